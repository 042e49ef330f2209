"""Partition bars Γ_i of Algorithm 1 in the ball world Ξ, with buffer-arc detours around holes,
and the sector membership rule they induce (which point of Ξ belongs to which agent).

The rule (DESIGN.md §2, decided; it replaces the paper's r̂_{k,i} = r̂_k(1 + iβ) with the global
index i, which lets bars N and 1 cross at the 2π wrap, and a bar that misses a hole but passes
through another bar's buffer ring cross that bar's arc):

* Bar i starts at the virtual centre c (default the origin) and is the ray at angle ψ_i from c
  to the unit circle. Agents are indexed by ring order: ψ_0, …, ψ_{N−1} are counter-clockwise
  in cyclic order (one wrap through 2π allowed, see `unwrap_ring`). Indices are 0-based here;
  the paper's agent i is our i − 1.
* Candidates of hole k: the bars whose ray meets the outermost buffer circle, radius
  r̂_k(1 + Nβ) about ô_k, N = number of live bars (len(psi)). Seen from c the hole's span is
  < π, so candidates form one contiguous run of the ring; rank them ρ = 1, 2, … from the
  clockwise-most. The bar of rank ρ uses the buffer radius r̂_k(1 + ρβ): radii grow
  counter-clockwise.
* A bar detours around hole k iff its ray meets (strictly, not tangentially) its own buffer
  circle. Every detour is on the counter-clockwise side: the arc leaves the ray at the entry
  point, goes around the hole on the side of larger angles and rejoins the ray at the exit.
* Why bars never cross (tested, not only argued): two candidate bars a, b of one hole with
  ψ_a < ψ_b have ρ_a < ρ_b. Arc a lies in the closed ccw half-plane of ray a inside disk ρ_a;
  if ray b meets that disk it meets the larger disk ρ_b too, so b detours and its remaining
  straight parts lie outside disk ρ_b ⊃ arc a; arc b (radius ρ_b ≠ ρ_a) lies in the ccw
  half-plane of ray b, which contains no point of ray a but c. Non-candidates miss every
  buffer disk of the hole. Different holes' outer buffer disks are disjoint (validated).
* If c lies inside a hole, that hole is excluded from detours and the bars start on its
  boundary. c inside a buffer ring (outside the hole) is refused: spans would reach π.
* Membership of q ∈ Ξ: nominal index = number of bars with ψ_j ≤ angle(q) (cyclically, so the
  points between ψ_{N−1} and ψ_0 + 2π belong to the last sector) minus the number of bars j
  whose detour region D_j contains q, mod N; D_j = (bar j's buffer disk minus the hole) ∩ (ccw
  side of ray j). Sector i is bounded by Γ_i and Γ_{i+1} (the paper's Ê_i). A point inside the
  detour regions of two nested bars moves back two sectors.

Sectors are connected but not always simply connected: while a bar's ray crosses its buffer
disk on the clockwise side of the hole, the hole sits inside the sector behind that bar.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poricov.mapper.circles import CircleDomain

TWO_PI = 2.0 * np.pi

# Phases may overshoot a full turn by this much (rounding in mod 2π) before they count as out
# of ring order.
RING_ORDER_TOL = 1e-9


class NMaxExceededError(ValueError):
    """The scenario has more agents than the partition can take (eq. Nlimit or buffer overlap).

    n_agents : the number asked for.
    n_max    : the bound that was violated (float; may be fractional).
    binding  : which term binds ("geometric", "iss" or "buffer overlap").
    """

    def __init__(self, message: str, *, n_agents: int, n_max: float, binding: str) -> None:
        super().__init__(message)
        self.n_agents = int(n_agents)
        self.n_max = float(n_max)
        self.binding = str(binding)


@dataclass(frozen=True)
class Detour:
    """One buffer-arc detour of a bar around a hole.

    hole    : index of the hole in the CircleDomain.
    rank    : ρ ≥ 1, the bar's rank among the hole's candidate bars (clockwise-most is 1).
    radius  : buffer radius r̂_k(1 + ρβ).
    entry   : (2,) point where the arc leaves the ray (nearer to c).
    exit    : (2,) point where the arc rejoins the ray.
    t_entry : distance of entry from c along the ray.
    t_exit  : distance of exit from c along the ray.
    sweep   : arc angle about the hole centre (radians, traversed clockwise about ô_k, which
              is the counter-clockwise side of the ray).
    """

    hole: int
    rank: int
    radius: float
    entry: np.ndarray
    exit: np.ndarray
    t_entry: float
    t_exit: float
    sweep: float


@dataclass(frozen=True)
class Bar:
    """Partition bar Γ_i: index, phase ψ_i, start point (c or the boundary of the hole that
    contains c), end point on the unit circle, and its detours ordered along the ray."""

    index: int
    phase: float
    start: np.ndarray
    end: np.ndarray
    detours: tuple[Detour, ...]


def unwrap_ring(psi: np.ndarray) -> np.ndarray:
    """Phases in ring order → unwrapped ψ̃ (N,): ψ̃_0 = ψ_0 mod 2π, non-decreasing,
    ψ̃_{N−1} ≤ ψ̃_0 + 2π; ψ̃_i ≡ ψ_i (mod 2π).

    Gaps are read mod 2π, so any representation (in [0, 2π) with one wrap, or already
    unwrapped) is accepted; phases whose gaps add up to more than a turn are not in ring order
    and raise ValueError, as do non-finite phases.
    """
    p = np.asarray(psi, dtype=float)
    if p.ndim != 1:
        p = p.reshape(-1)
    n = p.size
    if n == 0:
        raise ValueError("unwrap_ring needs at least one phase.")
    out = np.empty(n)
    out[0] = p[0] % TWO_PI
    total = 0.0
    if n > 1:
        diff = np.diff(p)
        gaps = np.mod(diff, TWO_PI)
        # a difference of a whole turn (e.g. ψ̃_{i+1} = ψ̃_i + 2π from a previous unwrap, or a
        # bar a hair clockwise of its predecessor) is a full gap, not an empty one
        full = (gaps == 0.0) & (diff > 0.0)
        if full.any():
            gaps[full] = TWO_PI
        np.cumsum(gaps, out=out[1:])
        total = float(out[-1])
        out[1:] += out[0]
    # NaN/inf fail these comparisons too.
    if not (total <= TWO_PI + RING_ORDER_TOL and out[0] <= TWO_PI):
        if not np.all(np.isfinite(p)):
            raise ValueError(f"Partition phases must be finite, got {p}.")
        raise ValueError(
            "Partition phases are not in ring order: going counter-clockwise from ψ_0 through "
            f"ψ_1, …, ψ_{n - 1} takes {total / TWO_PI:.3f} turns (must be ≤ 1). "
            "Index agents by ring order.")
    return out


def ring_gaps(psi: np.ndarray) -> np.ndarray:
    """(N,) angular gaps ψ_{i+1} − ψ_i of the ring (the last one closes through 2π); sum 2π."""
    pt = unwrap_ring(psi)
    g = np.empty_like(pt)
    g[:-1] = np.diff(pt)
    g[-1] = pt[0] + TWO_PI - pt[-1]
    return g


class PartitionGeometry:
    """Geometry of Algorithm 1 for one (domain, β, c, maximal number of bars).

    Precomputes each hole's view from c (distance, direction, half-angles of the buffer
    circles of every rank) and validates the scenario: the outermost buffer disks
    r̂_k(1 + n_bars β) must lie inside the unit disk and be pairwise disjoint (else
    NMaxExceededError), and c must not sit in a buffer ring. Any number of bars up to n_bars
    may then be partitioned (fewer after failures).
    """

    def __init__(self, domain: CircleDomain, beta: float, n_bars: int,
                 c: tuple[float, float] | np.ndarray = (0.0, 0.0)) -> None:
        beta = float(beta)
        n_bars = int(n_bars)
        if not (np.isfinite(beta) and beta > 0):
            raise ValueError(f"The sequence factor β must be positive and finite, got {beta}.")
        if n_bars < 1:
            raise ValueError(f"A partition needs at least one bar, got n_bars = {n_bars}.")
        cc = np.asarray(c, dtype=float).reshape(2)
        if not (np.all(np.isfinite(cc)) and cc @ cc < 1.0):
            raise ValueError(f"The virtual centre c must lie inside the unit disk, got {cc}.")
        self.domain = domain
        self.beta = beta
        self.n_bars = n_bars
        self.c = cc
        centers, radii = domain.centers, domain.radii
        dist = np.linalg.norm(centers - cc, axis=1)
        inner = np.nonzero(dist < radii)[0]
        self.inner_hole: int | None = int(inner[0]) if inner.size else None
        outer_r = radii * (1.0 + n_bars * beta)
        in_ring = np.nonzero((dist >= radii) & (dist <= outer_r))[0]
        if in_ring.size:
            k = int(in_ring[0])
            raise ValueError(
                f"The virtual centre c = {cc} lies in the buffer ring of hole {k} (distance "
                f"{dist[k]:.4g} from its centre, ring {radii[k]:.4g}…{outer_r[k]:.4g}); move c or "
                "reduce β so that c is outside every buffer circle.")
        self._validate_buffers(outer_r)
        det = np.array([k for k in range(domain.n_holes) if k != self.inner_hole], dtype=int)
        self.detour_holes = det
        self.centers = centers[det]
        self.radii = radii[det]
        self.dist = dist[det]
        rel = self.centers - cc
        self.phi = np.arctan2(rel[:, 1], rel[:, 0])
        ranks = np.arange(1, n_bars + 1, dtype=float)
        # rank_radii[k, ρ−1] = r̂_k(1 + ρβ); alpha = half-angle of that circle seen from c.
        self.rank_radii = self.radii[:, None] * (1.0 + beta * ranks[None, :])
        self.alpha = np.arcsin(self.rank_radii / self.dist[:, None])
        self.alpha_hole = np.arcsin(self.radii / self.dist)
        self._phi_minus_pi = (self.phi - np.pi)[:, None]
        self._alpha_flat = self.alpha.reshape(-1)
        self._row0 = (np.arange(det.size) * n_bars)[:, None]
        self._cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}

    def _validate_buffers(self, outer_r: np.ndarray) -> None:
        d = self.domain
        k_in = self.inner_hole
        # The hole containing c never detours, so only its own disk must stay clear.
        reach = outer_r.copy()
        if k_in is not None:
            reach[k_in] = d.radii[k_in]
        n = self.n_bars
        for k in range(d.n_holes):
            gap = 1.0 - np.linalg.norm(d.centers[k]) - reach[k]
            if gap <= 0:
                raise NMaxExceededError(
                    f"With N = {n} bars and β = {self.beta:g} the buffer circle of hole {k} "
                    f"(radius r̂_k(1 + Nβ) = {reach[k]:.4g}) leaves the unit disk; use fewer agents or "
                    "a smaller β.", n_agents=n, n_max=_max_n_for_gap(d, k, None, self.beta, k_in),
                    binding="buffer overlap")
            for l in range(k + 1, d.n_holes):
                gap = np.linalg.norm(d.centers[k] - d.centers[l]) - reach[k] - reach[l]
                if gap <= 0:
                    raise NMaxExceededError(
                        f"With N = {n} bars and β = {self.beta:g} the buffer circles of holes {k} and "
                        f"{l} overlap (radii {reach[k]:.4g}, {reach[l]:.4g}); use fewer agents or a "
                        "smaller β.", n_agents=n, n_max=_max_n_for_gap(d, k, l, self.beta, k_in),
                        binding="buffer overlap")

    # -- the detour rule, vectorised over holes and bars ----------------------------------
    def detour_plan(self, psi_unwrapped: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Ranks and detours of every bar at every detour-capable hole.

        psi_unwrapped : (N,) output of `unwrap_ring`, N ≤ n_bars.
        Returns rank (K, N) int (0-based ρ − 1 where bar j is a candidate of hole k, else 0),
        detour (K, N) bool (bar j goes around hole self.detour_holes[k]) and
        delta (K, N) float (ψ_j − φ_k wrapped to [−π, π), φ_k the hole's direction from c).
        This is the hot path of `sector_workloads`: few, small array operations.
        """
        pt = psi_unwrapped
        n = pt.size
        if n > self.n_bars:
            raise ValueError(f"{n} phases given but the geometry was built for at most {self.n_bars} bars.")
        ar, alpha_hat = self._per_n(n)
        # x = ψ̃_j − φ_k + π; q = its number of turns. Bar j's lift nearest the hole has angle
        # φ_k + delta and lifted ring index j − n q: these indices are n consecutive integers in
        # counter-clockwise order (ties in phase keep ring order, also across the 2π wrap), so
        # index − min is the position counted from the antipode of the hole.
        x = pt - self._phi_minus_pi
        q = np.floor(x * (1.0 / TWO_PI))
        delta = x - (q * TWO_PI + np.pi)
        lifted = ar - n * q
        pos = lifted - lifted.min(axis=1, keepdims=True)
        absd = np.abs(delta)
        cand = absd <= alpha_hat
        before = np.count_nonzero(delta < -alpha_hat, axis=1)
        rank = np.where(cand, pos.astype(np.int64) - before[:, None], 0)
        alpha_r = self._alpha_flat[self._row0 + rank]
        detour = cand & (absd < alpha_r)
        return rank, detour, delta

    def _per_n(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        cached = self._cache.get(n)
        if cached is None:
            cached = (np.arange(n, dtype=float), self.alpha[:, n - 1:n].copy())
            self._cache[n] = cached
        return cached

    # -- explicit geometry (plots, tests) -----------------------------------------------------
    def _ray_ends(self, u: np.ndarray) -> tuple[float, float]:
        c = self.c
        cu = float(c @ u)
        t1 = -cu + np.sqrt(cu * cu - float(c @ c) + 1.0)
        t0 = 0.0
        if self.inner_hole is not None:
            o = self.domain.centers[self.inner_hole]
            r = self.domain.radii[self.inner_hole]
            b = float((o - c) @ u)
            t0 = b + np.sqrt(max(b * b - float((o - c) @ (o - c)) + r * r, 0.0))
        return t0, t1

    def bars(self, psi: np.ndarray) -> list[Bar]:
        """The bars Γ_i with their detours (structured description)."""
        pt = unwrap_ring(psi)
        rank, detour, _ = self.detour_plan(pt)
        c = self.c
        out = []
        for j, ang in enumerate(pt):
            u = np.array([np.cos(ang), np.sin(ang)])
            t0, t1 = self._ray_ends(u)
            dets = []
            left = np.array([-u[1], u[0]])
            for kk in np.nonzero(detour[:, j])[0]:
                o = self.centers[kk]
                rad = float(self.rank_radii[kk, rank[kk, j]])
                b = float((o - c) @ u)
                e = float((o - c) @ left)  # > 0: the hole centre is on the ray's ccw side
                s = np.sqrt(max(rad * rad - e * e, 0.0))
                t_in, t_out = b - s, b + s
                # the arc on the ray's ccw side is the major arc iff the centre is on that
                # side; written this way a grazing ray gets 2π (whole circle) or 0, matching
                # the membership rule, instead of an ill-conditioned difference of angles
                sweep = float(np.pi + 2.0 * np.arcsin(np.clip(e / rad, -1.0, 1.0)))
                dets.append(Detour(hole=int(self.detour_holes[kk]), rank=int(rank[kk, j]) + 1,
                                   radius=rad, entry=c + t_in * u, exit=c + t_out * u,
                                   t_entry=float(t_in), t_exit=float(t_out), sweep=sweep))
            dets.sort(key=lambda d: d.t_entry)
            out.append(Bar(index=j, phase=float(ang), start=c + t0 * u, end=c + t1 * u,
                           detours=tuple(dets)))
        return out

    def polylines(self, psi: np.ndarray, arc_points: int = 32) -> list[np.ndarray]:
        """(m_i, 2) polyline of each bar; each arc is sampled with arc_points points."""
        arc_points = max(int(arc_points), 2)
        lines = []
        for bar in self.bars(psi):
            pts = [bar.start[None, :]]
            for d in bar.detours:
                o = self.domain.centers[d.hole]
                a_in = np.arctan2(*(d.entry - o)[::-1])
                a = a_in - d.sweep * np.linspace(0.0, 1.0, arc_points)
                arc = o + d.radius * np.column_stack([np.cos(a), np.sin(a)])
                arc[0], arc[-1] = d.entry, d.exit
                pts.append(arc)
            pts.append(bar.end[None, :])
            lines.append(np.vstack(pts))
        return lines

    def sector_of(self, points: np.ndarray, psi: np.ndarray) -> np.ndarray:
        """(q,) sector index in 0…N−1 of each (q, 2) point; −1 for points outside Ξ."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        pt = unwrap_ring(psi)
        n = pt.size
        rel = p - self.c
        theta = np.arctan2(rel[:, 1], rel[:, 0])
        th = pt[0] + np.mod(theta - pt[0], TWO_PI)
        nominal = np.searchsorted(pt, th, side="right")  # 1 … N
        back = np.zeros(p.shape[0], dtype=np.int64)
        rank, detour, _ = self.detour_plan(pt)
        for kk in np.nonzero(detour.any(axis=1))[0]:
            # only points inside the hole's outermost buffer ring can be in a detour region
            o = self.centers[kk]
            d2 = np.einsum("ij,ij->i", p - o, p - o)
            near = np.nonzero((d2 < self.rank_radii[kk, -1] ** 2) & (d2 > self.radii[kk] ** 2))[0]
            d2n, reln = d2[near], rel[near]
            for j in np.nonzero(detour[kk])[0]:
                rad = self.rank_radii[kk, rank[kk, j]]
                ux, uy = np.cos(pt[j]), np.sin(pt[j])
                back[near] += (d2n < rad * rad) & (ux * reln[:, 1] - uy * reln[:, 0] > 0.0)
        s = np.mod(nominal - 1 - back, n)
        s[~self.domain.contains(p)] = -1
        return s


def _max_n_for_gap(domain: CircleDomain, k: int, l: int | None, beta: float,
                   k_in: int | None) -> float:
    """Largest (fractional) N for which the buffers of hole k and l (or the outer circle when
    l is None) stay clear."""
    r_k = 0.0 if k == k_in else domain.radii[k]
    if l is None:
        room = 1.0 - np.linalg.norm(domain.centers[k]) - domain.radii[k]
        return room / (r_k * beta) if r_k > 0 else np.inf
    r_l = 0.0 if l == k_in else domain.radii[l]
    room = np.linalg.norm(domain.centers[k] - domain.centers[l]) - domain.radii[k] - domain.radii[l]
    return room / ((r_k + r_l) * beta)


def partition_bars(psi: np.ndarray, domain: CircleDomain, beta: float,
                   c: tuple[float, float] | np.ndarray = (0.0, 0.0),
                   arc_points: int = 32) -> list[np.ndarray]:
    """Algorithm 1: polylines (m_i, 2) of the bars Γ_i for phases psi (N,) in ring order."""
    psi = np.asarray(psi, dtype=float).reshape(-1)
    return PartitionGeometry(domain, beta, psi.size, c).polylines(psi, arc_points)


def bar_detours(psi: np.ndarray, domain: CircleDomain, beta: float,
                c: tuple[float, float] | np.ndarray = (0.0, 0.0)) -> list[Bar]:
    """Algorithm 1, structured: each bar's start, end and detours (hole, rank, radius, entry,
    exit)."""
    psi = np.asarray(psi, dtype=float).reshape(-1)
    return PartitionGeometry(domain, beta, psi.size, c).bars(psi)


def sector_of(points: np.ndarray, psi: np.ndarray, domain: CircleDomain, beta: float,
              c: tuple[float, float] | np.ndarray = (0.0, 0.0)) -> np.ndarray:
    """Sector membership (0…N−1, −1 outside Ξ) of (q, 2) points for phases psi (N,)."""
    psi = np.asarray(psi, dtype=float).reshape(-1)
    return PartitionGeometry(domain, beta, psi.size, c).sector_of(points, psi)
