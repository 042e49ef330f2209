"""Typed publish/subscribe over a ZenohLink, with a per-agent fault layer on what the agent hears.

Inbound path (a Zenoh thread): bytes → decode (a DecodeError is counted per reason, never
raised) → fault layer → sink(event). The fault layer is pass-through unless the supervisor sets
FaultSettings: loss, delay with jitter, duplication, reordering, and a partition that
also hides the peers outside this agent's group (PeerLeft on partition, PeerJoined on heal).
Faults act on what *this* agent receives; a link-wide fault is the same settings on every agent.
Commands (poricov/<swarm>/cmd/…, the supervisor's orders) pass the fault layer untouched: a crash
ordered during a partition must happen.
A fault active from the very start (discovery and planning included) comes in the environment:
PORICOV_FAULTS=<FaultSettings JSON> (the supervisor sets it when it spawns the agent).
"""
from __future__ import annotations

import heapq
import json
import os
import random
import threading
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Protocol

from poricov.agent.events import CommandReceived, MessageReceived, PeerJoined, PeerLeft
from poricov.runtime.node.session import ZenohLink


class Codec(Protocol):
    """What the transport needs of a codec (poricov.protocol.codec is one): encode(message) -> bytes,
    decode(bytes) -> message, and the DecodeError it raises, whose `reason` is counted."""

    DecodeError: type[Exception]

    def encode(self, message: Any) -> bytes: ...

    def decode(self, data: bytes) -> Any: ...


@dataclass(frozen=True)
class FaultSettings:
    """Inbound faults of one agent. All zero / None: pass-through."""

    loss: float = 0.0  # probability a message is dropped
    delay_s: float = 0.0  # added latency
    jitter_s: float = 0.0  # latency uniform in delay_s ± jitter_s (never below 0)
    duplicate: float = 0.0  # probability a message is delivered twice
    reorder: float = 0.0  # probability a message is held back by reorder_s (later ones overtake)
    reorder_s: float = 0.05
    group: frozenset[int] | None = None  # partition: only senders in this set are heard
    seed: int = 0

    @property
    def passthrough(self) -> bool:
        return (self.loss == 0 and self.delay_s == 0 and self.jitter_s == 0 and self.duplicate == 0
                and self.reorder == 0 and self.group is None)

    def to_json(self) -> bytes:
        d = asdict(self)
        d["group"] = None if self.group is None else sorted(self.group)
        return json.dumps(d).encode()

    @classmethod
    def from_json(cls, data: bytes) -> "FaultSettings":
        d = json.loads(data)
        if d.get("group") is not None:
            d["group"] = frozenset(int(x) for x in d["group"])
        return cls(**d)


def _check_settings(f: FaultSettings) -> None:
    """Refuse settings the fault layer cannot apply (a bad control message is counted, not fatal)."""
    for name in ("loss", "duplicate", "reorder"):
        v = getattr(f, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
            raise ValueError(f"FaultSettings.{name} = {v!r} must be a probability")
    for name in ("delay_s", "jitter_s", "reorder_s"):
        v = getattr(f, name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 60.0:
            raise ValueError(f"FaultSettings.{name} = {v!r} must be 0..60 s")
    if isinstance(f.seed, bool) or not isinstance(f.seed, int):
        raise ValueError("FaultSettings.seed must be an integer")


def sender_of(message: Any) -> int | None:
    """The sender id of a message: protocol messages carry it in env.sender, fixtures as sender."""
    env = getattr(message, "env", None)
    sender = getattr(env, "sender", None) if env is not None else getattr(message, "sender", None)
    return sender if isinstance(sender, int) else None


def round_of(message: Any) -> int | None:
    """The round of a message (protocol: env.round; the fixtures' Ping: seq)."""
    env = getattr(message, "env", None)
    r = getattr(env, "round", None) if env is not None else getattr(message, "round", getattr(message, "seq", None))
    return r if isinstance(r, int) else None


FAULTS_ENV = "PORICOV_FAULTS"
"""Environment variable with the FaultSettings JSON an agent's transport starts with."""


def fault_control_key(swarm: str, agent_id: int) -> str:
    """Runtime-level control key (not the agent protocol): JSON FaultSettings for one agent."""
    return f"poricov/{swarm}/runtime/{int(agent_id)}/faults"


class _DelayLine:
    """One thread delivering (due, callable) in time order; started on first use."""

    def __init__(self) -> None:
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._cv = threading.Condition()
        self._seq = 0
        self._thread: threading.Thread | None = None
        self._stopped = False

    def call_at(self, due: float, fn: Callable[[], None]) -> None:
        with self._cv:
            if self._stopped:
                return
            self._seq += 1
            heapq.heappush(self._heap, (due, self._seq, fn))
            if self._thread is None:
                self._thread = threading.Thread(target=self._run, name="poricov-delay-line", daemon=True)
                self._thread.start()
            self._cv.notify()

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._stopped and (not self._heap or self._heap[0][0] > time.monotonic()):
                    self._cv.wait(None if not self._heap else max(0.0, self._heap[0][0] - time.monotonic()))
                if self._stopped:
                    return
                _, _, fn = heapq.heappop(self._heap)
            fn()

    def stop(self) -> None:
        with self._cv:
            self._stopped = True
            self._heap.clear()
            self._cv.notify()
        if self._thread is not None:
            self._thread.join(timeout=1.0)


@dataclass(frozen=True)
class TransportStatistics:
    published: int
    published_bytes: int
    received: int
    received_bytes: int
    rejected: dict[str, int] = field(default_factory=dict)  # DecodeError.reason → count
    dropped_by_faults: int = 0
    tagged: dict = field(default_factory=dict)  # key → fault injector's tag → received (session.TAG_PREFIX)
    reopened: int = 0  # sessions re-opened after the process was stopped (ZenohLink.watch_for_stops)
    # message class → {"messages", "bytes"} (payload bytes) of what was received and decoded
    received_by_kind: dict = field(default_factory=dict)


class Transport:
    """Publish messages, subscribe to key expressions, report peers — all as events on `sink`.

    sink(event) must be thread-safe and must never declare or undeclare anything in Zenoh
    (Driver.post enqueues; Driver.offer may run the core on the calling Zenoh thread, whose
    actions are then only puts, timers and logs). The events are poricov.agent.events'.
    """

    def __init__(self, link: ZenohLink, codec: Codec, sink: Callable[[Any], None] | None, *,
                 swarm: str, agent_id: int | None):
        self.link, self.codec, self.sink = link, codec, sink
        self.swarm, self.agent_id = swarm, agent_id
        self.faults = FaultSettings()
        self._passthrough = True  # cached faults.passthrough: the hot path reads one attribute
        self._rng = random.Random(0)
        self._delay = _DelayLine()
        self._lock = threading.Lock()
        self._rejected: Counter[str] = Counter()
        self._dropped = 0
        self._by_kind: dict[str, list[int]] = {}  # message class → [received, payload bytes]
        self._alive: set[int] = set()  # peers whose token exists (what liveliness says)
        self._cmd_prefix = f"poricov/{swarm}/cmd/"
        # the codec's size limit (poricov.protocol.limits.MAX_MESSAGE_BYTES): a larger payload is
        # counted as "oversize" without being copied out of Zenoh (ZenohLink.subscribe)
        self._max_bytes: int | None = getattr(codec, "MAX_MESSAGE_BYTES", None)
        initial = os.environ.get(FAULTS_ENV)
        if initial:  # faults from the start (before any subscription delivers)
            settings = FaultSettings.from_json(initial.encode())
            _check_settings(settings)
            self.set_faults(settings)

    # -- out --------------------------------------------------------------------------------
    def publish(self, key: str, message: Any) -> None:
        self.link.put(key, self.codec.encode(message))

    def publish_raw(self, key: str, payload: bytes) -> None:
        self.link.put(key, payload)

    # -- in ---------------------------------------------------------------------------------
    def subscribe(self, key_expr: str) -> None:
        self.link.subscribe(key_expr, self._on_bytes, max_bytes=self._max_bytes, on_oversize=self._on_oversize)

    def unsubscribe(self, key_expr: str) -> None:
        self.link.unsubscribe(key_expr)

    def _on_oversize(self, _key: str, _size: int) -> None:  # Zenoh thread: never copied out of Zenoh
        with self._lock:
            self._rejected["oversize"] += 1

    def _on_bytes(self, key: str, data: bytes) -> None:  # Zenoh thread: decode + hand over only
        try:
            message = self.codec.decode(data)
        except self.codec.DecodeError as exc:
            with self._lock:
                self._rejected[str(getattr(exc, "reason", type(exc).__name__))] += 1
            return
        self._count_kind(type(message).__name__, len(data))
        # Supervisor orders arrive as CommandReceived (the core's table treats them apart) — so
        # the core never sees their key or envelope: a command of another swarm is refused here.
        is_cmd = key.startswith(self._cmd_prefix)
        env = getattr(message, "env", None)
        if is_cmd and env is not None and getattr(env, "swarm", self.swarm) != self.swarm:
            with self._lock:
                self._rejected["foreign_swarm"] += 1
            return
        if is_cmd:  # the supervisor's orders (a fault to inject among them) are not the network's to lose
            self.sink(CommandReceived(message))
            return
        self._inbound(MessageReceived(key, message), sender_of(message))

    def _count_kind(self, kind: str, size: int) -> None:
        """Count one decoded message of class `kind` and its payload bytes (what this agent
        receives of each kind: the scale benchmark's traffic per round)."""
        with self._lock:
            c = self._by_kind.get(kind)
            if c is None:
                c = self._by_kind[kind] = [0, 0]
            c[0] += 1
            c[1] += size

    def _inbound(self, event: Any, sender: int | None) -> None:
        if self._passthrough:
            self.sink(event)
            return
        f = self.faults
        if f.group is not None and sender is not None and int(sender) not in f.group:
            self._count_drop()
            return
        rng = self._rng
        if f.loss and rng.random() < f.loss:
            self._count_drop()
            return
        copies = 2 if f.duplicate and rng.random() < f.duplicate else 1
        for _ in range(copies):
            lag = max(0.0, f.delay_s + (rng.uniform(-f.jitter_s, f.jitter_s) if f.jitter_s else 0.0))
            if f.reorder and rng.random() < f.reorder:
                lag += f.reorder_s
            if lag <= 0:
                self.sink(event)
            else:
                self._delay.call_at(time.monotonic() + lag, lambda e=event: self.sink(e))

    def _count_drop(self) -> None:
        with self._lock:
            self._dropped += 1

    # -- peers ------------------------------------------------------------------------------
    def watch_peers(self) -> None:
        """Peers from liveliness — and, for an agent, a re-dial of every link when the process was
        stopped past its lease (ZenohLink.watch_for_stops): on SIGCONT a peer that let us go may
        never hear from us again on the old session."""
        self.link.watch_peers(self.swarm, self._on_peer, exclude=self.agent_id)
        watch = getattr(self.link, "watch_for_stops", None)
        if watch is not None and self.agent_id is not None:
            watch(on_reopen=self._after_reopen)

    def reconnect(self, action=None) -> None:
        """The core's Reconnect (poricov.agent.events): re-open the session — every link re-dialled,
        subscribers and our token declared again — on a thread of its own (never a Zenoh callback,
        and the driver goes on meanwhile), then _after_reopen."""
        reopen = getattr(self.link, "reopen", None)
        if reopen is None:
            return

        def run():
            try:
                reopen()
            except Exception:  # noqa: BLE001 — closing under us: nothing to re-dial
                return
            self._after_reopen()

        threading.Thread(target=run, name="poricov-reconnect", daemon=True).start()

    def _after_reopen(self) -> None:
        """After a re-dial (the stop watch's thread): the new session's liveliness history says who
        is there; a peer we held that is not back within a lease has gone while we were stopped."""
        time.sleep(self.link.lease_s())
        try:
            present = self.link.alive_peers(self.swarm, timeout=1.0)
        except Exception:  # noqa: BLE001 — closing under us
            return
        with self._lock:
            gone = sorted(self._alive - present - {self.agent_id})
        for i in gone:
            self._on_peer(i, False)

    def _on_peer(self, agent_id: int, alive: bool) -> None:  # Zenoh thread
        with self._lock:
            (self._alive.add if alive else self._alive.discard)(agent_id)
        g = self.faults.group
        if g is not None and agent_id not in g:
            return  # hidden by the partition; re-announced on heal
        self.sink(PeerJoined(agent_id) if alive else PeerLeft(agent_id))

    def announce(self) -> None:
        """Declare our liveliness token: call after every subscriber is declared."""
        if self.agent_id is not None:
            self.link.declare_alive(self.swarm, self.agent_id)

    # -- faults -----------------------------------------------------------------------------
    def listen_for_fault_settings(self) -> None:
        """Let the supervisor set our FaultSettings at poricov/<swarm>/runtime/<id>/faults."""
        if self.agent_id is not None:
            self.link.subscribe(fault_control_key(self.swarm, self.agent_id), self._on_fault_settings)

    def _on_fault_settings(self, _key: str, data: bytes) -> None:  # Zenoh thread
        try:
            settings = FaultSettings.from_json(data)
            _check_settings(settings)
        except (ValueError, TypeError, KeyError, AttributeError):  # garbage on the control key
            with self._lock:
                self._rejected["fault_settings"] += 1
            return
        self.set_faults(settings)

    def set_faults(self, settings: FaultSettings) -> None:
        """Apply new settings; a partition change turns hidden/visible peers into PeerLeft/Joined."""
        old = self.faults.group
        with self._lock:
            alive = set(self._alive)
            self._rng = random.Random(settings.seed)
            self.faults = settings
            self._passthrough = settings.passthrough
        new = settings.group
        for i in sorted(alive):
            was, now = (old is None or i in old), (new is None or i in new)
            if was and not now:
                self.sink(PeerLeft(i))
            elif now and not was:
                self.sink(PeerJoined(i))

    def statistics(self) -> TransportStatistics:
        s = self.link.statistics()
        with self._lock:
            return TransportStatistics(s.published, s.published_bytes, s.received, s.received_bytes,
                                       dict(self._rejected), self._dropped, dict(s.tagged or {}),
                                       int(getattr(self.link, "reopened", 0)), self._kinds_json())

    def received_counters(self) -> tuple[int, int, dict[str, tuple[int, int]]]:
        """What this agent has received so far: (samples its link delivered, their payload bytes,
        {message class: (decoded messages, payload bytes)}). Cumulative; a snapshot cheap enough
        to take every round (poricov.runtime.node.telemetry.CoverWindow)."""
        totals = getattr(self.link, "received_totals", None)
        if totals is not None:
            n, b = totals()
        else:
            s = self.link.statistics()
            n, b = s.received, s.received_bytes
        with self._lock:
            return n, b, {k: (c[0], c[1]) for k, c in self._by_kind.items()}

    def _kinds_json(self) -> dict:  # under self._lock
        return {k: dict(messages=c[0], bytes=c[1]) for k, c in self._by_kind.items()}

    def close(self) -> None:
        self._delay.stop()
        self.link.close()


__all__ = ["FAULTS_ENV", "FaultSettings", "Transport", "TransportStatistics", "fault_control_key"]
