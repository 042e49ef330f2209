"""The agent as a sans-I/O state machine: events in, actions out, no clock, no socket.

    m = AgentMachine(AgentConfig(agent_id=3, swarm="demo", scenario=sc, map_result=...))
    actions = m.start(now)                    # subscriptions, first Hello, timers
    actions = m.handle(MessageReceived(key, msg), now)   # … and so on, one event at a time
    m.state                                   # phase name

Phases (the TRANSITIONS table below; validated when this module is imported):
  discover  — Hello from every scenario agent 1..N (answering each new Hello, re-announcing on
              a timer); with config.wait_for_start also a Command "start".
  map       — a MapPhase (agent.map_phase) yields the World; the reference one holds it already.
              Then every agent builds the same initial SwarmState (agent.swarm.initial_state).
  centre    — leader-following consensus on the virtual centre (agent.consensus) over ring
              neighbours. Leaders are the agents whose sector touches the outer circle: in a
              sectorial partition every sector does (bars run from the centre to the outer
              circle), so by default every agent is a leader, holds c* = 0 and is done at round
              0; config.centre_leaders narrows the set (tests exercise the follower iteration).
              A follower stops when its own step and its neighbours' last steps are ≤ tol.
  plan      — Algorithm 2: episodes k = 1..K* are shared out over the ring (episode k to the
              alive agent at ring position (k−1) mod n); each is evaluated WHOLE on the agent's
              own copy of the swarm (agent.planning.run_episode — identical inputs, identical
              J^k) and published as EpisodeCost(k, J^k). Each agent takes k* = argmin J^k (lowest
              k on ties, as np.argmin), publishes EpisodeChoice, and enters cover once every
              alive agent's choice is in (disagreement is logged and counted).
  cover     — rounds t = 0..iterations−1 of agent.swarm.swarm_round, agent by agent (below).
  converged — the scenario's iterations are done (terminal; still answers Hellos). The agent
              publishes its final state as round `iterations` (PartitionState and Position, the
              state after the last round) and emits Stop only once every other ring member has
              published its own or left (departure notice or PeerLeft): a finished agent's token
              must not vanish while a slower peer still waits for its last-round values — Zenoh
              may deliver the PeerLeft before those values (seen with 24 agents on 2 cores), and
              the peer would then finish its last round without it.
  stopped   — Command "stop", or parked by a "kill" fault (terminal).

Lockstep round t (config.lockstep): publish PartitionState(ψ_i^t) and Position(p̂_i^t); when
the round-t values of every ring member are held, compute exactly what swarm_round computes for
this agent — m^t = workload of the full ψ^t, Ĵ_i and u_i from agent_motion on the full p^t,
ψ_i^{t+1} = partition_step(ψ^t, m^t)[i] with Alg. 2's anchor held for t < T_ε/Δt — and move to
t+1. Async mode: the same computation on a timer (config.round_period) with the latest values
held from each member, whatever their round (the ages go into Metrics).

Failures (Appendix F; agent.swarm.remove_agents semantics): an agent j leaves the ring from
round R on, where R is the round named in j's departure notice (a RingMembership whose
`removed` holds its own sender — published by an agent parked by a "kill" fault or stopped), or
else the round this agent is in when PeerLeft(j) arrives. The ring re-links (epoch + 1,
RingMembership published) and the round goes on without j. A lockstep "kill at round R" is a
Command(action="fault", kind="kill", params={"at_round": R}) to the victim: it parks at the
start of round R (publishes its notice and Metrics {"parked_round": R}, enters stopped) and the
supervisor then SIGKILLs it — so the failure lands exactly where runtime.simulate puts it,
whatever the delivery order.
Subscriptions: every agent's partition and position (agent/*/…), not only the ring neighbours':
the lockstep computation needs the full ψ^t (the buffer radii of Alg. 1 rank all bars, and
swarm_round computes m from the whole vector) and every p̂^t (safe_step and σ_i use all other
agents) — fine for N ≤ 48. The centre consensus uses only ring neighbours' values.
Network input is never fatal: a message that is foreign, mis-keyed, from a non-member or stale
is dropped and counted in `counters` (reported in Metrics). Driver mistakes are: an event of
no known type, an event the table does not allow in the current phase, or handle() before
start() raise IllegalEventError naming the event and the phase.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from agent.consensus import consensus_step
from agent.events import (
    EVENT_TYPES, Action, CancelTimer, CommandReceived, Event, Log, MessageReceived, PeerJoined, PeerLeft, Publish,
    SetTimer, Stop, Subscribe, Tick, TimerFired,
)
from agent.map_phase import MAP_MESSAGE_TYPES, MapPhase, MapResult, MapStep, ReferenceMapPhase
from agent.partition_dynamics import partition_step
from agent.planning import anchored, run_episode
from agent.scenario import Scenario
from agent.swarm import Gains, SwarmState, agent_motion, initial_state, sector_labels
from protocol import keys
from protocol.keys import KeyExprError, parse_key
from protocol.messages import (
    CentreConsensus, Command, EpisodeChoice, EpisodeCost, Hello, Metrics, PartitionState, Position, RingMembership,
    envelope,
)

PHASES = ("discover", "map", "centre", "plan", "cover", "converged", "stopped")
INITIAL_PHASE = "discover"
TERMINAL_PHASES = frozenset({"converged", "stopped"})
C_STAR = np.zeros(2)
"""The virtual centre of Ξ: the mapper normalises Ξ to the unit disk, so c* is the origin."""


class IllegalEventError(RuntimeError):
    """The driver fed an event the machine does not accept in its current phase."""


class TransitionTableError(ValueError):
    """The transition table is malformed (raised when it is defined)."""


@dataclass(frozen=True)
class Transition:
    """handler: AgentMachine method name; targets: the phases the handler may leave the machine in."""

    handler: str
    targets: frozenset[str]


def _t(handler: str, *targets: str) -> Transition:
    return Transition(handler, frozenset(targets))


_AFTER_PLAN = ("plan", "cover", "converged", "stopped")
_AFTER_COVER = ("cover", "converged", "stopped")

TRANSITIONS: dict[tuple[str, type[Event]], Transition] = {
    ("discover", MessageReceived): _t("on_message", "discover", "map"),
    ("discover", TimerFired): _t("discover_timer", "discover"),
    ("discover", PeerJoined): _t("on_peer_joined", "discover"),
    ("discover", PeerLeft): _t("discover_peer_left", "discover"),
    ("discover", CommandReceived): _t("on_command", "discover", "map", "stopped"),
    ("discover", Tick): _t("on_tick", "discover"),

    ("map", MessageReceived): _t("on_message", "map", "centre", "plan"),
    ("map", TimerFired): _t("map_timer", "map", "centre", "plan"),
    ("map", PeerJoined): _t("on_peer_joined", "map"),
    ("map", PeerLeft): _t("note_peer_left", "map"),
    ("map", CommandReceived): _t("on_command", "map", "stopped"),
    ("map", Tick): _t("on_tick", "map"),

    ("centre", MessageReceived): _t("on_message", "centre", "plan"),
    ("centre", TimerFired): _t("stall_timer", "centre"),
    ("centre", PeerJoined): _t("on_peer_joined", "centre"),
    ("centre", PeerLeft): _t("centre_peer_left", "centre", "plan"),
    ("centre", CommandReceived): _t("on_command", "centre", "stopped"),
    ("centre", Tick): _t("on_tick", "centre"),

    ("plan", MessageReceived): _t("on_message", *_AFTER_PLAN),
    ("plan", TimerFired): _t("plan_timer", *_AFTER_PLAN),
    ("plan", PeerJoined): _t("on_peer_joined", "plan"),
    ("plan", PeerLeft): _t("plan_peer_left", *_AFTER_PLAN),
    ("plan", CommandReceived): _t("on_command", "plan", "stopped"),
    ("plan", Tick): _t("on_tick", "plan"),

    ("cover", MessageReceived): _t("on_message", *_AFTER_COVER),
    ("cover", TimerFired): _t("cover_timer", *_AFTER_COVER),
    ("cover", PeerJoined): _t("on_peer_joined", "cover"),
    ("cover", PeerLeft): _t("cover_peer_left", *_AFTER_COVER),
    ("cover", CommandReceived): _t("on_command", "cover", "stopped"),
    ("cover", Tick): _t("on_tick", "cover"),

    # terminal: timers died with the phase (CancelTimer on entry), so TimerFired is illegal
    ("converged", MessageReceived): _t("on_message", "converged"),
    ("converged", PeerJoined): _t("on_peer_joined", "converged"),
    ("converged", PeerLeft): _t("converged_peer_left", "converged"),
    ("converged", CommandReceived): _t("on_command", "converged", "stopped"),
    ("converged", Tick): _t("on_tick", "converged"),

    ("stopped", MessageReceived): _t("ignore", "stopped"),
    ("stopped", PeerJoined): _t("ignore", "stopped"),
    ("stopped", PeerLeft): _t("ignore", "stopped"),
    ("stopped", CommandReceived): _t("ignore", "stopped"),
    ("stopped", Tick): _t("ignore", "stopped"),
}

REQUIRED_EVERYWHERE = (MessageReceived, PeerJoined, PeerLeft, CommandReceived)
"""Network-driven events: legal in every phase (peer join/leave handled everywhere)."""


def validate_table(table: dict, phases=PHASES, initial=INITIAL_PHASE, terminal=TERMINAL_PHASES,
                   owner: type | None = None) -> None:
    """Raise TransitionTableError unless: every key is (known phase, known event type); every
    handler exists on `owner`; every target is a phase; every phase handles the network events;
    every phase is reachable from `initial`; every non-terminal phase can reach a terminal one
    (no trap states); terminal phases only lead to terminal phases."""
    problems: list[str] = []
    known = set(phases)
    if initial not in known:
        problems.append(f"initial phase {initial!r} is not a phase")
    if not set(terminal) <= known:
        problems.append(f"terminal phases {sorted(set(terminal) - known)} are not phases")
    edges: dict[str, set[str]] = {p: set() for p in phases}
    for (phase, ev), tr in table.items():
        if phase not in known:
            problems.append(f"({phase!r}, {getattr(ev, '__name__', ev)}) names an unknown phase")
            continue
        if ev not in EVENT_TYPES:
            problems.append(f"({phase!r}, {ev!r}) names an unknown event type")
        if owner is not None and not callable(getattr(owner, tr.handler, None)):
            problems.append(f"({phase!r}, {getattr(ev, '__name__', ev)}) → handler {tr.handler!r} does not exist")
        bad = set(tr.targets) - known
        if bad:
            problems.append(f"({phase!r}, {getattr(ev, '__name__', ev)}) targets unknown phases {sorted(bad)}")
        edges[phase] |= set(tr.targets) & known
    for phase in phases:
        for ev in REQUIRED_EVERYWHERE:
            if (phase, ev) not in table:
                problems.append(f"phase {phase!r} does not handle {ev.__name__}")
    if initial in known:
        seen, todo = {initial}, [initial]
        while todo:
            for q in edges[todo.pop()]:
                if q not in seen:
                    seen.add(q)
                    todo.append(q)
        for p in phases:
            if p not in seen:
                problems.append(f"phase {p!r} is unreachable from {initial!r}")
    for p in phases:
        if p in terminal:
            if edges[p] - set(terminal):
                problems.append(f"terminal phase {p!r} leads out to {sorted(edges[p] - set(terminal))}")
            continue
        seen, todo = {p}, [p]
        while todo:
            for q in edges[todo.pop()]:
                if q not in seen:
                    seen.add(q)
                    todo.append(q)
        if not seen & set(terminal):
            problems.append(f"phase {p!r} is a trap: no path to a terminal phase {sorted(terminal)}")
    if problems:
        raise TransitionTableError("malformed transition table: " + "; ".join(problems) + ".")


@dataclass(frozen=True)
class AgentConfig:
    """What one agent is given at start.

    agent_id       : its 1-based paper id (1..scenario.agents).
    swarm          : swarm id (the <swarm> of protocol.keys).
    scenario       : the scenario every agent of the swarm shares.
    map_result     : a prebuilt MapResult (tests share one World) — or
    map_builder    : Scenario → MapResult, run in the map phase (runtime passes prepare) — or
    map_phase      : a MapPhase object of its own (the future patch pipeline); exactly one.
    lockstep       : round-synchronous (reproduces runtime.simulate) or async on a timer.
    round_period   : async mode: seconds between rounds.
    hello_period   : discover: seconds between Hello re-announcements.
    stall_warning  : lockstep/centre: log the missing peers after this many seconds of waiting.
    centre_leaders : ids that know c* (None: all — every sector touches the outer circle).
    centre_tol     : follower stopping tolerance on its and its neighbours' steps.
    centre_max_rounds : cap on consensus rounds (then done, with a warning).
    wait_for_start : discovery also waits for a Command "start".
    metrics_every  : publish cover Metrics every this many rounds (0: never).
    """

    agent_id: int
    swarm: str
    scenario: Scenario
    map_result: MapResult | None = None
    map_builder: Callable[[Scenario], MapResult] | None = None
    map_phase: MapPhase | None = None
    lockstep: bool = True
    round_period: float = 0.05
    hello_period: float = 0.5
    stall_warning: float = 5.0
    centre_leaders: tuple[int, ...] | None = None
    centre_tol: float = 1e-9
    centre_max_rounds: int = 10_000
    wait_for_start: bool = False
    metrics_every: int = 1

    def __post_init__(self):
        n = self.scenario.agents
        if isinstance(self.agent_id, bool) or not isinstance(self.agent_id, int) or not 1 <= self.agent_id <= n:
            raise ValueError(f"agent_id = {self.agent_id!r} must be an integer in 1..scenario.agents = 1..{n}.")
        keys.swarm_prefix(self.swarm)  # validates the swarm id
        given = sum(x is not None for x in (self.map_result, self.map_builder, self.map_phase))
        if given != 1:
            raise ValueError("AgentConfig needs exactly one of map_result, map_builder or map_phase.")
        if self.centre_leaders is not None and not self.centre_leaders:
            raise ValueError("centre_leaders must name at least one leader (or be None: every agent).")


class AgentMachine:
    """One agent (module docstring). `state` is the phase name; `counters` the drop/event counts."""

    def __init__(self, config: AgentConfig):
        self.config = config
        self.me = config.agent_id
        self.swarm = config.swarm
        self.scenario: Scenario = config.scenario
        self.n_agents = config.scenario.agents
        self.map_phase: MapPhase = config.map_phase or ReferenceMapPhase(config.map_result, config.map_builder)
        self.state = INITIAL_PHASE
        self.counters: dict[str, int] = {}
        self._started = False
        self._out: list[Action] = []
        self._timers: set[str] = set()
        self._go = not config.wait_for_start
        self._left = False  # converged: Stop emitted
        self.done_peers: set[int] = set()  # peers that published their final state (round `iterations`)
        # discovery and membership
        self.known: set[int] = set()
        self.dead_at: dict[int, int] = {}  # id → first round it is no longer in the ring
        self.ring: tuple[int, ...] = tuple(range(1, self.n_agents + 1))
        self.epoch = 0
        # map
        self.world = None
        self.to_surface = None
        self.state0: SwarmState | None = None
        s = config.scenario
        self.gains = Gains(s.gains.k_psi, s.gains.k_p, s.dt, s.metric.r_a)
        self.steps = int(round(s.gains.T_eps / s.dt))
        # Alg. 2 episodes start from the balanced family member through the anchor when the
        # initial bars are balanced (as runtime.simulate does)
        self._balanced = s.initial.phases == "balanced"
        # centre
        self.centre_round = 0
        self.centre_value: np.ndarray | None = None
        self.centre_done = False
        self.centre_inbox: dict[int, dict[int, CentreConsensus]] = {}
        self.centre_final: dict[int, CentreConsensus] = {}
        # plan
        self.episode_costs: dict[int, float] = {}
        self.episode_pending: list[int] = []
        self.choice: int | None = None
        self.choices: dict[int, int] = {}
        # Planning messages are re-sent every hello_period until every member is seen covering
        # (a lost EpisodeCost/EpisodeChoice would otherwise stall planning forever).
        self.my_episode_costs: dict[int, float] = {}
        self.cover_heard: set[int] = set()
        self.k_star: int | None = None
        # cover
        self.t = 0
        self.anchor: int | None = None
        self.psi_own = 0.0
        self.p_own = np.zeros(2)
        self.m_last: float | None = None
        self.inbox_psi: dict[int, dict[int, float]] = {}
        self.inbox_p: dict[int, dict[int, np.ndarray]] = {}
        self.latest: dict[int, tuple[int, float, np.ndarray | None, int]] = {}  # id → (ψ round, ψ, p, p round)
        self.park_at: int | None = None
        self.history: list[dict] = []
        """Own per-round record (round, ψ, m (full vector), u, J_i, p̂ before the step)."""

    # -- public API ------------------------------------------------------------------------
    def start(self, now: float) -> list[Action]:
        """Subscriptions (declared before anyone can hear our Hello), the first Hello, the hello timer."""
        if self._started:
            raise IllegalEventError(f"start() called twice on agent {self.me} (phase {self.state!r}).")
        self._started = True
        sw = self.swarm
        for kind in keys.AGENT_KINDS:
            self._emit(Subscribe(keys.agent_wildcard(sw, kind)))
        for expr in (keys.ring_key(sw), keys.cmd_key(sw, self.me), keys.cmd_key(sw, "all"),
                     *self.map_phase.subscriptions(sw, self.me)):
            self._emit(Subscribe(expr))
        self._hello()
        self._set_timer("discover.hello", self.config.hello_period)
        self._log("info", "agent started", ids=self.n_agents, lockstep=self.config.lockstep)
        self._discover_advance()
        return self._flush()

    def handle(self, event: Event, now: float) -> list[Action]:
        """Feed one event; returns the actions to execute, in order."""
        if not isinstance(event, EVENT_TYPES):
            raise IllegalEventError(
                f"agent {self.me} in phase {self.state!r} got {event!r}, which is not an event "
                f"({', '.join(e.__name__ for e in EVENT_TYPES)}).")
        if not self._started:
            raise IllegalEventError(f"agent {self.me} got {event!r} in phase {self.state!r} before start().")
        tr = TRANSITIONS.get((self.state, type(event)))
        if tr is None:
            raise IllegalEventError(f"agent {self.me}: event {event!r} is not allowed in phase {self.state!r}.")
        before = self.state
        getattr(self, tr.handler)(event)
        if self.state not in tr.targets:
            raise AssertionError(f"handler {tr.handler} took agent {self.me} from {before!r} to {self.state!r}, "
                                 f"outside its declared targets {sorted(tr.targets)}.")
        return self._flush()

    def report(self) -> dict:
        """A JSON-ready summary of this agent (the runtime writes it into agent.json)."""
        last = self.history[-1] if self.history else None
        return dict(
            agent_id=self.me, phase=self.state, rounds=len(self.history), ring=list(self.ring), epoch=self.epoch,
            k_star=self.k_star, episode_costs={str(k): c for k, c in sorted(self.episode_costs.items())},
            centre_rounds=self.centre_round,
            centre_residual=None if self.centre_value is None else float(np.linalg.norm(self.centre_value - C_STAR)),
            psi=self.psi_own, position_xi=[float(x) for x in self.p_own], counters=dict(self.counters),
            departed={str(k): v for k, v in sorted(self.dead_at.items())},
            last_round=None if last is None else dict(round=last["round"], m=[float(x) for x in last["m"]],
                                                      u=last["u"], J=last["J"]),
        )

    # -- plumbing --------------------------------------------------------------------------
    def _emit(self, action: Action):
        self._out.append(action)

    def _flush(self) -> list[Action]:
        out, self._out = self._out, []
        return out

    def _count(self, reason: str, n: int = 1):
        self.counters[reason] = self.counters.get(reason, 0) + n

    def _log(self, level: str, text: str, **fields):
        self._emit(Log(level, text, dict(agent=self.me, phase=self.state, **fields)))

    def _env(self, round: int = 0):
        return envelope(self.swarm, self.me, round=round, epoch=self.epoch)

    def _publish(self, kind: str, message):
        self._emit(Publish(keys.agent_key(self.swarm, self.me, kind), message))

    def _set_timer(self, name: str, delay: float):
        self._timers.add(name)
        self._emit(SetTimer(name, float(delay)))

    def _cancel_timer(self, name: str):
        if name in self._timers:
            self._timers.discard(name)
            self._emit(CancelTimer(name))

    def _cancel_phase_timers(self, prefix: str):
        for name in sorted(n for n in self._timers if n.startswith(prefix)):
            self._cancel_timer(name)

    def _hello(self):
        caps = ("lockstep" if self.config.lockstep else "async", "map." + type(self.map_phase).__name__)
        self._publish("hello", Hello(self._env(), role="agent", capabilities=caps))

    def _metrics(self, round: int, **values):
        vals = {k: (float(v) if isinstance(v, (float, np.floating)) else int(v)) for k, v in values.items()}
        vals.update({f"drop.{k}": v for k, v in self.counters.items()})
        self._emit(Publish(keys.metrics_key(self.swarm, self.me), Metrics(self._env(round), values=vals)))

    def _goto(self, phase: str):
        self.state = phase

    def _enter_terminal(self, phase: str):
        for name in sorted(self._timers):
            self._cancel_timer(name)
        self._goto(phase)

    def _alive_ring(self, at_round: int) -> tuple[int, ...]:
        return tuple(i for i in self.ring if self.dead_at.get(i, 1 << 62) > at_round)

    # -- generic handlers ------------------------------------------------------------------
    def ignore(self, event: Event):
        self._count("ignored_" + type(event).__name__)

    def on_tick(self, event: Tick):
        pass  # the machine runs on its own timers; ticks are accepted for drivers that send them

    def on_peer_joined(self, event: PeerJoined):
        j = event.agent_id
        if j == self.me:
            return
        if j in self.dead_at:
            # a stale peer came back (SIGSTOP/SIGCONT): it stays fenced out of the ring
            self._count("rejoin_refused")
            self._log("warning", "peer rejoined after leaving; it stays out of the ring", peer=j)
        self._hello()  # let the newcomer learn us even if it missed earlier Hellos

    def note_peer_left(self, event: PeerLeft):
        j = event.agent_id
        if j != self.me and 1 <= j <= self.n_agents and j not in self.dead_at:
            self.dead_at[j] = self._departure_round(j)
            self._log("warning", "peer left", peer=j, from_round=self.dead_at[j])
        if self.state == "map" and j != self.me and hasattr(self.map_phase, "on_peer_left"):
            self._map_step(self.map_phase.on_peer_left(j))  # e.g. re-assign its patches

    def _departure_round(self, j: int) -> int:
        """First round without j: the current round, or later ones whose values j already sent.

        Messages of one sender arrive in order and before its liveliness token vanishes (one
        link), so every agent holds the same rounds of j when PeerLeft(j) arrives — all agree
        on this round without talking about it (in async mode: the current round)."""
        if self.state != "cover":
            return 0
        r = self.t
        while self.config.lockstep and j in self.inbox_psi.get(r, {}) and j in self.inbox_p.get(r, {}):
            r += 1
        return r

    def on_command(self, event: CommandReceived):
        self._command(event.command)

    def _command(self, cmd):
        if not isinstance(cmd, Command):
            self._count("bad_command")
            return
        if cmd.action == "start":
            self._go = True
            if self.state == "discover":
                self._discover_advance()
        elif cmd.action == "stop":
            self._log("info", "stop command")
            if self.state == "cover":
                self._notice_departure(self.t + 1)  # our round-t values are out: we count in round t
            self._enter_terminal("stopped")
            self._emit(Stop("stopped"))
        elif cmd.action == "fault":
            if cmd.kind == "kill" and isinstance(cmd.params.get("at_round"), int) and cmd.params["at_round"] >= 0:
                self.park_at = cmd.params["at_round"]
                self._log("info", "kill fault armed", at_round=self.park_at)
            else:
                self._count("unsupported_fault")
                self._log("warning", "unsupported fault command", kind=cmd.kind, params=dict(cmd.params))

    def _notice_departure(self, at_round: int):
        alive = tuple(i for i in self._alive_ring(at_round) if i != self.me) or (self.me,)
        if alive != (self.me,):
            self._emit(Publish(keys.ring_key(self.swarm),
                               RingMembership(self._env(at_round), ids=alive, removed=(self.me,))))

    # -- messages --------------------------------------------------------------------------
    def on_message(self, event: MessageReceived):
        msg = event.message
        try:
            pk = parse_key(event.key, swarm=self.swarm)
        except KeyExprError:
            self._count("bad_key")
            return
        tag = getattr(type(msg), "TYPE", None)
        if tag is None or pk.message_type != tag:
            self._count("wrong_type")
            return
        if msg.env.swarm != self.swarm:
            self._count("foreign_swarm")
            return
        if pk.agent is not None and pk.kind != "cmd" and pk.agent != msg.env.sender:
            self._count("sender_mismatch")
            return
        if tag == "command":
            if pk.all_agents or pk.agent == self.me:
                self._command(msg)
            return
        sender = msg.env.sender
        if sender == self.me:
            return  # our own publication echoed back
        if tag in MAP_MESSAGE_TYPES:
            if self.state == "map":
                self._map_step(self.map_phase.on_message(event.key, msg))
            elif self.state != "discover":  # done mapping: still answer a peer's map re-sends
                for a in self.map_phase.on_message(event.key, msg).actions:
                    if isinstance(a, Publish):
                        self._emit(a)
            return
        if tag == "metrics":
            return
        if not 1 <= sender <= self.n_agents:
            self._count("unknown_sender")
            return
        getattr(self, "_msg_" + tag)(msg, sender)

    def _msg_hello(self, msg: Hello, sender: int):
        if sender not in self.known:
            self.known.add(sender)
            self._hello()  # the newcomer may have missed our earlier Hellos
        if self.state == "discover":
            self._discover_advance()

    def _msg_ring(self, msg: RingMembership, sender: int):
        if sender in msg.removed:  # a departure notice: the sender leaves from round msg.round on
            if sender not in self.dead_at or self.dead_at[sender] > msg.round:
                self.dead_at[sender] = msg.round
                self._log("info", "departure notice", peer=sender, at_round=msg.round)
                self._advance()
            return
        if self.state == "cover" and msg.env.epoch == self.epoch and msg.ids != self.ring:
            self._count("ring_disagreement")
            self._log("warning", "ring views differ at the same epoch", peer=sender, theirs=list(msg.ids),
                      ours=list(self.ring))

    def _msg_centre(self, msg: CentreConsensus, sender: int):
        if sender in self.dead_at:
            self._count("not_member")
            return
        if msg.done:
            self.centre_final[sender] = msg
        self.centre_inbox.setdefault(msg.round, {})[sender] = msg
        if self.state == "centre":
            self._centre_advance()

    def _msg_episode_cost(self, msg: EpisodeCost, sender: int):
        if msg.K != self.scenario.gains.K_star:
            self._count("episode_K_mismatch")
            return
        if msg.k in self.episode_costs and self.episode_costs[msg.k] != msg.cost:
            self._count("episode_conflict")
            self._log("error", "two costs for one episode", k=msg.k, ours=self.episode_costs[msg.k], theirs=msg.cost)
            return
        self.episode_costs[msg.k] = msg.cost
        if msg.k in self.episode_pending:
            self.episode_pending.remove(msg.k)
        if self.state == "plan":
            self._plan_advance()

    def _msg_episode_choice(self, msg: EpisodeChoice, sender: int):
        if msg.K != self.scenario.gains.K_star:
            self._count("episode_K_mismatch")
            return
        self.choices[sender] = msg.k_star
        if self.state == "plan":
            self._plan_advance()

    def _note_done(self, msg, sender: int) -> bool:
        """A round-`iterations` PartitionState/Position is a peer's final state: it is done."""
        if msg.round < self.scenario.iterations:
            return False
        if sender not in self.done_peers:
            self.done_peers.add(sender)
            self._leave_when_alone()
        return True

    def _msg_partition(self, msg: PartitionState, sender: int):
        self.cover_heard.add(sender)
        if self._note_done(msg, sender):
            return
        if self._cover_accepts(msg, sender):
            self.inbox_psi.setdefault(msg.round, {})[sender] = msg.psi
            r, psi, p, pr = self.latest.get(sender, (-1, 0.0, None, -1))
            if msg.round >= r:
                self.latest[sender] = (msg.round, msg.psi, p, pr)
            self._cover_advance()

    def _msg_position(self, msg: Position, sender: int):
        if self._note_done(msg, sender):
            return
        if self._cover_accepts(msg, sender):
            self.inbox_p.setdefault(msg.round, {})[sender] = msg.p_xi
            r, psi, p, pr = self.latest.get(sender, (-1, 0.0, None, -1))
            if msg.round >= pr:
                self.latest[sender] = (r, psi, msg.p_xi, msg.round)
            self._cover_advance()

    def _cover_accepts(self, msg, sender: int) -> bool:
        if self.dead_at.get(sender, 1 << 62) <= msg.round:
            self._count("not_member")
            return False
        if self.state == "cover" and self.config.lockstep and msg.round < self.t:
            self._count("stale_round")
            return False
        horizon = self.t + 2 if self.state == "cover" else 2
        if self.config.lockstep and msg.round > horizon:
            self._count("future_round")  # no peer can be 2 rounds ahead in lockstep
            return False
        return True

    def _advance(self):
        {"discover": self._discover_advance, "centre": self._centre_advance, "plan": self._plan_advance,
         "cover": self._cover_advance, "converged": self._leave_when_alone}.get(self.state, lambda: None)()

    def _leave_when_alone(self):
        """converged: Stop once every other ring member is done (its final state) or gone."""
        if self.state != "converged" or self._left:
            return
        if all(j == self.me or j in self.dead_at or j in self.done_peers for j in self.ring):
            self._left = True
            self._emit(Stop("converged"))

    def converged_peer_left(self, event: PeerLeft):
        self.note_peer_left(event)
        self._leave_when_alone()

    # -- discover --------------------------------------------------------------------------
    def discover_timer(self, event: TimerFired):
        if event.name != "discover.hello" or event.name not in self._timers:
            self._count("stale_timer")
            return
        self._hello()
        self._set_timer("discover.hello", self.config.hello_period)

    def discover_peer_left(self, event: PeerLeft):
        # before the swarm is assembled a vanished peer may still come back: forget its Hello
        self.known.discard(event.agent_id)

    def _discover_advance(self):
        missing = [i for i in range(1, self.n_agents + 1) if i != self.me and i not in self.known]
        if missing or not self._go:
            return
        self._cancel_timer("discover.hello")
        self._goto("map")
        self._log("info", "swarm assembled; mapping", agents=self.n_agents)
        self._set_timer("map.begin", 0.0)

    # -- map -------------------------------------------------------------------------------
    def map_timer(self, event: TimerFired):
        if event.name not in self._timers:
            self._count("stale_timer")
            return
        self._timers.discard(event.name)
        if event.name == "map.begin":
            self._map_step(self.map_phase.begin(self.swarm, self.me, self.scenario))
        else:
            self._map_step(self.map_phase.on_timer(event.name))

    def _map_step(self, step: MapStep):
        for a in step.actions:
            if isinstance(a, SetTimer):
                self._timers.add(a.name)
            self._emit(a)
        if step.result is None:
            return
        self.world, self.to_surface = step.result.world, step.result.to_surface
        sc = self.scenario
        points = np.array(sc.initial.points) if sc.initial.rule == "explicit" else None
        self.state0 = initial_state(self.world, sc.agents, sc.initial.seed, sc.metric.r_a, points, sc.initial.phases)
        self.ring = self.state0.ids
        self._cancel_phase_timers("map.")
        self._enter_centre()

    # -- centre ----------------------------------------------------------------------------
    def _is_leader(self) -> bool:
        lead = self.config.centre_leaders
        return lead is None or self.me in lead

    def _centre_neighbours(self) -> list[int]:
        alive = [i for i in self.ring if i not in self.dead_at]
        k = alive.index(self.me)
        n = len(alive)
        return sorted({alive[(k - 1) % n], alive[(k + 1) % n]} - {self.me})

    def _enter_centre(self):
        self._goto("centre")
        self.centre_round = 0
        if self._is_leader():
            self.centre_value = C_STAR.copy()
        else:
            self.centre_value = self.state0.p[self.state0.ids.index(self.me)].copy()
        self._centre_publish(0.0, done=self._is_leader())
        if self._is_leader():
            self._centre_finish()
        else:
            self._set_timer("centre.stall", self.config.stall_warning)
            self._centre_advance()

    def _centre_publish(self, step: float, done: bool):
        self.centre_done = done
        self._publish("centre", CentreConsensus(self._env(self.centre_round), value=self.centre_value,
                                                residual=float(step), leader=self._is_leader(), done=done))

    def _centre_value_of(self, j: int, r: int) -> CentreConsensus | None:
        msg = self.centre_inbox.get(r, {}).get(j)
        if msg is not None:
            return msg
        fin = self.centre_final.get(j)
        return fin if fin is not None and fin.round <= r else None

    def _centre_advance(self):
        while self.state == "centre" and not self.centre_done:
            nbrs = self._centre_neighbours()
            got = [self._centre_value_of(j, self.centre_round) for j in nbrs]
            if any(g is None for g in got):
                return
            # ĉ_j ← (deg_j + 1)⁻¹ (ĉ_j + Σ_l ĉ_l) on the star of this agent (agent.consensus)
            vals = np.vstack([self.centre_value] + [g.value for g in got])
            star = [list(range(1, len(nbrs) + 1))] + [[0] for _ in nbrs]
            new = consensus_step(vals, star, np.zeros(len(vals), dtype=bool), C_STAR)[0]
            step = float(np.linalg.norm(new - self.centre_value))
            self.centre_inbox.pop(self.centre_round - 1, None)
            self.centre_value = new
            self.centre_round += 1
            quiet = step <= self.config.centre_tol and all(g.done or g.residual <= self.config.centre_tol for g in got)
            capped = self.centre_round >= self.config.centre_max_rounds
            if capped and not quiet:
                self._log("warning", "centre consensus hit its round cap", rounds=self.centre_round, step=step)
            self._centre_publish(step, done=quiet or capped)
            if self.centre_done:
                self._centre_finish()

    def _centre_finish(self):
        residual = float(np.linalg.norm(self.centre_value - C_STAR))
        self._metrics(0, centre_rounds=self.centre_round, centre_residual=residual, centre_leader=int(self._is_leader()))
        self._log("info", "virtual centre agreed", rounds=self.centre_round, residual=residual)
        self._cancel_timer("centre.stall")
        self._enter_plan()

    def centre_peer_left(self, event: PeerLeft):
        self.note_peer_left(event)
        self._centre_advance()

    def stall_timer(self, event: TimerFired):
        if event.name not in self._timers:
            self._count("stale_timer")
            return
        self._log("warning", "still waiting", waiting_for=self._waiting_for())
        self._set_timer(event.name, self.config.stall_warning)

    def _waiting_for(self) -> list[int]:
        if self.state == "centre":
            return [j for j in self._centre_neighbours() if self._centre_value_of(j, self.centre_round) is None]
        if self.state == "plan":
            return [j for j in self._alive_ring(0) if j not in self.choices and j != self.me]
        if self.state == "cover":
            members = self._alive_ring(self.t)
            return [j for j in members if j != self.me and (j not in self.inbox_psi.get(self.t, {})
                                                             or j not in self.inbox_p.get(self.t, {}))]
        return []

    # -- plan (Algorithm 2) ----------------------------------------------------------------
    def _assign_episodes(self):
        alive = [i for i in self.ring if i not in self.dead_at]
        idx, n = alive.index(self.me), len(alive)
        K = self.scenario.gains.K_star
        mine = [k for k in range(1, K + 1) if (k - 1) % n == idx and k not in self.episode_costs]
        for k in mine:
            if k not in self.episode_pending:
                self.episode_pending.append(k)
        if self.episode_pending and "plan.episode" not in self._timers:
            self._set_timer("plan.episode", 0.0)

    def _enter_plan(self):
        self._goto("plan")
        self._assign_episodes()
        self._set_timer("plan.stall", self.config.stall_warning)
        self._set_timer("plan.resend", self.config.hello_period)
        self._plan_advance()

    def _resend_plan(self):
        K = self.scenario.gains.K_star
        for k, J in sorted(self.my_episode_costs.items()):
            self._publish("episode_cost", EpisodeCost(self._env(), k=k, K=K, cost=float(J)))
        if self.choice is not None:
            self._publish("episode_choice", EpisodeChoice(self._env(), k_star=self.choice, K=K,
                                                          cost=float(self.episode_costs[self.choice])))

    def _plan_unconfirmed(self) -> bool:
        """Some alive member has not been seen covering yet (it may still miss our plan messages)."""
        return any(j not in self.cover_heard for j in self._alive_ring(0) if j != self.me)

    def plan_timer(self, event: TimerFired):
        if event.name not in self._timers:
            self._count("stale_timer")
            return
        if event.name == "plan.stall":
            self.stall_timer(event)
            return
        if event.name == "plan.resend":
            self._resend_plan()
            self._set_timer("plan.resend", self.config.hello_period)
            return
        self._timers.discard("plan.episode")
        if self.episode_pending:
            k = self.episode_pending.pop(0)
            K = self.scenario.gains.K_star
            _, J = run_episode(self.world, self.state0, k, K, self.steps, self.gains, self._balanced)
            self.episode_costs[k] = J
            self.my_episode_costs[k] = J
            self._publish("episode_cost", EpisodeCost(self._env(), k=k, K=K, cost=float(J)))
            if self.episode_pending:
                self._set_timer("plan.episode", 0.0)
        self._plan_advance()

    def plan_peer_left(self, event: PeerLeft):
        self.note_peer_left(event)
        if self.me in self.ring and event.agent_id in self.ring:
            self._assign_episodes()  # the leaver's episodes are shared out again
        self._plan_advance()

    def _plan_advance(self):
        if self.state != "plan":
            return
        K = self.scenario.gains.K_star
        if self.choice is None and len(self.episode_costs) == K:
            costs = np.array([self.episode_costs[k] for k in range(1, K + 1)])
            self.choice = int(np.argmin(costs)) + 1
            self._publish("episode_choice", EpisodeChoice(self._env(), k_star=self.choice, K=K,
                                                          cost=float(costs[self.choice - 1])))
        if self.choice is None:
            return
        others = [j for j in self._alive_ring(0) if j != self.me]
        if any(j not in self.choices for j in others):
            return
        differ = {j: self.choices[j] for j in others if self.choices[j] != self.choice}
        if differ:
            self._count("choice_disagreement")
            self._log("error", "agents chose different episodes", ours=self.choice, theirs=differ)
        self.k_star = self.choice
        self._cancel_phase_timers("plan.")
        self._enter_cover()

    # -- cover -----------------------------------------------------------------------------
    def _enter_cover(self):
        self._goto("cover")
        K = self.scenario.gains.K_star
        state, self.anchor, phase = anchored(self.state0, self.k_star, K, self.world if self._balanced else None)
        self.ring = state.ids
        i = state.ids.index(self.me)
        self.psi_own, self.p_own = float(state.psi[i]), state.p[i].copy()
        self._log("info", "covering", k_star=self.k_star, anchor=self.anchor, anchor_phase=phase)
        self._metrics(0, k_star=self.k_star, anchor_index=self.anchor,
                      **{f"episode_cost.{k}": c for k, c in sorted(self.episode_costs.items())})
        self.t = 0
        if self._plan_unconfirmed():
            self._set_timer("cover.resend_plan", self.config.hello_period)
        self._enter_round()

    def _relink(self):
        gone = tuple(i for i in self.ring if self.dead_at.get(i, 1 << 62) <= self.t)
        if not gone:
            return
        self.ring = tuple(i for i in self.ring if i not in gone)
        self.epoch += 1
        for j in gone:
            self.latest.pop(j, None)
            for box in (self.inbox_psi, self.inbox_p):
                for r in box:
                    box[r].pop(j, None)
        self._emit(Publish(keys.ring_key(self.swarm), RingMembership(self._env(self.t), ids=self.ring, removed=gone)))
        self._log("warning", "ring re-linked", removed=list(gone), ring=list(self.ring), round=self.t)

    def _enter_round(self):
        """Start round self.t: re-link, maybe finish or park, publish ψ_i^t and p̂_i^t, try to compute."""
        while True:
            if self.t >= self.scenario.iterations:  # (peers that finish and exit now are no failure)
                # the state after the last round (runtime.simulate's final ψ and p̂)
                self._metrics(self.t, converged=1, rounds=self.t, agents=len(self.ring), psi_final=self.psi_own,
                              x_final=float(self.p_own[0]), y_final=float(self.p_own[1]))
                self._log("info", "iterations done", rounds=self.t)
                self._enter_terminal("converged")
                self._publish_state(self.t)  # round `iterations`: the final state, also "I am done"
                self._leave_when_alone()
                return
            self._relink()
            if self.park_at is not None and self.t >= self.park_at:
                self._notice_departure(self.t)
                self._metrics(self.t, parked_round=self.t)
                self._log("warning", "parked by kill fault", round=self.t)
                self._enter_terminal("stopped")
                return
            t = self.t
            self._publish_state(t)
            if not self.config.lockstep:
                self._set_timer("cover.round", self.config.round_period)
                return
            self._set_timer("cover.stall", self.config.stall_warning)
            if not self._lockstep_ready():
                return
            self._compute_round(*self._lockstep_inputs())

    def _publish_state(self, t: int):
        self._publish("partition", PartitionState(self._env(t), psi=self.psi_own, m=self.m_last))
        p_s = None if self.to_surface is None else np.asarray(self.to_surface(self.p_own[None]))[0]
        self._publish("position", Position(self._env(t), p_xi=self.p_own, p_s=p_s))

    def _lockstep_ready(self) -> bool:
        members = self._alive_ring(self.t)
        if self.me not in members:
            return False
        psi, p = self.inbox_psi.get(self.t, {}), self.inbox_p.get(self.t, {})
        return all(j == self.me or (j in psi and j in p) for j in members)

    def _lockstep_inputs(self):
        psi_box, p_box = self.inbox_psi.get(self.t, {}), self.inbox_p.get(self.t, {})
        psi = np.array([self.psi_own if j == self.me else psi_box[j] for j in self.ring])
        p = np.array([self.p_own if j == self.me else p_box[j] for j in self.ring])
        return psi, p, {}

    def _compute_round(self, psi: np.ndarray, p: np.ndarray, ages: dict[int, int]):
        """What agent.swarm.swarm_round computes for this agent at round t (bit for bit)."""
        t, w, g = self.t, self.world, self.gains
        i = self.ring.index(self.me)
        m = w.workload.sector_workloads(psi)
        labels = sector_labels(w, psi)
        new_p, u, J_i = agent_motion(w, i, p, labels, g)
        a = self.anchor if (self.anchor is not None and t < self.steps and self.anchor < len(self.ring)) else None
        new_psi = partition_step(psi, m, g.k_psi, g.dt, anchor=a)
        u_norm = float(np.hypot(*u))
        self.history.append(dict(round=t, ids=self.ring, psi=psi.copy(), m=np.asarray(m).copy(), u=u_norm,
                                 J=float(J_i), p=self.p_own.copy()))
        every = self.config.metrics_every
        if every and t % every == 0:
            extra = {"max_age": max(ages.values(), default=0)} if not self.config.lockstep else {}
            self._metrics(t, psi=self.psi_own, m=float(m[i]), u=u_norm, J=float(J_i), x=float(self.p_own[0]),
                          y=float(self.p_own[1]), agents=len(self.ring), epoch=self.epoch,
                          imbalance=float(np.max(m) / np.min(m)), **extra)
        self.psi_own, self.p_own, self.m_last = float(new_psi[i]), np.asarray(new_p, dtype=float), float(m[i])
        for box in (self.inbox_psi, self.inbox_p):
            for r in [r for r in box if r <= t]:
                del box[r]
        self.t = t + 1

    def _cover_advance(self):
        if self.state != "cover" or not self.config.lockstep:
            return
        self._relink()
        if self._lockstep_ready():
            self._compute_round(*self._lockstep_inputs())
            self._enter_round()

    def cover_timer(self, event: TimerFired):
        if event.name not in self._timers:
            self._count("stale_timer")
            return
        if event.name == "cover.stall":
            self.stall_timer(event)
            return
        self._timers.discard(event.name)
        if event.name == "cover.resend_plan":
            if self._plan_unconfirmed():
                self._resend_plan()
                self._set_timer("cover.resend_plan", self.config.hello_period)
            return
        if event.name != "cover.round":
            self._count("stale_timer")
            return
        # async: the latest values held from every member, whatever their round
        members = self._alive_ring(self.t)
        missing = [j for j in members if j != self.me and (j not in self.latest or self.latest[j][2] is None)]
        if missing:
            self._log("debug", "async round waits for first values", waiting_for=missing)
            self._set_timer("cover.round", self.config.round_period)
            return
        self._relink()
        psi = np.array([self.psi_own if j == self.me else self.latest[j][1] for j in self.ring])
        p = np.array([self.p_own if j == self.me else self.latest[j][2] for j in self.ring])
        ages = {j: self.t - min(self.latest[j][0], self.latest[j][3]) for j in self.ring if j != self.me}
        self._compute_round(psi, p, ages)
        self._enter_round()

    def cover_peer_left(self, event: PeerLeft):
        self.note_peer_left(event)
        self._cover_advance()


validate_table(TRANSITIONS, owner=AgentMachine)


def machine_from_scenario(scenario: Scenario, *, swarm: str, agent_id: int,
                          map_builder: Callable[[Scenario], MapResult] | None = None,
                          map_result: MapResult | None = None, **options) -> AgentMachine:
    """The factory runtime.agent_process calls: one AgentMachine for `agent_id` of `swarm`.

    The agent core cannot import runtime/ (DESIGN.md §1: runtime → agent), so the caller passes
    the map: map_builder(scenario) -> MapResult — for `poricov run` that is runtime.prepare.prepare
    plus mapper.inverse.InverseMap(cmap.mesh, cmap.W).to_surface, the same inputs simulate uses —
    or a prebuilt map_result. options: the other AgentConfig fields (lockstep, round_period, …).
    """
    if map_builder is None and map_result is None:
        raise ValueError(
            "machine_from_scenario needs map_builder (Scenario -> agent.map_phase.MapResult, e.g. from "
            "runtime.prepare.prepare) or map_result: the agent core does not import runtime/.")
    return AgentMachine(AgentConfig(agent_id=agent_id, swarm=swarm, scenario=scenario, map_builder=map_builder,
                                    map_result=map_result, **options))
