"""Transport and driver: real Zenoh sessions between real processes on loopback (fixed ports,
multicast off), plus the driver's timers and the fault layer in memory."""
from __future__ import annotations

import json
import os
import signal
import time
from dataclasses import dataclass

import pytest

from poricov.agent.events import (CancelTimer, MessageReceived, PeerJoined, PeerLeft, Publish, SetTimer, Stop,
                                  Subscribe, TimerFired)
from poricov.runtime.bench.echo_core import Ping, TinyCodec
from poricov.runtime.node.driver import Driver
from poricov.runtime.node.transport import FaultSettings, Transport
from tests.runtime.test_zenoh_helpers import find_log, time_limit, wait_for
ECHO = "poricov.runtime.bench.echo_core:echo_machine"
PING = "poricov.runtime.bench.echo_core:ping_machine"


def test_two_processes_exchange_messages_through_the_driver(tmp_path, procs):
    with time_limit(40):
        echo = procs.agent(tmp_path / "a1", "tx1", 1, 17611, [17612], ECHO)
        ping = procs.agent(tmp_path / "a2", "tx1", 2, 17612, [17611], PING, target=1, rounds=100)
        assert ping.wait(timeout=30) == 0
        rtt = find_log(tmp_path / "a2" / "events.jsonl", "rtt")
        assert rtt is not None and rtt["n"] == 100
        assert 0 < rtt["median_s"] < 0.05
        os.killpg(echo.pid, signal.SIGTERM)
        assert echo.wait(timeout=10) == 0
        summary = json.loads((tmp_path / "a1" / "agent.json").read_text())
        assert summary["transport"]["received"] >= 120  # 20 warm-up + 100 measured pings
        assert summary["transport"]["published"] == summary["transport"]["received"]
        assert summary["driver"]["by_event"]["MessageReceived"] >= 120


def test_garbage_on_a_subscribed_key_is_counted_never_fatal(tmp_path, procs):
    """Random bytes, truncated and wrong-version messages: rejected per reason, agent still answers."""
    import random

    from poricov.runtime.node.session import ZenohLink, load_config, loopback_endpoint, LOOPBACK_CONFIG

    with time_limit(40):
        echo = procs.agent(tmp_path / "a1", "tx2", 1, 17621, [17622], ECHO)
        link = ZenohLink(load_config(LOOPBACK_CONFIG, listen=[loopback_endpoint(17622)],
                                     connect=[loopback_endpoint(17621)], multicast=False))
        try:
            got = []
            link.subscribe("poricov/tx2/pong/1", lambda k, d: got.append(d))
            alive = []
            link.watch_peers("tx2", lambda i, a: alive.append((i, a)))
            wait_for(lambda: (1, True) in alive, 20, "echo agent's liveliness token")
            rng = random.Random(1)
            good = TinyCodec.encode(Ping(9, 7, b"x"))
            bad = [bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 64))) for _ in range(200)]
            bad += [good[:-3], b"\x94\x02\x09\x07\xc4\x01x"]  # truncated; version 2
            for payload in bad:
                link.put("poricov/tx2/ping/9", payload)
            wait_for(lambda: link.put("poricov/tx2/ping/9", good) or got, 10, "a pong after the garbage")
        finally:
            link.close()
        os.killpg(echo.pid, signal.SIGTERM)
        assert echo.wait(timeout=10) == 0
        t = json.loads((tmp_path / "a1" / "agent.json").read_text())["transport"]
        assert sum(t["rejected"].values()) + t["published"] >= len(bad)  # random bytes may decode
        assert t["rejected"].get("version") == 1
        assert t["rejected"].get("malformed", 0) >= 1
        assert TinyCodec.decode(got[0]).seq == 7


# -- in memory: driver timers, crash propagation, fault layer ------------------------------------

class FakeLink:
    def __init__(self):
        self.sent, self.subs = [], {}

    def put(self, key, payload):
        self.sent.append((key, payload))

    def subscribe(self, key_expr, on_bytes, max_bytes=None, on_oversize=None):
        self.subs[key_expr] = on_bytes
        self.limits = getattr(self, "limits", {})
        self.limits[key_expr] = (max_bytes, on_oversize)

    def unsubscribe(self, key_expr):
        self.subs.pop(key_expr, None)

    def watch_peers(self, swarm, on_change, exclude=None):
        self.on_peer = on_change

    def statistics(self):
        from poricov.runtime.node.session import LinkStatistics
        return LinkStatistics(len(self.sent), 0, 0, 0)

    def close(self):
        pass


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


class TimerMachine:
    def __init__(self):
        self.seen = []

    def handle(self, event, now):
        self.seen.append((type(event).__name__, getattr(event, "name", None), now))
        if isinstance(event, MessageReceived):
            return [SetTimer("a", 2.0), SetTimer("b", 1.0), SetTimer("c", 3.0), CancelTimer("c"),
                    SetTimer("b", 0.5)]  # re-arm replaces
        return []


def test_driver_timers_fire_in_deadline_order_and_cancel_and_rearm():
    clock = Clock()
    m = TimerMachine()
    d = Driver(m, FakeLink(), clock=clock)
    d.post(MessageReceived("k", None))
    d.queue.put(None)  # one loop turn handles the message: emulate with _dispatch
    d._dispatch(d.queue.get())
    d.queue.get()
    for t in (100.4, 100.6, 101.5, 102.1, 104.0):
        clock.t = t
        d._fire_due_timers()
    fired = [(n, now) for kind, n, now in m.seen if kind == "TimerFired"]
    assert fired == [("b", 100.6), ("a", 102.1)]


def test_driver_sends_deferred_publishes_after_the_following_ones_but_never_past_other_actions():
    """defer/overtake hooks (agent_process: Metrics / PartitionState+Position): a round's Metrics
    goes after the round's data (peers first), but before any SetTimer/Log/Stop or any other
    publication that follows, and nothing is dropped."""
    link = FakeLink()
    tr = Transport(link, TinyCodec, None, swarm="s", agent_id=1)
    d = Driver(TimerMachine(), tr, defer=lambda a: a.key.startswith("metrics"),
               overtake=lambda a: a.key in ("partition", "position"))
    d.execute([Publish("metrics/1", Ping(1, 0)), Publish("partition", Ping(1, 1)), Publish("position", Ping(1, 2)),
               SetTimer("t", 5.0), Publish("metrics/1", Ping(1, 3)), Publish("partition", Ping(1, 4)),
               Publish("metrics/1", Ping(1, 5)), Publish("ring", Ping(1, 6)), Publish("position", Ping(1, 7))])
    # round data overtakes a Metrics; a timer or another publication (ring) does not
    assert [TinyCodec.decode(p).seq for _k, p in link.sent] == [1, 2, 0, 4, 3, 5, 6, 7]
    assert "t" in d._timers  # the timer was set between the two groups
    plain = Driver(TimerMachine(), tr)
    link.sent.clear()
    plain.execute([Publish("metrics/1", Ping(1, 0)), Publish("partition", Ping(1, 1))])
    assert [TinyCodec.decode(p).seq for _k, p in link.sent] == [0, 1]  # no hook: in order


def test_driver_runs_on_its_thread_and_publishes():
    class Echo:
        codec = TinyCodec

        def handle(self, event, now):
            if isinstance(event, MessageReceived):
                return [Publish("out", Ping(1, event.message.seq)), SetTimer("t", 0.01)]
            if isinstance(event, TimerFired):
                return [Publish("timer", Ping(1, -1))]
            return []

    link = FakeLink()
    tr = Transport(link, TinyCodec, None, swarm="s", agent_id=1)
    d = Driver(Echo(), tr)
    tr.sink = d.post
    d.execute([Subscribe("in")])
    d.start()
    link.subs["in"]("in", TinyCodec.encode(Ping(2, 5)))
    wait_for(lambda: len(link.sent) == 2, 5, "publish and timer publish")
    d.stop()
    assert [k for k, _ in link.sent] == ["out", "timer"]
    assert TinyCodec.decode(link.sent[0][1]).seq == 5


def test_driver_carries_out_actions_by_their_class_not_their_name():
    """The core's Publish goes out and its Stop ends the driver; a record that is only named
    Publish is an unknown action; a class given in action_handlers goes to its handler."""
    @dataclass(frozen=True)
    class LookAlike:
        key: str
        message: object

    LookAlike.__name__ = "Publish"

    class Beep:
        pass

    class Sent:
        def __init__(self):
            self.out = []

        def publish(self, key, message):
            self.out.append((key, message))

    class Core:
        def handle(self, event, now):
            return [Publish("k", 1), LookAlike("k", 2), Beep(), Stop("converged"), Publish("k", 3)]

    beeps, sent = [], Sent()
    d = Driver(Core(), sent, action_handlers={Beep: beeps.append})
    d._dispatch(MessageReceived("in", None))
    assert sent.out == [("k", 1)]  # … and nothing after the Stop
    assert len(beeps) == 1 and d.statistics().unknown_actions == {"Publish": 1}
    assert d._stopping.is_set()


def test_a_crash_in_the_core_stops_the_driver_and_is_reraised():
    class Boom:
        def handle(self, event, now):
            raise ZeroDivisionError("core bug")

    d = Driver(Boom(), FakeLink()).start()
    d.post(PeerJoined(3))
    with pytest.raises(ZeroDivisionError):
        d.join(timeout=5)
    assert not d.running


def test_fault_layer_loss_duplicate_delay_and_partition():
    got = []
    link = FakeLink()
    tr = Transport(link, TinyCodec, got.append, swarm="s", agent_id=1)
    tr.subscribe("k")
    tr.watch_peers()
    deliver = link.subs["k"]
    deliver("k", TinyCodec.encode(Ping(2, 0)))
    assert len(got) == 1  # pass-through by default
    tr.set_faults(FaultSettings(loss=1.0))
    deliver("k", TinyCodec.encode(Ping(2, 1)))
    assert len(got) == 1 and tr.statistics().dropped_by_faults == 1
    tr.set_faults(FaultSettings(duplicate=1.0))
    deliver("k", TinyCodec.encode(Ping(2, 2)))
    assert [e.message.seq for e in got[1:]] == [2, 2]
    tr.set_faults(FaultSettings(delay_s=0.05))
    t0 = time.monotonic()
    deliver("k", TinyCodec.encode(Ping(2, 3)))
    wait_for(lambda: len(got) == 4, 2, "the delayed message")
    assert time.monotonic() - t0 >= 0.045
    # partition: peers 2 and 3 alive; we (1) may hear only 3 → PeerLeft(2); heal → PeerJoined(2)
    link.on_peer(2, True)
    link.on_peer(3, True)
    got.clear()
    tr.set_faults(FaultSettings(group=frozenset({1, 3})))
    assert got == [PeerLeft(2)]
    deliver("k", TinyCodec.encode(Ping(2, 4)))
    deliver("k", TinyCodec.encode(Ping(3, 5)))
    assert [getattr(e, "message", None) for e in got[1:]] == [Ping(3, 5)]
    tr.set_faults(FaultSettings())
    assert got[-1] == PeerJoined(2)
    tr.close()


def test_decode_errors_are_counted_per_reason():
    got = []
    link = FakeLink()
    tr = Transport(link, TinyCodec, got.append, swarm="s", agent_id=1)
    tr.subscribe("k")
    for payload in (b"\xc1", b"\x93\x01\x02\x03", msgpack_packb([3, 1, 1, b""])):
        link.subs["k"]("k", payload)
    assert got == []
    assert tr.statistics().rejected == {"malformed": 1, "shape": 1, "version": 1}


def test_a_payload_over_the_codecs_limit_is_counted_without_being_copied_out_of_zenoh():
    """ZenohLink.subscribe(max_bytes=…): a larger sample goes to on_oversize(key, size), never to
    on_bytes (no Python copy of it); the transport passes the codec's MAX_MESSAGE_BYTES and counts
    such a payload as "oversize"."""
    from poricov.protocol import codec
    from poricov.runtime.node.session import ZenohLink, load_config, loopback_endpoint, LOOPBACK_CONFIG

    link = FakeLink()
    tr = Transport(link, codec, [].append, swarm="s", agent_id=1)
    tr.subscribe("k")
    max_bytes, on_oversize = link.limits["k"]
    assert max_bytes == codec.MAX_MESSAGE_BYTES
    on_oversize("k", max_bytes + 1)
    assert tr.statistics().rejected == {"oversize": 1}
    with time_limit(40):
        a = ZenohLink(load_config(LOOPBACK_CONFIG, listen=[loopback_endpoint(17650)], multicast=False))
        b = ZenohLink(load_config(LOOPBACK_CONFIG, listen=[loopback_endpoint(17651)],
                                  connect=[loopback_endpoint(17650)], multicast=False))
        try:
            small, big = [], []
            a.subscribe("poricov/ov/x", lambda k, d: small.append(d), max_bytes=1000,
                        on_oversize=lambda k, n: big.append((k, n)))
            wait_for(lambda: b.put("poricov/ov/x", b"warm") or small, 20, "a first sample")
            b.put("poricov/ov/x", b"y" * 5000)
            b.put("poricov/ov/x", b"z" * 1000)
            wait_for(lambda: len(small) >= 2 and b"z" * 1000 in small, 20, "the payload at the limit")
            assert big == [("poricov/ov/x", 5000)] and all(len(d) <= 1000 for d in small)
            s = a.statistics()
            assert s.received == len(small) + 1 and s.received_bytes == sum(map(len, small)) + 5000
        finally:
            b.close()
            a.close()


def msgpack_packb(x):
    import msgpack
    return msgpack.packb(x, use_bin_type=True)


def test_driver_round_records_tell_computing_from_waiting():
    """driver.rounds: (round, handle s, execute s, start, handle CPU s, execute CPU s) — a handle that
    spins is all CPU, one that sleeps (as one pre-empted or waiting for the GIL would) is not."""
    import time as _time

    class Rounds:
        codec = TinyCodec

        def handle(self, event, now):
            seq = event.message.seq
            if seq == 0:
                end = _time.thread_time() + 0.02
                while _time.thread_time() < end:
                    pass
            else:
                _time.sleep(0.02)
            return [Publish("partition", Ping(1, seq))]

    tr = Transport(FakeLink(), TinyCodec, None, swarm="s", agent_id=1)
    d = Driver(Rounds(), tr, round_of=lambda actions: actions[0].message.seq)
    for seq in (0, 1):
        d._dispatch(MessageReceived("in", Ping(2, seq)))
    (r0, h0, x0, _t0, c0, xc0), (r1, h1, _x1, _t1, c1, _xc1) = d.statistics().rounds
    assert (r0, r1) == (0, 1)
    assert c0 >= 0.02 and c0 <= h0 + 1e-3  # spun: on a core the whole handle
    assert h1 >= 0.02 and c1 < 0.5 * h1  # slept: the handle's wall time was not CPU
    assert 0 <= xc0 <= x0 + 1e-3


def test_driver_round_records_are_a_ring_buffer_of_the_latest():
    """driver.rounds keeps the latest MAX_ROUND_RECORDS rounds (memory stays flat however long the
    run); rounds_timed counts every timed round."""

    class Rounds:
        codec = TinyCodec

        def handle(self, event, now):
            return [Publish("partition", Ping(1, event.message.seq))]

    class SmallDriver(Driver):
        MAX_ROUND_RECORDS = 3

    tr = Transport(FakeLink(), TinyCodec, None, swarm="s", agent_id=1)
    d = SmallDriver(Rounds(), tr, round_of=lambda actions: actions[0].message.seq)
    for seq in range(10):
        d._dispatch(MessageReceived("in", Ping(2, seq)))
    stats = d.statistics()
    assert [r[0] for r in stats.rounds] == [7, 8, 9]
    assert stats.rounds_timed == 10
