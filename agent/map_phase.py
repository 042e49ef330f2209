"""The map phase seam of the agent machine: how an agent comes to hold τ and the World.

`AgentMachine` drives a `MapPhase` object — begin, then messages and timers — until it returns
a `MapResult`. `ReferenceMapPhase`: every agent holds (or
computes itself, by a builder the runtime passes in — poricov.runtime.setup.prepare.prepare) the centralized
reference map and its World; identical inputs give every agent the identical World.

The distributed patch mapping (Alg. 3 between the agents) is poricov.agent.patch_map_phase.PatchMapPhase:
its MapData messages reach `MapPhase.on_message` (MAP_MESSAGE_TYPES), and an optional
`on_peer_left(agent_id) -> MapStep` is called when a peer's token vanishes while mapping.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from poricov.agent.events import Action, Log
from poricov.agent.scenario import Scenario
from poricov.agent.world import World

MAP_MESSAGE_TYPES = ("patch_assignment", "map_data")
"""TYPE tags the machine forwards to MapPhase.on_message while mapping — and after it (from
centre on: only the Publish actions of the returned MapStep are executed, so an agent done
mapping still answers the re-sends of a peer that is not)."""


@dataclass(frozen=True)
class MapResult:
    """What the map phase yields. world: the shared World; to_surface: (n,2) Ξ points → (n,3)
    points on S (τ⁻¹, e.g. poricov.mapper.inverse.InverseMap(...).to_surface), or None (positions are
    then published without p_s)."""

    world: World
    to_surface: Callable[[np.ndarray], np.ndarray] | None = None


@dataclass
class MapStep:
    """One reaction of a MapPhase: actions to run, and the result once the map is known."""

    actions: list[Action] = field(default_factory=list)
    result: MapResult | None = None


class MapPhase(Protocol):
    """Per-agent mapping state machine (one object per AgentMachine)."""

    def subscriptions(self, swarm: str, agent_id: int) -> list[str]:
        """Key expressions to subscribe at start (before the Hello), e.g. patch neighbours."""

    def begin(self, swarm: str, agent_id: int, scenario: Scenario) -> MapStep:
        """Entering the map phase (all agents discovered)."""

    def on_message(self, key: str, message) -> MapStep:
        """A map-phase message (MAP_MESSAGE_TYPES) arrived."""

    def on_timer(self, name: str) -> MapStep:
        """A timer this phase armed (names start with "map.") fired."""

    # optional: def on_peer_left(self, agent_id: int) -> MapStep — a peer left while mapping.


class ReferenceMapPhase:
    """Every agent holds the reference map: `result` given (tests share one World), or built by
    `builder(scenario)` (the runtime passes poricov.runtime.setup.prepare.prepare wrapped into a MapResult)."""

    def __init__(self, result: MapResult | None = None, builder: Callable[[Scenario], MapResult] | None = None):
        if (result is None) == (builder is None):
            raise ValueError("ReferenceMapPhase needs exactly one of result (a prebuilt MapResult) or builder.")
        self._result, self._builder = result, builder

    def subscriptions(self, swarm: str, agent_id: int) -> list[str]:
        return []

    def begin(self, swarm: str, agent_id: int, scenario: Scenario) -> MapStep:
        how = "shared" if self._result is not None else "built"
        result = self._result if self._result is not None else self._builder(scenario)  # type: ignore[misc]
        if not isinstance(result, MapResult):
            raise TypeError(f"the map builder must return a MapResult, got {type(result).__name__}.")
        self._result = result
        return MapStep([Log("info", f"reference map {how}", {"holes": result.world.domain.n_holes,
                                                              "total_mass": result.world.total_mass})], result)

    def on_message(self, key: str, message) -> MapStep:
        return MapStep()

    def on_timer(self, name: str) -> MapStep:
        return MapStep()
