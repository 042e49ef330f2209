"""The driver: one thread that feeds the sans-I/O agent core and carries out what it asks.

Everything reaches the core through one queue (queue.SimpleQueue) — Zenoh callbacks (via
poricov.runtime.node.transport) enqueue, or with inline dispatch (below) run the core themselves when it is
idle — and the core's actions are executed in order, one event at a time (the `_core` lock):
Publish, Subscribe/Unsubscribe, SetTimer/CancelTimer (serviced by this loop's own wait, no
timer threads), Log. Actions are dispatched on their class (a table keyed by the classes of
poricov.agent.events, plus any the caller adds: Stop, Crash, a body command). An exception in the
core stops the driver and is re-raised by `join()` (a crashed agent must look crashed, not hang).

Inline dispatch (`inline=True`; the sink is then `offer`): an event offered while the driver is
idle — nothing queued or in hand — is handled on the offering thread (a Zenoh callback) instead
of waking the driver thread: one thread hand-off less per message, the cost that dominated a
2-agent lockstep round's runtime overhead after the compute (bench-runtime). Order is kept: an
event goes inline only when every event posted before it has been handled (`_pending` == 0)
and no other thread holds the core (`_core`, which every dispatch and timer holds). Inline, the
actions Publish, SetTimer, CancelTimer and Log are carried out on the spot; a list with any
other action (Subscribe — no Zenoh declarations inside a Zenoh callback —, Stop, Crash, a body
command) is handed whole to the driver thread, ahead of anything offered later. A timer set
inline earlier than the driver thread's wait wakes it.

DESIGN §4: a slow callback stalls the whole Zenoh session, hence "callbacks only enqueue". An
inline dispatch holds the session for one event's handling — in the agents only while covering
(a 2-agent round ~1.3 ms; 24 agents on 2 cores: 6 ms median, 31 ms p90), when the core could do
nothing else anyway, and far below the link lease (3 s). A handling that takes longer than
`inline_max_s` (default 0.5 s) of the thread's CPU time turns inline dispatch off for good
(`inline_off_after_s` in the statistics): from then on every event is queued. CPU time, not wall
time: a process stopped mid-handling (SIGSTOP: a pause fault, bench-runtime's turns) or waiting for
a core is not slow — by wall time one such stop turned it off for the rest of the run (bench-runtime:
one of the two agents in every measurement, which then ran every round through the queue).
"""
from __future__ import annotations

import heapq
import queue
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Any, Callable, Protocol

from poricov.agent.events import CancelTimer, Log, Publish, SetTimer, Stop, Subscribe, Tick, TimerFired, Unsubscribe

_STOP = object()
_WAKE = object()  # re-compute the wait (an inline dispatch set an earlier timer)
INLINE_ACTIONS = frozenset({Publish, SetTimer, CancelTimer, Log})  # safe on a Zenoh callback thread


class Machine(Protocol):
    """What the driver needs of an agent core: `handle(event, now) -> list[Action]` (and, if it has
    one, `start(now) -> list[Action]`), events and actions those of poricov.agent.events."""

    def handle(self, event: Any, now: float) -> list[Any]: ...


class _Handover:
    """Actions of an inline dispatch for the driver thread to carry out."""

    __slots__ = ("actions",)

    def __init__(self, actions):
        self.actions = actions


@dataclass(frozen=True)
class DriverStatistics:
    events: int  # events handed to the core
    actions: int  # actions executed
    handle_seconds: float  # total time inside machine.handle
    max_queue: int  # deepest queue seen when taking an event
    by_event: dict[str, int]
    unknown_actions: dict[str, int]
    # (round, handle seconds, execute seconds, start: perf_counter, handle thread-CPU seconds,
    # execute thread-CPU seconds) of each event whose actions publish a round (the `round_of`
    # hook): what the core and the publishing cost per round, measured in the agent; wall − CPU
    # is the time the driver thread was not running (another thread or process had the core,
    # or it waited for the GIL) — the latest Driver.MAX_ROUND_RECORDS of them, oldest first
    rounds: list = None
    inline_events: int = 0  # events handled on the offering thread (inline dispatch)
    inline_off_after_s: float | None = None  # CPU seconds of the inline handling that turned it off
    inline_wakes: int = 0  # inline dispatches that woke the driver thread (they set an earlier timer)
    rounds_timed: int = 0  # events timed in all (those `rounds` no longer holds included)


class Driver:
    """Run `machine` against `transport`.

    machine: has handle(event, now) -> list of actions. transport: poricov.runtime.node.transport.Transport
    (or anything with publish/subscribe/unsubscribe). recorder: poricov.runtime.node.recorder.Recorder or
    None. action_handlers: action class → callable(action), added to (or replacing) the built-in
    ones for Publish, Subscribe, Unsubscribe, SetTimer, CancelTimer, Log and Stop.
    tick_interval: if set, a Tick(now) event every tick_interval seconds.
    inline: False, True or a predicate of the event: `offer` may handle it on the caller's thread
    (module docstring); inline_max_s: a longer inline handling turns it off.
    round_of: actions → the round they publish, or None; its events are timed in `rounds`.
    defer, overtake: Publish action → bool; a deferred Publish lets the overtaking Publish
    actions right behind it go first (both needed; see execute).
    """

    MAX_ROUND_RECORDS = 10_000
    """The round records kept (a ring buffer of the latest, ~2.4 MB full): memory stays flat."""

    def __init__(self, machine: Machine, transport, *, recorder=None,
                 clock: Callable[[], float] = time.monotonic, tick_interval: float | None = None,
                 action_handlers: dict[type, Callable[[Any], None]] | None = None,
                 round_of: Callable[[list], int | None] | None = None,
                 defer: Callable[[Any], bool] | None = None, overtake: Callable[[Any], bool] | None = None,
                 inline: bool | Callable[[Any], bool] = False, inline_max_s: float = 0.5):
        self.machine, self.transport, self.recorder = machine, transport, recorder
        self.clock = clock
        self.queue: queue.SimpleQueue = queue.SimpleQueue()  # C-level: half the handoff cost of queue.Queue (5 vs 10 µs)
        self.tick_interval = tick_interval
        self._timers: dict[str, tuple[float, int]] = {}  # name → (deadline, generation)
        self._heap: list[tuple[float, int, str]] = []
        self._gen = 0
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self._error: BaseException | None = None
        self._handlers: dict[type, Callable[[Any], None]] = {
            Publish: lambda a: self.transport.publish(a.key, a.message),
            Subscribe: lambda a: self.transport.subscribe(a.key_expr),
            Unsubscribe: lambda a: self.transport.unsubscribe(a.key_expr),
            SetTimer: lambda a: self._set_timer(a.name, float(a.delay)),
            CancelTimer: lambda a: self._timers.pop(a.name, None),
            Log: self._log,
            Stop: self.stop_action,
        }
        self._handlers.update(action_handlers or {})
        self._events = 0
        self._actions = 0
        self._handle_s = 0.0
        self._max_queue = 0
        self._by_event: Counter[str] = Counter()
        self._unknown: Counter[str] = Counter()
        self._round_of = round_of
        self._defer = defer if overtake is not None else None
        self._overtake = overtake
        self._rounds: deque[tuple] = deque(maxlen=self.MAX_ROUND_RECORDS)  # see DriverStatistics.rounds
        self._rounds_timed = 0
        # inline: True, or a predicate of the event, asked while holding the core (e.g. "the core
        # is covering": its handlers are short; a map phase's World build must not hold a Zenoh thread)
        self.inline = bool(inline)
        self._inline_ok: Callable[[Any], bool] = inline if callable(inline) else (lambda _e: True)
        self._core = threading.Lock()  # held by whoever runs the core (driver thread or an inline offer)
        self._plock = threading.Lock()
        self._pending = 0  # events posted and not yet handled (inline only when 0: order kept)
        self._waiting_until = float("inf")  # the deadline the driver thread sleeps toward
        self._inline_events = 0
        self._inline_wakes = 0
        self.inline_max_s = float(inline_max_s)
        self._inline_off_after: float | None = None

    def set_handler(self, action_type: type, handler: Callable[[Any], None]) -> None:
        """Carry out actions of this class with handler(action) from now on."""
        self._handlers[action_type] = handler

    # -- input (any thread) ------------------------------------------------------------------
    def post(self, event: Any) -> None:  # noqa: D401
        """Hand an event to the core; thread-safe, never blocks (the transport's sink)."""
        with self._plock:
            self._pending += 1
        self.queue.put(event)

    def offer(self, event: Any) -> None:
        """post(), or — with inline=True, the driver idle and nothing pending — handle the event
        on this thread (module docstring). Thread-safe; blocks only for the core's own work."""
        if (self.inline and self._thread is not None and not self._stopping.is_set() and self._pending == 0
                and self._core.acquire(blocking=False)):
            try:
                if self._pending == 0 and self._inline_ok(event):  # nothing posted before us is unhandled
                    self._inline(event)
                    return
            finally:
                self._core.release()
        self.post(event)

    def _inline(self, event: Any) -> None:
        try:
            self._inline_events += 1
            t0, c0 = time.perf_counter(), time.thread_time()
            self._dispatch(event, inline=True)
            took = time.thread_time() - c0  # its own work: a SIGSTOP or a wait for a core is not the handler's
            if took > self.inline_max_s:  # held the Zenoh session too long: queue from now on
                self.inline, self._inline_off_after = False, took
                if self.recorder is not None:
                    self.recorder.event("inline_dispatch_off", cpu_seconds=took, seconds=time.perf_counter() - t0,
                                        limit=self.inline_max_s)
            heap = self._heap
            if heap and heap[0][0] < self._waiting_until:
                self._inline_wakes += 1
                self.queue.put(_WAKE)  # the driver thread's wait is too long now
        except BaseException as exc:  # noqa: BLE001 — the agent crashed: the driver thread re-raises
            if self._error is None and not self._stopping.is_set():
                self._error = exc
            self._stopping.set()
            self.queue.put(_STOP)

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> "Driver":
        self._thread = threading.Thread(target=self._run_guarded, name="poricov-driver", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 5.0) -> None:
        """Stop after the event in hand; pending events and timers are dropped."""
        self._stopping.set()
        self.queue.put(_STOP)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def join(self, timeout: float | None = None) -> None:
        """Wait for the driver thread; re-raise the core's exception if it crashed."""
        if self._thread is not None:
            self._thread.join(timeout)
        if self._error is not None:
            raise self._error

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        return self._error

    def _run_guarded(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # noqa: BLE001 — kept and re-raised by join()
            self._error = exc
            self._stopping.set()

    # -- the loop ----------------------------------------------------------------------------
    def run(self) -> None:
        """The loop (call directly to run on the current thread)."""
        if self.tick_interval:
            self._set_timer("__tick__", self.tick_interval)
        q, core = self.queue, self._core
        while not self._stopping.is_set():
            with core:
                deadline = self._next_deadline()
                # the heap's own deadline, not clock() + wait: a second clock reading would put it
                # past heap[0], and every inline dispatch would wake this thread for nothing
                self._waiting_until = float("inf") if deadline is None else deadline
                wait = None if deadline is None else max(0.0, deadline - self.clock())
            try:
                event = q.get(timeout=wait) if wait is None or wait > 0 else q.get_nowait()
            except queue.Empty:
                event = None
            if event is _STOP:
                break
            with core:
                self._waiting_until = -float("inf")  # busy: an inline dispatch need not wake us
                self._fire_due_timers()
                if event is None or event is _WAKE:
                    continue
                depth = q.qsize() + 1
                if depth > self._max_queue:
                    self._max_queue = depth
                try:
                    if type(event) is _Handover:
                        self.execute(event.actions)
                    else:
                        self._dispatch(event)
                finally:
                    with self._plock:
                        self._pending -= 1

    def bootstrap(self) -> None:
        """Execute the core's start(now) actions, if it has one, on the calling thread.

        Call before start() and before the liveliness token: the core's first Subscribe
        actions are then declared before any peer can see us (DESIGN §4).
        """
        start = getattr(self.machine, "start", None)
        if start is not None:
            with self._core:
                self.execute(start(self.clock()))

    def _dispatch(self, event: Any, inline: bool = False) -> None:
        now = self.clock()
        c0, t0 = time.thread_time(), time.perf_counter()
        actions = self.machine.handle(event, now)
        t1, c1 = time.perf_counter(), time.thread_time()
        self._handle_s += t1 - t0
        self._events += 1
        self._by_event[type(event).__name__] += 1
        if inline and actions and not all(type(a) in INLINE_ACTIONS for a in actions):
            with self._plock:
                self._pending += 1
            self.queue.put(_Handover(actions))  # carried out by the driver thread, before anything later
            return
        self.execute(actions)
        if self._round_of is not None and actions:
            r = self._round_of(actions)
            if r is not None:
                self._rounds.append((r, t1 - t0, time.perf_counter() - t1, t0, c1 - c0, time.thread_time() - c1))
                self._rounds_timed += 1

    def execute(self, actions) -> None:
        """Carry out actions in order (driver thread, or bootstrap before it starts) — except that
        a Publish the `defer` hook names (e.g. Metrics, which only the recorder reads) lets the
        Publish actions right behind it that `overtake` names (a round's data, what peers wait
        for) go first. Any other action sends the deferred ones first, so they never cross a
        timer, a log, a Stop or another kind of publication (a departure notice, say)."""
        defer = self._defer
        if defer is not None and actions:
            actions = self._reorder(actions, defer, self._overtake)
        for action in actions or ():
            handler = self._handlers.get(type(action))
            if handler is None:
                name = type(action).__name__
                self._unknown[name] += 1
                if self.recorder is not None:
                    self.recorder.event("unknown_action", action=name)
                continue
            handler(action)
            self._actions += 1
            if self._stopping.is_set():
                break

    @staticmethod
    def _reorder(actions, defer, overtake) -> list:
        out, held = [], []
        for a in actions:
            is_pub = type(a) is Publish
            if is_pub and defer(a):
                held.append(a)
            elif is_pub and overtake(a):
                out.append(a)
            else:
                out.extend(held)
                held.clear()
                out.append(a)
        out.extend(held)
        return out

    # -- timers ------------------------------------------------------------------------------
    def _set_timer(self, name: str, delay: float) -> None:
        self._gen += 1
        deadline = self.clock() + max(0.0, delay)
        self._timers[name] = (deadline, self._gen)
        heapq.heappush(self._heap, (deadline, self._gen, name))

    def _next_deadline(self) -> float | None:
        """The earliest live timer's deadline (cancelled and re-armed entries dropped), or None."""
        heap = self._heap
        while heap and self._timers.get(heap[0][2], (None, None))[1] != heap[0][1]:
            heapq.heappop(heap)  # cancelled or re-armed
        return heap[0][0] if heap else None

    def _fire_due_timers(self) -> None:
        now = self.clock()
        heap = self._heap
        while heap and heap[0][0] <= now:
            deadline, gen, name = heapq.heappop(heap)
            if self._timers.get(name, (None, None))[1] != gen:
                continue
            del self._timers[name]
            if name == "__tick__":
                self._set_timer("__tick__", self.tick_interval)
                self._dispatch(Tick(now))
            else:
                self._dispatch(TimerFired(name))

    # -- actions -----------------------------------------------------------------------------
    def _log(self, a) -> None:
        if self.recorder is not None:
            self.recorder.log(a.level, a.text, **dict(getattr(a, "fields", None) or {}))

    def stop_action(self, _action=None) -> None:
        """What a Stop action does: stop after the event in hand."""
        self._stopping.set()

    def statistics(self) -> DriverStatistics:
        return DriverStatistics(self._events, self._actions, self._handle_s, self._max_queue,
                                dict(self._by_event), dict(self._unknown), list(self._rounds), self._inline_events,
                                self._inline_off_after, self._inline_wakes, self._rounds_timed)
