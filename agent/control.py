"""The agent control law of eq. (u) in Ξ and its discrete-time step with a safety guard.

In Ξ coordinates the Riemannian gradient flow is dp̂_i/dt = −k_p (1 + σ_i(p̂_i))⁻² ∇Ĵ_i(p̂_i) with
σ_i = σ_0 + Σ_j σ_ij (DESIGN.md §2: J η⁻¹ Jᵀ = η̂⁻¹). Proposition 3.3's invariance argument
(Nagumo) is continuous-time only: a forward-Euler step of finite Δt can jump over the vanishing
layer of (1 + σ_i)⁻², so safe_step clips every step to a fraction κ < 1/2 of the current clearance.
"""
from __future__ import annotations

import numpy as np

from poricov.agent.length_metric import R_AGENT_DEFAULT, LengthMetric, _as_points
from poricov.mapper.circles import CircleDomain

STEP_FRACTION_DEFAULT = 0.4


def control_velocity(p_i: np.ndarray, grad: np.ndarray, neighbours: np.ndarray, metric: LengthMetric,
                     k_p: float, r_a: float = R_AGENT_DEFAULT) -> np.ndarray:
    """u_i (2,) = −k_p (1 + σ_i(p_i))⁻² ∇Ĵ_i(p_i)   # eq. (u) pushed to Ξ.

    p_i        : (2,) agent position in Ξ.
    grad       : (2,) ∇_p Ĵ_i(p_i) (CostModel.agent_cost_gradient).
    neighbours : (m, 2) positions of the neighbours j ∈ N_i (may be empty).
    u = 0 on ∂F_i, where σ_i = ∞ (the inverse metric vanishes there).
    """
    if not k_p > 0:
        raise ValueError(f"control_velocity needs k_p > 0, got {k_p}.")
    g = np.asarray(grad, dtype=float).reshape(2)
    sigma = metric.sigma_agent(p_i, neighbours, r_a)
    if not np.isfinite(sigma):
        return np.zeros(2)
    return -k_p * g / (1.0 + sigma) ** 2


def feasible_clearance(p_i: np.ndarray, domain: CircleDomain, neighbours: np.ndarray,
                       r_a: float = R_AGENT_DEFAULT) -> float:
    """Distance from p_i to the boundary of F_i: the holes, the unit circle, and every neighbour's
    collision disk (|p − p_j| = 2 r_a). ≤ 0 means p_i is not feasible."""
    p = np.asarray(p_i, dtype=float).reshape(1, 2)
    c = min(float(domain.hole_clearance(p)[0]), 1.0 - float(np.linalg.norm(p)))
    nb = _as_points(neighbours)
    if nb.shape[0]:
        c = min(c, float(np.min(np.linalg.norm(nb - p, axis=1))) - 2.0 * r_a)
    return c


def safe_step(p_i: np.ndarray, u: np.ndarray, dt: float, domain: CircleDomain, neighbours: np.ndarray,
              r_a: float = R_AGENT_DEFAULT, fraction: float = STEP_FRACTION_DEFAULT,
              clearance: float | None = None) -> np.ndarray:
    """p_i + Δt u, the displacement clipped to fraction × feasible_clearance(p_i) (direction kept;
    `clearance`: that value, if the caller has it already).

    Why it is safe: a move of length ≤ κc shrinks every distance to a hole or the unit circle by at
    most κc, leaving ≥ (1 − κ)c > 0. For a neighbour j, c ≤ g_ij = |p_i − p_j| − 2 r_a; if j applies
    the same rule to the same snapshot of positions (lockstep rounds, symmetric neighbour sets),
    the gap shrinks by at most 2κ g_ij and stays ≥ (1 − 2κ) g_ij > 0 for κ < 1/2. With stale
    neighbour positions (async rounds) the neighbour bound needs their motion bound added.
    Far from ∂F_i the clip is inactive and the step is plain forward Euler.
    """
    if not (0 < fraction < 0.5):
        raise ValueError(f"safe_step needs 0 < fraction < 1/2, got {fraction}.")
    if not dt >= 0:
        raise ValueError(f"safe_step needs Δt ≥ 0, got {dt}.")
    p = np.asarray(p_i, dtype=float).reshape(2)
    step = dt * np.asarray(u, dtype=float).reshape(2)
    if not np.all(np.isfinite(step)):
        raise ValueError(f"safe_step: non-finite velocity {u}.")
    c = feasible_clearance(p, domain, neighbours, r_a) if clearance is None else float(clearance)
    if c <= 0:
        raise ValueError(f"safe_step: p_i = {p} is not feasible (clearance {c:.3g}).")
    n = float(np.linalg.norm(step))
    limit = fraction * c
    if n > limit:
        step *= limit / n
    return p + step


def escape_step(p_i: np.ndarray, domain: CircleDomain, neighbours: np.ndarray, r_a: float = R_AGENT_DEFAULT,
                fraction: float = STEP_FRACTION_DEFAULT) -> np.ndarray:
    """The way out of neighbours' collision disks for an agent already inside one (feasible_clearance
    ≤ 0 against neighbours only): straight away from the intruding neighbours (the sum of the unit
    vectors from each), by their deepest overlap, clipped to fraction × the clearance to the holes
    and the unit circle, which stays positive. Lockstep rounds never get here (safe_step keeps every
    gap); async rounds can — a side of a partition moves on positions the other side never heard
    of — and each of two overlapping agents then steps away from the other.

    Raises ValueError if p_i is outside Ξ itself (in a hole or beyond the unit circle)."""
    if not (0 < fraction < 0.5):
        raise ValueError(f"escape_step needs 0 < fraction < 1/2, got {fraction}.")
    p = np.asarray(p_i, dtype=float).reshape(2)
    c_static = min(float(domain.hole_clearance(p.reshape(1, 2))[0]), 1.0 - float(np.linalg.norm(p)))
    if not c_static > 0:
        raise ValueError(f"escape_step: p_i = {p} is outside Ξ (clearance {c_static:.3g}).")
    nb = _as_points(neighbours)
    if nb.shape[0] == 0:
        return p.copy()
    away = p - nb
    dist = np.linalg.norm(away, axis=1)
    inside = dist < 2.0 * r_a
    if not np.any(inside):
        return p.copy()
    units = np.where(dist[inside, None] > 0, away[inside] / np.maximum(dist[inside, None], 1e-300), 0.0)
    d = units.sum(axis=0)
    n = float(np.linalg.norm(d))
    if n == 0.0:  # coincident or symmetric intruders: towards the centre of Ξ, else along x
        d = -p if np.linalg.norm(p) > 0 else np.array([1.0, 0.0])
        n = float(np.linalg.norm(d))
    overlap = float(np.max(2.0 * r_a - dist[inside]))
    return p + (min(overlap, fraction * c_static) / n) * d

