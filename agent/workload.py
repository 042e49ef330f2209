"""Sector workloads m_i (eq. mi) of the Algorithm-1 partition in Ξ, as smooth functions of the
phases ψ: tables built once per map, then a few vectorised look-ups per call.

Derivation (membership rule of agent/partition.py). Lift the angle about c to the real line.
The points clockwise of Γ_j (above a fixed reference ray) are {angle < ψ_j} ∪ D_j, because
every detour is on the counter-clockwise side; bars never cross, so these sets are nested and

    m_i = W(ψ_{i+1}) − W(ψ_i) + |D_{i+1}| − |D_i|,     ψ_N = ψ_0 + 2π, D_N = D_0,

where W(θ) = ∫^θ ω̂ is the cumulative angular mass about c (eq. mi: ω̂(θ) = ∫ ρ̂ r dr along the
ray) and |D_j| = Σ_k Δ_{k,ρ}(ψ_j) over the holes that bar j goes around, with
Δ_{k,ρ}(ψ) = mass of (buffer disk r̂_k(1 + ρβ) minus hole k) ∩ {angle > ψ}. So Γ_i's own detour
mass leaves sector i, Γ_{i+1}'s enters it, and a point in two nested detour regions moves back
two sectors. The sum telescopes: Σ m_i = W(ψ_0 + 2π) − W(ψ_0) = M exactly.

Tables. W: the angle about c is cut into `angular_bins` uniform bins (extra break points at the
holes' tangent angles, where ω̂ has square-root kinks); each piece is integrated with
Gauss–Legendre in θ, and each ray with Gauss–Legendre in r over its exact intervals outside the
holes (circle geometry, no masking error); W is linear between bin edges. Δ: for each hole a
uniform grid over its outermost span with `ring_bins` cells (break points at every buffer
circle's and the hole's tangent angles); each ray's chords through the thin annuli between
consecutive buffer radii are exact, so the ring (only r̂_k Nβ wide) is resolved however thin it
is; a look-up in the cell that holds a rank's tangent interpolates from the tangent itself,
where Δ is exactly the ring mass (or 0). Both tables are piecewise linear in ψ, so m(ψ) is
continuous except at the rule's own events (see `WorkloadField` for where and how much). With
c off the origin, rays are integrated in s, t = t* + b sinh s about their closest approach to
the origin, where densities given in Ξ's polar coordinates turn sharply.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from poricov.agent.partition import TWO_PI, PartitionGeometry, unwrap_ring
from poricov.agent.segments import Runner, serial_runner
from poricov.mapper.circles import CircleDomain

Density = Callable[[np.ndarray], np.ndarray]

# Rays are integrated in chunks of this many to bound memory.
_RAY_CHUNK = 4096


def _gauss(n: int) -> tuple[np.ndarray, np.ndarray]:
    x, w = np.polynomial.legendre.leggauss(int(n))
    return x, w


def _split_nodes(edges: np.ndarray, breaks: np.ndarray, n_theta: int
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss nodes on the pieces of the grid `edges` (uniform) split at `breaks`.

    Returns (angles, weights, cell index) of every node."""
    lo, hi = edges[0], edges[-1]
    b = breaks[(breaks > lo) & (breaks < hi)]
    allx = np.unique(np.concatenate([edges, b]))
    a, z = allx[:-1], allx[1:]
    keep = z - a > 0
    a, z = a[keep], z[keep]
    h = (hi - lo) / (edges.size - 1)
    cell = np.clip(np.floor((0.5 * (a + z) - lo) / h).astype(np.int64), 0, edges.size - 2)
    x, w = _gauss(n_theta)
    mid, half = 0.5 * (a + z), 0.5 * (z - a)
    ang = (mid[:, None] + half[:, None] * x[None, :]).ravel()
    wt = (half[:, None] * w[None, :]).ravel()
    return ang, wt, np.repeat(cell, n_theta)


def _interval_mass(density: Density, c: np.ndarray, u: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                   n_r: int, focus: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, float]:
    """∫_{lo}^{hi} ρ̂(c + t u) t dt for rays u (R, 2) and intervals lo, hi (R, P).

    focus = (t*, b) per ray: Gauss–Legendre in s with t = t* + b sinh(s) instead of in t. With c
    off the origin a ray passes the origin at distance b (at t = t*), where a density given in
    the polar coordinates of Ξ (the paper's) turns like atan((t − t*)/b) = gd(s): smooth in s
    however small b is. Returns (R, P) masses and the largest density sample."""
    x, w = _gauss(n_r)
    if focus is None:
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        t = mid[..., None] + half[..., None] * x  # (R, P, n_r)
        jac = half[..., None]
    else:
        t_star, b = focus[0][:, None], np.maximum(focus[1], 1e-12)[:, None]
        s_lo, s_hi = np.arcsinh((lo - t_star) / b), np.arcsinh((hi - t_star) / b)
        mid, half = 0.5 * (s_lo + s_hi), 0.5 * (s_hi - s_lo)
        s = mid[..., None] + half[..., None] * x
        t = t_star[..., None] + b[..., None] * np.sinh(s)
        jac = half[..., None] * b[..., None] * np.cosh(s)
    pts = c + t[..., None] * u[:, None, None, :]
    rho = np.asarray(density(pts.reshape(-1, 2)), dtype=float).reshape(t.shape)
    if not np.all(np.isfinite(rho)):
        raise ValueError("The density returned non-finite values inside Ξ.")
    if np.any(rho < 0):
        raise ValueError("The density must be non-negative (it is a workload density).")
    mass = np.einsum("rpn,n->rp", rho * t * jac, w)
    return mass, float(rho.max(initial=0.0))


def _chords(c: np.ndarray, u: np.ndarray, o: np.ndarray, r: np.ndarray, ahead: bool = True
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray–circle chords: for rays u (R, 2) and circles (o (K, 2), r (K,)) return
    (t_in, t_out, meets), each (R, K); a missed circle gets t_in = t_out = foot of the
    perpendicular from its centre. With ahead=True (c outside the circles) a circle behind c
    counts as missed; use ahead=False for the hole that contains c."""
    rel = o - c
    b = u @ rel.T  # (R, K)
    disc = r[None, :] ** 2 - (np.einsum("kd,kd->k", rel, rel)[None, :] - b * b)
    meets = disc > 0
    if ahead:
        meets &= b > 0  # the line also meets a circle behind c
    s = np.sqrt(np.where(meets, disc, 0.0))
    return b - s, b + s, meets


class WorkloadField:
    """Workload of each sector as a smooth function of the phases, for one map and density.

    domain    : CircleDomain (Ξ).
    density   : ρ̂(points (q, 2)) → (q,), mass density w.r.t. dA_Ξ (zero inside holes; it is
                only evaluated outside them).
    n_agents  : N, the largest number of bars (tables hold ranks 1…N; fewer phases are fine,
                e.g. after failures).
    beta      : sequence factor β.
    c         : virtual centre (2,), default the origin.
    angular_bins, theta_nodes, radial_nodes : resolution of W (bins of the angle about c, Gauss
                nodes per bin piece, Gauss nodes per ray interval).
    ring_bins, ring_theta_nodes, ring_radial_nodes : resolution of the ring tables Δ_{k,ρ}.

    Discontinuities of m(ψ) (inherent to the decided rule, bounded by `discontinuity_bound`):
    * a bar's ray becomes tangent to its own buffer circle on the clockwise side of the hole:
      D_j jumps between ∅ and the whole ring (r̂_k, r̂_k(1 + ρβ)), so the ring's mass
      `ring_masses[k, ρ−1]` moves between sectors j and j−1 at once;
    * a bar enters or leaves a hole's candidate set on the clockwise side (tangent to the
      outermost circle r̂_k(1 + Nβ)): every other candidate's rank shifts by one and each
      detouring bar's D_j grows or shrinks by the annulus between two consecutive radii.
    In each case the mass moved lies in the outermost ring of one hole, so |Δm_i| ≤ the largest
    `ring_masses[k, N−1]`. The counter-clockwise tangents are continuous (D_j shrinks to ∅).
    """

    def __init__(self, domain: CircleDomain, density: Density, n_agents: int, beta: float,
                 c: tuple[float, float] | np.ndarray = (0.0, 0.0), *, angular_bins: int = 4096,
                 theta_nodes: int = 4, radial_nodes: int = 16, ring_bins: int = 1024,
                 ring_theta_nodes: int = 3, ring_radial_nodes: int = 6, runner: Runner | None = None) -> None:
        self.geometry = PartitionGeometry(domain, beta, n_agents, c)
        bin_mass, rho_max = self._bins_from_density(density, int(angular_bins), int(theta_nodes),
                                                    int(radial_nodes), runner or serial_runner)
        self._finish(bin_mass, density, rho_max, int(ring_bins), int(ring_theta_nodes),
                     int(ring_radial_nodes), runner or serial_runner)

    @classmethod
    def from_weighted_points(cls, domain: CircleDomain, points: np.ndarray, weights: np.ndarray,
                             density: Density, n_agents: int, beta: float,
                             c: tuple[float, float] | np.ndarray = (0.0, 0.0), *,
                             angular_bins: int | None = None, ring_bins: int = 1024,
                             ring_theta_nodes: int = 3, ring_radial_nodes: int = 6,
                             runner: Runner | None = None) -> "WorkloadField":
        """Field from a density given on the surface mesh.

        points  : (q, 2) Ξ positions (e.g. τ of triangle centroids).
        weights : (q,) masses ρ dA_S (= ρ̂ dA_Ξ, DESIGN §2), summed into the angular bins.
        density : ρ̂ callable on Ξ used only for the thin ring tables Δ_{k,ρ}, which a mesh
                  cannot resolve (rings are r̂_k β wide per rank); the caller provides both, e.g.
                  a per-face interpolant of ρ̂ = ρ / det(J_τ) pushed to Ξ. Σ m = Σ weights
                  holds exactly whatever the callable returns; only the split inside the rings
                  uses it.
        angular_bins : default max(64, min(4096, q // 8)), so bins hold several points.
        """
        self = cls.__new__(cls)
        self.geometry = PartitionGeometry(domain, beta, n_agents, c)
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        w = np.asarray(weights, dtype=float).reshape(-1)
        if p.shape[0] != w.shape[0]:
            raise ValueError(f"{p.shape[0]} points but {w.shape[0]} weights; give one weight per point.")
        if not (np.all(np.isfinite(w)) and np.all(w >= 0)):
            raise ValueError("Point weights must be finite and non-negative.")
        bins = int(angular_bins) if angular_bins is not None else max(64, min(4096, p.shape[0] // 8))
        rel = p - self.geometry.c
        th = np.mod(np.arctan2(rel[:, 1], rel[:, 0]), TWO_PI)
        idx = np.clip((th / (TWO_PI / bins)).astype(np.int64), 0, bins - 1)
        bin_mass = np.bincount(idx, weights=w, minlength=bins)
        inside = self.geometry.domain.contains(p)
        rho_pts = np.asarray(density(p[inside]), dtype=float) if inside.any() else np.zeros(1)
        self._finish(bin_mass, density, float(rho_pts.max(initial=0.0)), int(ring_bins),
                     int(ring_theta_nodes), int(ring_radial_nodes), runner or serial_runner)
        return self

    # -- construction ---------------------------------------------------------------------------
    def _rays(self, ang: np.ndarray) -> np.ndarray:
        return np.column_stack([np.cos(ang), np.sin(ang)])

    def _bins_from_density(self, density: Density, bins: int, n_theta: int, n_r: int, runner: Runner
                           ) -> tuple[np.ndarray, float]:
        g = self.geometry
        dom, c = g.domain, g.c
        edges = np.linspace(0.0, TWO_PI, bins + 1)
        others = np.array([k for k in range(dom.n_holes) if k != g.inner_hole], dtype=int)
        o, r = dom.centers[others], dom.radii[others]
        rel = o - c
        phi = np.arctan2(rel[:, 1], rel[:, 0])
        a = np.arcsin(np.clip(r / np.linalg.norm(rel, axis=1), -1, 1)) if others.size else np.zeros(0)
        breaks = np.mod(np.concatenate([phi - a, phi + a]), TWO_PI)
        if c @ c > 0:  # the ray through the origin (see _interval_mass)
            breaks = np.append(breaks, np.mod(np.arctan2(-c[1], -c[0]), TWO_PI))
        ang, wt, cell = _split_nodes(edges, breaks, n_theta)
        omega = np.empty_like(ang)
        rho_max = 0.0
        starts = range(0, ang.size, _RAY_CHUNK)
        chunks = runner(lambda s: self._ray_omega(density, self._rays(ang[s:s + _RAY_CHUNK]), o, r, n_r), starts)
        for s, (om, rm) in zip(starts, chunks):
            omega[s:s + _RAY_CHUNK] = om
            rho_max = max(rho_max, rm)
        return np.bincount(cell, weights=wt * omega, minlength=bins), rho_max

    def _ray_omega(self, density: Density, u: np.ndarray, o: np.ndarray, r: np.ndarray,
                   n_r: int) -> tuple[np.ndarray, float]:
        """ω̂ along rays u (R, 2): ∫ ρ̂ t dt over the ray's parts in Ξ."""
        g = self.geometry
        c = g.c
        cu = u @ c
        t1 = -cu + np.sqrt(cu * cu - c @ c + 1.0)
        t0 = np.zeros_like(t1)
        if g.inner_hole is not None:
            _, t_out, _ = _chords(c, u, g.domain.centers[[g.inner_hole]],
                                  g.domain.radii[[g.inner_hole]], ahead=False)
            t0 = t_out[:, 0]
        if o.shape[0]:
            t_in, t_out, meets = _chords(c, u, o, r)
            t_in = np.where(meets, t_in, t1[:, None])
            t_out = np.where(meets, t_out, t1[:, None])
            order = np.argsort(t_in, axis=1)
            t_in = np.take_along_axis(t_in, order, axis=1)
            t_out = np.take_along_axis(t_out, order, axis=1)
            lo = np.column_stack([t0, t_out])
            hi = np.column_stack([t_in, t1])
        else:
            lo, hi = t0[:, None], t1[:, None]
        focus = None
        if c @ c > 0:
            focus = (-cu, np.abs(u[:, 0] * c[1] - u[:, 1] * c[0]))
        mass, rho_max = _interval_mass(density, c, u, lo, hi, n_r, focus)
        return mass.sum(axis=1), rho_max

    def _finish(self, bin_mass: np.ndarray, density: Density, rho_max: float, ring_bins: int,
                ring_theta_nodes: int, ring_radial_nodes: int, runner: Runner = serial_runner) -> None:
        bins = bin_mass.size
        self._h = TWO_PI / bins
        self._edges = np.linspace(0.0, TWO_PI, bins + 1)
        self._w_nodes = np.concatenate([[0.0], np.cumsum(bin_mass)])
        self.total_mass = float(self._w_nodes[-1])
        if not self.total_mass > 0:
            raise ValueError("The density carries no mass on Ξ; workloads cannot be balanced.")
        self._bin_density = bin_mass / self._h
        # W over two turns, so that unwrapped phases (in [0, 4π)) need one interpolation.
        self._edges2 = np.concatenate([self._edges, self._edges[1:] + TWO_PI])
        self._w_nodes2 = np.concatenate([self._w_nodes, self._w_nodes[1:] + self.total_mass])
        self._ring_rho_max = 0.0
        self._build_ring_tables(density, ring_bins, ring_theta_nodes, ring_radial_nodes, runner)
        self.density_max = max(rho_max, self._ring_rho_max)

    def _build_ring_tables(self, density: Density, cells: int, n_theta: int, n_r: int,
                           runner: Runner = serial_runner) -> None:
        g = self.geometry
        K, N = g.centers.shape[0], g.n_bars
        # grid of hole k: delta = ψ − φ_k from −α̂_k to α̂_k in `cells` cells.
        self._ring_half = g.alpha[:, N - 1:N].copy()
        self._ring_inv_h = cells / (2.0 * self._ring_half)
        self._ring_h = 1.0 / self._ring_inv_h
        self._ring_cells = cells
        tables = np.zeros((K, N, cells + 1))
        plans = []
        for k in range(K):
            lo, hi = g.phi[k] - g.alpha[k, N - 1], g.phi[k] + g.alpha[k, N - 1]
            edges = np.linspace(lo, hi, cells + 1)
            breaks = g.phi[k] + np.concatenate([g.alpha[k], -g.alpha[k],
                                                [g.alpha_hole[k], -g.alpha_hole[k]]])
            ang, wt, cell = _split_nodes(edges, breaks, n_theta)
            radii = np.concatenate([[g.radii[k]], g.rank_radii[k]])  # R_0 = r̂_k, R_ρ
            plans.append((ang, wt, cell, radii))

        def masses(job):
            k, s = job
            ang, _, _, radii = plans[k]
            u = self._rays(ang[s:s + _RAY_CHUNK])
            t_in, t_out, _ = _chords(g.c, u, np.repeat(g.centers[[k]], N + 1, axis=0), radii)
            # annulus b between R_{b−1} and R_b: [in_b, in_{b−1}] and [out_{b−1}, out_b]
            lo_t = np.concatenate([t_in[:, 1:], t_out[:, :-1]], axis=1)
            hi_t = np.concatenate([t_in[:, :-1], t_out[:, 1:]], axis=1)
            focus = None
            if g.c @ g.c > 0:
                focus = (-(u @ g.c), np.abs(u[:, 0] * g.c[1] - u[:, 1] * g.c[0]))
            return _interval_mass(density, g.c, u, lo_t, hi_t, n_r, focus)

        jobs = [(k, s) for k in range(K) for s in range(0, plans[k][0].size, _RAY_CHUNK)]
        results = iter(runner(masses, jobs))
        for k in range(K):
            _, wt, cell, _ = plans[k]
            piece = np.zeros((N, cells))
            for s in range(0, plans[k][0].size, _RAY_CHUNK):
                mass, rm = next(results)
                self._ring_rho_max = max(self._ring_rho_max, rm)
                per_ray = (mass[:, :N] + mass[:, N:]) * wt[s:s + _RAY_CHUNK, None]
                for b in range(N):
                    piece[b] += np.bincount(cell[s:s + _RAY_CHUNK], weights=per_ray[:, b],
                                            minlength=cells)
            ring = np.cumsum(piece, axis=0)  # ring ρ = annuli 1…ρ
            # Δ at node g = mass at angles above node g.
            tables[k, :, :-1] = np.cumsum(ring[:, ::-1], axis=1)[:, ::-1]
        self._tables = tables
        self._tables_flat = tables.reshape(-1)
        self.ring_masses = tables[:, :, 0].copy() if K else np.zeros((0, N))

    # -- saved state (a World file restores the field without integrating ρ̂ again) ----------
    def state(self) -> dict[str, np.ndarray]:
        """The field's tables as arrays (everything but the geometry, which from_state rebuilds
        from domain, N, β, c): what the mass integrals computed, bit for bit."""
        return {k: np.asarray(v) for k, v in vars(self).items() if k not in ("geometry", "_tables_flat", "_prep")}

    @classmethod
    def from_state(cls, domain: CircleDomain, n_agents: int, beta: float, state: dict,
                   c: tuple[float, float] | np.ndarray = (0.0, 0.0)) -> "WorkloadField":
        """The field whose state() this is, on the same domain, N, β and c."""
        self = cls.__new__(cls)
        self.geometry = PartitionGeometry(domain, beta, n_agents, c)
        for k, v in state.items():
            v = np.asarray(v)
            setattr(self, k, v.item() if v.ndim == 0 else v)
        self._tables_flat = self._tables.reshape(-1)
        if self._tables.shape[:2] != (self.geometry.centers.shape[0], self.geometry.n_bars):
            raise ValueError(f"saved workload tables {self._tables.shape[:2]} do not fit "
                             f"{self.geometry.centers.shape[0]} holes × {self.geometry.n_bars} bars.")
        return self

    # -- queries ---------------------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        return self.geometry.n_bars

    @property
    def beta(self) -> float:
        return self.geometry.beta

    @property
    def discontinuity_bound(self) -> float:
        """Largest jump of any m_i at a rule event: the heaviest outermost buffer ring."""
        return float(self.ring_masses[:, -1].max(initial=0.0))

    @property
    def omega_min(self) -> float:
        """min_θ ω̂(θ) over the angular bins (bin averages)."""
        return float(self._bin_density.min())

    @property
    def omega_max(self) -> float:
        """max_θ ω̂(θ) over the angular bins (bin averages)."""
        return float(self._bin_density.max())

    def cumulative_mass(self, theta: np.ndarray) -> np.ndarray:
        """W(θ): mass at angles about c in [0, θ), θ unwrapped (W(θ + 2π) = W(θ) + M)."""
        th = np.asarray(theta, dtype=float)
        turns = np.floor(th / TWO_PI)
        return np.interp(th - turns * TWO_PI, self._edges, self._w_nodes) + turns * self.total_mass

    def marginal_density(self, theta: np.ndarray) -> np.ndarray:
        """ω̂(θ) of eq. mi (about c): bin averages, linear between bin centres, periodic."""
        th = np.mod(np.asarray(theta, dtype=float), TWO_PI)
        centres = self._edges[:-1] + 0.5 * self._h
        xp = np.concatenate([[centres[-1] - TWO_PI], centres, [centres[0] + TWO_PI]])
        fp = np.concatenate([[self._bin_density[-1]], self._bin_density, [self._bin_density[0]]])
        return np.interp(th, xp, fp)

    def detour_masses(self, psi: np.ndarray) -> np.ndarray:
        """(N,) |D_j|: mass each bar's detours move to the sector behind it."""
        return self._detour_masses(unwrap_ring(psi))

    def _detour_masses(self, pt: np.ndarray) -> np.ndarray:
        g = self.geometry
        if g.centers.shape[0] == 0:
            return np.zeros_like(pt)
        rank, detour, delta = g.detour_plan(pt)
        row = g._row0 + rank
        alpha_r = g._alpha_flat[row]
        d = np.where(detour, delta, 0.0)  # 0 is inside every span: harmless for the others
        pos = (d + self._ring_half) * self._ring_inv_h
        i = np.minimum(pos.astype(np.int64), self._ring_cells - 1)
        # Linear between the cell's nodes, except that the cell holding the rank's tangent
        # starts (ends) at the tangent itself, where Δ is exactly the ring mass (zero): the
        # jump at the clockwise tangent is then the ring mass, not a grid-dependent fraction.
        x_lo = np.maximum(i * self._ring_h - self._ring_half, -alpha_r)
        x_hi = np.minimum((i + 1) * self._ring_h - self._ring_half, alpha_r)
        f = (d - x_lo) / (x_hi - x_lo)
        base = row * (self._ring_cells + 1) + i
        t = self._tables_flat
        lo = t[base]
        val = lo + f * (t[base + 1] - lo)
        val *= detour
        return val.sum(axis=0)

    def sector_workloads(self, psi: np.ndarray) -> np.ndarray:
        """(N,) m_i for phases psi (N,) in ring order; Σ m_i = total_mass."""
        pt = unwrap_ring(psi)
        # C_j = W(ψ̃_j) + |D_j| is the mass clockwise of Γ_j; m_i = C_{i+1} − C_i.
        cum = np.interp(pt, self._edges2, self._w_nodes2)
        cum += self._detour_masses(pt)
        m = np.empty_like(cum)
        m[:-1] = cum[1:] - cum[:-1]
        m[-1] = cum[0] + self.total_mass - cum[-1]
        return m

    def sector_of(self, points: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """(q,) sector index 0…N−1 of each point (−1 outside Ξ), the membership rule.

        The same arithmetic as PartitionGeometry.sector_of; what depends on the points alone
        (their angle about c, which of them lie in Ξ and in each hole's outermost buffer ring)
        is computed once for the last array of points and reused while the same values come
        again (the cost quadrature, every round)."""
        g = self.geometry
        prep = self._prepared_points(points)
        pt = unwrap_ring(psi)
        n = pt.size
        th = pt[0] + np.mod(prep.theta - pt[0], TWO_PI)
        nominal = np.searchsorted(pt, th, side="right")  # 1 … N
        back = np.zeros(prep.theta.shape[0], dtype=np.int64)
        rank, detour, _ = g.detour_plan(pt)
        for kk in np.nonzero(detour.any(axis=1))[0]:
            near, d2n, reln = prep.ring(kk)
            for j in np.nonzero(detour[kk])[0]:
                rad = g.rank_radii[kk, rank[kk, j]]
                ux, uy = np.cos(pt[j]), np.sin(pt[j])
                back[near] += (d2n < rad * rad) & (ux * reln[:, 1] - uy * reln[:, 0] > 0.0)
        s = np.mod(nominal - 1 - back, n)
        s[prep.outside] = -1
        return s

    def _prepared_points(self, points: np.ndarray) -> "_PreparedPoints":
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        prep = getattr(self, "_prep", None)
        if prep is None or not np.array_equal(prep.points, p):
            prep = self._prep = _PreparedPoints(self.geometry, p)
        return prep


class _PreparedPoints:
    """The point-only parts of the membership rule (PartitionGeometry.sector_of) for fixed points."""

    def __init__(self, geometry: PartitionGeometry, p: np.ndarray) -> None:
        self.points = p.copy()
        self._g = geometry
        self._rel = p - geometry.c
        self.theta = np.arctan2(self._rel[:, 1], self._rel[:, 0])
        self.outside = ~geometry.domain.contains(p)
        self._rings: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def ring(self, kk: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(indices, squared distances to ô_k, positions about c) of the points strictly between
        detour hole kk's circle and its outermost buffer circle."""
        out = self._rings.get(kk)
        if out is None:
            g, p = self._g, self.points
            o = g.centers[kk]
            d2 = np.einsum("ij,ij->i", p - o, p - o)
            near = np.nonzero((d2 < g.rank_radii[kk, -1] ** 2) & (d2 > g.radii[kk] ** 2))[0]
            out = self._rings[kk] = (near, d2[near], self._rel[near])
        return out
