"""Algorithm 2: the K* anchor episodes, planned virtually, the lowest-J one executed.

A physical swarm cannot run K* physical episodes (DESIGN.md §2), so each agent evaluates the
episodes on its model of the swarm (the same pure rounds), the global J^k is summed over the
ring and the argmin agreed by min-consensus; here that is one function over all episodes.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poricov.agent.swarm import ControlParams, SwarmState, balanced_phases, swarm_round, total_cost
from poricov.agent.world import World


@dataclass(frozen=True)
class Plan:
    """k_star (0-based) of the winning episode, its anchor phase and anchor's ring index, J^k for all k."""

    k_star: int
    anchor_phase: float
    anchor_index: int
    costs: np.ndarray


def anchor_of(psi: np.ndarray, phase: float) -> int:
    """χ_k: the agent whose phase is nearest (circularly) the anchor phase."""
    d = np.abs(np.angle(np.exp(1j * (psi - phase))))
    return int(np.argmin(d))


def anchored(state: SwarmState, k: int, K: int, balanced: World | None = None) -> tuple[SwarmState, int, float]:
    """The state with the anchor agent's phase set to 2π(k−1)/K (k 1-based).

    balanced : when given, the other bars are re-placed at equal nominal workload from the anchor
               (poricov.agent.swarm.balanced_phases) — the member of the balanced family that the episode
               explores — instead of keeping their phases (moving one bar alone unbalances the
               two sectors beside it by up to a factor 3).
    """
    phase = 2 * np.pi * (k - 1) / K
    a = anchor_of(state.psi, phase)
    if balanced is not None:
        psi = np.roll(balanced_phases(balanced, phase, len(state.psi)), a)
    else:
        psi = state.psi.copy()
        psi[a] = phase
    return SwarmState(state.ids, psi, state.p.copy(), state.iteration), a, phase


def run_episode(world: World, state: SwarmState, k: int, K: int, steps: int, g: ControlParams,
                balanced: bool = True) -> tuple[SwarmState, float]:
    s, a, _ = anchored(state, k, K, world if balanced else None)
    for _ in range(steps):
        s, _ = swarm_round(world, s, g, anchor=a)
    return s, total_cost(world, s)


def plan_episodes(world: World, state: SwarmState, K: int, steps: int, g: ControlParams, balanced: bool = True) -> Plan:
    """Evaluate all K episodes of T_ε = steps rounds from `state`; return the lowest-J one."""
    costs = np.array([run_episode(world, state, k, K, steps, g, balanced)[1] for k in range(1, K + 1)])
    k_star = int(np.argmin(costs))
    _, a, phase = anchored(state, k_star + 1, K, world if balanced else None)
    return Plan(k_star, phase, a, costs)
