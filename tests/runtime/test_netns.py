"""poricov.runtime.chaos.netns: a virtual network of hosts in Linux network namespaces.

Real namespaces, veth pairs, a bridge, TCP between hosts (a tiny Python echo server inside one
host, a client inside another); link cut/restore, partition/heal, tc tbf; teardown, atexit and
stale clean-up. Skips with the probe's reason where namespaces cannot be made."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import pytest

from poricov.runtime.chaos import netns
from poricov.runtime.chaos.netns import NetemUnavailable, VirtualNetwork
from poricov.runtime.node.procmem import pid_alive
from tests.paths import REPO
from tests.runtime.test_zenoh_helpers import time_limit

REASON = netns.skip_reason()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")

PORT = 9000  # inside the hosts' own namespaces: never the machine's loopback
SERVER = textwrap.dedent("""
    import socket, sys
    s = socket.socket(); s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("0.0.0.0", int(sys.argv[1]))); s.listen(16)
    print("ready", flush=True)
    while True:
        c, _ = s.accept()
        while True:
            b = c.recv(65536)
            if not b:
                break
        c.sendall(b"ok"); c.close()
""")
CLIENT = textwrap.dedent("""
    import socket, sys
    s = socket.create_connection((sys.argv[1], int(sys.argv[2])), timeout=float(sys.argv[3]))
    s.sendall(b"x" * int(sys.argv[4])); s.shutdown(socket.SHUT_WR)
    print(s.recv(2).decode())
""")


def serve(net: VirtualNetwork, h: int) -> subprocess.Popen:
    p = net.popen(h, [sys.executable, "-c", SERVER, str(PORT)], stdout=subprocess.PIPE, text=True)
    assert p.stdout.readline().strip() == "ready"
    return p


def reach(net: VirtualNetwork, a: int, b: int, timeout: float = 1.0, nbytes: int = 10) -> bool:
    """True when host a can open a TCP connection to host b and get the echo server's answer."""
    r = net.run(a, [sys.executable, "-c", CLIENT, net.address(b), str(PORT), str(timeout), str(nbytes)],
                check=False, timeout=timeout + 60)
    return r.returncode == 0 and r.stdout.strip() == "ok"


def test_capability_says_what_works_and_why_not():
    cap = netns.capability()
    assert cap.ok and cap.reason is None
    assert cap.tbf or cap.tbf_reason
    if not cap.netem:  # this kernel: no sch_netem — the reason names it
        assert "netem" in cap.netem_reason and "unknown" in cap.netem_reason.lower()


def test_hosts_have_their_own_addresses_and_reach_each_other_then_everything_is_deleted():
    with time_limit(60):
        with VirtualNetwork(3) as net:
            names = net.namespaces()
            assert set(names) <= set(netns.our_namespaces())
            for h in (1, 2, 3):
                out = net.run(h, ["ip", "-4", "-o", "addr", "show", "dev", "eth0"]).stdout
                assert f"inet 10.231.0.{h}/24" in out
            for h in (2, 3):
                serve(net, h)
            assert reach(net, 1, 2) and reach(net, 1, 3) and reach(net, 3, 2)
            # the root namespace does not see the hosts' network
            r = subprocess.run([sys.executable, "-c", CLIENT, "10.231.0.2", str(PORT), "0.5", "1"],
                               capture_output=True, text=True)
            assert r.returncode != 0
            inside = netns.ns_pids(net.host(2).ns)
            assert inside
        assert not set(names) & set(netns.our_namespaces())
        for pid in inside:  # teardown killed what ran inside
            assert not pid_alive(pid)


def test_cut_and_restore_a_hosts_link():
    with time_limit(60), VirtualNetwork(3) as net:
        serve(net, 3)
        serve(net, 1)
        assert reach(net, 1, 3)
        net.cut(3)
        assert not net.link_up(3)
        assert not reach(net, 1, 3) and not reach(net, 2, 3)
        assert not reach(net, 3, 1)
        serve(net, 2)
        assert reach(net, 1, 2)  # the others still talk
        net.restore(3)
        assert net.link_up(3)
        assert reach(net, 1, 3) and reach(net, 3, 1)


def test_partition_into_groups_and_heal():
    with time_limit(90), VirtualNetwork(4) as net:
        for h in (1, 2, 3, 4):
            serve(net, h)
        net.partition([[1, 2], [3, 4]])
        assert net.bridge_of(1) == net.bridge_of(2) != net.bridge_of(3) == net.bridge_of(4)
        assert reach(net, 1, 2) and reach(net, 3, 4)
        assert not reach(net, 1, 3) and not reach(net, 4, 2)
        net.partition([[1], [2, 3, 4]])  # re-partition replaces the previous one
        assert not reach(net, 1, 2) and reach(net, 2, 3)
        net.heal()
        assert {net.bridge_of(h) for h in (1, 2, 3, 4)} == {"br0"}
        assert reach(net, 1, 3) and reach(net, 4, 1)
        with pytest.raises(ValueError):
            net.partition([[1, 2], [2, 3]])


def _tbf_stats(net: VirtualNetwork, h: int) -> tuple[int, int]:
    """(bytes sent, overlimits) of the tbf on host h's hub port (traffic towards host h)."""
    out = subprocess.run(["ip", "netns", "exec", net.hub, "tc", "-s", "qdisc", "show", "dev", net.host(h).port],
                         capture_output=True, text=True, check=True).stdout
    assert "tbf" in out, out
    import re

    sent = int(re.search(r"Sent (\d+) bytes", out).group(1))
    over = int(re.search(r"overlimits (\d+)", out).group(1))
    return sent, over


def test_tbf_rate_limit_shapes_the_link_and_is_removed():
    if not netns.capability().tbf:
        pytest.skip(f"tc tbf unavailable: {netns.capability().tbf_reason}")
    with time_limit(90), VirtualNetwork(2) as net:
        serve(net, 2)
        net.rate_limit(2, rate="2mbit", burst="16kbit", latency="400ms")
        assert "tbf" in net.qdisc(2) and "rate 2Mbit" in net.qdisc(2)
        # 300 kB through a 2 kB bucket: the shaper must hold packets back (overlimits), not drop the data
        assert reach(net, 1, 2, timeout=20.0, nbytes=300_000)
        sent, over = _tbf_stats(net, 2)
        assert sent >= 300_000 and over > 0
        q = net.qdisc_stats(2)
        assert q["ingress"]["kind"] == "tbf" and q["ingress"]["sent_bytes"] >= 300_000 and q["ingress"]["overlimits"] > 0
        net.clear_qdisc(2)
        assert "tbf" not in net.qdisc(2)
        assert reach(net, 1, 2)
        with pytest.raises(ValueError, match="cannot hold one"):  # a bucket smaller than a frame
            net.rate_limit(2, rate="1mbit", burst="4kbit")
        assert netns.tc_bytes("32kbit") == 4096 and netns.tc_bytes("2kb") == 2048


def test_netem_is_refused_with_the_kernels_reason_where_missing():
    cap = netns.capability()
    with VirtualNetwork(2) as net:
        if cap.netem:
            net.netem(2, delay_ms=5, loss_pct=1)
            assert "netem" in net.qdisc(2)
        else:
            with pytest.raises(NetemUnavailable, match="CONFIG_NET_SCH_NETEM"):
                net.netem(2, delay_ms=50, jitter_ms=20, loss_pct=20)
            assert "netem" not in net.qdisc(2)
            pytest.skip(cap.netem_reason)


def test_two_networks_at_once_never_collide():
    with time_limit(60), VirtualNetwork(2) as a, VirtualNetwork(2) as b:
        assert not set(a.namespaces()) & set(b.namespaces())
        serve(a, 2)
        serve(b, 2)
        a.cut(2)  # a fault in one run does not touch the other
        assert not reach(a, 1, 2) and reach(b, 1, 2)


BUILDER = textwrap.dedent("""
    import sys, time
    from poricov.runtime.chaos.netns import VirtualNetwork
    net = VirtualNetwork(2).build()
    print(" ".join(net.namespaces()), flush=True)
    if sys.argv[1] == "hang":
        time.sleep(600)
""")


def _builder(mode: str) -> tuple[subprocess.Popen, list[str]]:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.Popen([sys.executable, "-c", BUILDER, mode], cwd=str(REPO), env=env, stdout=subprocess.PIPE,
                         text=True, start_new_session=True)
    return p, p.stdout.readline().split()


def test_atexit_tears_down_a_network_left_open():
    with time_limit(60):
        p, names = _builder("exit")
        assert len(names) == 3
        assert p.wait(timeout=30) == 0
        assert not set(names) & set(netns.our_namespaces())


def test_an_aborted_runs_namespaces_are_cleaned_up_as_stale():
    with time_limit(60):
        p, names = _builder("hang")
        try:
            assert set(names) <= set(netns.our_namespaces())
            assert not set(names) & set(netns.cleanup_stale())  # its owner is alive: kept
            assert set(names) <= set(netns.our_namespaces())
        finally:
            os.killpg(p.pid, signal.SIGKILL)  # no atexit, no teardown
            p.wait(timeout=10)
        gone = netns.cleanup_stale()
        assert set(names) <= set(gone)
        assert not set(names) & set(netns.our_namespaces())


def test_unusable_host_numbers_and_sizes_are_refused():
    with pytest.raises(ValueError):
        VirtualNetwork(0)
    net = VirtualNetwork(2)
    with pytest.raises(ValueError, match="no host 3"):
        net.prefix(3)
    with pytest.raises(ValueError):
        VirtualNetwork(2, tag="other-name")
