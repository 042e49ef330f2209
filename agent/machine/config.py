"""What one agent is given at start (AgentConfig), checked when it is built."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from poricov.agent.map_phase import MapPhase, MapResult
from poricov.agent.scenario import Scenario
from poricov.protocol import keys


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
    round_period   : async mode: seconds between rounds; lockstep: between the rounds of an agent
                     alone in its ring (after merge_wait), which hears returning peers in between.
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
    keep_rounds    : how many of its own per-round records AgentMachine.history keeps, the latest
                     (None: every one — for tests that compare each round with the simulator).
    external_body  : the agent's body is a robot the runtime drives (PoseMeasured in, DriveBody
                     out; poricov.agent.machine.body_loop), not the scenario's body model.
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
    keep_rounds: int | None = 1
    external_body: bool = False

    def __post_init__(self):
        n = self.scenario.agents
        if isinstance(self.agent_id, bool) or not isinstance(self.agent_id, int) or self.agent_id < 1 \
                or (self.agent_id > n and not self.join):
            raise ValueError(f"agent_id = {self.agent_id!r} must be an integer in 1..scenario.agents = 1..{n} "
                             f"(a new id beyond {n} only with join=True).")
        if isinstance(self.round_window, bool) or not isinstance(self.round_window, int) or self.round_window < 2:
            raise ValueError(f"round_window = {self.round_window!r} must be an integer ≥ 2.")
        if self.keep_rounds is not None and (isinstance(self.keep_rounds, bool) or not isinstance(self.keep_rounds, int)
                                             or self.keep_rounds < 1):
            raise ValueError(f"keep_rounds = {self.keep_rounds!r} must be an integer ≥ 1 or None (every round).")
        keys.swarm_prefix(self.swarm)  # validates the swarm id
        given = sum(x is not None for x in (self.map_result, self.map_builder, self.map_phase))
        if given != 1:
            raise ValueError("AgentConfig needs exactly one of map_result, map_builder or map_phase.")
        if self.centre_leaders is not None and not self.centre_leaders:
            raise ValueError("centre_leaders must name at least one leader (or be None: every agent).")
