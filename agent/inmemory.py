"""A whole swarm of AgentMachines on an in-memory bus with a fake clock (h11's ConnectionPair,
for a swarm): the tests' stand-in for Zenoh, and a replay harness.

Faithful to what the machines may rely on and no more: every Publish goes through
poricov.protocol.codec (bytes on the wire, decoded per delivery), subscriptions match with Zenoh
wildcards, a publisher also hears itself, each (sender → receiver) link is FIFO (like one Zenoh
transport link) but links have independent, seeded random latencies, and an agent's liveliness
change (PeerJoined / PeerLeft) travels down its links behind its data. Timers fire on the fake
clock. A machine that emits Stop exits (as the runtime's driver does), and one that enters
`stopped` is killed the way the supervisor would (SIGKILL): either way its queued events are
dropped and the others get PeerLeft behind its last data. A Crash action kills the agent
the same way (the runtime's process dies with a traceback).

Faults as the runtime produces them: pause/expire/resume (SIGSTOP, the link lease
running out, SIGCONT: the resumed agent first loses then re-finds every peer), partition/heal
(the fault layer's groups: no traffic across, PeerLeft/PeerJoined for the hidden peers), add
(a restarted agent with its old id, or a new id, started mid-run).
"""
from __future__ import annotations

import heapq
import random
from dataclasses import dataclass, field
from typing import Callable

from poricov.agent.events import (
    CancelTimer, CommandReceived, Crash, Log, MessageReceived, PeerJoined, PeerLeft, Publish, Reconnect, SetTimer,
    Stop, Subscribe, TimerFired, Unsubscribe,
)
from poricov.agent.machine import AgentMachine
from poricov.protocol import codec, keys


@dataclass
class BusStats:
    """Messages and bytes put on the bus, events delivered, logs collected."""

    messages: int = 0
    bytes: int = 0
    deliveries: int = 0
    events: int = 0
    logs: list = field(default_factory=list)


class InMemorySwarm:
    """Machines by id; `latency(rng) -> seconds` per delivery (default 1 ms ± jitter)."""

    def __init__(self, machines: dict[int, AgentMachine], seed: int = 0,
                 latency: Callable[[random.Random], float] | None = None, auto_kill_stopped: bool = True):
        self.machines = dict(machines)
        self.now = 0.0
        self.rng = random.Random(seed)
        self.latency = latency or (lambda r: 0.001 + 0.002 * r.random())
        self.auto_kill_stopped = auto_kill_stopped
        self.alive: set[int] = set()
        self.subs: dict[int, set[str]] = {i: set() for i in self.machines}
        self._queue: list = []
        self._seq = 0
        self._timers: dict[tuple[int, str], int] = {}
        self._link_clock: dict[tuple[int, int], float] = {}
        self._exiting: set[int] = set()
        self.paused: set[int] = set()
        self._held: dict[int, list] = {}
        self.cut_off: set[int] = set()  # paused past the lease: traffic to it is lost
        self.groups: list[frozenset[int]] | None = None  # partition
        self.cut_links: set[frozenset[int]] = set()  # links whose lease lapsed (cut_link)
        self.crashed: list[int] = []
        self.stats = BusStats()
        self.published: list[tuple[float, int, str, object]] = []
        """(time, sender, key, message) of every publication — the recorder's view."""

    # -- scheduling ------------------------------------------------------------------------
    def _push(self, when: float, target: int, event, token: int | None = None):
        self._seq += 1
        heapq.heappush(self._queue, (when, self._seq, target, event, token))

    def _connected(self, a: int, b: int) -> bool:
        if a in self.cut_off or b in self.cut_off or frozenset((a, b)) in self.cut_links:
            return False
        return self.groups is None or any(a in g and b in g for g in self.groups)

    def _link(self, src: int, dst: int, event):
        """Deliver over the src → dst link: random latency, never overtaking earlier traffic."""
        if not self._connected(src, dst) and not isinstance(event, (PeerJoined, PeerLeft)):
            return
        when = max(self.now + self.latency(self.rng), self._link_clock.get((src, dst), 0.0))
        self._link_clock[(src, dst)] = when
        self._push(when, dst, event)

    def _execute(self, src: int, actions):
        for a in actions:
            if src in self.crashed:
                return  # the process died at its Crash: nothing after it happens
            if isinstance(a, Publish):
                data = codec.encode(a.message)
                self.stats.messages += 1
                self.stats.bytes += len(data)
                self.published.append((self.now, src, a.key, a.message))
                for dst in sorted(self.alive):
                    if any(keys.key_matches(e, a.key) for e in self.subs[dst]):
                        self._link(src, dst, MessageReceived(a.key, codec.decode(data)))
            elif isinstance(a, Subscribe):
                self.subs[src].add(a.key_expr)
            elif isinstance(a, Unsubscribe):
                self.subs[src].discard(a.key_expr)
            elif isinstance(a, SetTimer):
                self._seq += 1
                self._timers[(src, a.name)] = self._seq
                heapq.heappush(self._queue, (self.now + a.delay, self._seq, src, TimerFired(a.name), self._seq))
            elif isinstance(a, CancelTimer):
                self._timers.pop((src, a.name), None)
            elif isinstance(a, Log):
                self.stats.logs.append((self.now, src, a))
            elif isinstance(a, Crash):
                self.stats.logs.append((self.now, src, a))
                self.crashed.append(src)
                self.kill(src)
            elif isinstance(a, Reconnect):
                self.stats.logs.append((self.now, src, a))
                self.reconnect(src)
            elif isinstance(a, Stop):
                self.stats.logs.append((self.now, src, a))
                self._exiting.add(src)  # the driver exits: its token goes, behind its last data
            else:
                raise TypeError(f"unknown action {a!r} from agent {src}")

    # -- lifecycle -------------------------------------------------------------------------
    def start(self):
        """Start every machine (subscriptions first), then declare their liveliness tokens."""
        for i, m in self.machines.items():
            self.alive.add(i)
            self._execute(i, m.start(self.now))
        for i in self.machines:
            for j in self.machines:
                if i != j:
                    self._link(i, j, PeerJoined(i))

    def command(self, target: int | str, message):
        """A supervisor Command to one agent (cmd/<id>) or all (cmd/all), through the codec."""
        key = keys.cmd_key(next(iter(self.machines.values())).swarm, target)
        for dst in sorted(self.alive):
            if target == "all" or target == dst:
                self._push(self.now, dst, CommandReceived(codec.decode(codec.encode(message))))
        self.published.append((self.now, 0, key, message))

    def kill(self, agent_id: int):
        """SIGKILL: the agent vanishes; its liveliness token's removal follows its data."""
        if agent_id not in self.alive:
            return
        self.alive.discard(agent_id)
        self._queue = [q for q in self._queue if q[2] != agent_id]
        heapq.heapify(self._queue)
        for j in sorted(self.alive):
            self._link(agent_id, j, PeerLeft(agent_id))

    def add(self, machine: AgentMachine):
        """Start one more machine mid-run (a restart with an old id, or a new id): subscriptions
        first, then the liveliness tokens are exchanged both ways."""
        i = machine.me
        self.kill(i)
        self.machines[i] = machine
        self.subs[i] = set()
        self.crashed = [c for c in self.crashed if c != i]
        self._exiting.discard(i)
        self.alive.add(i)
        self._execute(i, machine.start(self.now))
        for j in sorted(self.alive - {i}):
            self._link(i, j, PeerJoined(i))
            self._link(j, i, PeerJoined(j))

    def pause(self, agent_id: int):
        """SIGSTOP: its events (messages, timers) wait; it publishes nothing."""
        self.paused.add(agent_id)

    def expire(self, agent_id: int):
        """The paused agent's link lease ran out: the others see it leave; what was held for
        it and what is sent to it from now on is lost."""
        self.cut_off.add(agent_id)
        self._held.pop(agent_id, None)
        for j in sorted(self.alive - {agent_id}):
            self._link(agent_id, j, PeerLeft(agent_id))

    def resume(self, agent_id: int):
        """SIGCONT: held events are delivered; after a lease expiry the agent first loses every
        peer (its links were closed) and then both sides re-find each other."""
        self.paused.discard(agent_id)
        for ev in self._held.pop(agent_id, []):
            self._push(self.now, agent_id, ev[0], ev[1])
        if agent_id in self.cut_off:
            self.cut_off.discard(agent_id)
            others = sorted(self.alive - {agent_id})
            for j in others:
                self._link(j, agent_id, PeerLeft(j))
            for j in others:
                if frozenset((agent_id, j)) in self.cut_links:
                    continue  # that link stays lapsed (cut_link): no token crosses it
                self._link(j, agent_id, PeerJoined(j))
                self._link(agent_id, j, PeerJoined(agent_id))

    def reconnect(self, agent_id: int):
        """The agent's Reconnect (poricov.runtime.node.session.ZenohLink.reopen): its session is
        new, so every link to it is dialled again and the cut ones come back. The others see its
        old token go and the new one come; it sees every token there (its new watch's history)."""
        self.cut_links = {c for c in self.cut_links if agent_id not in c}
        for j in sorted(self.alive - {agent_id}):
            if self._connected(agent_id, j):
                self._link(agent_id, j, PeerLeft(agent_id))
                self._link(agent_id, j, PeerJoined(agent_id))
                self._link(j, agent_id, PeerJoined(j))

    def partition(self, groups):
        """The fault layer's partition: no traffic between groups; each side sees the other leave."""
        self.groups = [frozenset(g) for g in groups]
        for a in sorted(self.alive):
            for b in sorted(self.alive):
                if a != b and not self._connected(a, b):
                    self._link(b, a, PeerLeft(b))

    def heal(self):
        hidden = [(a, b) for a in sorted(self.alive) for b in sorted(self.alive) if a != b and not self._connected(a, b)]
        self.groups = None
        for a, b in hidden:
            self._link(b, a, PeerJoined(b))

    def cut_link(self, a: int, b: int):
        """The lease of the one link between a and b lapsed (a starved host: the rest of the
        mesh stays up): no traffic between them, and each sees the other leave."""
        self.cut_links.add(frozenset((a, b)))
        self._link(a, b, PeerLeft(a))
        self._link(b, a, PeerLeft(b))

    def restore_link(self, a: int, b: int):
        """The link between a and b is back: each sees the other again."""
        self.cut_links.discard(frozenset((a, b)))
        self._link(a, b, PeerJoined(a))
        self._link(b, a, PeerJoined(b))

    def step(self) -> bool:
        """Deliver the next event; False when nothing is left."""
        while self._queue:
            when, seq, target, event, token = heapq.heappop(self._queue)
            if target not in self.alive:
                continue
            if target in self.paused:
                if target not in self.cut_off or token is not None:
                    self._held.setdefault(target, []).append((event, token))
                continue
            if token is not None:
                if self._timers.get((target, event.name)) != token:
                    continue  # cancelled or re-armed
                del self._timers[(target, event.name)]
            self.now = max(self.now, when)
            self.stats.events += 1
            if isinstance(event, MessageReceived):
                self.stats.deliveries += 1
            m = self.machines[target]
            self._execute(target, m.handle(event, self.now))
            if target in self._exiting or (self.auto_kill_stopped and m.state == "stopped"):
                self.kill(target)
            return True
        return False

    def run(self, until: Callable[["InMemorySwarm"], bool] | None = None, max_events: int = 10_000_000,
            max_time: float = float("inf")) -> int:
        """Step until `until(self)`, the queue is empty, or a bound is hit; returns events run."""
        n = 0
        while n < max_events and self.now <= max_time and not (until and until(self)):
            if not self.step():
                break
            n += 1
        return n

    def states(self) -> dict[int, str]:
        return {i: m.state for i, m in self.machines.items()}
