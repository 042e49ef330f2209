"""poricov.runtime.node.driver's inline dispatch: an event that finds the driver idle is handled on the
offering thread; order, timers, hand-over of unsafe actions and crashes stay as with post()."""
from __future__ import annotations

import threading
import time

import pytest

from poricov.agent.events import MessageReceived, PeerJoined, Publish, SetTimer, Subscribe, TimerFired
from poricov.runtime.bench.echo_core import Ping
from poricov.runtime.node.driver import Driver
from tests.runtime.test_zenoh_helpers import wait_for


class Link:
    """publish/subscribe recorder (what Driver needs of a transport), thread-safe."""

    def __init__(self):
        self.sent, self.subs, self.lock = [], [], threading.Lock()

    def publish(self, key, message):
        with self.lock:
            self.sent.append((key, message, threading.get_ident()))

    def subscribe(self, key_expr):
        with self.lock:
            self.subs.append((key_expr, threading.get_ident()))

    def unsubscribe(self, key_expr):
        pass


class Recording:
    """Handles MessageReceived(key, Ping): publishes the seq; key "gate" blocks until released;
    key "sub" asks for a Subscribe; key "timer" sets a timer; key "boom" raises."""

    def __init__(self):
        self.seen, self.threads = [], []
        self.gate, self.entered = threading.Event(), threading.Event()

    def handle(self, event, now):
        self.threads.append(threading.get_ident())
        if isinstance(event, TimerFired):
            self.seen.append(("timer", event.name))
            return [Publish("fired", Ping(1, -1))]
        if not isinstance(event, MessageReceived):
            return []
        self.seen.append(event.message.seq)
        if event.key == "gate":
            self.entered.set()
            assert self.gate.wait(5)
        if event.key == "sub":
            return [Subscribe("more"), Publish("after-sub", Ping(1, event.message.seq))]
        if event.key == "timer":
            return [SetTimer("soon", 0.05)]
        if event.key == "far":
            return [SetTimer("far", 60.0)]
        if event.key == "boom":
            raise ZeroDivisionError("core bug")
        if event.key == "busy":  # CPU-bound for seq/1000 s (thread CPU time, what inline_max_s counts)
            t0 = time.thread_time()
            while time.thread_time() - t0 < event.message.seq / 1000:
                pass
        return [Publish("out", Ping(1, event.message.seq))]


@pytest.fixture
def driver():
    made = []

    def make(inline=True):
        d = Driver(Recording(), Link(), inline=inline)
        made.append(d)
        return d.start()
    yield make
    for d in made:
        d.stop()


def test_an_idle_driver_handles_an_offer_on_the_offering_thread(driver):
    d = driver()
    d.offer(MessageReceived("k", Ping(2, 1)))
    assert d.machine.seen == [1] and d.machine.threads == [threading.get_ident()]
    assert d.transport.sent[0][2] == threading.get_ident()  # published on the spot
    assert d.statistics().inline_events == 1
    plain = driver(inline=False)
    plain.offer(MessageReceived("k", Ping(2, 1)))
    wait_for(lambda: plain.machine.seen == [1], 5, "the driver thread")
    assert plain.machine.threads != [threading.get_ident()] and plain.statistics().inline_events == 0


def test_offers_never_overtake_an_event_in_hand_or_queued(driver):
    d = driver()
    d.post(MessageReceived("gate", Ping(2, 0)))  # the driver thread takes it and blocks inside handle
    assert d.machine.entered.wait(5)
    d.post(MessageReceived("k", Ping(2, 1)))  # queued behind it
    for seq in (2, 3):  # offered while the core is busy and one event is queued: they queue too
        d.offer(MessageReceived("k", Ping(2, seq)))
    d.machine.gate.set()
    wait_for(lambda: len(d.machine.seen) == 4, 5, "every event")
    assert d.machine.seen == [0, 1, 2, 3]
    assert [m.seq for k, m, _ in d.transport.sent if k == "out"] == [0, 1, 2, 3]
    wait_for(lambda: d._pending == 0, 5, "the queue drained")
    d.offer(MessageReceived("k", Ping(2, 4)))  # idle again: inline
    assert d.machine.seen[-1] == 4 and d.machine.threads[-1] == threading.get_ident()


def test_offers_from_many_threads_keep_each_threads_order(driver):
    d = driver()
    n = 200

    def feed(base):
        for i in range(n):
            d.offer(MessageReceived("k", Ping(2, base + i)))
    threads = [threading.Thread(target=feed, args=(b,)) for b in (0, 10_000, 20_000)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    wait_for(lambda: len(d.machine.seen) == 3 * n, 10, "every event")
    for base in (0, 10_000, 20_000):
        mine = [s for s in d.machine.seen if base <= s < base + n]
        assert mine == list(range(base, base + n))  # per-sender FIFO, as Zenoh delivers


def test_unsafe_actions_of_an_inline_dispatch_run_on_the_driver_thread_in_order(driver):
    d = driver()
    d.offer(MessageReceived("sub", Ping(2, 7)))
    d.offer(MessageReceived("k", Ping(2, 8)))  # must wait for the handed-over actions
    wait_for(lambda: len(d.transport.sent) == 2, 5, "both publications")
    (sub_key, sub_thread), = d.transport.subs
    assert sub_key == "more" and sub_thread == d._thread.ident  # never declared on the offering thread
    assert [k for k, _m, _t in d.transport.sent] == ["after-sub", "out"]  # the list's order, then the next event


def test_a_timer_set_inline_wakes_the_sleeping_driver(driver):
    d = driver()
    time.sleep(0.05)  # the driver thread is asleep with no deadline
    t0 = time.monotonic()
    d.offer(MessageReceived("timer", Ping(2, 1)))
    wait_for(lambda: ("timer", "soon") in d.machine.seen, 5, "the timer")
    assert time.monotonic() - t0 < 2.0  # fired at ~50 ms, not at the next unrelated wake-up
    assert [k for k, _m, _t in d.transport.sent] == ["fired"]


def test_an_inline_dispatch_wakes_the_driver_only_for_an_earlier_timer(driver):
    """The driver thread sleeps toward its first timer; an inline dispatch that sets none earlier
    must not wake it (each wake is a thread switch and a fight for the GIL, once a round)."""
    d = driver()
    d.offer(MessageReceived("far", Ping(2, 0)))  # a first timer: the sleeping thread must re-aim
    wait_for(lambda: d.statistics().inline_wakes == 1 and d._waiting_until < float("inf"), 5, "re-aimed wait")
    for k in range(1, 41):
        d.offer(MessageReceived("k", Ping(2, k)))
        time.sleep(0.002)
    wait_for(lambda: len(d.transport.sent) == 40, 5, "40 pings handled")
    s = d.statistics()
    assert s.inline_events >= 30  # most found the driver idle and went inline …
    assert s.inline_wakes == 1  # … and none of them woke it
    d.offer(MessageReceived("timer", Ping(2, 99)))  # an earlier timer (50 ms) does
    wait_for(lambda: ("timer", "soon") in d.machine.seen, 5, "the 50 ms timer")
    assert d.statistics().inline_wakes == 2


def test_a_crash_in_an_inline_dispatch_stops_the_driver_and_is_reraised(driver):
    d = driver()
    d.offer(MessageReceived("boom", Ping(2, 1)))  # raises on this thread: caught, not propagated
    with pytest.raises(ZeroDivisionError):
        d.join(timeout=5)
    assert not d.running
    d.offer(MessageReceived("k", Ping(2, 2)))  # stopped: no inline dispatch any more
    assert d.machine.seen == [1]


def test_no_inline_dispatch_before_the_driver_runs():
    d = Driver(Recording(), Link(), inline=True)
    d.offer(PeerJoined(3))  # not started: queued for the driver thread
    assert d.machine.seen == [] and d.queue.qsize() == 1


def test_an_offer_waits_for_an_event_posted_before_it_even_with_the_core_free():
    """The driver thread may have an event out of the queue but not yet in hand (or not have woken
    for it yet): the core is free, yet an offer must queue behind it."""
    d = Driver(Recording(), Link(), inline=True)
    d._thread = threading.current_thread()  # "running", but this thread never takes from the queue
    d.post(MessageReceived("k", Ping(2, 1)))
    d.offer(MessageReceived("k", Ping(2, 2)))
    assert d.machine.seen == [] and d.queue.qsize() == 2
    d._thread = None
    d.start()
    wait_for(lambda: len(d.machine.seen) == 2, 5, "both events")
    d.stop()
    assert d.machine.seen == [1, 2]


def test_the_inline_predicate_is_asked_holding_the_core_and_can_refuse(driver):
    asked = []

    def only_odd(event):
        asked.append(d._core.locked())
        return event.message.seq % 2 == 1

    d = Driver(Recording(), Link(), inline=only_odd).start()
    try:
        d.offer(MessageReceived("k", Ping(2, 1)))
        assert d.machine.threads == [threading.get_ident()]
        d.offer(MessageReceived("k", Ping(2, 2)))  # refused: the driver thread handles it
        wait_for(lambda: len(d.machine.seen) == 2, 5, "the refused event")
        assert d.machine.threads[1] == d._thread.ident and asked == [True, True]
    finally:
        d.stop()


def test_agents_go_inline_only_while_covering():
    from poricov.runtime.node.process import inline_while_covering

    class Core:
        state = "map"
    core = Core()
    ok = inline_while_covering(core)
    assert not ok(None)
    core.state = "cover"
    assert ok(None)
    assert not inline_while_covering(object())(None)


def test_a_long_inline_handling_turns_inline_dispatch_off():
    """DESIGN §4: a slow callback stalls the whole Zenoh session — past inline_max_s, queue."""
    d = Driver(Recording(), Link(), inline=True, inline_max_s=0.05).start()
    try:
        d.machine.gate.set()
        d.offer(MessageReceived("k", Ping(2, 1)))  # quick: inline, stays on
        assert d.inline and d.statistics().inline_off_after_s is None
        d.offer(MessageReceived("busy", Ping(2, 150)))  # 0.15 s of CPU on this thread
        assert not d.inline and d.statistics().inline_off_after_s >= 0.1
        d.offer(MessageReceived("k", Ping(2, 3)))
        wait_for(lambda: len(d.machine.seen) == 3, 5, "the queued event")
        assert d.machine.threads[2] == d._thread.ident  # queued now, not inline
    finally:
        d.stop()


def test_an_inline_handling_that_only_waits_leaves_inline_dispatch_on():
    """A handling stopped from outside — SIGSTOP (a pause fault, bench-runtime's turns) or waiting
    for a core — is long by the clock, not by its own work: by wall time one such stop turned
    inline dispatch off for the rest of a run."""
    d = Driver(Recording(), Link(), inline=True, inline_max_s=0.05).start()
    try:
        threading.Timer(0.2, d.machine.gate.set).start()
        d.offer(MessageReceived("gate", Ping(2, 1)))  # 0.2 s on this thread, ~no CPU
        assert d.inline and d.statistics().inline_off_after_s is None
        d.offer(MessageReceived("k", Ping(2, 2)))
        assert d.machine.threads == [threading.get_ident()] * 2  # still inline
    finally:
        d.stop()
