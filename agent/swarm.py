"""One round of the swarm (partition dynamics eq. 5 + control law eq. u), as pure functions.

A round t, in lockstep (the order the runtime's --lockstep mode reproduces exactly):
  1. every agent knows ψ^t and p̂^t of the ring;
  2. m^t = sector workloads of ψ^t (Alg. 1, eq. mi); sector labels of the cost quadrature;
  3. agent i: (Ĵ_i, ∇Ĵ_i) at p̂_i^t over its sector, u_i = −k_p (1+σ_i)⁻² ∇Ĵ_i (eq. u),
     p̂_i^{t+1} = safe_step(p̂_i^t, u_i) against the others' p̂^t;
  4. ψ^{t+1} = ψ^t + Δt k_ψ (m_i − m_{i−1}) (eq. 5), the anchor of Alg. 2 (if any) held; with
     ControlParams.update = "momentum", at the gain α and with the momentum terms of ψ^{t−1},
     m^{t−1} (partition_update).
Agents are kept in ring order; `ids` carries their 1-based paper ids across failures.
"""
from __future__ import annotations

import weakref
from dataclasses import dataclass, replace

import numpy as np

from poricov.agent.control import control_velocity, escape_step, feasible_clearance, safe_step
from poricov.agent.partition_dynamics import (PARTITION_UPDATES, linearised_lambda_min, momentum_coefficients,
                                              momentum_step, partition_step)
from poricov.agent.world import World


@dataclass(frozen=True)
class SwarmState:
    """ids (N,) 1-based agent ids in ring order; psi (N,) phases; p (N,2) positions in Ξ.

    psi_prev, m_prev : (N,) ψ^{t−1} of the same ring members and their workloads m^{t−1}, read
               only by the "momentum" update; None where the ring has no past — the start, an
               Alg. 2 anchoring (planning.anchored), a re-link (remove_agents) or an admission:
               no momentum, the step is eq. 5's.
    """

    ids: tuple[int, ...]
    psi: np.ndarray
    p: np.ndarray
    iteration: int = 0
    psi_prev: np.ndarray | None = None
    m_prev: np.ndarray | None = None


@dataclass(frozen=True)
class RoundRecord:
    """What round t measured: m^t, |u^t|, ψ^t, J^t = Σ Ĵ_i(p̂_i^t), and the labels used."""

    m: np.ndarray
    u: np.ndarray
    psi: np.ndarray
    cost: float


@dataclass(frozen=True)
class ControlParams:
    """The constants of one round: the gains k_ψ (eq. 5) and k_p (eq. u) of the scenario's Table I
    (poricov.agent.scenario.Gains), the step Δt, the agent radius r_a (the safe step's margin) and
    the partition update (scenario partition.update: "paper" eq. 5, or "momentum")."""

    k_psi: float
    k_p: float
    dt: float
    r_a: float
    update: str = "paper"

    def __post_init__(self):
        if self.update not in PARTITION_UPDATES:
            raise ValueError(f"partition update {self.update!r} is unknown: use one of {', '.join(PARTITION_UPDATES)}.")


def sector_labels(world: World, psi: np.ndarray) -> np.ndarray:
    """(Q,) sector index (ring position) of every cost quadrature point."""
    return world.workload.sector_of(world.quad_points, psi)


# Halvings of a step that would raise the agent's own cost Ĵ_i before it stays put.
MAX_STEP_HALVINGS = 30
# A step's first-order decrease |∇Ĵ_i · Δp| below this fraction of Ĵ_i is under the rounding of
# Ĵ_i's float64 sum: no evaluation can confirm it, so the agent holds (it is at its centroid to
# within floating point). Without this floor a converged agent spent all 30 halvings every round.
RESOLVABLE_DECREASE = 4.0 * float(np.finfo(float).eps)


def agent_motion(world: World, i: int, p: np.ndarray, labels: np.ndarray, g: ControlParams) -> tuple[np.ndarray, np.ndarray, float]:
    """Agent i's control and step: (p̂_i^{t+1}, u_i, Ĵ_i). p (N,2) all positions at round t.

    u_i is eq. u. The executed step is Δt u_i clipped to the clearance (poricov.agent.control.safe_step)
    and then halved until Ĵ_i does not increase: forward Euler at a fixed Δt can otherwise
    2-cycle across a narrow valley of Ĵ_i (seen with coarse cost tables). With the partition
    fixed, J = Σ Ĵ_i is then non-increasing, the discrete form of Prop. 3.4's dJ/dt ≤ 0. A step
    too small for Ĵ_i to resolve (RESOLVABLE_DECREASE) is not tried: the agent holds. An agent
    already inside a neighbour's collision disk (async rounds on stale positions) steps out of it
    (poricov.agent.control.escape_step; u reported 0).
    """
    others = np.delete(p, i, axis=0)
    member = labels == i
    J_i, grad = world.cost.agent_cost_gradient(p[i], member)
    c = feasible_clearance(p[i], world.domain, others, g.r_a)
    if c <= 0:  # inside a neighbour's disk (async)
        return escape_step(p[i], world.domain, others, g.r_a), np.zeros(2), J_i
    u = control_velocity(p[i], grad, others, world.metric, g.k_p, g.r_a)
    new = safe_step(p[i], u, g.dt, world.domain, others, g.r_a, clearance=c)
    floor = RESOLVABLE_DECREASE * abs(J_i)
    for _ in range(MAX_STEP_HALVINGS):
        if abs(float(grad @ (new - p[i]))) < floor:  # u ∥ −∇Ĵ_i: this is |∇Ĵ_i| |Δp|
            new = p[i].copy()
            break
        if world.cost.agent_cost(new, member) <= J_i:
            break
        new = p[i] + 0.5 * (new - p[i])
    else:
        new = p[i].copy()
    return new, u, J_i


def partition_update(world: World, psi: np.ndarray, psi_prev: np.ndarray | None, m: np.ndarray,
                     g: ControlParams, anchor: int | None = None, m_prev: np.ndarray | None = None) -> np.ndarray:
    """ψ^{t+1} from ψ^t, m^t (and ψ^{t−1}, m^{t−1}): g.update "paper" is eq. 5 (partition_step, the
    past unused); "momentum" is momentum_step with (β, γ, α) = momentum_coefficients(k_ψ, Δt, λ_min,
    ω_max, N), λ_min = spectral_floor(world, N, the anchor's phase while Alg. 2 holds it) — the
    map, N and the anchor's phase, all known to every agent. psi_prev None: no past — eq. 5's
    step, at gain 1 (the gain α > 1 from rest would first amplify the fast modes, |1 − α μ̂| > 1;
    eq. 5's step within its bound μ̂ < 2 shrinks every mode, and the iteration runs at rate r
    from there); m_prev None with psi_prev given: m^{t−1} = the workloads of psi_prev (the same
    numbers, recomputed)."""
    if g.update == "paper":
        return partition_step(psi, m, g.k_psi, g.dt, anchor=anchor)
    n = len(psi)
    lam = spectral_floor(world, n, None if anchor is None else float(psi[anchor]))
    beta, gamma, gain = momentum_coefficients(g.k_psi, g.dt, lam, world.workload.omega_max, n)
    if psi_prev is None:
        psi_prev, m_prev, gain = psi, None, 1.0
    elif m_prev is None:
        m_prev = world.workload.sector_workloads(psi_prev)
    return momentum_step(psi, psi_prev, m, m_prev, g.k_psi, g.dt, beta, gamma, anchor=anchor, gain=gain)


def ring_past(ids: tuple[int, ...], t: int, last: dict | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(ψ^{t−1}, m^{t−1}) for round t of the ring `ids` from the record of the last round an agent
    computed (keys "round", "ids", "psi", "m": the ring, ψ and m that round started from), or
    (None, None) — no past, as SwarmState after a re-link, an admission or the start — unless that
    record is round t − 1 of the same ring. What swarm_round carries in SwarmState.psi_prev/m_prev."""
    if last is None or last["round"] != t - 1 or tuple(last["ids"]) != tuple(ids):
        return None, None
    return last["psi"], last["m"]


# Members of the balanced family (shifts by 1/FLOOR_SHIFTS of a sector's mass) spectral_floor tries.
FLOOR_SHIFTS = 8
_FLOORS: "weakref.WeakKeyDictionary[object, dict]" = weakref.WeakKeyDictionary()


def spectral_floor(world: World, n: int, anchor_phase: float | None = None) -> float:
    """λ_min of eq. 5's linearisation L_cycle Ω̂ (partition_dynamics.linearised_lambda_min) at the
    map's balanced partitions of n bars (balanced_phases): with anchor_phase, the one with a bar
    there, that bar held; without, the least over FLOOR_SHIFTS members of the balanced family
    (λ_min depends on where the bars sit when ω̂ varies; the least errs on the safe side,
    momentum_coefficients). Only the shared map, n and the anchor's phase (rounded to 1e-9)
    enter, so every agent computes the same coefficients alone; computed once per map and key."""
    key = (int(n), None if anchor_phase is None else round(float(anchor_phase) % (2 * np.pi), 9))
    cache = _FLOORS.setdefault(world.workload, {})
    if key not in cache:
        wl = world.workload
        if key[1] is not None:
            cache[key] = linearised_lambda_min(wl.marginal_density(balanced_phases(world, key[1], key[0])), anchored=0)
        else:
            grid = np.linspace(0.0, 2 * np.pi, 8193)
            w = wl.cumulative_mass(grid)
            starts = np.interp(w[0] + np.arange(FLOOR_SHIFTS) * world.total_mass / (FLOOR_SHIFTS * key[0]), w, grid)
            cache[key] = min(linearised_lambda_min(wl.marginal_density(balanced_phases(world, float(s), key[0])))
                             for s in starts)
    return cache[key]


def agent_round(world: World, i: int, psi: np.ndarray, p: np.ndarray, g: ControlParams,
                anchor: int | None = None, psi_prev: np.ndarray | None = None, m_prev: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, np.ndarray]:
    """Ring member i's share of swarm_round, from the ring's ψ^t and p̂^t (and, for the "momentum"
    update, SwarmState.psi_prev and m_prev: ψ^{t−1} and m^{t−1}, or None): (m^t, p̂_i^{t+1}, u_i,
    Ĵ_i, ψ^{t+1}) — the same calls in the same order, so bit for bit what swarm_round gives it
    (an agent process computes this alone; swarm_round shares m^t and the labels between all)."""
    m = world.workload.sector_workloads(psi)
    labels = sector_labels(world, psi)
    new_p, u, J_i = agent_motion(world, i, p, labels, g)
    return m, new_p, u, J_i, partition_update(world, psi, psi_prev, m, g, anchor, m_prev)


def swarm_round(world: World, state: SwarmState, g: ControlParams, anchor: int | None = None) -> tuple[SwarmState, RoundRecord]:
    """Advance every agent by one round (module docstring)."""
    m = world.workload.sector_workloads(state.psi)
    labels = sector_labels(world, state.psi)
    new_p = np.empty_like(state.p)
    u = np.empty(len(state.ids))
    J = 0.0
    for i in range(len(state.ids)):
        new_p[i], ui, J_i = agent_motion(world, i, state.p, labels, g)
        u[i] = float(np.hypot(*ui))
        J += J_i
    psi = partition_update(world, state.psi, state.psi_prev, m, g, anchor, state.m_prev)
    rec = RoundRecord(m=m, u=u, psi=state.psi.copy(), cost=J)
    return SwarmState(state.ids, psi, new_p, state.iteration + 1, psi_prev=state.psi, m_prev=m), rec


def total_cost(world: World, state: SwarmState) -> float:
    """J (eq. cost) of a configuration."""
    return world.cost.total_cost(state.p, sector_labels(world, state.psi))


def remove_agents(state: SwarmState, failed: tuple[int, ...]) -> SwarmState:
    """Agents with these ids fail: their bars disappear and the ring re-links (Appendix F; on ψ
    alone, by ring position: poricov.agent.partition_dynamics.remove_bars). The momentum restarts
    (psi_prev, m_prev None): the previous workloads belong to the old ring's sectors, the
    coefficients change with N, and keeping the survivors' past re-balances no faster."""
    keep = np.array([i not in failed for i in state.ids])
    if not keep.any():
        raise ValueError("every agent failed; at least one must survive.")
    return replace(state, ids=tuple(i for i in state.ids if i not in failed), psi=state.psi[keep], p=state.p[keep],
                   psi_prev=None, m_prev=None)


def balanced_phases(world: World, psi_1: float, n: int) -> np.ndarray:
    """ψ_1 and the n − 1 phases after it at equal nominal workload: W(ψ_i) = W(ψ_1) + (i − 1) M / n,
    W the cumulative angular mass (eq. mi, detours ignored)."""
    grid = psi_1 + np.linspace(0.0, 2 * np.pi, 8193)
    w = world.workload.cumulative_mass(grid)
    targets = w[0] + np.arange(n) * world.total_mass / n
    return np.mod(np.interp(targets, w, grid), 2 * np.pi)


def initial_state(world: World, n: int, seed: int, r_a: float, points: np.ndarray | None = None,
                  phases: str = "balanced") -> SwarmState:
    """Seeded (or explicit) start: positions in Ξ with clearance, ring order by angle about the
    centre; bars "agents": ψ_i = angle(p̂_i) − π/N, or "balanced": ψ_1 so and the rest at equal
    nominal workload (balanced_phases)."""
    if points is None:
        rng = np.random.default_rng(seed)
        pts: list[np.ndarray] = []
        while len(pts) < n:
            q = rng.uniform(-1, 1, 2)
            if np.hypot(*q) > 0.9 or world.domain.hole_clearance(q[None])[0] < 0.08:
                continue
            if any(np.hypot(*(q - o)) < 8 * r_a for o in pts):
                continue
            pts.append(q)
        points = np.array(pts)
    points = np.asarray(points, dtype=float).reshape(n, 2)
    ang = np.mod(np.arctan2(points[:, 1], points[:, 0]), 2 * np.pi)
    order = np.argsort(ang, kind="stable")
    psi = np.mod(ang[order] - np.pi / n, 2 * np.pi)
    if phases == "balanced":
        psi = balanced_phases(world, float(psi[0]), n)
    return SwarmState(tuple(range(1, n + 1)), psi, points[order].copy(), 0)
