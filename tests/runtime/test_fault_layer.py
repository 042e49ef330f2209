"""The per-agent fault layer lets the supervisor's orders through; overlapping faults on one agent
compose; a link re-opened (a re-dial) keeps its subscribers and token; a process stopped past its
lease re-dials on SIGCONT and its peer hears it again."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

from poricov.agent.events import CommandReceived, MessageReceived
from poricov.protocol import codec
from poricov.protocol.keys import agent_key, cmd_key
from poricov.protocol.messages import Command, PartitionState, envelope
from poricov.runtime.chaos.faults import combine_settings
from poricov.runtime.node.transport import FaultSettings, Transport
from tests.runtime.test_zenoh_helpers import time_limit, wait_for
from tests.runtime.test_zenoh_transport import FakeLink


def test_commands_pass_a_partition_and_total_loss_round_data_does_not():
    got = []
    link = FakeLink()
    tr = Transport(link, codec, got.append, swarm="s", agent_id=1)
    for k in (cmd_key("s", 1), agent_key("s", 2, "partition")):
        tr.subscribe(k)
    tr.set_faults(FaultSettings(loss=1.0, group=frozenset({1})))
    crash = Command(envelope("s", 0), action="fault", kind="crash", params={})
    link.subs[cmd_key("s", 1)](cmd_key("s", 1), codec.encode(crash))
    state = PartitionState(envelope("s", 2, round=3), psi=1.0, m=None, p_xi=None)
    link.subs[agent_key("s", 2, "partition")](agent_key("s", 2, "partition"), codec.encode(state))
    assert [type(e) for e in got] == [CommandReceived] and got[0].command == crash
    assert not any(isinstance(e, MessageReceived) for e in got) and tr.statistics().dropped_by_faults == 1
    tr.close()


def test_overlapping_faults_on_one_agent_compose():
    part = FaultSettings(group=frozenset({1, 2, 3}))
    lossy = FaultSettings(loss=0.2, delay_s=0.01, jitter_s=0.005, seed=4)
    worse = FaultSettings(loss=0.5, delay_s=0.02, group=frozenset({2, 3, 4}))
    c = combine_settings([part, lossy, worse])
    assert abs(c.loss - (1 - 0.8 * 0.5)) < 1e-12 and abs(c.delay_s - 0.03) < 1e-12 and c.jitter_s == 0.005
    assert c.group == frozenset({2, 3}) and c.seed == 4
    assert combine_settings([]).passthrough and combine_settings([part]).group == part.group


def _link(port, connect=()):
    from poricov.runtime.node.session import LOOPBACK_CONFIG, ZenohLink, load_config

    return ZenohLink(load_config(LOOPBACK_CONFIG, listen=[f"tcp/127.0.0.1:{port}"],
                                 connect=[f"tcp/127.0.0.1:{p}" for p in connect], multicast=False))


def test_a_reopened_link_keeps_its_subscribers_and_token_and_can_publish():
    with time_limit(60):
        a, b = _link(19781), _link(19782, connect=(19781,))
        try:
            heard, peers = [], []
            a.subscribe("poricov/ro/x", lambda k, d: heard.append(d))
            a.declare_alive("ro", 1)
            b.watch_peers("ro", lambda i, alive: peers.append((i, alive)))
            wait_for(lambda: (1, True) in peers, 10, "a's token at b")
            wait_for(lambda: b.put("poricov/ro/x", b"1") or heard, 10, "a hears b")
            a.reopen()
            assert a.reopened == 1
            wait_for(lambda: peers.count((1, True)) >= 2, 10, "a's token back at b after the re-open")
            assert (1, False) in peers  # it went (the old session's token), then came back
            heard.clear()
            wait_for(lambda: b.put("poricov/ro/x", b"2") or heard, 10, "a hears b on its new session")
            got = []
            b.subscribe("poricov/ro/y", lambda k, d: got.append(d))
            wait_for(lambda: a.put("poricov/ro/y", b"3") or got, 10, "b hears a's new session")
        finally:
            a.close()
            b.close()


def test_the_cores_reconnect_re_opens_the_session_off_the_drivers_thread():
    """Transport.reconnect (the core's Reconnect action) re-opens the link on a thread of its own:
    the caller returns at once, the peer sees our token go and come back, and we hear it again."""
    with time_limit(60):
        a, b = _link(19785), _link(19786, connect=(19785,))
        tr = Transport(a, codec, lambda e: None, swarm="rc", agent_id=1)
        try:
            heard, peers = [], []
            a.subscribe("poricov/rc/x", lambda k, d: heard.append(d))
            a.declare_alive("rc", 1)
            b.watch_peers("rc", lambda i, alive: peers.append((i, alive)))
            wait_for(lambda: (1, True) in peers, 10, "a's token at b")
            tr.reconnect()
            wait_for(lambda: a.reopened == 1, 20, "the re-open")
            wait_for(lambda: peers.count((1, True)) >= 2, 10, "a's token back at b after the re-open")
            assert (1, False) in peers
            wait_for(lambda: b.put("poricov/rc/x", b"1") or heard, 10, "a hears b on its new session")
        finally:
            tr.close()
            b.close()


CHILD = textwrap.dedent("""
    import sys, time
    from poricov.runtime.node.session import LOOPBACK_CONFIG, ZenohLink, load_config
    link = ZenohLink(load_config(LOOPBACK_CONFIG, listen=["tcp/127.0.0.1:19784"],
                                 connect=["tcp/127.0.0.1:19783"], multicast=False))
    link.declare_alive("rs", 2)
    link.watch_for_stops(on_reopen=lambda: print("reopened", flush=True))
    print("up", flush=True)
    time.sleep(60)
""")


def test_a_process_stopped_past_its_lease_re_dials_and_is_heard_again(procs):
    with time_limit(90):
        me = _link(19783)
        try:
            peers = []
            me.watch_peers("rs", lambda i, alive: peers.append((time.monotonic(), i, alive)))
            child = procs.popen([sys.executable, "-c", CHILD], stdout=subprocess.PIPE, text=True)
            assert child.stdout.readline().strip() == "up"
            wait_for(lambda: any(i == 2 and alive for _, i, alive in peers), 20, "the child's token")
            os.killpg(child.pid, signal.SIGSTOP)
            wait_for(lambda: any(i == 2 and not alive for _, i, alive in peers), 10, "the lease running out")
            time.sleep(1.0)
            resumed = time.monotonic()
            os.killpg(child.pid, signal.SIGCONT)
            assert child.stdout.readline().strip() == "reopened"  # the stop watch re-dialled
            wait_for(lambda: any(t > resumed and i == 2 and alive for t, i, alive in peers), 10,
                     "the child's token back after SIGCONT")
        finally:
            me.close()
