"""The safety-aware conformal weight of Ξ (paper §4.B, eqs. Metric_Xi and dl): σ_0 for the static
obstacles, σ_ij for neighbours, and the closed-form barrier potential Φ with ∇Φ = −Σ σ_k n_k.

The Riemannian metric of Ξ is (1 + σ)² |dξ|² (the paper's (1+σ)² diag(1, r̂²) in polar
coordinates), so a path's length is ∫ (1 + σ(γ)) |γ'| dt.

Choice of μ and r_a (the paper gives neither), in Ξ units where the disk has radius 1:
- σ_k = (e^{μ s} − 1)⁻¹ equals 1 at s = ln 2 / μ and 0.1 at s = ln 11 / μ. With μ = 30 the
  metric doubles within 0.023 of a boundary and is within 10% of Euclidean beyond 0.08: thin
  against typical hole radii (0.1–0.3) and the gaps between holes (≳ 0.1), so the coverage
  geometry stays close to the Euclidean one, yet thick enough to be resolved by a 0.02 grid whose
  edges are integrated exactly along their segments. μ = 20 widens the layer to 0.035 / 0.12
  (narrow passages between holes cost noticeably more); μ = 40 thins it to 0.017 / 0.06.
  Against the hard-obstacle distances (μ = ∞), pairs across a 4-hole Ξ come out longer by a
  median 32% for μ = 10, 6% for μ = 20, 2.4% for μ = 30, 1.3% for μ = 40 (worst pairs, squeezed
  between holes: 46 / 15 / 10 / 7%) — tests/agent/test_length_metric.py::test_mu_sensitivity.
- r_a = 0.02: collision disks of radius 0.02 (diameter 2% of the disk's). σ_ij reaches 1 at a
  separation of 2 r_a + 0.023 ≈ 0.063 and falls below 0.01 beyond 2 r_a + ln(101)/μ ≈ 0.19, so
  neighbours matter only when they are about to touch; at N = 6 agents in a unit disk the
  coverage optimum keeps them ≳ 0.5 apart, where σ_ij ≈ 1e-6.
- The paper's σ_0 has no outer-circle term, so nothing keeps an agent inside the unit disk. We add
  (e^{μ(1 − |ξ|)} − 1)⁻¹ by default (DESIGN.md §2); outer_term=False gives the paper's metric.
- mu = inf is the hard-obstacle Euclidean limit (σ ≡ 0, Φ ≡ 0), used to check distances against
  the exact shortest paths around round holes.

Barrier potential: φ(s) = ∫_s^∞ (e^{μt} − 1)⁻¹ dt = −ln(1 − e^{−μs}) / μ, Φ = Σ φ(s_k). It carries
the logarithmic blow-up of d_l near ∂Ξ exactly (d_l(p, q) − Φ(p) stays smooth as p → ∂Ξ), which
is what the distance table interpolates (agent/geodesic.py).
"""
from __future__ import annotations

import math

import numpy as np

from poricov.mapper.circles import CircleDomain

MU_DEFAULT = 30.0
R_AGENT_DEFAULT = 0.02


def _sigma_of_clearance(s: np.ndarray, mu: float) -> np.ndarray:
    """(e^{μ s} − 1)⁻¹ elementwise; +inf for s ≤ 0 (outside the free set), 0 for μ = ∞ and s > 0."""
    s = np.asarray(s, dtype=float)
    if np.isinf(mu):
        return np.where(s > 0, 0.0, np.inf)
    with np.errstate(divide="ignore"):
        out = 1.0 / np.expm1(np.minimum(mu * s, 700.0))
    out[s <= 0] = np.inf
    return out


def _phi_of_clearance(s: np.ndarray, mu: float) -> np.ndarray:
    """φ(s) = −ln(1 − e^{−μ s}) / μ, the antiderivative of −σ(s) vanishing at s = ∞; +inf for s ≤ 0."""
    s = np.asarray(s, dtype=float)
    if np.isinf(mu):
        return np.where(s > 0, 0.0, np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        out = -np.log(-np.expm1(-mu * np.maximum(s, 0.0))) / mu
    out[s <= 0] = np.inf
    return out


class LengthMetric:
    """The static conformal weight 1 + σ_0 of Ξ and the neighbour terms σ_ij of the control metric.

    domain     : CircleDomain, Ξ.
    mu         : μ > 0, the curvature parameter of every σ term (np.inf: σ ≡ 0, hard obstacles).
    outer_term : include (e^{μ(1 − |ξ|)} − 1)⁻¹ for the unit circle (default; False = paper's σ_0).
    """

    def __init__(self, domain: CircleDomain, mu: float = MU_DEFAULT, outer_term: bool = True) -> None:
        if not isinstance(domain, CircleDomain):
            raise ValueError(f"LengthMetric needs a CircleDomain, got {type(domain).__name__}.")
        mu = float(mu)
        if not mu > 0:
            raise ValueError(f"LengthMetric needs μ > 0 (np.inf for σ ≡ 0), got {mu}.")
        self.domain = domain
        self.mu = mu
        self.outer_term = bool(outer_term)
        # (cx, cy, r) of the holes as Python floats, and the σ terms (cx, cy, r, sign), for the
        # single-point paths below (called several times per agent and round)
        self._holes = [(cx, cy, r) for (cx, cy), r in zip(domain.centers.tolist(), domain.radii.tolist())]
        self._terms = [(cx, cy, r, 1.0) for cx, cy, r in self._holes] + ([(0.0, 0.0, 1.0, -1.0)] if self.outer_term else [])
        self._last_at: tuple[float, float, tuple[float, float, float, float]] | None = None

    def __repr__(self) -> str:
        return f"LengthMetric(n_holes={self.domain.n_holes}, mu={self.mu}, outer_term={self.outer_term})"

    # -- clearances -------------------------------------------------------------------------------
    def _clearances_t(self, p: np.ndarray) -> np.ndarray:
        """(k+1, q) signed clearances, holes first, unit circle last (rows contiguous: fast reductions)."""
        s = np.empty((self.domain.n_holes + 1, p.shape[0]))
        x, y = p[:, 0], p[:, 1]
        for k, (c, r) in enumerate(zip(self.domain.centers, self.domain.radii)):
            s[k] = np.sqrt((x - c[0]) ** 2 + (y - c[1]) ** 2) - r
        s[-1] = 1.0 - np.sqrt(x * x + y * y)
        return s

    def boundary_clearances(self, points: np.ndarray) -> np.ndarray:
        """(q, k+1) signed distances s_k to every boundary circle: holes 0..k−1, unit circle last.

        Positive inside Ξ; negative inside a hole (for that hole) or outside the disk (last column).
        """
        return self._clearances_t(_as_points(points)).T.copy()

    def clearance(self, points: np.ndarray) -> np.ndarray:
        """(q,) distance to ∂Ξ (holes and unit circle, whatever outer_term says); ≤ 0 outside Ξ."""
        return self._clearances_t(_as_points(points)).min(axis=0)

    def _sigma_rows(self, s: np.ndarray) -> np.ndarray:
        """The clearance rows that carry a σ term (the outer one only with outer_term)."""
        return s if self.outer_term else s[:-1]

    def sigma_clearance(self, points: np.ndarray) -> np.ndarray:
        """(q,) distance to the nearest boundary that carries a σ term (+inf if none does)."""
        s = self._sigma_rows(self._clearances_t(_as_points(points)))
        return s.min(axis=0) if s.shape[0] else np.full(s.shape[1], np.inf)

    # -- σ_0 and Φ ----------------------------------------------------------------------------------
    def sigma0(self, points: np.ndarray) -> np.ndarray:
        """(q,) σ_0(ξ) = Σ_k (e^{μ s_k} − 1)⁻¹ (+ outer term); +inf outside Ξ or on ∂Ξ."""
        s = self._clearances_t(_as_points(points))
        out = _sigma_of_clearance(self._sigma_rows(s), self.mu).sum(axis=0)
        out[s.min(axis=0) <= 0] = np.inf
        return out

    def weight(self, points: np.ndarray) -> np.ndarray:
        """(q,) the conformal factor 1 + σ_0 of the static metric (1 + σ_0)² |dξ|²."""
        return 1.0 + self.sigma0(points)

    def sigma0_and_gradient(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """σ_0 (q,) and ∇σ_0 (q, 2); dσ/ds = −μ e^{μ s} (e^{μ s} − 1)⁻² = −μ σ (1 + σ)."""
        p = _as_points(points)
        s = self._clearances_t(p)
        sig = _sigma_of_clearance(self._sigma_rows(s), self.mu)
        dsig = -self.mu * sig * (1.0 + sig) if not np.isinf(self.mu) else np.zeros_like(sig)
        grad = np.einsum("kq,kqd->qd", dsig, self._normals(p))
        val = sig.sum(axis=0)
        bad = s.min(axis=0) <= 0
        val[bad] = np.inf
        grad[bad] = np.nan
        return val, grad

    def barrier(self, points: np.ndarray) -> np.ndarray:
        """(q,) Φ(ξ) = Σ_k φ(s_k), φ(s) = −ln(1 − e^{−μ s}) / μ; +inf outside Ξ or on ∂Ξ."""
        s = self._clearances_t(_as_points(points))
        out = _phi_of_clearance(self._sigma_rows(s), self.mu).sum(axis=0)
        out[s.min(axis=0) <= 0] = np.inf
        return out

    def barrier_and_gradient(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Φ (q,) and ∇Φ = −Σ_k σ_k ∇s_k (q, 2): it points towards the nearest boundaries."""
        p = _as_points(points)
        s = self._clearances_t(p)
        rows = self._sigma_rows(s)
        val = _phi_of_clearance(rows, self.mu).sum(axis=0)
        grad = -np.einsum("kq,kqd->qd", _sigma_of_clearance(rows, self.mu), self._normals(p))
        bad = s.min(axis=0) <= 0
        val[bad] = np.inf
        grad[bad] = np.nan
        return val, grad

    def _normals(self, p: np.ndarray) -> np.ndarray:
        """(k', q, 2) unit gradients ∇s_k of the σ-carrying clearances (pointing into Ξ)."""
        out = []
        for c in self.domain.centers:
            v = p - c[None]
            n = np.sqrt(np.einsum("qd,qd->q", v, v))[:, None]
            out.append(v / np.where(n > 0, n, 1.0))
        if self.outer_term:
            n = np.sqrt(np.einsum("qd,qd->q", p, p))[:, None]
            out.append(-p / np.where(n > 0, n, 1.0))
        return np.stack(out) if out else np.zeros((0, p.shape[0], 2))

    # -- single-point fast paths (the per-iteration calls; same values as the vector forms) ------------
    def clearance_at(self, p: np.ndarray) -> float:
        """clearance() of one point, without array overhead."""
        x, y = float(p[0]), float(p[1])
        c = 1.0 - math.hypot(x, y)
        for cx, cy, r in self._holes:
            d = math.hypot(x - cx, y - cy) - r
            if d < c:
                c = d
        return c

    def barrier_and_gradient_at(self, p: np.ndarray) -> tuple[float, float, float, float]:
        """(Φ, ∂xΦ, ∂yΦ, σ_0) at one point of Ξ; Φ = σ_0 = inf (gradient nan) outside or on ∂Ξ.

        The last point's values are kept: an agent's round asks for its own position twice (the
        cost gradient's table read, then σ_i of the control law)."""
        x, y = float(p[0]), float(p[1])
        last = self._last_at
        if last is not None and last[0] == x and last[1] == y:
            return last[2]
        out = self._barrier_and_gradient_at(p, x, y)
        self._last_at = (x, y, out)
        return out

    def _barrier_and_gradient_at(self, p: np.ndarray, x: float, y: float) -> tuple[float, float, float, float]:
        if self.clearance_at(p) <= 0:
            return math.inf, math.nan, math.nan, math.inf
        if math.isinf(self.mu):
            return 0.0, 0.0, 0.0, 0.0
        mu = self.mu
        phi = gx = gy = sig = 0.0
        for cx, cy, r, sign in self._terms:
            dx, dy = x - cx, y - cy
            n = math.hypot(dx, dy)
            s = sign * (n - r)
            e = math.expm1(-mu * s)
            sk = 1.0 / math.expm1(min(mu * s, 700.0))
            phi += -math.log(-e) / mu
            sig += sk
            if n > 0:
                # ∇Φ = −σ_k ∇s_k, ∇s_k = sign·(ξ − c)/|ξ − c|
                gx -= sk * sign * dx / n
                gy -= sk * sign * dy / n
        return phi, gx, gy, sig

    # -- neighbours (the control metric only) ---------------------------------------------------------
    def sigma_neighbours(self, p: np.ndarray, neighbours: np.ndarray, r_a: float = R_AGENT_DEFAULT) -> float:
        """Σ_j σ_ij(p) = Σ_j (e^{μ(|p − p_j| − 2 r_a)} − 1)⁻¹ over the (m, 2) neighbour positions.

        +inf when p lies in some neighbour's collision disk |p − p_j| ≤ 2 r_a; 0 with no neighbours.
        """
        p = np.asarray(p, dtype=float).reshape(2)
        nb = _as_points(neighbours)
        if nb.shape[0] == 0:
            return 0.0
        if not r_a >= 0:
            raise ValueError(f"sigma_neighbours needs r_a ≥ 0, got {r_a}.")
        gap = np.linalg.norm(nb - p[None], axis=1) - 2.0 * r_a
        return float(_sigma_of_clearance(gap, self.mu).sum())

    def sigma_agent(self, p: np.ndarray, neighbours: np.ndarray, r_a: float = R_AGENT_DEFAULT) -> float:
        """σ_i(p) = σ_0(p) + Σ_j σ_ij(p), the weight of agent i's control metric η̂_i = (1 + σ_i)²."""
        return self.barrier_and_gradient_at(np.asarray(p, float).reshape(2))[3] + self.sigma_neighbours(p, neighbours, r_a)


def _as_points(points: np.ndarray) -> np.ndarray:
    p = np.asarray(points, dtype=float)
    if p.size == 0:
        return p.reshape(0, 2)
    if p.ndim == 1 and p.shape[0] == 2:
        p = p.reshape(1, 2)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"expected points of shape (q, 2), got {p.shape}.")
    return p
