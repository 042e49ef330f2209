"""The coverage cost of eq. (cost) in Ξ with f(x) = x² and its gradient, read from a DistanceTable:
J = Σ_i Ĵ_i, Ĵ_i(p) = ∫_{Ê_i} d̂(p, q)² ρ̂(q) dA ≈ Σ_{q ∈ Ê_i} w_q d̂(p, q)², and the sector's
Riemannian centroid (the minimiser of Ĵ_i, the paper's green stars).

Only the static metric enters J (paper, after eq. dl). The sector boundaries move with ψ, not with
p, so ∇_p Ĵ_i = Σ_{q ∈ Ê_i} 2 w_q d̂ ∇_p d̂ has no boundary term.
"""
from __future__ import annotations

import math

import numpy as np

from poricov.agent.geodesic import DistanceTable


class CostModel:
    """Ĵ_i and ∇Ĵ_i for agents of Ξ against the quadrature of a DistanceTable.

    table        : DistanceTable over the quadrature points q (Q of them).
    quad_weights : (Q,) w_q = ρ̂(q) dA_Ξ(q) ≥ 0 (the caller's quadrature of the density).
    """

    def __init__(self, table: DistanceTable, quad_weights: np.ndarray) -> None:
        w = np.asarray(quad_weights, dtype=float).reshape(-1)
        if w.shape[0] != table.n_quad:
            raise ValueError(f"CostModel: {w.shape[0]} weights for {table.n_quad} quadrature points.")
        if not (np.all(np.isfinite(w)) and np.all(w >= 0)):
            raise ValueError("CostModel: quadrature weights must be finite and ≥ 0.")
        self.table = table
        self.weights = w

    def members(self, member: np.ndarray) -> np.ndarray:
        """Index array of a sector given as a (Q,) boolean mask or an index array."""
        m = np.asarray(member)
        if m.dtype == bool:
            if m.shape != (self.table.n_quad,):
                raise ValueError(f"member mask has shape {m.shape}, expected ({self.table.n_quad},).")
            return np.flatnonzero(m)
        m = m.astype(np.int64, copy=False).reshape(-1)
        if m.size and (m.min() < 0 or m.max() >= self.table.n_quad):
            raise ValueError(f"member indices must lie in [0, {self.table.n_quad}).")
        return m

    def columns(self, member: np.ndarray) -> np.ndarray | slice:
        """members() as a slice when they are one run of consecutive columns (most sectors: the
        quadrature is ordered by angle), which the table then reads as contiguous memory."""
        idx = self.members(member)
        if idx.size and np.asarray(member).dtype == bool and int(idx[-1]) - int(idx[0]) == idx.size - 1:
            return slice(int(idx[0]), int(idx[-1]) + 1)     # sorted and distinct, so consecutive
        return idx

    def sector_mass(self, member: np.ndarray) -> float:
        """m_i = Σ_{q ∈ Ê_i} w_q (eq. mi) for the sector."""
        return float(self.weights[self.members(member)].sum())

    def agent_cost(self, p: np.ndarray, member: np.ndarray) -> float:
        """Ĵ_i(p) = Σ_{q ∈ member} w_q d̂(p, q)²."""
        idx = self.columns(member)
        if isinstance(idx, np.ndarray) and idx.size == 0:
            return 0.0
        r, phi, _ = self.table.interpolate_raw(p, idx)
        d = r[0] + phi
        return float(_dot(self.weights[idx] * d, d))

    def agent_cost_gradient(self, p: np.ndarray, member: np.ndarray) -> tuple[float, np.ndarray]:
        """(Ĵ_i(p), ∇_p Ĵ_i(p) (2,)), ∇Ĵ_i = Σ 2 w_q d̂ ∇_p d̂ (the exact gradient of the interpolant)."""
        idx = self.columns(member)
        if isinstance(idx, np.ndarray) and idx.size == 0:
            self.table._check_point(p)
            return 0.0, np.zeros(2)
        r, phi, gphi = self.table.interpolate_raw(p, idx)
        d = r[0] + phi
        wd = self.weights[idx] * d
        return float(_dot(wd, d)), 2.0 * (np.einsum("km,m->k", r[1:], wd) + gphi * wd.sum())

    def total_cost(self, positions: np.ndarray, membership: np.ndarray) -> float:
        """J = Σ_i Ĵ_i(p_i).

        positions  : (N, 2) agent positions in Ξ.
        membership : (Q,) int sector label of each quadrature point (−1: in no sector), or an
                     (N, Q) boolean matrix.
        """
        pos = np.asarray(positions, dtype=float).reshape(-1, 2)
        mem = np.asarray(membership)
        if mem.ndim == 2:
            if mem.shape != (pos.shape[0], self.table.n_quad):
                raise ValueError(f"membership matrix has shape {mem.shape}, expected {(pos.shape[0], self.table.n_quad)}.")
            return float(sum(self.agent_cost(p, mem[i].astype(bool)) for i, p in enumerate(pos)))
        if mem.shape != (self.table.n_quad,):
            raise ValueError(f"membership labels have shape {mem.shape}, expected ({self.table.n_quad},).")
        return float(sum(self.agent_cost(p, np.flatnonzero(mem == i)) for i, p in enumerate(pos)))


def centroid(model: CostModel, member: np.ndarray, start: np.ndarray | None = None,
             gtol: float = 1e-9, max_iter: int = 200) -> tuple[np.ndarray, float]:
    """The Riemannian centroid of a fixed sector: argmin_p Ĵ_i(p) over Ξ, found from `start`.

    Newton steps on the interpolated Ĵ_i (Hessian by central differences of the exact gradient)
    with an Armijo backtracking that never leaves Ξ; a metric-preconditioned gradient step
    (η̂⁻¹ = (1 + σ_0)⁻²) whenever the Newton step is not a descent direction. The barrier Φ makes
    Ĵ_i → ∞ at ∂Ξ, so the minimiser is interior. start defaults to the member point nearest the
    weighted Euclidean mean. Returns (p*, Ĵ_i(p*)); stops when |∇Ĵ_i| ≤ gtol·(1 + Ĵ_i).
    """
    idx = model.members(member)
    if idx.size == 0 or model.weights[idx].sum() <= 0:
        raise ValueError("centroid: the sector carries no mass.")
    metric = model.table.metric
    q = model.table.quad_points[idx]
    if start is None:
        w = model.weights[idx]
        mean = (w[:, None] * q).sum(axis=0) / w.sum()
        start = q[np.argmin(np.linalg.norm(q - mean, axis=1))]
    p = np.asarray(start, dtype=float).reshape(2).copy()
    if metric.clearance(p[None])[0] <= 0:
        raise ValueError(f"centroid: start {p} is not in Ξ.")
    J, g = model.agent_cost_gradient(p, idx)
    for _ in range(max_iter):
        if np.linalg.norm(g) <= gtol * (1.0 + J):
            break
        eps = 1e-5 * model.table.lattice_step
        hess = np.empty((2, 2))
        for k in range(2):
            e = np.zeros(2)
            e[k] = eps
            hess[:, k] = (_grad_or_nan(model, p + e, idx) - _grad_or_nan(model, p - e, idx)) / (2 * eps)
        hess = 0.5 * (hess + hess.T)
        direction = None
        if np.all(np.isfinite(hess)) and np.all(np.linalg.eigvalsh(hess) > 0):
            direction = -np.linalg.solve(hess, g)
        if direction is None or direction @ g >= 0:
            direction = -g / (1.0 + metric.sigma0(p[None])[0]) ** 2
        step = 1.0
        while step > 1e-12:
            cand = p + step * direction
            Jc, gc = _cost_or_nan(model, cand, idx)
            if Jc <= J + 1e-4 * step * (direction @ g):      # False for nan (outside Ξ or the table)
                break
            step *= 0.5
        else:
            break
        if np.linalg.norm(cand - p) < 1e-14:
            p, J, g = cand, Jc, gc
            break
        p, J, g = cand, Jc, gc
    return p, float(J)


def _dot(a: np.ndarray, b: np.ndarray) -> float:
    # einsum, not BLAS: OpenBLAS threads its ddot above ~10k entries, which costs milliseconds
    # when every agent is its own process on a shared machine.
    return float(np.einsum("m,m->", a, b))


def _cost_or_nan(model: CostModel, p: np.ndarray, idx: np.ndarray) -> tuple[float, np.ndarray]:
    if model.table.metric.clearance_at(p) <= 0:
        return math.nan, np.full(2, np.nan)
    try:
        return model.agent_cost_gradient(p, idx)
    except ValueError:                                     # beyond a box-restricted table
        return math.nan, np.full(2, np.nan)


def _grad_or_nan(model: CostModel, p: np.ndarray, idx: np.ndarray) -> np.ndarray:
    return _cost_or_nan(model, p, idx)[1]
