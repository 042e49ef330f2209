"""The agent as a sans-I/O state machine: events in, actions out, no clock, no socket.

    m = AgentMachine(AgentConfig(agent_id=3, swarm="demo", scenario=sc, map_result=...))
    actions = m.start(now)                    # subscriptions, first Hello, timers
    actions = m.handle(MessageReceived(key, msg), now)   # … and so on, one event at a time
    m.state                                   # phase name

The shell holds what the agent knows whatever its phase (its ring, its round values, its own ψ
and p̂, the map, the counters) and one phase object (poricov.agent.machine.phases) that owns the
phase's own data. handle() looks the event up in the transition table (poricov.agent.machine.table:
(phase, event type, timer name) → handler), calls the phase's handler and, when it returns the
next phase (its name and entry arguments), leaves the old one — its timers die with it — and
builds and enters the new one.

Phases: discover → map → centre → plan → cover → converged, with join (a restarted or new agent,
or one the swarm went on without, poricov.agent.machine.ring) and stopped (Command "stop", or parked
by a "kill" fault). Subscriptions: every agent's partition and position (agent/*/…), not only the
ring neighbours': the lockstep computation needs the full ψ^t (the buffer radii of Alg. 1 rank
all bars, and swarm_round computes m from the whole vector) and every p̂^t (safe_step and σ_i use
all other agents) — fine for N ≤ 48. Driver mistakes are: an event of no known type, an event
the table does not allow in the current phase, or handle() before start() — they raise
IllegalEventError naming the event and the phase.
"""
from __future__ import annotations

from collections import deque
from typing import Callable

import numpy as np

from poricov.agent.events import (
    EVENT_TYPES, Action, CancelTimer, Crash, Event, Log, Publish, SetTimer, Subscribe, TimerFired,
)
from poricov.agent.machine.body_loop import body_waiting
from poricov.agent.machine.config import AgentConfig
from poricov.agent.machine.inbox import RoundInbox
from poricov.agent.machine.phases.base import Next
from poricov.agent.machine.phases.centre import C_STAR, CentreMail
from poricov.agent.machine.phases.plan import EpisodeLedger
from poricov.agent.machine.ring import Membership
from poricov.agent.machine.table import (
    INITIAL_PHASE, PHASE_CLASSES, TIMED_PHASES, TRANSITIONS, IllegalEventError, Transition,
)
from poricov.agent.map_phase import MapPhase, MapResult, ReferenceMapPhase
from poricov.agent.scenario import Scenario
from poricov.agent.swarm import ControlParams, SwarmState
from poricov.protocol import keys
from poricov.protocol.keys import KeyExprError, parse_key
from poricov.protocol.messages import Hello, Metrics, PartitionState, Position, envelope


class AgentMachine:
    """One agent (module docstring). `state` is the phase name; `counters` the drop/event counts."""

    def __init__(self, config: AgentConfig):
        self.config = config
        self.me = config.agent_id
        self.swarm = config.swarm
        self.scenario: Scenario = config.scenario
        self.n_agents = config.scenario.agents
        self.map_phase: MapPhase = config.map_phase or ReferenceMapPhase(config.map_result, config.map_builder)
        self.counters: dict[str, int] = {}
        self._own_keys: dict[str, str] = {}  # our agent/<id>/… publication keys by kind (built once)
        self._metrics_key: str | None = None
        self._parsed_keys: dict[str, object] = {}  # parse_key of the keys we hear (pure: parsed once)
        self._started = False
        self._out: list[Action] = []
        self._timers: set[str] = set()  # armed: all of them the current phase's
        s = config.scenario
        self.gains = ControlParams(s.gains.k_psi, s.gains.k_p, s.dt, s.metric.r_a, update=s.partition.update)
        self.steps = int(round(s.gains.T_eps / s.dt))
        # Alg. 2 episodes start from the balanced family member through the anchor when the
        # initial bars are balanced (as poricov.runtime.sim.simulate does)
        self.balanced = s.initial.phases == "balanced"
        # what the agent knows, whatever its phase
        self.members = Membership(range(1, self.n_agents + 1))
        self.inbox = RoundInbox(2 if config.lockstep else config.round_window)
        self.centre_mail: CentreMail | None = CentreMail()  # until the centre phase takes it over
        self.episodes = EpisodeLedger()
        self.world = None
        self.to_surface = None
        self.state0: SwarmState | None = None
        self.centre_round = 0
        self.centre_value: np.ndarray | None = None  # our estimate ĉ_i of the virtual centre
        self.k_star: int | None = None
        self.t = 0  # our round
        self.psi_own = 0.0
        self.p_own = np.zeros(2)
        self.m_last: float | None = None
        self.has_position = False  # a joiner that covered before keeps its own p̂
        self.park_at: int | None = None
        self.crash_at: int | None = None
        self.history: deque[dict] = deque(maxlen=config.keep_rounds)
        """Own per-round records, the latest config.keep_rounds (round, ψ, m (full vector), u, J_i,
        p̂ before the step)."""
        self.rounds_computed = 0
        """Rounds this agent computed (every one, whatever history keeps)."""
        self.body_loop = None
        """Covering with an inexact body: its poricov.agent.machine.body_loop.BodyLoop."""
        self.phase = PHASE_CLASSES[INITIAL_PHASE](self)
        self.state = self.phase.NAME

    # -- public API ------------------------------------------------------------------------
    def start(self, now: float) -> list[Action]:
        """Subscriptions (declared before anyone can hear our Hello), the first Hello, the hello timer."""
        if self._started:
            raise IllegalEventError(f"start() called twice on agent {self.me} (phase {self.state!r}).")
        self._started = True
        sw = self.swarm
        for kind in keys.AGENT_KINDS:
            self.emit(Subscribe(keys.agent_wildcard(sw, kind)))
        for expr in (keys.ring_key(sw), keys.cmd_key(sw, self.me), keys.cmd_key(sw, "all"),
                     *self.map_phase.subscriptions(sw, self.me)):
            self.emit(Subscribe(expr))
        self.hello()
        self.set_timer("discover.hello", self.config.hello_period)
        self.log("info", "agent started", ids=self.n_agents, lockstep=self.config.lockstep)
        self._change(self.phase.advance())
        return self._flush()

    def handle(self, event: Event, now: float) -> list[Action]:
        """Feed one event; returns the actions to execute, in order."""
        if not isinstance(event, EVENT_TYPES):
            raise IllegalEventError(
                f"agent {self.me} in phase {self.state!r} got {event!r}, which is not an event "
                f"({', '.join(e.__name__ for e in EVENT_TYPES)}).")
        if not self._started:
            raise IllegalEventError(f"agent {self.me} got {event!r} in phase {self.state!r} before start().")
        timer = event.name if isinstance(event, TimerFired) else None
        if timer is not None and timer not in self._timers and self.state in TIMED_PHASES:
            self.count("stale_timer")  # cancelled or re-armed after it was due
            return self._flush()
        tr = TRANSITIONS.get((self.state, type(event), timer))
        if tr is None and timer is not None:
            tr = TRANSITIONS.get((self.state, TimerFired, None))  # a timer of the phase's delegate
        if tr is None:
            raise IllegalEventError(f"agent {self.me}: event {event!r} is not allowed in phase {self.state!r}.")
        self._timers.discard(timer)  # a fired timer is spent (its handler may re-arm it)
        self._change(getattr(self.phase, tr.handler)(event), tr)
        return self._flush()

    def report(self) -> dict:
        """A JSON-ready summary of this agent (the runtime writes it into agent.json)."""
        last = self.history[-1] if self.history else None
        return dict(
            agent_id=self.me, phase=self.state, rounds=self.rounds_computed, ring=list(self.ring), epoch=self.epoch,
            k_star=self.k_star, episode_costs={str(k): c for k, c in sorted(self.episodes.costs.items())},
            centre_rounds=self.centre_round,
            centre_residual=None if self.centre_value is None else float(np.linalg.norm(self.centre_value - C_STAR)),
            psi=self.psi_own, position_xi=[float(x) for x in self.p_own], counters=dict(self.counters),
            body=None if self.body_loop is None else dict(
                model=self.body_loop.model.name, position_xi=[float(x) for x in self.body_loop.state.p],
                heading=float(self.body_loop.state.heading), projections=int(self.body_loop.state.projections)),
            departed={str(k): v for k, v in sorted(self.dead_at.items())},
            last_round=None if last is None else dict(round=last["round"], m=[float(x) for x in last["m"]],
                                                      u=last["u"], J=last["J"]),
        )

    # what drivers and tests read (the ring's members by the names the paper's Appendix F uses)
    ring = property(lambda self: self.members.ids, doc="The ring, counter-clockwise.")
    epoch = property(lambda self: self.members.epoch)
    dead_at = property(lambda self: self.members.dead_at)
    join_at = property(lambda self: self.members.join_at)
    sent_admissions = property(lambda self: self.members.sent_admissions)
    done_peers = property(lambda self: self.members.done_peers)
    member_since = property(lambda self: self.members.member_since)
    live = property(lambda self: self.members.live)
    known = property(lambda self: self.members.known)
    latest = property(lambda self: self.inbox.latest)
    episode_costs = property(lambda self: self.episodes.costs)
    unresolved = property(lambda self: getattr(self.phase, "unresolved", frozenset()),
                          doc="Covering (lockstep): re-appeared peers whose view a round waits for.")
    fresh_member = property(lambda self: getattr(self.phase, "fresh_member", False),
                            doc="Covering: within merge_wait of taking our place in the ring.")

    # -- changing phase --------------------------------------------------------------------
    def _change(self, nxt: Next | None, tr: Transition | None = None):
        """Leave the current phase for `nxt` — its timers die with it, its data is dropped — and
        enter the new one (and on, while entering one moves on at once)."""
        while nxt is not None:
            if tr is not None and nxt.phase not in tr.targets:
                raise AssertionError(f"handler {tr.handler} took agent {self.me} from {self.state!r} to "
                                     f"{nxt.phase!r}, outside its declared targets {sorted(tr.targets)}.")
            for name in sorted(self._timers):
                self.cancel_timer(name)
            self.phase = PHASE_CLASSES[nxt.phase](self, **nxt.args)
            self.state = self.phase.NAME
            nxt = self.phase.enter()

    # -- plumbing for the phases -----------------------------------------------------------
    def emit(self, action: Action):
        self._out.append(action)

    def _flush(self) -> list[Action]:
        out, self._out = self._out, []
        return out

    def count(self, reason: str, n: int = 1):
        self.counters[reason] = self.counters.get(reason, 0) + n

    def record_round(self, record: dict):
        """A round computed: its record goes into `history` (which keeps the latest few)."""
        self.history.append(record)
        self.rounds_computed += 1

    def log(self, level: str, text: str, **fields):
        self.emit(Log(level, text, dict(agent=self.me, phase=self.state, **fields)))

    def env(self, round: int = 0):
        return envelope(self.swarm, self.me, round=round, epoch=self.members.epoch)

    def publish(self, kind: str, message):
        key = self._own_keys.get(kind)
        if key is None:
            key = self._own_keys[kind] = keys.agent_key(self.swarm, self.me, kind)
        self.emit(Publish(key, message))

    def publish_ring(self, message):
        self.emit(Publish(keys.ring_key(self.swarm), message))

    def set_timer(self, name: str, delay: float):
        if name not in self.phase.TIMERS:
            raise AssertionError(f"phase {self.state!r} sets timer {name!r}, which it does not declare.")
        self.arm(name)
        self.emit(SetTimer(name, float(delay)))

    def arm(self, name: str):
        """Note a timer as armed (SetTimer emitted by the caller: the phase's delegate)."""
        self._timers.add(name)

    def armed(self, name: str) -> bool:
        return name in self._timers

    def cancel_timer(self, name: str):
        if name in self._timers:
            self._timers.discard(name)
            self.emit(CancelTimer(name))

    def key_of(self, key: str):
        """parse_key of a key we hear (None, counted, if it is not one of ours)."""
        pk = self._parsed_keys.get(key)
        if pk is None:
            try:
                pk = parse_key(key, swarm=self.swarm)
            except KeyExprError:
                self.count("bad_key")
                return None
            if len(self._parsed_keys) < 4096:  # a key is parsed once (the same few keys every round)
                self._parsed_keys[key] = pk
        return pk

    def hello(self):
        """Hello; its last capability says where we are: "cover" (envelope round = our round),
        "converged", "join" (asking to be admitted) or nothing (assembling)."""
        caps = ("lockstep" if self.config.lockstep else "async", "map." + type(self.map_phase).__name__)
        where = self.phase.HELLO_WHERE
        if where is not None:
            caps += (where,)
        r = self.t if where in ("cover", "converged") else 0
        self.publish("hello", Hello(self.env(r), role="agent", capabilities=caps))

    def metrics(self, round: int, **values):
        vals = {k: (v if type(v) is float else float(v) if isinstance(v, (float, np.floating)) else int(v))
                for k, v in values.items()}
        if self.counters:
            vals.update({f"drop.{k}": v for k, v in self.counters.items()})
        if self._metrics_key is None:
            self._metrics_key = keys.metrics_key(self.swarm, self.me)
        self.emit(Publish(self._metrics_key, Metrics(self.env(round), values=vals)))

    def publish_state(self, t: int):
        """Round t's ψ and p̂ in ONE PartitionState (one publication, one decode at each peer per
        round). The final state (t = iterations) also sends a Position with p_i = τ⁻¹(p̂_i): no
        peer reads p_s during the rounds, and τ⁻¹'s point location every round cost ~100–400 µs
        on the round's critical path. An external body whose pose for the round is not in yet
        has no p̂ to tell (nothing is sent)."""
        if body_waiting(self):
            return
        self.publish("partition", PartitionState(self.env(t), psi=self.psi_own, m=self.m_last, p_xi=self.p_own))
        if t >= self.scenario.iterations:
            p_s = None if self.to_surface is None else np.asarray(self.to_surface(self.p_own[None]))[0]
            self.publish("position", Position(self.env(t), p_xi=self.p_own, p_s=p_s))

    def crash(self):
        """A "crash" fault: fail now (poricov.agent.events.Crash)."""
        self.log("warning", "crash fault: failing now", round=self.t)
        self.emit(Crash(f"injected crash fault (agent {self.me}, phase {self.state}, round {self.t})"))


def machine_from_scenario(scenario: Scenario, *, swarm: str, agent_id: int,
                          map_builder: Callable[[Scenario], MapResult] | None = None,
                          map_result: MapResult | None = None, **options) -> AgentMachine:
    """The factory poricov.runtime.node.process calls: one AgentMachine for `agent_id` of `swarm`.

    The agent core cannot import runtime/ (DESIGN.md §1: runtime → agent), so the caller passes
    the map: map_builder(scenario) -> MapResult — for `poricov run` that is poricov.runtime.setup.prepare.prepare
    plus poricov.mapper.inverse.InverseMap(cmap.mesh, cmap.W).to_surface, the same inputs simulate uses —
    or a prebuilt map_result. options: the other AgentConfig fields (lockstep, round_period, …).
    """
    if map_builder is None and map_result is None:
        raise ValueError(
            "machine_from_scenario needs map_builder (Scenario -> poricov.agent.map_phase.MapResult, e.g. from "
            "poricov.runtime.setup.prepare.prepare) or map_result: the agent core does not import runtime/.")
    return AgentMachine(AgentConfig(agent_id=agent_id, swarm=swarm, scenario=scenario, map_builder=map_builder,
                                    map_result=map_result, **options))
