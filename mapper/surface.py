"""The project's own poriferous surface S: a curved height-field sheet with k holes of clearly
different sizes (one of them not star-shaped), meshed with near-equilateral triangles.

The planar mesher behind it (`mesh_planar_domain`) also builds the known-answer meshes.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from scipy.optimize import linprog, minimize
from scipy.spatial import Delaunay, cKDTree

from .quality import signed_areas

# A curve is a periodic map t ∈ [0, 1) ↦ (len(t), 2) points, counter-clockwise.
Curve = Callable[[np.ndarray], np.ndarray]

# Lattice points closer than LATTICE_CLEARANCE·h to a boundary curve are dropped: nearer ones
# make slivers against the boundary samples (spacing h), the gap left behind is relaxed away.
LATTICE_CLEARANCE = 0.5
# Relaxation of the band of lattice points within BAND·h of a boundary (the deep lattice is
# equilateral already): ROUNDS re-triangulations, each followed by SWEEPS steps of RELAX × the
# spring force (springs of rest length SPRING_REST·h that only push); a step that would come
# nearer than SMOOTHING_CLEARANCE·h to a boundary is not taken.
BAND = 3.0
SMOOTHING_ROUNDS = 4
SMOOTHING_SWEEPS = 8
SMOOTHING_RELAX = 0.35
SPRING_REST = 1.2
SMOOTHING_CLEARANCE = 0.3
# Gaps between holes, and between a hole and the outer boundary, measured between
# circumscribed circles, are at least HOLE_GAP × (largest hole circumradius).
HOLE_GAP = 1.5
# Every hole boundary gets at least this many samples; a request too coarse for that is refused.
MIN_HOLE_SAMPLES = 8
# Thickness and mouth of the C-shaped hole must span at least this many mesh spacings.
MIN_C_SPANS = 1.2
# The lattice spacing is adjusted until the vertex count is within COUNT_RTOL of the request.
COUNT_RTOL = 0.02

_SQRT3_2 = np.sqrt(3.0) / 2.0


# --------------------------------------------------------------------------------------------
# boundary curves


@dataclass(frozen=True)
class RadialCurve:
    """Star-shaped closed curve c + ρ(θ) e^{iθ}, ρ(θ) = scale·(1 + Σ a_k cos(kθ + φ_k)).

    center : (2,) float; scale : float; modes : ((k, a_k, φ_k), ...); ccw in t.
    """

    center: tuple[float, float]
    scale: float
    modes: tuple[tuple[int, float, float], ...] = ()

    def radius(self, theta: np.ndarray) -> np.ndarray:
        rho = np.ones_like(theta)
        for k, a, phi in self.modes:
            rho = rho + a * np.cos(k * theta + phi)
        return self.scale * rho

    def __call__(self, t: np.ndarray) -> np.ndarray:
        theta = 2.0 * np.pi * np.asarray(t, dtype=float)
        rho = self.radius(theta)
        return np.column_stack([self.center[0] + rho * np.cos(theta),
                                self.center[1] + rho * np.sin(theta)])


@dataclass(frozen=True)
class CCurve:
    """Boundary of a C-shaped hole: the arc of radius `rho` about `center` over axis ± `half_span`,
    thickened by `half_width` and closed by round caps. Its kernel is empty when half_span > π/2
    (the inner arc then has tangents facing opposite ways). ccw in t, arc-length parametrised.
    """

    center: tuple[float, float]
    rho: float
    half_width: float
    half_span: float
    axis: float = 0.0

    def __post_init__(self) -> None:
        if not (0 < self.half_width < self.rho and 0 < self.half_span < np.pi):
            raise ValueError("CCurve needs 0 < half_width < rho and 0 < half_span < π.")
        w, a = self.half_width, self.half_span
        ro, ri = self.rho + w, self.rho - w
        gap = 2 * self.rho * np.sin(np.pi - a) - 2 * w if a > np.pi / 2 else np.inf
        if gap <= 0:
            raise ValueError("CCurve caps overlap: widen the mouth (smaller half_span) or thin the C.")
        lengths = np.array([2 * a * ro, np.pi * w, 2 * a * ri, np.pi * w])
        object.__setattr__(self, "_breaks", np.concatenate([[0.0], np.cumsum(lengths) / lengths.sum()]))

    @property
    def outer_radius(self) -> float:
        return self.rho + self.half_width

    @property
    def mouth(self) -> float:
        """Width of the opening between the two caps."""
        return 2 * self.rho * np.sin(np.pi - self.half_span) - 2 * self.half_width

    def __call__(self, t: np.ndarray) -> np.ndarray:
        t = np.mod(np.asarray(t, dtype=float), 1.0)
        b = self._breaks
        a, w, rho = self.half_span, self.half_width, self.rho
        piece = np.clip(np.searchsorted(b, t, side="right") - 1, 0, 3)
        u = (t - b[piece]) / (b[piece + 1] - b[piece])
        cx = np.empty_like(t)
        cy = np.empty_like(t)
        rad = np.empty_like(t)
        ang = np.empty_like(t)
        # 0: outer arc −a → a about the centre; 2: inner arc a → −a (clockwise)
        for k, (r, a0, a1) in ((0, (rho + w, -a, a)), (2, (rho - w, a, -a))):
            m = piece == k
            cx[m], cy[m], rad[m], ang[m] = 0.0, 0.0, r, a0 + (a1 - a0) * u[m]
        # 1: cap at +a, 3: cap at −a; each a half turn about the end of the centre arc
        for k, (e, a0) in ((1, (a, a)), (3, (-a, np.pi - a))):
            m = piece == k
            cx[m], cy[m], rad[m], ang[m] = rho * np.cos(e), rho * np.sin(e), w, a0 + np.pi * u[m]
        ca, sa = np.cos(self.axis), np.sin(self.axis)
        lx, ly = cx + rad * np.cos(ang), cy + rad * np.sin(ang)
        return np.column_stack([self.center[0] + ca * lx - sa * ly, self.center[1] + sa * lx + ca * ly])


def _polygon_area(p: np.ndarray) -> float:
    x, y = p[:, 0], p[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _dense(curve: Curve, n: int) -> np.ndarray:
    return curve(np.arange(n) / n)


def _curve_length(curve: Curve, n: int = 4096) -> float:
    p = _dense(curve, n)
    return float(np.sum(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1)))


def _arclength_samples(curve: Curve, count: int, phase: float = 0.0) -> np.ndarray:
    """`count` points of the curve equally spaced in arc length (points exactly on the curve)."""
    m = max(4096, 32 * count)
    t = np.arange(m + 1) / m
    p = curve(t)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    targets = s[-1] * ((np.arange(count) + phase) / count)
    return curve(np.interp(targets, s, t))


# --------------------------------------------------------------------------------------------
# the planar mesher


class _BoundaryDistance:
    """Signed distance to the union of boundary curves, positive inside the domain.

    Exact (to the dense sampling) within FAR·h of a curve; farther points get ±inf, their side
    read from a raster whose cell centres were classified by even-odd scanlines. (A k-d tree
    asked for the nearest of many points on a circle from near its centre visits them all, so
    far points must not be asked.)
    """

    FAR = 6.0  # > BAND + 1.5: the relaxed band and its fixed frame get true distances

    def __init__(self, curves: Sequence[Curve], inward: Sequence[float], h: float):
        pts, nrm = [], []
        for curve, sign in zip(curves, inward):
            n = max(256, int(np.ceil(10 * _curve_length(curve) / h)))
            p = _dense(curve, n)
            tan = np.roll(p, -1, axis=0) - np.roll(p, 1, axis=0)
            tan /= np.linalg.norm(tan, axis=1, keepdims=True)
            pts.append(p)
            nrm.append(sign * np.column_stack([-tan[:, 1], tan[:, 0]]))
        self.h = h
        self.points = np.vstack(pts)
        self.normals = np.vstack(nrm)
        self.tree = cKDTree(self.points)
        self._raster(pts)

    def _raster(self, polylines: list[np.ndarray]) -> None:
        c = self.h  # cell diagonal √2·h < FAR·h: a far point shares its cell centre's side
        lo = self.points.min(axis=0) - 2 * c
        nx, ny = (np.ceil((self.points.max(axis=0) + 2 * c - lo) / c).astype(int))
        a = np.vstack(polylines)
        b = np.vstack([np.roll(p, -1, axis=0) for p in polylines])
        ymin, ymax = np.minimum(a[:, 1], b[:, 1]), np.maximum(a[:, 1], b[:, 1])
        # rows j whose centre y_j = lo_y + (j + ½)c lies in [ymin, ymax): each crossing once
        j0 = np.ceil((ymin - lo[1]) / c - 0.5).astype(np.int64)
        j1 = np.ceil((ymax - lo[1]) / c - 0.5).astype(np.int64)
        cnt = np.maximum(j1 - j0, 0)
        seg = np.repeat(np.arange(a.shape[0]), cnt)
        rows = j0[seg] + (np.arange(seg.shape[0]) - np.repeat(np.cumsum(cnt) - cnt, cnt))
        yj = lo[1] + (rows + 0.5) * c
        xc = a[seg, 0] + (yj - a[seg, 1]) * (b[seg, 0] - a[seg, 0]) / (b[seg, 1] - a[seg, 1])
        width = nx * c + 1.0
        keys = np.sort(rows * width + (xc - lo[0]))
        jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
        left = np.searchsorted(keys, jj * width + (ii + 0.5) * c) - np.searchsorted(keys, jj * width)
        self._lo, self._shape, self._inside = lo, (ny, nx), (left % 2 == 1)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, dtype=float).reshape(-1, 2)
        d, i = self.tree.query(q, distance_upper_bound=self.FAR * self.h)
        out = np.empty(q.shape[0])
        near = np.isfinite(d)
        side = np.einsum("ij,ij->i", q[near] - self.points[i[near]], self.normals[i[near]])
        out[near] = np.where(side >= 0, d[near], -d[near])
        far = ~near
        cell = np.floor((q[far] - self._lo) / self.h).astype(np.int64)
        ok = (cell >= 0).all(axis=1) & (cell[:, 0] < self._shape[1]) & (cell[:, 1] < self._shape[0])
        inside = np.zeros(cell.shape[0], dtype=bool)
        inside[ok] = self._inside[cell[ok, 1], cell[ok, 0]]
        out[far] = np.where(inside, np.inf, -np.inf)
        return out


class _Segments:
    """The boundary segments (consecutive samples of each curve) and their diametral circles.

    A segment whose diametral circle holds no other point (a Gabriel edge) is an edge of every
    Delaunay triangulation, so keeping lattice points out of these circles recovers the boundary.
    """

    def __init__(self, bnd: np.ndarray, loops: list[np.ndarray]):
        self.ends = np.vstack([np.column_stack([lp, np.roll(lp, -1)]) for lp in loops])
        a, b = bnd[self.ends[:, 0]], bnd[self.ends[:, 1]]
        self.mid = 0.5 * (a + b)
        self.rad = 0.5 * np.linalg.norm(a - b, axis=1)
        self.tree = cKDTree(self.mid)
        # boundary samples must not encroach on each other's segments either
        d, j = self.tree.query(bnd, k=min(4, self.mid.shape[0]))
        me = np.arange(bnd.shape[0])[:, None]
        own = (self.ends[j, 0] == me) | (self.ends[j, 1] == me)
        if np.any((d < self.rad[j]) & ~own):
            raise RuntimeError("mesh_planar_domain: boundary curves come too close for this mesh "
                               "spacing (a sample encroaches on another curve's segment).")

    def encroached(self, q: np.ndarray) -> np.ndarray:
        """(q,) bool: which points lie in some segment's diametral circle."""
        d, j = self.tree.query(q, k=min(4, self.mid.shape[0]))
        return np.any(d < self.rad[j] * (1 + 1e-9), axis=1)


def _hex_lattice(lo: np.ndarray, hi: np.ndarray, h: float, offset: np.ndarray):
    """Hexagonal lattice with spacing h covering [lo, hi]: points (q, 2) and their (row, col)."""
    dy = _SQRT3_2 * h
    j0 = int(np.floor((lo[1] - offset[1]) / dy)) - 1
    i0 = int(np.floor((lo[0] - offset[0]) / h)) - 2
    ny = int(np.ceil((hi[1] - offset[1]) / dy)) + 2 - j0
    nx = int(np.ceil((hi[0] - offset[0]) / h)) + 2 - i0
    jj, ii = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    # Row parity from the absolute row number, so that (row, col) ↦ point is one fixed lattice.
    x = offset[0] + (i0 + ii + 0.5 * ((j0 + jj) % 2)) * h
    y = offset[1] + (j0 + jj) * dy
    rc = np.column_stack([jj.ravel(), ii.ravel()])
    return np.column_stack([x.ravel(), y.ravel()]), rc, (j0 % 2, ny, nx)


@dataclass
class _PointSet:
    bnd: np.ndarray  # (nb, 2) boundary samples, curve after curve
    loops: list[np.ndarray]  # index arrays into bnd, outer first
    segs: _Segments
    lattice: np.ndarray  # (nl, 2) lattice points kept
    rc: np.ndarray  # (nl, 2) their (row, col) in the lattice grid
    grid: tuple[int, int, int]  # (parity of row 0, rows, cols)


def _point_set(curves, h, offset, sdist) -> _PointSet:
    """Boundary samples (spacing ≈ h, ≥ MIN_HOLE_SAMPLES per curve) and the hex lattice points
    well inside the domain and off every segment's diametral circle."""
    bnd, loops, start = [], [], 0
    for curve in curves:
        n = max(MIN_HOLE_SAMPLES, int(round(_curve_length(curve) / h)))
        bnd.append(_arclength_samples(curve, n))
        loops.append(np.arange(start, start + n))
        start += n
    bnd = np.vstack(bnd)
    segs = _Segments(bnd, loops)
    lattice, rc, grid = _hex_lattice(bnd.min(axis=0), bnd.max(axis=0), h, offset)
    sd = sdist(lattice)
    keep = sd > LATTICE_CLEARANCE * h
    near = keep & (sd < 2 * h)  # only these can lie in a diametral circle (radius ≈ h/2)
    keep[near] = ~segs.encroached(lattice[near])
    return _PointSet(bnd, loops, segs, lattice[keep], rc[keep], grid)


def _unique_edges(faces: np.ndarray) -> np.ndarray:
    e = np.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    e = e[np.lexsort((e[:, 1], e[:, 0]))]
    return e[np.concatenate([[True], np.any(e[1:] != e[:-1], axis=1)])]


def _relax(p: np.ndarray, mov: slice, sdist, segs: _Segments, h: float) -> np.ndarray:
    """Distmesh-style relaxation of the points p[mov]; every other point stays put.

    Every Delaunay edge shorter than SPRING_REST·h pushes its ends apart. A step that would come
    nearer than SMOOTHING_CLEARANCE·h to a boundary, or into a segment's diametral circle, is
    not taken (so the boundary stays recoverable).
    """
    p = p.copy()
    for _ in range(SMOOTHING_ROUNDS):
        e = _unique_edges(Delaunay(p).simplices)
        for _ in range(SMOOTHING_SWEEPS):
            d = p[e[:, 1]] - p[e[:, 0]]
            length = np.linalg.norm(d, axis=1)
            f = d * (np.maximum(SPRING_REST * h - length, 0.0) / length)[:, None]
            force = np.zeros_like(p)
            np.add.at(force, e[:, 1], f)
            np.add.at(force, e[:, 0], -f)
            step = SMOOTHING_RELAX * force[mov]
            # at most h per sweep: sdist's far-point test stays valid along the way
            norm = np.linalg.norm(step, axis=1, keepdims=True)
            new = p[mov] + step * np.minimum(1.0, h / np.maximum(norm, 1e-300))
            ok = (sdist(new) > SMOOTHING_CLEARANCE * h) & ~segs.encroached(new)
            p[mov][ok] = new[ok]
    return p


def _lattice_triangles(rc: np.ndarray, grid: tuple[int, int, int], index: np.ndarray) -> np.ndarray:
    """Triangles (t, 3) of the hex lattice among the points with (row, col) `rc`, numbered
    `index`, keeping those whose three corners are all present."""
    parity, ny, nx = grid
    table = np.full((ny + 1, nx + 1), -1, dtype=np.int64)
    table[rc[:, 0], rc[:, 1]] = index
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    a, b = table[j, i], table[j, i + 1]
    c, d = table[j + 1, i], table[j + 1, i + 1]  # row j+1 is shifted by +h/2 when row j is even
    even = ((j + parity) % 2 == 0)
    t1 = np.where(even[..., None], np.stack([a, b, c], -1), np.stack([a, b, d], -1))
    t2 = np.where(even[..., None], np.stack([b, d, c], -1), np.stack([a, d, c], -1))
    t = np.vstack([t1.reshape(-1, 3), t2.reshape(-1, 3)])
    return t[np.all(t >= 0, axis=1)]


def circumcircles(p: np.ndarray, tri: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centres (m, 2) and radii (m,) of the circumcircles of triangles `tri` of points `p`."""
    a, b, c = p[tri[:, 0]], p[tri[:, 1]], p[tri[:, 2]]
    ba, ca = b - a, c - a
    det = 2.0 * (ba[:, 0] * ca[:, 1] - ba[:, 1] * ca[:, 0])
    bb, cc = np.einsum("ij,ij->i", ba, ba), np.einsum("ij,ij->i", ca, ca)
    ux = (ca[:, 1] * bb - ba[:, 1] * cc) / det
    uy = (ba[:, 0] * cc - ca[:, 0] * bb) / det
    return a + np.column_stack([ux, uy]), np.hypot(ux, uy)


def _all_empty(p: np.ndarray, tri: np.ndarray, tree: cKDTree) -> bool:
    """Whether no point lies strictly inside any triangle's circumcircle (Delaunay triangles)."""
    center, radius = circumcircles(p, tri)
    d, j = tree.query(center, k=4)
    inside = d < radius[:, None] * (1 - 1e-9)
    return not np.any(inside & ~np.any(j[:, :, None] == tri[:, None, :], axis=2))


def _domain_faces(points: np.ndarray, tri: np.ndarray, n_bnd: int, segs: _Segments, sdist) -> np.ndarray:
    """The triangles inside the domain, after checking every boundary segment is an edge."""
    n = points.shape[0]
    edges = _unique_edges(tri)
    keys = edges[:, 0] * n + edges[:, 1]  # sorted, since edges are lexsorted
    s = np.sort(segs.ends, axis=1)
    want = s[:, 0] * n + s[:, 1]
    at = np.minimum(np.searchsorted(keys, want), keys.shape[0] - 1)
    if not np.all(keys[at] == want):
        raise RuntimeError(f"mesh_planar_domain: {int(np.sum(keys[at] != want))} boundary "
                           "segments are not mesh edges.")
    # A triangle with a lattice vertex cannot straddle a recovered boundary; the rest (all three
    # vertices on boundaries) are classified by their centroid.
    all_bnd = np.all(tri < n_bnd, axis=1)
    inside = np.ones(tri.shape[0], dtype=bool)
    if all_bnd.any():
        inside[all_bnd] = sdist(points[tri[all_bnd]].mean(axis=1)) > 0
    return tri[inside]


def _triangulate(ps: _PointSet, sdist, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Points (boundary first) and the Delaunay triangles of the domain, band relaxed.

    Only the band within BAND·h of a boundary is relaxed and re-triangulated; the deep lattice
    keeps its own equilateral triangles. The union is checked to be Delaunay (empty circles)
    and to cover the domain; if not, one global Delaunay is used instead.
    """
    n_bnd = ps.bnd.shape[0]
    sd = sdist(ps.lattice)
    band = np.flatnonzero(sd < BAND * h)
    frame = np.flatnonzero((sd >= BAND * h) & (sd < (BAND + 1.5) * h))
    fixed = np.flatnonzero(sd >= BAND * h)
    sub = np.vstack([ps.bnd, ps.lattice[band], ps.lattice[frame]])
    sub = _relax(sub, slice(n_bnd, n_bnd + band.shape[0]), sdist, ps.segs, h)
    lattice = ps.lattice.copy()
    lattice[band] = sub[n_bnd:n_bnd + band.shape[0]]
    points = np.vstack([ps.bnd, lattice])
    # numbering: sub index → point index
    sub_to_pt = np.concatenate([np.arange(n_bnd), n_bnd + band, n_bnd + frame])
    tri_sub = Delaunay(sub).simplices
    free = np.zeros(sub.shape[0], dtype=bool)
    free[:n_bnd + band.shape[0]] = True
    tri_band = sub_to_pt[tri_sub[free[tri_sub].any(axis=1)]]
    tri_deep = _lattice_triangles(ps.rc[fixed], ps.grid, n_bnd + fixed)
    tri = np.vstack([tri_band, tri_deep]).astype(np.int64)
    tree = cKDTree(points)
    faces = _domain_faces(points, tri, n_bnd, ps.segs, sdist)
    covered = np.sum(np.abs(signed_areas(points, faces)))
    area = sum(abs(_polygon_area(ps.bnd[lp])) * (1 if k == 0 else -1) for k, lp in enumerate(ps.loops))
    if abs(covered - area) > 1e-9 * area or not _all_empty(points, tri, tree):
        tri = Delaunay(points).simplices.astype(np.int64)  # rare fallback
        faces = _domain_faces(points, tri, n_bnd, ps.segs, sdist)
    return points, faces


def _orient_ccw(points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    faces = faces.copy()
    flip = signed_areas(points, faces) < 0
    faces[flip] = faces[flip][:, [0, 2, 1]]
    return faces


def mesh_planar_domain(outer: Curve, holes: Sequence[Curve], vertices: int,
                       seed: int = 0) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Near-uniform triangulation of the planar region inside `outer` and outside every hole.

    outer, holes : closed ccw curves t ∈ [0, 1) ↦ (len(t), 2) points; holes disjoint, inside outer.
    vertices     : target vertex count (met to within a few per cent).
    seed         : shifts the lattice (deterministically).
    Returns P (n, 2) float64, F (m, 3) int64 ccw, and the boundary loops (outer first) as index
    arrays into P; boundary vertices are points of the curves, ordered along them (ccw), and
    come first in P.
    """
    if vertices < 3 * (len(holes) + 1) * MIN_HOLE_SAMPLES:
        raise ValueError(f"mesh_planar_domain: {vertices} vertices cannot resolve {len(holes)} holes.")
    curves = [outer, *holes]
    area = abs(_polygon_area(_dense(outer, 4096))) - sum(
        abs(_polygon_area(_dense(c, 4096))) for c in holes)
    offset = np.random.default_rng(seed).uniform(0.0, 1.0, size=2)
    # n(h) ≈ area / (√3/2 h²): a few steps on n ∝ h⁻² hit the target.
    h = np.sqrt(area / (_SQRT3_2 * vertices))
    sdist = _BoundaryDistance(curves, [1.0] + [-1.0] * len(holes), h)
    for _ in range(8):
        ps = _point_set(curves, h, offset * h, sdist)
        n = ps.bnd.shape[0] + ps.lattice.shape[0]
        if abs(n - vertices) <= COUNT_RTOL * vertices:
            break
        h *= (n / vertices) ** 0.5
    points, faces = _triangulate(ps, sdist, h)
    # Lattice points no kept face uses cannot occur (each sits inside the domain), but check.
    used = np.zeros(points.shape[0], dtype=bool)
    used[faces.ravel()] = True
    if not used.all():
        raise RuntimeError(f"mesh_planar_domain: {int(np.sum(~used))} vertices are in no face.")
    return points, _orient_ccw(points, faces).astype(np.int64), ps.loops


# --------------------------------------------------------------------------------------------
# the poriferous surface


def surface_height(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Height z = h(x, y) of the sheet: three bumps and a dimple (Gaussians), slope below 0.8."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    bumps = ((0.26, 0.35, 0.30, 0.16), (-0.20, -0.40, -0.10, 0.13), (0.15, 0.05, -0.55, 0.09),
             (0.09, -0.35, 0.65, 0.10))
    z = np.zeros(np.broadcast(x, y).shape)
    for amp, cx, cy, s in bumps:
        z += amp * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / s)
    return z


@dataclass(frozen=True)
class _Layout:
    outer: RadialCurve
    holes: tuple[Curve, ...]
    centers: np.ndarray  # (k, 2)
    circumradii: np.ndarray  # (k,)


def _relative_sizes(k: int) -> np.ndarray:
    # Geometric from 1 down to 1/2: consecutive sizes differ by ≥ 10 % up to k = 7.
    return np.array([1.0]) if k == 1 else 0.5 ** (np.arange(k) / (k - 1))


def _place_centers(outer: RadialCurve, sizes: np.ndarray, start: np.ndarray) -> np.ndarray:
    """Hole centres that maximise (softly) the common scale λ of the gap constraints."""
    k = sizes.shape[0]
    smax = sizes.max()
    iu = np.triu_indices(k, 1)
    pair_need = (sizes[:, None] + sizes[None, :] + HOLE_GAP * smax)[iu]
    wall_need = sizes + HOLE_GAP * smax

    def soft_neg_min(x: np.ndarray) -> float:
        p = x.reshape(k, 2)
        r = np.hypot(p[:, 0], p[:, 1])
        ratios = [(outer.radius(np.arctan2(p[:, 1], p[:, 0])) - r) / wall_need]
        if k > 1:
            ratios.append(np.linalg.norm(p[:, None] - p[None, :], axis=2)[iu] / pair_need)
        g = np.concatenate(ratios)
        beta = 80.0
        gmin = g.min()
        return float(-gmin + np.log(np.sum(np.exp(-beta * (g - gmin)))) / beta)

    res = minimize(soft_neg_min, start.ravel(), method="L-BFGS-B", options=dict(maxiter=500))
    return res.x.reshape(k, 2)


def _layout(holes: int, seed: int) -> _Layout:
    if not isinstance(holes, (int, np.integer)) or holes < 1:
        raise ValueError(f"generate_surface needs holes ≥ 1 (an integer), got {holes!r}.")
    rng = np.random.default_rng([seed, holes])
    jit = lambda s, size=None: s * rng.standard_normal(size)  # noqa: E731 — small seeded jitter
    outer = RadialCurve((0.0, 0.0), 1.0, ((2, 0.07, 0.6 + jit(0.15)), (3, 0.045, 2.1 + jit(0.15)),
                                          (5, 0.018, 4.0 + jit(0.15))))
    sizes = _relative_sizes(holes)
    # Start from a sunflower spiral so that the largest hole starts innermost, then spread out.
    j = np.arange(holes)
    rad = 0.62 * np.sqrt((j + 0.5) / holes) if holes > 1 else np.zeros(1)
    ang = 0.9 + j * np.pi * (3 - np.sqrt(5)) + jit(0.05)
    start = np.column_stack([rad * np.cos(ang), rad * np.sin(ang)]) + jit(0.01, (holes, 2))
    centers = _place_centers(outer, sizes, start) + jit(0.012, (holes, 2))
    # Exact scale from the true distances to the (dense) outer curve, with a 10 % margin.
    outer_pts = _dense(outer, 8192)
    wall = cKDTree(outer_pts).query(centers)[0]
    smax = sizes.max()
    lam = np.min(wall / (sizes + HOLE_GAP * smax))
    if holes > 1:
        d = np.linalg.norm(centers[:, None] - centers[None, :], axis=2)
        iu = np.triu_indices(holes, 1)
        lam = min(lam, np.min(d[iu] / (sizes[:, None] + sizes[None, :] + HOLE_GAP * smax)[iu]))
    radii = 0.9 * lam * sizes
    curves: list[Curve] = []
    for i, (c, r) in enumerate(zip(centers, radii)):
        c = (float(c[0]), float(c[1]))
        if i == 0 and holes >= 3:
            # The largest hole is a C (kernel empty): outer radius r, mouth ≈ thickness ≈ 0.55 r.
            curves.append(CCurve(c, 0.72 * r, 0.28 * r, np.deg2rad(130.0), axis=1.3 + jit(0.2)))
        else:
            modes = ((2, 0.13 + jit(0.015), rng.uniform(0, 2 * np.pi)),
                     (3, 0.06 + jit(0.01), rng.uniform(0, 2 * np.pi)))
            probe = RadialCurve(c, 1.0, modes)
            peak = float(probe.radius(np.linspace(0, 2 * np.pi, 4096)).max())
            curves.append(RadialCurve(c, r / peak, modes))  # circumradius r
    return _Layout(outer, tuple(curves), centers, radii)


def surface_outline(holes: int = 4, seed: int = 0, samples: int = 512) -> np.ndarray:
    """(samples, 2) ccw polygon of the outer boundary of the surface's planar domain."""
    return _dense(_layout(holes, seed).outer, samples)


def surface_holes(holes: int = 4, seed: int = 0, samples: int = 256) -> list[np.ndarray]:
    """The hole polygons of the surface's planar domain: `holes` arrays (samples, 2), ccw.

    Hole 0 is the largest (and, for holes ≥ 3, the one that is not star-shaped).
    """
    return [_dense(c, samples) for c in _layout(holes, seed).holes]


def _check_resolution(layout: _Layout, vertices: int) -> None:
    area = abs(_polygon_area(_dense(layout.outer, 4096))) - sum(
        abs(_polygon_area(_dense(c, 4096))) for c in layout.holes)
    h = np.sqrt(area / (_SQRT3_2 * vertices))
    need = min(_curve_length(c) for c in layout.holes) / MIN_HOLE_SAMPLES
    for c in layout.holes:
        if isinstance(c, CCurve):
            need = min(need, min(2 * c.half_width, c.mouth) / MIN_C_SPANS)
    if h > need:
        enough = int(np.ceil(area / (_SQRT3_2 * need ** 2)))
        raise ValueError(f"generate_surface: {vertices} vertices are too few to resolve "
                         f"{len(layout.holes)} holes; use at least {enough}.")


def generate_surface(holes: int = 4, vertices: int = 1850,
                     seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """The project's default poriferous surface S ⊂ R³, a curved sheet z = h(x, y) with holes.

    holes    : number of holes k ≥ 1, of clearly different sizes, their circumscribed circles
               apart from each other and from the outer boundary by ≥ 1.5 × the largest
               circumradius; for k ≥ 3 the largest is C-shaped (not star-shaped).
    vertices : target vertex count, met within ±10 % for 1,000 ≤ vertices ≤ 200,000 (within a
               few per cent in practice; 200,000 vertices took 3.3 s on a busy 2-core machine,
               so the tests stop at 20,000). Too few vertices to resolve the holes raise
               ValueError.
    seed     : varies hole placement and shape slightly; the same arguments give the same
               arrays bit for bit.
    Returns V (n, 3) float64 and F (m, 3) int64, faces counter-clockwise seen from +z.
    """
    layout = _layout(holes, seed)
    if not isinstance(vertices, (int, np.integer)) or vertices < 1:
        raise ValueError(f"generate_surface needs a positive integer vertex count, got {vertices!r}.")
    _check_resolution(layout, int(vertices))
    p, f, _ = mesh_planar_domain(layout.outer, layout.holes, int(vertices), seed=seed)
    v = np.column_stack([p, surface_height(p[:, 0], p[:, 1])])
    return np.ascontiguousarray(v, dtype=np.float64), np.ascontiguousarray(f, dtype=np.int64)


def is_star_shaped(polygon: np.ndarray) -> bool:
    """Whether the simple polygon (b, 2) (either orientation) has a kernel with interior.

    The kernel is the intersection of the inner half-planes of the edges; linear programming
    finds the point deepest inside all of them (Chebyshev-style), star-shaped iff depth > 0.
    """
    p = np.asarray(polygon, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
        raise ValueError(f"is_star_shaped needs a (b, 2) polygon with b ≥ 3, got shape {p.shape}.")
    if np.allclose(p[0], p[-1]):
        p = p[:-1]
    if _polygon_area(p) < 0:
        p = p[::-1]
    e = np.roll(p, -1, axis=0) - p
    length = np.linalg.norm(e, axis=1)
    keep = length > 0
    p, e, length = p[keep], e[keep], length[keep]
    inner = np.column_stack([-e[:, 1], e[:, 0]]) / length[:, None]  # left of a ccw edge
    # inner·x ≥ inner·p + t  ⇔  −inner·x + t ≤ −inner·p; maximise t ≤ diameter.
    scale = float(np.ptp(p, axis=0).max())
    a_ub = np.column_stack([-inner, np.ones(p.shape[0])])
    b_ub = -np.einsum("ij,ij->i", inner, p)
    res = linprog(c=[0.0, 0.0, -1.0], A_ub=a_ub, b_ub=b_ub,
                  bounds=[(None, None), (None, None), (None, scale)], method="highs")
    if res.status != 0:
        raise RuntimeError(f"is_star_shaped: linear program failed ({res.message}).")
    return bool(-res.fun > 1e-9 * scale)


def write_surface(path: str | Path, holes: int = 4, vertices: int = 1850, seed: int = 0) -> Path:
    """Generate the surface and write it with trimesh; the format follows the file extension
    (no extension: .ply is appended). Returns the path written."""
    import trimesh  # file I/O only here, away from the numerics

    path = Path(path)
    if not path.suffix:
        path = path.with_suffix(".ply")
    v, f = generate_surface(holes=holes, vertices=vertices, seed=seed)
    trimesh.Trimesh(v, f, process=False).export(path, file_type=path.suffix[1:].lower())
    return path
