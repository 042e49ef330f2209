"""The agent as a sans-I/O state machine: events in, actions out, no clock, no socket.

    m = AgentMachine(AgentConfig(agent_id=3, swarm="demo", scenario=sc, map_result=...))
    actions = m.start(now)                    # subscriptions, first Hello, timers
    actions = m.handle(MessageReceived(key, msg), now)   # … and so on, one event at a time
    m.state                                   # phase name

Phases (the TRANSITIONS table below; validated when this module is imported):
  discover  — Hello from every scenario agent 1..N (answering each new Hello, re-announcing on
              a timer); with config.wait_for_start also a Command "start".
  map       — a MapPhase (poricov.agent.map_phase) yields the World; the reference one holds it already.
              Then every agent builds the same initial SwarmState (poricov.agent.swarm.initial_state).
  centre    — leader-following consensus on the virtual centre (poricov.agent.consensus) over ring
              neighbours. Leaders are the agents whose sector touches the outer circle: in a
              sectorial partition every sector does (bars run from the centre to the outer
              circle), so by default every agent is a leader, holds c* = 0 and is done at round
              0; config.centre_leaders narrows the set (tests exercise the follower iteration).
              A follower stops when its own step and its neighbours' last steps are ≤ tol.
  plan      — Algorithm 2: episodes k = 1..K* are shared out over the ring (episode k to the
              alive agent at ring position (k−1) mod n); each is evaluated WHOLE on the agent's
              own copy of the swarm (poricov.agent.planning.run_episode — identical inputs, identical
              J^k) and published as EpisodeCost(k, J^k). Each agent takes k* = argmin J^k (lowest
              k on ties, as np.argmin), publishes EpisodeChoice, and enters cover once every
              alive agent's choice is in (disagreement is logged and counted).
  cover     — rounds t = 0..iterations−1 of poricov.agent.swarm.swarm_round, agent by agent (below).
  converged — the scenario's iterations are done (terminal; still answers Hellos). The agent
              publishes its final state as round `iterations` (PartitionState and Position, the
              state after the last round) and emits Stop only once every other ring member has
              published its own or left (departure notice or PeerLeft): a finished agent's token
              must not vanish while a slower peer still waits for its last-round values — Zenoh
              may deliver the PeerLeft before those values (seen with 24 agents on 2 cores), and
              the peer would then finish its last round without it.
  stopped   — Command "stop", or parked by a "kill" fault (terminal).

Lockstep round t (config.lockstep): publish PartitionState(ψ_i^t, p̂_i^t) (one message); when
the round-t values of every ring member are held, compute exactly what swarm_round computes for
this agent — m^t = workload of the full ψ^t, Ĵ_i and u_i from agent_motion on the full p^t,
ψ_i^{t+1} = partition_step(ψ^t, m^t)[i] with Alg. 2's anchor held for t < T_ε/Δt — and move to
t+1. Async mode: the same computation on a timer (config.round_period) with the latest values
held from each member, whatever their round (the ages go into Metrics).

Failures (Appendix F; poricov.agent.swarm.remove_agents semantics): an agent j leaves the ring from
round R on, where R is the round named in j's departure notice (a RingMembership whose
`removed` holds its own sender — published by an agent parked by a "kill" fault or stopped), or
else the round this agent is in when PeerLeft(j) arrives. The ring re-links (epoch + 1,
RingMembership published) and the round goes on without j. A lockstep "kill at round R" is a
Command(action="fault", kind="kill", params={"at_round": R}) to the victim: it parks at the
start of round R (publishes its notice and Metrics {"parked_round": R}, enters stopped) and the
supervisor then SIGKILLs it — so the failure lands exactly where poricov.runtime.sim.simulate puts it,
whatever the delivery order.
Membership (Appendix F read forwards; poricov.agent.membership has the rules). A ring changes shape
without re-mapping in both directions:
  * join phase — an agent that finds the swarm covering (a "cover" Hello while discovering: a
    restart with an old id, or config.join for a new id) maps (loads the same map) and joins; so
    does a covering agent that learns its ring lost: a view (RingMembership, nothing removed)
    from a member of its ring that leaves it out ("the ring went on without us": a SIGSTOPped
    agent after its lease), or from a disjoint ring with precedence (poricov.agent.membership.view_key:
    more members, then the lower smallest id — a healed partition). It says goodbye to its ring
    (departure notice), then sends Hello "join" every hello_period.
  * admission — the coordinator (the lowest id of the ring) admits one joiner at a time:
    RingMembership(round R, ids = its ring + (joiner,)) with R = max(t + 2, T_ε/Δt) (every member
    hears it before it can enter round R: FIFO behind our round-(R−1) values). The joiner adopts
    round R and the swarm's state: from the members' round-R values (async: their latest) it takes
    its position (its own p̂, or poricov.agent.membership.entry_position), its bar half-way across the
    sector it stands in, and its place in the ring by phase; every member places it the same way
    from the same ψ^R. Its values count only after its "join" Hello (older ones were sent before).
    It keeps its own p̂ only when clear of the members (poricov.agent.membership.keeps_position). For
    merge_wait after taking its place it ignores views of members that leave it out: async
    members' rounds say nothing about when they heard of the admission, and one that had not
    yet placed us sends such a view (stale_view). A departure notice from an admitted joiner not
    yet placed cancels its admission (the coordinator admits it again when it asks). The World's
    tables hold N bars: a full ring refuses joiners (ring_full).
  * views — a covering agent publishes its view when a peer re-appears and again every
    hello_period while a live peer is outside its ring: a view published the moment a healed
    link brings the token can be lost (routes are re-declared after it), and two rings that
    never hear each other's view never merge.
  * lockstep holds — a round waits (≤ merge_wait) while a peer that re-appeared has not told us
    its ring, or while we are alone after losing every peer (so a resumed agent does not race
    through the rounds alone before it learns it was left behind).
Round windows (forged or stale input): round values are kept only within t … t+2 (lockstep) or
t ± round_window (async); a final-state notice (round = iterations) only from a member near the
end (lockstep: our t ≥ iterations − 2; async: its own last ψ within FINAL_SLACK of the end); a
departure notice only within the window. Rejects are counted per reason: future_round,
stale_round, early_final, before_admission, not_member, stale_view.
A "crash" fault (Command fault/crash, at once or at_round) emits poricov.agent.events.Crash.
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

from dataclasses import dataclass
from typing import Callable

import numpy as np

from poricov.agent.consensus import consensus_step
from poricov.agent.events import (
    EVENT_TYPES, Action, CancelTimer, CommandReceived, Crash, Event, Log, MessageReceived, PeerJoined, PeerLeft,
    Publish, SetTimer, Stop, Subscribe, Tick, TimerFired,
)
from poricov.agent.map_phase import MAP_MESSAGE_TYPES, MapPhase, MapResult, MapStep, ReferenceMapPhase
from poricov.agent.membership import entry_phase, entry_position, insert_by_phase, keeps_position, view_key
from poricov.agent.partition import unwrap_ring
from poricov.agent.planning import anchored, run_episode
from poricov.agent.scenario import Scenario
from poricov.agent.swarm import Gains, SwarmState, agent_round, initial_state
from poricov.protocol import keys
from poricov.protocol.keys import KeyExprError, parse_key
from poricov.protocol.messages import (
    CentreConsensus, Command, EpisodeChoice, EpisodeCost, Hello, Metrics, PartitionState, Position, RingMembership,
    envelope,
)

PHASES = ("discover", "map", "centre", "plan", "join", "cover", "converged", "stopped")
INITIAL_PHASE = "discover"
TERMINAL_PHASES = frozenset({"converged", "stopped"})
FINAL_SLACK = 5
"""Async: a final-state notice counts only if the sender's last ψ we hold is this near the end."""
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
_AFTER_COVER = ("cover", "join", "converged", "stopped")
_AFTER_JOIN = ("join", "cover", "converged", "stopped")

TRANSITIONS: dict[tuple[str, type[Event]], Transition] = {
    ("discover", MessageReceived): _t("on_message", "discover", "map", "converged"),
    ("discover", TimerFired): _t("discover_timer", "discover"),
    ("discover", PeerJoined): _t("on_peer_joined", "discover"),
    ("discover", PeerLeft): _t("discover_peer_left", "discover"),
    ("discover", CommandReceived): _t("on_command", "discover", "map", "stopped"),
    ("discover", Tick): _t("on_tick", "discover"),

    ("map", MessageReceived): _t("on_message", "map", "centre", "plan", "join"),
    ("map", TimerFired): _t("map_timer", "map", "centre", "plan", "join"),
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

    # join (Appendix F, forwards): a restarted or new agent, or one the swarm went on without,
    # asks to be admitted, adopts the swarm's round and enters the ring (poricov.agent.membership)
    ("join", MessageReceived): _t("on_message", *_AFTER_JOIN),
    ("join", TimerFired): _t("join_timer", "join"),
    ("join", PeerJoined): _t("on_peer_joined", "join"),
    ("join", PeerLeft): _t("join_peer_left", *_AFTER_JOIN),
    ("join", CommandReceived): _t("on_command", "join", "stopped"),
    ("join", Tick): _t("on_tick", "join"),

    ("cover", MessageReceived): _t("on_message", *_AFTER_COVER),
    ("cover", TimerFired): _t("cover_timer", *_AFTER_COVER),
    ("cover", PeerJoined): _t("on_peer_joined", "cover"),
    ("cover", PeerLeft): _t("cover_peer_left", *_AFTER_COVER),
    ("cover", CommandReceived): _t("on_command", "cover", "stopped"),
    ("cover", Tick): _t("on_tick", "cover"),

    # terminal: timers died with the phase (CancelTimer on entry) but the final-state re-send
    ("converged", MessageReceived): _t("on_message", "converged"),
    ("converged", TimerFired): _t("converged_timer", "converged"),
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
PRE_COVER = ("discover", "map")
"""Phases where a peer whose token vanished and came back is forgiven (no round has been played
without it; the map phase re-assigns patches on its own, poricov.agent.patch_map_phase)."""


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
    swarm          : swarm id (the <swarm> of poricov.protocol.keys).
    scenario       : the scenario every agent of the swarm shares.
    map_result     : a prebuilt MapResult (tests share one World) — or
    map_builder    : Scenario → MapResult, run in the map phase (runtime passes prepare) — or
    map_phase      : a MapPhase object of its own (the future patch pipeline); exactly one.
    lockstep       : round-synchronous (reproduces poricov.runtime.sim.simulate) or async on a timer.
    round_period   : async mode: seconds between rounds.
    hello_period   : discover: seconds between Hello re-announcements.
    stall_warning  : lockstep/centre: log the missing peers after this many seconds of waiting
                     (covering: after stall_warning … 2 × stall_warning — the watch is armed once
                     and re-armed when it finds the rounds went on, not re-armed every round).
    centre_leaders : ids that know c* (None: all — every sector touches the outer circle).
    centre_tol     : follower stopping tolerance on its and its neighbours' steps.
    centre_max_rounds : cap on consensus rounds (then done, with a warning).
    wait_for_start : discovery also waits for a Command "start".
    metrics_every  : publish cover Metrics every this many rounds (0: never).
    join           : this agent joins a running swarm (a new id beyond scenario.agents is allowed
                     only then; a restarted agent with an old id finds out by itself).
    round_window   : async mode: values more than this many rounds from our own are refused
                     (lockstep: rounds t … t+2 only). Async agents drift apart: 4 agents at
                     round_period 0.05 s on 2 loaded cores were > 20 rounds apart within 400.
    merge_wait     : lockstep: seconds a round waits for the view of a peer that re-appeared (or,
                     alone in the ring, for peers to re-appear) before going on without it.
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
    join: bool = False
    round_window: int = 100
    merge_wait: float = 2.0

    def __post_init__(self):
        n = self.scenario.agents
        if isinstance(self.agent_id, bool) or not isinstance(self.agent_id, int) or self.agent_id < 1 \
                or (self.agent_id > n and not self.join):
            raise ValueError(f"agent_id = {self.agent_id!r} must be an integer in 1..scenario.agents = 1..{n} "
                             f"(a new id beyond {n} only with join=True).")
        if isinstance(self.round_window, bool) or not isinstance(self.round_window, int) or self.round_window < 2:
            raise ValueError(f"round_window = {self.round_window!r} must be an integer ≥ 2.")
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
        self._own_keys: dict[str, str] = {}  # our agent/<id>/… publication keys by kind (built once)
        self._metrics_key: str | None = None
        self._parsed_keys: dict[str, object] = {}  # parse_key of the keys we hear (pure: parsed once)
        self._started = False
        self._out: list[Action] = []
        self._timers: set[str] = set()
        self._stall_round = -1  # covering: our round when the stall watch was (re-)armed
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
        # initial bars are balanced (as poricov.runtime.sim.simulate does)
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
        self.crash_at: int | None = None
        # membership (poricov.agent.membership; Appendix F forwards)
        self.live: set[int] = set()  # peers whose liveliness token we hold (PeerJoined, not PeerLeft)
        self.joining = config.join  # found the swarm running: map, then join (no centre, no plan)
        self.swarm_running = False  # a "cover" Hello was heard in discover
        self.join_at: dict[int, int] = {}  # admitted joiner → first round it is a member (not yet placed)
        self.join_requests: set[int] = set()  # peers asking to be admitted (Hello "join")
        self.join_fresh: set[int] = set()  # joiners whose "join" Hello we saw: their values are new
        self.admission: tuple[int, tuple[int, ...], int] | None = None  # joiner: (R, base ring, epoch)
        self.unresolved: set[int] = set()  # lockstep: re-appeared peers whose view we wait for
        self.alone_hold = False  # lockstep: alone in the ring, waiting merge_wait for peers
        self.answered_views: set[tuple[int, int, int]] = set()
        self.has_position = False  # a joiner that covered before keeps its own p̂
        self.join_target: frozenset[int] | None = None
        self.member_since = 0  # the round we (last) took our place in the ring
        self.out_of_step: set[int] = set()  # ring members whose round values fell outside our window
        self.sent_admissions: dict[int, RingMembership] = {}  # coordinator: notices, re-sent on request
        self.fresh_member = False  # merge_wait after taking our place: members' views may predate it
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
        key = self._own_keys.get(kind)
        if key is None:
            key = self._own_keys[kind] = keys.agent_key(self.swarm, self.me, kind)
        self._emit(Publish(key, message))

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
        """Hello; its last capability says where we are: "cover" (envelope round = our round),
        "converged", "join" (asking to be admitted) or nothing (assembling)."""
        caps = ("lockstep" if self.config.lockstep else "async", "map." + type(self.map_phase).__name__)
        where = {"cover": "cover", "converged": "converged", "join": "join"}.get(self.state)
        if where is not None:
            caps += (where,)
        r = self.t if self.state in ("cover", "converged") else 0
        self._publish("hello", Hello(self._env(r), role="agent", capabilities=caps))

    def _metrics(self, round: int, **values):
        vals = {k: (v if type(v) is float else float(v) if isinstance(v, (float, np.floating)) else int(v))
                for k, v in values.items()}
        if self.counters:
            vals.update({f"drop.{k}": v for k, v in self.counters.items()})
        if self._metrics_key is None:
            self._metrics_key = keys.metrics_key(self.swarm, self.me)
        self._emit(Publish(self._metrics_key, Metrics(self._env(round), values=vals)))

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
        self.live.add(j)
        if j in self.dead_at:
            self._count("peer_returned")
            self._log("info", "peer re-appeared after leaving", peer=j)
            if self.state in PRE_COVER and self.dead_at[j] == 0:
                del self.dead_at[j]  # back before any round was played without it: a flap, not a failure
        if self.state == "map" and hasattr(self.map_phase, "on_peer_joined"):
            self._map_step(self.map_phase.on_peer_joined(j))
        self._hello()  # let the newcomer learn us even if it missed earlier Hellos
        if self.state == "cover":
            # it may hold another view of the ring (a healed partition, a resumed agent): tell it
            # ours, and in lockstep let no round pass until we know which ring it is in
            self._publish_view()
            if "cover.views" not in self._timers:
                self._set_timer("cover.views", self.config.hello_period)
            # (unless its Hello "join" came first — data can overtake a token: it is in no other ring)
            if self.config.lockstep and j not in self._alive_ring(self.t) and j not in self.join_fresh:
                self.unresolved.add(j)
                self._set_timer("cover.merge_wait", self.config.merge_wait)

    def note_peer_left(self, event: PeerLeft):
        j = event.agent_id
        self.live.discard(j)
        self.join_requests.discard(j)
        self.unresolved.discard(j)
        self.join_fresh.discard(j)
        if j in self.join_at:
            self._cancel_admission(j)  # admitted but gone before it took its place
        if j != self.me and j in self.ring and j not in self.dead_at:
            self.dead_at[j] = self._departure_round(j)
            self._log("warning", "peer left", peer=j, from_round=self.dead_at[j])
        if self.state == "map" and j != self.me and hasattr(self.map_phase, "on_peer_left"):
            self._map_step(self.map_phase.on_peer_left(j))  # e.g. re-assign its patches

    def _cancel_admission(self, j: int):
        del self.join_at[j]
        self.sent_admissions.pop(j, None)
        self._log("warning", "admitted peer left before taking its place", peer=j)
        self._maybe_admit()

    def _is_peer(self, j: int) -> bool:
        """A sender we may hear: a scenario id, a ring member, or a peer whose token we hold."""
        return 1 <= j <= self.n_agents or j in self.live or j in self.ring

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
            at = cmd.params.get("at_round")
            if cmd.kind == "kill" and isinstance(at, int) and not isinstance(at, bool) and at >= 0:
                self.park_at = cmd.params["at_round"]
                self._log("info", "kill fault armed", at_round=self.park_at)
            elif cmd.kind == "crash" and (at is None or (isinstance(at, int) and not isinstance(at, bool) and at >= 0)):
                if at is None or (self.state == "cover" and self.t >= at):
                    self._crash()
                else:
                    self.crash_at = at
                    self._log("info", "crash fault armed", at_round=at)
            else:
                self._count("unsupported_fault")
                self._log("warning", "unsupported fault command", kind=cmd.kind, params=dict(cmd.params))

    def _crash(self):
        self._log("warning", "crash fault: failing now", round=self.t)
        self._emit(Crash(f"injected crash fault (agent {self.me}, phase {self.state}, round {self.t})"))

    def _notice_departure(self, at_round: int):
        alive = tuple(i for i in self._alive_ring(at_round) if i != self.me) or (self.me,)
        if alive != (self.me,):
            self._emit(Publish(keys.ring_key(self.swarm),
                               RingMembership(self._env(at_round), ids=alive, removed=(self.me,))))

    # -- messages --------------------------------------------------------------------------
    def on_message(self, event: MessageReceived):
        msg = event.message
        pk = self._parsed_keys.get(event.key)
        if pk is None:
            try:
                pk = parse_key(event.key, swarm=self.swarm)
            except KeyExprError:
                self._count("bad_key")
                return
            if len(self._parsed_keys) < 4096:  # a key is parsed once (the same few keys every round)
                self._parsed_keys[event.key] = pk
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
        if not self._is_peer(sender):
            self._count("unknown_sender")
            return
        getattr(self, "_msg_" + tag)(msg, sender)

    def _msg_hello(self, msg: Hello, sender: int):
        if sender not in self.known:
            self.known.add(sender)
            self._hello()  # the newcomer may have missed our earlier Hellos
        where = msg.capabilities[-1] if msg.capabilities else ""
        if where != "cover":
            self.unresolved.discard(sender)  # not covering: it is no other ring
        if where == "join":
            self._on_join_request(sender)
        if self.state == "discover":
            if where == "converged":
                self._log("info", "the swarm has finished; nothing to join", peer=sender)
                self._enter_terminal("converged")
                self._left = True
                self._emit(Stop("converged"))
                return
            if where == "cover" and not self.swarm_running:
                self.joining = self.swarm_running = True
                self._log("info", "the swarm is already covering: joining it", peer=sender, round=msg.round)
            self._discover_advance()
        elif self.state == "cover":
            self._cover_advance()

    def _msg_ring(self, msg: RingMembership, sender: int):
        """Departure notices, admissions and views (module docstring, "Membership")."""
        if sender in msg.removed:  # a departure notice: the sender leaves from round msg.round on
            if (sender not in self.ring and sender not in self.join_at) or not self._round_ok(msg.round, "ring"):
                return
            if sender in self.join_at:  # admitted, not placed: a dead_at of its own is from before
                if sender not in self.ring and set(msg.ids).isdisjoint(self._alive_ring(self.t)):
                    # the goodbye to the ring it left to join ours (a healed partition), overtaken
                    # by our admission of it: senders are not ordered with each other
                    self._count("old_ring_departure")
                    return
                self._cancel_admission(sender)
                if sender not in self.ring:
                    self._advance()
                    return
            if sender not in self.dead_at or self.dead_at[sender] > msg.round:
                self.dead_at[sender] = msg.round
                self._log("info", "departure notice", peer=sender, at_round=msg.round)
                self._advance()
            return
        ids = tuple(msg.ids)
        if self.state == "join":
            base = set(ids[:-1])
            if (ids[-1] == self.me and not msg.removed and self.admission is None and base
                    and sender == min(base) and (self.join_target is None or base & self.join_target)):
                self._adopt_admission(msg, sender)
            return
        if self.state != "cover":
            return
        alive = self._alive_ring(self.t)
        if self._is_admission(msg, sender, alive):
            self._admit(ids[-1], msg.round, sender)
            self._cover_advance()
            return
        self.unresolved.discard(sender)
        # (no liveliness check: a view can arrive before the token of its sender)
        if msg.removed:
            pass  # a re-link notice: what the sender removed, not a ring to compare with ours (a
            # partition removes on both sides alike); the views that decide are sent on re-appearance
        elif msg.round < self.member_since:
            self._count("stale_view")  # sent before we took our place (e.g. when we re-appeared)
        elif self.me not in ids and (sender in alive or set(ids) & self.out_of_step):
            # the sender — or a member of ours whose rounds are out of our window — is in a ring
            # without us: ours is stale (a member's own word, or two pieces of evidence) — unless we
            # have only just taken our place: then it may not have placed us yet
            if self.fresh_member:
                self._count("stale_view")
            else:
                self._leave_for(ids, sender, "the ring went on without us")
                return
        elif sender not in alive and set(ids).isdisjoint(alive):
            if view_key(ids) > view_key(alive):
                self._leave_for(ids, sender, "another ring has precedence")
                return
            answer = (sender, msg.env.epoch, len(ids))
            if answer not in self.answered_views:  # make sure the other ring hears ours
                self.answered_views.add(answer)
                self._publish_view()
        elif sender in alive and msg.env.epoch == self.epoch and ids != alive:
            self._count("ring_disagreement")
            self._log("warning", "ring views differ at the same epoch", peer=sender, theirs=list(ids),
                      ours=list(self.ring))
        self._cover_advance()

    def _is_admission(self, msg: RingMembership, sender: int, alive: tuple[int, ...]) -> bool:
        """An admission notice: from our coordinator (the lowest id of our ring), nothing removed,
        our ring (lockstep: exactly) followed by one peer that is not in it."""
        ids = tuple(msg.ids)
        x = ids[-1]
        if msg.removed or not alive or sender != min(alive) or self.me not in ids:
            return False
        if x in alive or x == self.me:
            return False
        return not self.config.lockstep or set(ids[:-1]) == set(alive) | set(self.join_at)

    def _publish_view(self):
        alive = self._alive_ring(self.t)
        if alive:
            self._emit(Publish(keys.ring_key(self.swarm), RingMembership(self._env(self.t), ids=alive)))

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

    def _window(self) -> int:
        return 2 if self.config.lockstep else self.config.round_window

    def _round_ok(self, r: int, what: str = "") -> bool:
        """Is round r inside the window around our own (lockstep t−2 … t+2, async ± round_window;
        before cover our round is 0)? Otherwise counted as future_round / stale_round."""
        t = self.t if self.state in ("cover", "converged", "join") else 0
        w = self._window()
        if r > t + w:
            self._count("future_round")
            return False
        if r < t - w:
            self._count("stale_round")
            return False
        return True

    def _note_done(self, msg, sender: int) -> bool:
        """A round-`iterations` PartitionState/Position is a peer's final state: it is done —
        if it comes from a member while our own round is near the end (a forged one is counted)."""
        n = self.scenario.iterations
        if msg.round < n:
            return False
        if msg.round > n:
            self._count("future_round")
            return True
        if self.state == "join" and self.admission is None:
            if sender in self.live:  # the swarm is finishing: no admission will come
                self.done_peers.add(sender)
                self._join_give_up()
            return True
        if self.config.lockstep:  # a finished peer is at most one round ahead of us
            near = self.state == "converged" or (self.state == "cover" and self.t >= n - 2)
        else:  # async peers drift apart: the sender's own last values must be near the end
            near = self.latest.get(sender, (-1,))[0] >= n - FINAL_SLACK
        if sender not in self.ring or not near:
            self._count("early_final")
            return True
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
                r, psi = msg.round, msg.psi
            if msg.p_xi is not None:  # p̂ in the same message (what _msg_position does with a Position)
                self.inbox_p.setdefault(msg.round, {})[sender] = msg.p_xi
                if msg.round >= pr:
                    p, pr = msg.p_xi, msg.round
            self.latest[sender] = (r, psi, p, pr)
            self._values_in()

    def _msg_position(self, msg: Position, sender: int):
        if self._note_done(msg, sender):
            return
        if self._cover_accepts(msg, sender):
            self.inbox_p.setdefault(msg.round, {})[sender] = msg.p_xi
            r, psi, p, pr = self.latest.get(sender, (-1, 0.0, None, -1))
            if msg.round >= pr:
                self.latest[sender] = (r, psi, msg.p_xi, msg.round)
            self._values_in()

    def _has_latest(self, j: int) -> bool:
        """Async: both a ψ and a p̂ of j are held (a Position alone leaves ψ a placeholder)."""
        v = self.latest.get(j)
        return v is not None and v[0] >= 0 and v[2] is not None

    def _values_in(self):
        if self.state == "join":
            self._join_try_place()
        else:
            self._cover_advance()

    def _cover_accepts(self, msg, sender: int) -> bool:
        """Round values we keep: from members (or admitted joiners, once their "join" Hello is in),
        inside the round window (lockstep: t … t+2 — no peer can be 2 rounds ahead). A member
        whose values fall outside the window is noted out of step (evidence we were left behind)."""
        ok = self._cover_accepts_(msg, sender)
        if not ok and self.state == "cover" and sender in self.ring and not self._round_ok_quiet(msg.round):
            self.out_of_step.add(sender)
        return ok

    def _round_ok_quiet(self, r: int) -> bool:
        t, w = self.t, self._window()
        return t - w <= r <= t + w

    def _cover_accepts_(self, msg, sender: int) -> bool:
        if self.state == "join" and self.admission is None:
            return self._join_buffer_ok(msg.round)
        if sender in self.join_at:
            if sender not in self.join_fresh or msg.round < self.join_at[sender]:
                self._count("before_admission")
                return False
        elif self.dead_at.get(sender, 1 << 62) <= msg.round:
            self._count("not_member")
            return False
        if self.state in ("cover", "join") and self.config.lockstep and msg.round < self.t:
            self._count("stale_round")
            return False
        return self._round_ok(msg.round)

    def _advance(self):
        {"discover": self._discover_advance, "centre": self._centre_advance, "plan": self._plan_advance,
         "cover": self._cover_advance, "converged": self._leave_when_alone, "join": self._join_try_place}.get(self.state, lambda: None)()

    def _leave_when_alone(self):
        """converged: Stop once every other ring member is done (its final state) or gone."""
        if self.state != "converged" or self._left:
            return
        if all(j == self.me or j in self.dead_at or j in self.done_peers for j in self.ring):
            self._left = True
            self._emit(Stop("converged"))

    def converged_timer(self, event: TimerFired):
        if event.name != "converged.resend" or event.name not in self._timers:
            self._count("stale_timer")
            return
        self._timers.discard(event.name)
        if not self._left:
            self._publish_state(self.t)
            self._set_timer("converged.resend", self.config.hello_period)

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
        if self.joining:
            if not self.swarm_running:
                return  # a joiner waits for a Hello from the covering swarm
        elif missing or not self._go:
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
        if self.joining:
            self._enter_join("the swarm is running")
        else:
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
            # ĉ_j ← (deg_j + 1)⁻¹ (ĉ_j + Σ_l ĉ_l) on the star of this agent (poricov.agent.consensus)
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
        if event.name == "cover.stall" and self.t > self._stall_round:  # rounds went on: watch again
            self._stall_round = self.t
        else:
            self._log("warning", "still waiting", waiting_for=self._waiting_for())
        self._set_timer(event.name, self.config.stall_warning)

    def _waiting_for(self) -> list[int]:
        if self.state == "centre":
            return [j for j in self._centre_neighbours() if self._centre_value_of(j, self.centre_round) is None]
        if self.state == "plan":
            return [j for j in self._alive_ring(0) if j not in self.choices and j != self.me]
        if self.state == "cover":
            members = self._alive_ring(self.t) + tuple(x for x, R in self.join_at.items() if R <= self.t)
            return [j for j in members if j != self.me and (j not in self.inbox_psi.get(self.t, {})
                                                             or j not in self.inbox_p.get(self.t, {}))]
        if self.state == "join" and self.admission is not None:
            R = self.admission[0]
            return [j for j in self.ring if self.dead_at.get(j, 1 << 62) > R
                    and (j not in self.inbox_psi.get(R, {}) or j not in self.inbox_p.get(R, {}))]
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

    # -- join (Appendix F, forwards; poricov.agent.membership) -----------------------------------------
    def _enter_join(self, why: str):
        """Ask the covering swarm to admit us ("join" Hello, again every hello_period)."""
        for name in sorted(self._timers):
            self._cancel_timer(name)
        self._goto("join")
        self.admission = None
        self.join_target = None  # the ring we leave ours for (None: any that admits us)
        self.ring, self.dead_at = (), {}
        for s in (self.join_at, self.join_requests, self.join_fresh, self.unresolved, self.done_peers):
            s.clear()
        self.alone_hold = self.fresh_member = False
        self.inbox_psi.clear()
        self.inbox_p.clear()
        self.latest.clear()
        self.anchor = None
        self._log("info", "asking to join the swarm", reason=why)
        self._hello()
        self._set_timer("join.request", self.config.hello_period)
        self._set_timer("join.stall", self.config.stall_warning)

    def _leave_for(self, ids: tuple[int, ...], sender: int, why: str):
        """Our ring loses to (or was left by) the ring `ids`: say goodbye to ours, then join theirs."""
        self._log("warning", "leaving our ring to join another", reason=why, theirs=list(ids), by=sender,
                  ours=list(self._alive_ring(self.t)), round=self.t)
        self._count("merge_join")
        self._notice_departure(self.t + 1)
        self._enter_join(why)
        self.join_target = frozenset(ids)

    def join_timer(self, event: TimerFired):
        if event.name not in self._timers:
            self._count("stale_timer")
            return
        self._timers.discard(event.name)
        if event.name == "join.request":
            if self.admission is None:
                self._hello()
            self._set_timer("join.request", self.config.hello_period)
        elif event.name == "join.stall":
            self._log("warning", "still not admitted", admission=None if self.admission is None else
                      dict(round=self.admission[0], ring=list(self.admission[1])), waiting_for=self._waiting_for())
            self._set_timer("join.stall", self.config.stall_warning)
        else:
            self._count("stale_timer")

    def join_peer_left(self, event: PeerLeft):
        self.note_peer_left(event)
        if self.admission is not None:
            R, base, _ = self.admission
            if event.agent_id in base and event.agent_id not in self.dead_at:
                self.dead_at[event.agent_id] = R  # it will not send the values we wait for
            self._join_try_place()

    def _join_buffer_ok(self, r: int) -> bool:
        """Before admission we do not know the swarm's round: keep any, but only the last few
        rounds (bounded memory; a forged far-future round cannot make us drop real ones)."""
        rounds = sorted(set(self.inbox_psi) | set(self.inbox_p))
        if len(rounds) >= 4 * self._window() and r not in rounds:
            for old in rounds[: len(rounds) - 4 * self._window() + 1]:
                self.inbox_psi.pop(old, None)
                self.inbox_p.pop(old, None)
        return True

    def _adopt_admission(self, msg: RingMembership, sender: int):
        R, base = msg.round, tuple(msg.ids[:-1])
        self.admission = (R, base, msg.env.epoch)
        self.t = R
        self.ring = base
        self.dead_at = {}  # (not from liveliness: a member's token can reach us after its notice)
        for box in (self.inbox_psi, self.inbox_p):
            for r in [r for r in box if r < R]:
                del box[r]
        self._cancel_timer("join.request")
        self._log("info", "admitted", round=R, ring=list(base), by=sender)
        self._join_try_place()

    def _join_try_place(self):
        """Once the members' values of our first round are in: take our position (our own, or
        poricov.agent.membership.entry_position), our bar half-way across the sector we stand in, our
        place in the ring by phase — and cover from the swarm's round on."""
        if self.state != "join" or self.admission is None:
            return
        R, _, epoch = self.admission
        members = tuple(j for j in self.ring if self.dead_at.get(j, 1 << 62) > R)
        if not members:
            self._enter_join("the ring we were admitted to has gone")
            return
        if self.config.lockstep:
            psi_box, p_box = self.inbox_psi.get(R, {}), self.inbox_p.get(R, {})
            if any(j not in psi_box or j not in p_box for j in members):
                return
            psi = {j: psi_box[j] for j in members}
            pos = [p_box[j] for j in members]
        else:
            if not all(self._has_latest(j) for j in members):
                return
            psi = {j: self.latest[j][1] for j in members}
            pos = [self.latest[j][2] for j in members]
        sc = self.scenario
        if not self.has_position or not keeps_position(self.p_own, np.array(pos), sc.metric.r_a):
            if self.has_position:
                self._count("entry_moved")
                self._log("info", "own position too near a member: taking an entry position",
                          x=float(self.p_own[0]), y=float(self.p_own[1]))
            self.p_own = entry_position(self.world.domain, np.array(pos), sc.initial.seed, self.me, sc.metric.r_a)
            self.has_position = True
        base_psi = np.array([psi[j] for j in members])
        psi[self.me] = entry_phase(self.world.workload.sector_of, base_psi, self.p_own)
        self.ring = insert_by_phase(members, psi, self.me)
        self.psi_own, self.m_last = psi[self.me], None
        self.member_since = R
        self.out_of_step.clear()
        self.epoch = epoch + 1
        self.admission = None
        self.dead_at = {}
        self._cancel_phase_timers("join.")
        self._log("info", "took its place in the ring", ring=list(self.ring), psi=self.psi_own, round=R,
                  x=float(self.p_own[0]), y=float(self.p_own[1]))
        self._goto("cover")
        self.fresh_member = True
        self._set_timer("cover.probation", self.config.merge_wait)
        self._metrics(R, joined_round=R, agents=len(self.ring), epoch=self.epoch)
        self._hello()
        self._enter_round()

    def _join_give_up(self):
        self._log("info", "the swarm is finishing: nothing left to join")
        self._enter_terminal("converged")
        self._left = True
        self._emit(Stop("converged"))

    # -- admission (members) -----------------------------------------------------------------
    def _on_join_request(self, x: int):
        """Hello "join" from x: its later values are new (FIFO link: old ones came before);
        the coordinator — the lowest id of the ring — admits it."""
        if x == self.me:
            return
        self._forget_values(x, self.dead_at.get(x, 1 << 62) if x in self.ring else 0)
        self.join_fresh.add(x)
        if self.state != "cover":
            return
        if x in self.join_at:
            notice = self.sent_admissions.get(x)
            if notice is not None and self.join_at[x] >= self.t:
                self._emit(Publish(keys.ring_key(self.swarm), notice))  # the joiner may have missed it
            return
        if x in self._alive_ring(self.t):
            self._count("join_while_member")
            return
        self.join_requests.add(x)
        self._maybe_admit()

    def _forget_values(self, x: int, from_round: int = 0):
        """Drop x's values of rounds ≥ from_round (those it sent as a member of our ring stay)."""
        if from_round == 0:
            self.latest.pop(x, None)
        for box in (self.inbox_psi, self.inbox_p):
            for r in box:
                if r >= from_round:
                    box[r].pop(x, None)

    def _maybe_admit(self):
        """Coordinator: admit one waiting joiner at a time, from round R = max(t + 2, T_ε/Δt) —
        every member is at most one round ahead of us in lockstep and hears the notice (our link)
        before our round-(R−1) values; after Alg. 2's anchor window the ring may change shape."""
        if self.state != "cover" or not self.join_requests or self.join_at:
            return
        alive = self._alive_ring(self.t)
        if not alive or self.me != min(alive):
            return
        cands = sorted(j for j in self.join_requests if j in self.live and j not in alive)
        if not cands:
            return
        if len(alive) >= self.n_agents:  # the World's tables hold ranks 1…N (poricov.agent.workload)
            self._count("ring_full")
            self._log("warning", "ring is full: join refused", waiting=cands, capacity=self.n_agents)
            self.join_requests.clear()
            return
        x = cands[0]
        R = max(self.t + 2, self.steps)
        self.join_requests.discard(x)
        if R >= self.scenario.iterations:
            self._count("join_too_late")
            return
        notice = RingMembership(self._env(R), ids=alive + (x,))
        self.sent_admissions[x] = notice
        self._admit(x, R, self.me)
        self._emit(Publish(keys.ring_key(self.swarm), notice))

    def _admit(self, x: int, R: int, by: int):
        if x in self.join_at:
            return
        if R < self.t:
            self._count("late_admission")
            R = self.t
        self.join_at[x] = R
        self.join_requests.discard(x)
        self._log("info", "peer admitted", peer=x, from_round=R, by=by)

    def _apply_joins(self):
        """Place admitted joiners whose first values are in (lockstep: round t; async: latest),
        by phase (poricov.agent.membership.insert_by_phase): the same place at every member."""
        placed = False
        for x, R in sorted(self.join_at.items()):
            if R > self.t:
                continue
            if self.config.lockstep:
                box = self.inbox_psi.get(self.t, {})
                if x not in box or any(j != self.me and j not in box for j in self.ring):
                    continue
                psi = {j: (self.psi_own if j == self.me else box[j]) for j in self.ring}
                psi[x] = box[x]
            else:
                if not self._has_latest(x) or not all(j == self.me or self._has_latest(j) for j in self.ring):
                    continue
                psi = {j: (self.psi_own if j == self.me else self.latest[j][1]) for j in self.ring}
                psi[x] = self.latest[x][1]
            self.ring = insert_by_phase(self.ring, psi, x)
            del self.join_at[x]
            if self.dead_at.get(x, 1 << 62) <= R:
                del self.dead_at[x]  # its old departure (a new notice, from a later round, stays)
            self.sent_admissions.pop(x, None)
            self.epoch += 1
            placed = True
            self._log("info", "peer took its place in the ring", peer=x, ring=list(self.ring), round=self.t)
        if placed:
            self._maybe_admit()

    # -- cover -----------------------------------------------------------------------------
    def _enter_cover(self):
        self._goto("cover")
        K = self.scenario.gains.K_star
        state, self.anchor, phase = anchored(self.state0, self.k_star, K, self.world if self._balanced else None)
        self.ring = state.ids
        i = state.ids.index(self.me)
        self.psi_own, self.p_own = float(state.psi[i]), state.p[i].copy()
        self.has_position = True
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
        if self.config.lockstep and self.ring == (self.me,) and self.state == "cover":
            # alone: we may be the one who was cut off (SIGSTOP/SIGCONT); do not race through the
            # rounds before the others re-appear and we learn which ring to be in
            self.alone_hold = True
            self._set_timer("cover.merge_wait", self.config.merge_wait)

    def _enter_round(self):
        """Start round self.t: re-link, maybe finish or park, publish ψ_i^t and p̂_i^t, try to compute."""
        while True:
            if self.t >= self.scenario.iterations:  # (peers that finish and exit now are no failure)
                # the state after the last round (poricov.runtime.sim.simulate's final ψ and p̂)
                self._metrics(self.t, converged=1, rounds=self.t, agents=len(self.ring), psi_final=self.psi_own,
                              x_final=float(self.p_own[0]), y_final=float(self.p_own[1]))
                self._log("info", "iterations done", rounds=self.t)
                self._enter_terminal("converged")
                self._publish_state(self.t)  # round `iterations`: the final state, also "I am done"
                self._leave_when_alone()
                if not self._left:  # re-sent until we leave: a lost copy must not hold a peer
                    self._set_timer("converged.resend", self.config.hello_period)
                return
            self._relink()
            if self.park_at is not None and self.t >= self.park_at:
                self._notice_departure(self.t)
                self._metrics(self.t, parked_round=self.t)
                self._log("warning", "parked by kill fault", round=self.t)
                self._enter_terminal("stopped")
                return
            if self.crash_at is not None and self.t >= self.crash_at:
                self.crash_at = None
                self._crash()
                return
            t = self.t
            self._publish_state(t)
            self._maybe_admit()
            if not self.config.lockstep:
                self._set_timer("cover.round", self.config.round_period)
                return
            if "cover.stall" not in self._timers:  # one watch; stall_timer re-arms it (not a timer a round)
                self._stall_round = t
                self._set_timer("cover.stall", self.config.stall_warning)
            if not self._lockstep_ready():
                return
            self._apply_joins()
            self._compute_round(*self._lockstep_inputs())

    def _publish_state(self, t: int):
        """Round t's ψ and p̂ in ONE PartitionState (one publication, one decode at each peer per
        round). The final state (t = iterations) also sends a Position with p_i = τ⁻¹(p̂_i): no
        peer reads p_s during the rounds, and τ⁻¹'s point location every round cost ~100–400 µs
        on the round's critical path."""
        self._publish("partition", PartitionState(self._env(t), psi=self.psi_own, m=self.m_last, p_xi=self.p_own))
        if t >= self.scenario.iterations:
            p_s = None if self.to_surface is None else np.asarray(self.to_surface(self.p_own[None]))[0]
            self._publish("position", Position(self._env(t), p_xi=self.p_own, p_s=p_s))

    def _lockstep_ready(self) -> bool:
        """Round t can be computed: every member's (and every joiner placed from t on) values
        are in, and no re-appeared peer's ring is still unknown (module docstring, Membership)."""
        members = self._alive_ring(self.t)
        if self.me not in members or self.unresolved or self.alone_hold:
            return False
        joiners = tuple(x for x, R in self.join_at.items() if R <= self.t)
        psi, p = self.inbox_psi.get(self.t, {}), self.inbox_p.get(self.t, {})
        return all(j == self.me or (j in psi and j in p) for j in members + joiners)

    def _lockstep_inputs(self):
        psi_box, p_box = self.inbox_psi.get(self.t, {}), self.inbox_p.get(self.t, {})
        psi = np.array([self.psi_own if j == self.me else psi_box[j] for j in self.ring])
        p = np.array([self.p_own if j == self.me else p_box[j] for j in self.ring])
        return psi, p, {}

    def _compute_round(self, psi: np.ndarray, p: np.ndarray, ages: dict[int, int]):
        """What poricov.agent.swarm.swarm_round computes for this agent at round t (bit for bit)."""
        t, w, g = self.t, self.world, self.gains
        i = self.ring.index(self.me)
        a = self.anchor if (self.anchor is not None and t < self.steps and self.anchor < len(self.ring)) else None
        m, new_p, u, J_i, new_psi = agent_round(w, i, psi, p, g, anchor=a)
        m = np.asarray(m)
        ml = m.tolist()  # small: Python's max/min and indexing beat numpy's per-call cost (exact alike)
        u_norm = float(np.hypot(*u))
        self.history.append(dict(round=t, ids=self.ring, psi=psi.copy(), m=m.copy(), u=u_norm,
                                 J=float(J_i), p=self.p_own.copy()))
        every = self.config.metrics_every
        if every and t % every == 0:
            extra = {"max_age": max(ages.values(), default=0)} if not self.config.lockstep else {}
            x, y = self.p_own.tolist()
            self._metrics(t, psi=self.psi_own, m=ml[i], u=u_norm, J=float(J_i), x=x, y=y, agents=len(self.ring),
                          epoch=self.epoch, imbalance=max(ml) / min(ml), **extra)
        self.psi_own, self.p_own, self.m_last = float(new_psi[i]), np.asarray(new_p, dtype=float), ml[i]
        for box in (self.inbox_psi, self.inbox_p):
            for r in [r for r in box if r <= t]:
                del box[r]
        self.t = t + 1

    def _cover_advance(self):
        if self.state != "cover" or not self.config.lockstep:
            return
        self._relink()
        if self._lockstep_ready():
            self._apply_joins()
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
        if event.name == "cover.merge_wait":
            if self.unresolved or self.alone_hold:
                self._log("warning", "going on without the views of re-appeared peers",
                          unresolved=sorted(self.unresolved), alone=self.alone_hold)
            self.unresolved.clear()
            self.alone_hold = False
            self._cover_advance()
            return
        if event.name == "cover.probation":
            self.fresh_member = False
            return
        if event.name == "cover.views":
            alive = self._alive_ring(self.t)
            if self.live - set(alive) - set(self.join_at):  # a peer outside our ring: it may be in another
                self._publish_view()
                self._set_timer("cover.views", self.config.hello_period)
            return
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
        missing = [j for j in members if j != self.me and not self._has_latest(j)]
        if missing:
            self._log("debug", "async round waits for first values", waiting_for=missing)
            self._publish_state(self.t)  # ours may be the values lost on the way to them
            self._set_timer("cover.round", self.config.round_period)
            return
        self._relink()
        self._apply_joins()
        if not all(j == self.me or self._has_latest(j) for j in self.ring):
            self._set_timer("cover.round", self.config.round_period)
            return
        psi = np.array([self.psi_own if j == self.me else self.latest[j][1] for j in self.ring])
        try:
            unwrap_ring(psi)
        except ValueError:  # values of different ages can put bars out of order: wait for fresher
            self._count("async_disorder")
            self._publish_state(self.t)
            self._set_timer("cover.round", self.config.round_period)
            return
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
