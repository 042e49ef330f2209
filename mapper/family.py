"""A generated family of hard sheets for the mapper: surface_spec(seed) says what a seed is,
family_surface(seed) builds its mesh (V, F), family(K) the first K of them.

Outer boundary square / wavy / elongated; 0–12 holes mixing wobbly blobs, crescents, rounded
slots and sharp stars; pairs of holes 0.02 apart and holes 0.02 from the outer edge; 1k–50k
vertices; some lifted to a height field so S is not planar. Sharp corners (square corners,
star notches) leave "ears" — triangles with two edges on one boundary loop — as real meshers
do. Meshed by Delaunay refinement (Ruppert's rules: split encroached boundary segments, insert
circumcentres of bad or large triangles), so boundary vertices lie on the exact curves.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import Delaunay, cKDTree

from .quality import signed_areas
from .surface import circumcircles

# Dense samples per closed curve: the "exact" boundary that segment splits sample from.
CURVE_SAMPLES = 4096
# The two deliberately tight clearances of the issue: hole–hole and hole–outer edge.
TIGHT_GAP = 0.02
# Ordinary clearance between shapes, in units of the mesh spacing h (at least this many h).
GAP_SPACINGS = 2.5
# Delaunay refinement: a triangle is bad when circumradius / shortest edge exceeds this ...
RADIUS_EDGE = 1.5
# ... or its circumradius exceeds SIZE × h; triangles with a corner at a sharp input corner and
# edges shorter than MIN_EDGE × h are left alone (Ruppert's rule would refine them forever).
SIZE = 0.75
MIN_EDGE = 0.2
ROUNDS = 12

SHAPES = ("blob", "crescent", "slot", "star")
OUTERS = ("square", "wavy", "elongated")


# --------------------------------------------------------------------------------------------
# closed curves as dense counter-clockwise polylines, with the indices of their sharp corners


@dataclass
class Curve:
    """A closed ccw polyline of CURVE_SAMPLES points; `corners` are sharp-corner indices."""

    points: np.ndarray
    corners: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    def moved(self, shift: np.ndarray) -> "Curve":
        return Curve(self.points + shift, self.corners)


def _polygon_curve(vertices: np.ndarray) -> Curve:
    """A polygon resampled by arc length, its vertices kept exactly as corners."""
    v = np.asarray(vertices, float)
    seg = np.linalg.norm(np.roll(v, -1, axis=0) - v, axis=1)
    counts = np.maximum(1, np.round(CURVE_SAMPLES * seg / seg.sum()).astype(int))
    pts, corners = [], []
    for i, n in enumerate(counts):
        corners.append(sum(len(p) for p in pts))
        t = np.arange(n)[:, None] / n
        pts.append(v[i] + t * (v[(i + 1) % len(v)] - v[i]))
    return Curve(np.vstack(pts), np.array(corners, np.int64))


def _radial_curve(center, rho) -> Curve:
    th = 2 * np.pi * np.arange(CURVE_SAMPLES) / CURVE_SAMPLES
    r = rho(th)
    return Curve(np.column_stack([center[0] + r * np.cos(th), center[1] + r * np.sin(th)]))


def _rotate(p: np.ndarray, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return p @ np.array([[c, s], [-s, c]])


def blob(rng, size: float) -> Curve:
    """A wobbly star-shaped blob of circumradius ≈ size."""
    modes = [(k, rng.uniform(0.04, 0.16) / k ** 0.5, rng.uniform(0, 2 * np.pi)) for k in range(2, 7)]
    rho = lambda th: 1 + sum(a * np.cos(k * th + p) for k, a, p in modes)  # noqa: E731
    peak = rho(np.linspace(0, 2 * np.pi, 2048)).max()
    return _radial_curve((0.0, 0.0), lambda th: size * rho(th) / peak)


def crescent(rng, size: float) -> Curve:
    """The region inside a disk of radius `size` and outside a smaller offset disk (sharp tips)."""
    R = size
    r = R * rng.uniform(0.7, 0.85)
    d = R * rng.uniform(0.35, 0.5)  # inner disk centre at (d, 0): the bite
    # the circles cross at x = (d² + R² − r²) / (2d)
    x = (d * d + R * R - r * r) / (2 * d)
    a_out = np.arccos(np.clip(x / R, -1, 1))
    a_in = np.arccos(np.clip((x - d) / r, -1, 1))
    n_out, n_in = 2 * CURVE_SAMPLES // 3, CURVE_SAMPLES - 2 * CURVE_SAMPLES // 3
    t_out = np.linspace(a_out, 2 * np.pi - a_out, n_out, endpoint=False)
    t_in = np.linspace(2 * np.pi - a_in, a_in, n_in, endpoint=False)
    p = np.vstack([np.column_stack([R * np.cos(t_out), R * np.sin(t_out)]),
                   np.column_stack([d + r * np.cos(t_in), r * np.sin(t_in)])])
    p = _rotate(p - p.mean(axis=0), rng.uniform(0, 2 * np.pi))
    return Curve(p, np.array([0, n_out], np.int64))


def slot(rng, size: float) -> Curve:
    """A rounded slot (stadium): a segment of half-length ≈ 0.7 size with round caps."""
    w = size * rng.uniform(0.18, 0.3)
    L = size - w
    n_cap = CURVE_SAMPLES // 4
    n_side = CURVE_SAMPLES // 2 - n_cap
    side = np.linspace(-L, L, n_side, endpoint=False)
    cap = np.linspace(-np.pi / 2, np.pi / 2, n_cap, endpoint=False)
    p = np.vstack([np.column_stack([side, -w + 0 * side]),
                   np.column_stack([L + w * np.cos(cap), w * np.sin(cap)]),
                   np.column_stack([-side, w + 0 * side]),
                   np.column_stack([-L - w * np.cos(cap), -w * np.sin(cap)])])
    return Curve(_rotate(p, rng.uniform(0, np.pi)))


def star(rng, size: float) -> Curve:
    """A sharp star polygon with 5–7 points, inner radius 0.45–0.6 of the outer."""
    n = int(rng.integers(5, 8))
    ratio = rng.uniform(0.45, 0.6)
    th = rng.uniform(0, 2 * np.pi) + np.pi * np.arange(2 * n) / n
    r = np.where(np.arange(2 * n) % 2 == 0, size, ratio * size)
    return _polygon_curve(np.column_stack([r * np.cos(th), r * np.sin(th)]))


def outer_curve(kind: str, rng) -> Curve:
    if kind == "square":
        return _polygon_curve(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]))
    if kind == "wavy":
        modes = [(k, rng.uniform(0.03, 0.08), rng.uniform(0, 2 * np.pi)) for k in (3, 5, 7)]
        return _radial_curve((0.0, 0.0), lambda th: 1 + sum(a * np.cos(k * th + p) for k, a, p in modes))
    if kind == "elongated":  # an ellipse of aspect 2.5–3.5 with the area of the unit disk
        asp = rng.uniform(2.5, 3.5)
        th = 2 * np.pi * np.arange(CURVE_SAMPLES) / CURVE_SAMPLES
        return Curve(np.column_stack([np.sqrt(asp) * np.cos(th), np.sin(th) / np.sqrt(asp)]))
    raise ValueError(f"unknown outer boundary {kind!r}; use one of {', '.join(OUTERS)}.")


_MAKERS = {"blob": blob, "crescent": crescent, "slot": slot, "star": star}


# --------------------------------------------------------------------------------------------
# a seed's sheet


@dataclass(frozen=True)
class SurfaceSpec:
    """What seed `seed` of the family is: outer kind, hole shapes, tight pairs, size, lift."""

    seed: int
    outer: str
    holes: tuple[str, ...]
    vertices: int
    touching: bool  # two holes TIGHT_GAP apart
    near_edge: bool  # a hole TIGHT_GAP from the outer boundary
    lifted: bool  # z = height field (else planar)

    @property
    def name(self) -> str:
        tags = "".join(t for t, on in (("T", self.touching), ("E", self.near_edge), ("3", self.lifted)) if on)
        return f"f{self.seed:03d}-{self.outer[:2]}-k{len(self.holes)}-{self.vertices // 1000}k{('-' + tags) if tags else ''}"


def surface_spec(seed: int) -> SurfaceSpec:
    """The spec of family member `seed` (≥ 0): a deterministic function of the seed.

    Seeds 0–2 are the small special cases (a disk, an annulus, two holes); after that k cycles
    through 2–12, vertex counts 1k–10k with every 10th seed 20k–50k.
    """
    if seed < 0:
        raise ValueError(f"family seeds are ≥ 0, got {seed}.")
    rng = np.random.default_rng([seed, 7919])
    outer = OUTERS[seed % 3]
    k = (0, 1, 2)[seed] if seed < 3 else 2 + (seed * 5) % 11
    holes = tuple(SHAPES[(seed + i) % 4] if i < 4 else SHAPES[int(rng.integers(4))] for i in range(k))
    if seed % 10 == 9:
        vertices = int(rng.integers(20, 51)) * 1000
    else:
        vertices = int(rng.integers(1, 11)) * 1000 if seed >= 3 else 2000
    vertices = max(vertices, 600 * (k + 1)) if k > 6 else vertices
    return SurfaceSpec(seed, outer, holes, vertices, touching=k >= 2 and seed % 2 == 1,
                       near_edge=k >= 1 and seed % 3 != 0, lifted=seed % 4 in (1, 2))


# Placement tests use every PLACEMENT_STRIDE-th dense point (spacing ≈ 0.003 on a hole).
PLACEMENT_STRIDE = 8


def _distance(a: Curve, b: Curve) -> float:
    s = PLACEMENT_STRIDE
    return float(cKDTree(b.points[::s]).query(a.points[::s])[0].min())


def _inside(poly: np.ndarray, q: np.ndarray) -> np.ndarray:
    from matplotlib.path import Path

    return Path(poly).contains_points(q)


def _inside_coarse(poly: np.ndarray, q: np.ndarray) -> np.ndarray:
    s = PLACEMENT_STRIDE
    return _inside(poly[::s], q[::s])


def _layout(spec: SurfaceSpec, h: float) -> tuple[Curve, list[Curve]]:
    """Outer curve and placed hole curves: random positions by rejection, then the tight pairs."""
    rng = np.random.default_rng([spec.seed, 104729])
    outer = outer_curve(spec.outer, rng)
    k = len(spec.holes)
    if k == 0:
        return outer, []
    area = abs(_shoelace(outer.points))
    gap = max(GAP_SPACINGS * h, 0.04)
    holes: list[Curve] = []
    size = min(0.42, np.sqrt(0.3 * area / (np.pi * k)))
    lo, hi = outer.points.min(axis=0), outer.points.max(axis=0)
    for kind in spec.holes:
        for attempt in range(4000):
            s = size * rng.uniform(0.6, 1.0) * (0.97 ** (attempt // 200))
            shape = _MAKERS[kind](rng, s)
            c = rng.uniform(lo, hi)
            cand = shape.moved(c)
            if not _inside_coarse(outer.points, cand.points).all():
                continue
            if _distance(cand, outer) < gap or any(_distance(cand, o) < gap for o in holes):
                continue
            holes.append(cand)
            break
        else:
            raise RuntimeError(f"family seed {spec.seed}: could not place hole {len(holes)} ({kind}).")
    if spec.near_edge:  # the last hole to the outer edge
        holes[-1] = _slide_to(holes[-1], outer, holes[:-1], TIGHT_GAP, outer)
    if spec.touching:  # the first hole (other than that one) that can reach another one
        for a in range(k - 1):
            for b in range(k):
                if b == a:
                    continue
                moved = _slide_to(holes[a], holes[b], [outer] + [h for i, h in enumerate(holes) if i not in (a, b)],
                                  TIGHT_GAP, outer)
                if moved is not holes[a]:
                    holes[a] = moved
                    return outer, holes
    return outer, holes


def _slide_to(mover: Curve, target: Curve, others: list[Curve], gap: float, outer: Curve) -> Curve:
    """`mover` translated toward `target` until their distance is `gap` (bisection on the
    translation), never closer than `gap` to the others."""
    c_m = mover.points.mean(axis=0)
    tgt = target.points[cKDTree(target.points).query(c_m)[1]]
    d = tgt - c_m
    lo, hi = 0.0, 1.0
    for _ in range(50):
        t = 0.5 * (lo + hi)
        cand = mover.moved(t * d)
        dist = _distance(cand, target)
        crossed = not _inside_coarse(outer.points, cand.points).all() if target is outer else \
            _inside_coarse(target.points, cand.points).any()
        if crossed or dist < gap:
            hi = t
        else:
            lo = t
    cand = mover.moved(lo * d)
    if abs(_distance(cand, target) - gap) > 0.1 * gap or any(_distance(cand, o) < gap for o in others):
        return mover
    return cand


def _shoelace(p: np.ndarray) -> float:
    return 0.5 * float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1]))


def height(x: np.ndarray, y: np.ndarray, seed: int) -> np.ndarray:
    """A smooth height field (three Gaussian bumps, slope < 1) for the lifted sheets."""
    rng = np.random.default_rng([seed, 31337])
    z = np.zeros_like(x)
    for _ in range(3):
        a, cx, cy, s = rng.uniform(-0.3, 0.3), *rng.uniform(-0.8, 0.8, 2), rng.uniform(0.15, 0.4)
        z += a * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / s)
    return z


# --------------------------------------------------------------------------------------------
# the mesher


class _Boundary:
    """Boundary samples as (curve, dense index) pairs; segments between consecutive samples."""

    def __init__(self, curves: list[Curve], h: float):
        self.curves = curves
        self.samples: list[np.ndarray] = []  # per curve: sorted dense indices in use
        for c in curves:
            n = max(8, int(np.ceil(_length(c.points) / h)))
            idx = np.unique(np.concatenate([np.linspace(0, CURVE_SAMPLES, n, endpoint=False).astype(int), c.corners]))
            self.samples.append(idx)

    def points(self) -> tuple[np.ndarray, list[np.ndarray]]:
        pts, loops, off = [], [], 0
        for c, idx in zip(self.curves, self.samples):
            pts.append(c.points[idx])
            loops.append(np.arange(off, off + idx.size))
            off += idx.size
        return np.vstack(pts), loops

    def split(self, curve: int, i: int) -> bool:
        """Split segment i (sample i → i+1) of a curve at its dense midpoint; False if too short."""
        idx = self.samples[curve]
        a, b = int(idx[i]), int(idx[(i + 1) % idx.size]) + (CURVE_SAMPLES if i + 1 == idx.size else 0)
        if b - a < 2:
            return False
        self.samples[curve] = np.sort(np.append(idx, ((a + b) // 2) % CURVE_SAMPLES))
        return True


def _length(p: np.ndarray) -> float:
    return float(np.linalg.norm(np.roll(p, -1, axis=0) - p, axis=1).sum())


def _segments(loops: list[np.ndarray]) -> np.ndarray:
    return np.vstack([np.column_stack([lp, np.roll(lp, -1)]) for lp in loops])


def _encroached(P: np.ndarray, seg: np.ndarray, tree: cKDTree) -> np.ndarray:
    """Segments whose diametral circle holds a point other than their ends."""
    mid = 0.5 * (P[seg[:, 0]] + P[seg[:, 1]])
    rad = 0.5 * np.linalg.norm(P[seg[:, 0]] - P[seg[:, 1]], axis=1)
    hits = tree.query_ball_point(mid, rad * (1 - 1e-9))
    return np.array([any(j != a and j != b for j in hs) for hs, (a, b) in zip(hits, seg)], bool)


def mesh_domain(outer: Curve, holes: list[Curve], h: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate the region inside `outer` and outside `holes` with spacing ≈ h.

    Returns P (n, 2), F (m, 3) ccw. Boundary vertices are points of the dense curves.
    """
    curves = [outer, *holes]
    bnd = _Boundary(curves, h)
    corner_pts = np.vstack([c.points[c.corners] for c in curves if c.corners.size] or [np.zeros((0, 2))])
    lattice = _lattice(outer, holes, h)
    interior = lattice
    for _ in range(ROUNDS):
        B, loops = bnd.points()
        seg = _segments(loops)
        P = np.vstack([B, interior])
        tree = cKDTree(P)
        enc = np.flatnonzero(_encroached(P, seg, tree))
        if enc.size:
            # interior points inside a diametral circle go, the segment is split
            _split_segments(bnd, loops, enc)
            interior = _drop_encroaching(interior, *bnd.points(), h)
            continue
        tri = Delaunay(P).simplices
        inside = _classify(P, tri, seg, B.shape[0], curves)
        if inside is None:  # a segment is missing from the triangulation: split all, retry
            _split_segments(bnd, loops, np.arange(seg.shape[0]))
            interior = _drop_encroaching(interior, *bnd.points(), h)
            continue
        T = tri[inside]
        cc, rr = circumcircles(P, T)
        e = np.linalg.norm(P[T] - P[np.roll(T, -1, axis=1)], axis=2)
        shortest = e.min(axis=1)
        bad = (rr / shortest > RADIUS_EDGE) | (rr > SIZE * h)
        if corner_pts.shape[0]:
            near_corner = cKDTree(corner_pts).query(P[T].reshape(-1, 2))[0].reshape(-1, 3).min(axis=1) < 1e-12
            bad &= ~(near_corner & (shortest < MIN_EDGE * h * 2))
        bad &= shortest > MIN_EDGE * h
        if not bad.any():
            return P, T
        cand = cc[bad]
        order = np.argsort(-rr[bad])
        cand = cand[order]
        # circumcentres that encroach a segment split it instead
        mid = 0.5 * (P[seg[:, 0]] + P[seg[:, 1]])
        rad = 0.5 * np.linalg.norm(P[seg[:, 0]] - P[seg[:, 1]], axis=1)
        d, j = cKDTree(mid).query(cand, k=min(6, mid.shape[0]))
        hit = d < rad[j] * 1.05
        enc_seg = np.unique(j[hit])
        ok = ~hit.any(axis=1)
        cand = cand[ok]
        if cand.shape[0]:
            # a circumcentre outside the domain splits the boundary segment nearest to it
            where = _locate(P, tri, inside, cand)
            if not where.all():
                enc_seg = np.union1d(enc_seg, cKDTree(mid).query(cand[~where])[1])
            cand = _thin(cand[where], 0.25 * h, P)
        n_before = sum(s.size for s in bnd.samples)
        if enc_seg.size:
            _split_segments(bnd, loops, enc_seg)
        if cand.shape[0] == 0 and sum(s.size for s in bnd.samples) == n_before:
            return P, T  # nothing left that the rules may refine
        interior = np.vstack([interior, cand]) if cand.shape[0] else interior
        interior = _drop_encroaching(interior, *bnd.points(), h)
    B, loops = bnd.points()
    P = np.vstack([B, interior])
    tri = Delaunay(P).simplices
    inside = _classify(P, tri, _segments(loops), B.shape[0], curves)
    if inside is None:
        raise RuntimeError("mesh_domain: the boundary was not recovered; use more vertices.")
    return P, tri[inside]


def _locate(P, tri, inside, q):
    from matplotlib.tri import Triangulation

    t = Triangulation(P[:, 0], P[:, 1], tri)
    f = t.get_trifinder()(q[:, 0], q[:, 1])
    return (f >= 0) & inside[np.maximum(f, 0)]


def _thin(cand: np.ndarray, r: float, P: np.ndarray) -> np.ndarray:
    """Drop candidates closer than r to an existing point or to an earlier candidate."""
    if cand.shape[0] == 0:
        return cand
    d, _ = cKDTree(P).query(cand)
    cand = cand[d > r]
    keep = np.ones(cand.shape[0], bool)
    t = cKDTree(cand)
    for i, j in sorted(t.query_pairs(r)):
        if keep[i] and keep[j]:
            keep[j] = False
    return cand[keep]


def _split_segments(bnd: _Boundary, loops, which) -> None:
    sizes = [len(l) for l in loops]
    starts = np.cumsum([0] + sizes)
    per_curve: dict[int, list[int]] = {}
    for s in np.asarray(which):
        c = int(np.searchsorted(starts, s, side="right") - 1)
        per_curve.setdefault(c, []).append(int(s - starts[c]))
    for c, segs in per_curve.items():
        for i in sorted(segs, reverse=True):  # higher indices first: lower ones stay valid
            bnd.split(c, i)


def _drop_encroaching(interior: np.ndarray, B: np.ndarray, loops, h: float) -> np.ndarray:
    if interior.shape[0] == 0:
        return interior
    seg = _segments(loops)
    mid = 0.5 * (B[seg[:, 0]] + B[seg[:, 1]])
    rad = 0.5 * np.linalg.norm(B[seg[:, 0]] - B[seg[:, 1]], axis=1)
    d, j = cKDTree(mid).query(interior, k=min(6, mid.shape[0]))
    return interior[~np.any(d < rad[j] * 1.05, axis=1)]


def _lattice(outer: Curve, holes: list[Curve], h: float) -> np.ndarray:
    lo, hi = outer.points.min(axis=0), outer.points.max(axis=0)
    dy = np.sqrt(3) / 2 * h
    ys = np.arange(lo[1] + dy / 2, hi[1], dy)
    pts = np.vstack([np.column_stack([np.arange(lo[0] + (0.5 * h if j % 2 else 0.0), hi[0], h), np.full(
        len(np.arange(lo[0] + (0.5 * h if j % 2 else 0.0), hi[0], h)), y)]) for j, y in enumerate(ys)])
    keep = _inside(outer.points, pts)
    for c in holes:
        keep &= ~_inside(c.points, pts)
    pts = pts[keep]
    dense = np.vstack([c.points for c in [outer, *holes]])
    d, _ = cKDTree(dense).query(pts)
    return pts[d > 0.6 * h]


def _classify(P, tri, seg, n_bnd, curves) -> np.ndarray | None:
    """(t,) bool inside-the-domain per Delaunay triangle, by flood fill across non-segment edges;
    None if some boundary segment is not an edge of the triangulation."""
    n = P.shape[0]
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    key = e[:, 0] * n + e[:, 1]
    s = np.sort(seg, axis=1)
    skey = s[:, 0] * n + s[:, 1]
    if not np.isin(skey, key).all():
        return None
    t = tri.shape[0]
    face = np.tile(np.arange(t), 3)
    order = np.argsort(key, kind="stable")
    ks, fs = key[order], face[order]
    same = ks[1:] == ks[:-1]
    a, b = fs[:-1][same], fs[1:][same]
    blocked = np.isin(ks[:-1][same], skey)
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = coo_matrix((np.ones(int((~blocked).sum())), (a[~blocked], b[~blocked])), shape=(t, t))
    _, comp = connected_components(g, directed=False)
    cen = P[tri].mean(axis=1)
    inside_comp = np.zeros(comp.max() + 1, bool)
    first = np.unique(comp, return_index=True)[1]
    rep = cen[first]
    ok = _inside(curves[0].points, rep)
    for c in curves[1:]:
        ok &= ~_inside(c.points, rep)
    inside_comp[comp[first]] = ok
    return inside_comp[comp]




def family_surface(seed: int) -> tuple[np.ndarray, np.ndarray, SurfaceSpec]:
    """(V (n, 3) float64, F (m, 3) int64, spec) of family member `seed`; deterministic."""
    spec = surface_spec(seed)
    # area of the domain ≈ outer area minus holes; n ≈ area / (√3/2 h²) + boundary samples
    rng_outer = outer_curve(spec.outer, np.random.default_rng([spec.seed, 104729]))
    area = abs(_shoelace(rng_outer.points)) * (1 - 0.25 * (len(spec.holes) > 0))
    h = np.sqrt(area / (np.sqrt(3) / 2 * spec.vertices))
    outer, holes = _layout(spec, h)
    # the true domain area and the boundary samples (≈ length / h) fix h for the vertex count
    area = abs(_shoelace(outer.points)) - sum(abs(_shoelace(c.points)) for c in holes)
    length = sum(_length(c.points) for c in [outer, *holes])
    # n = area / (√3/2 h²) + length / h, solved for 1/h
    a, b = area / (np.sqrt(3) / 2), length
    h = 2 * a / (-b + np.sqrt(b * b + 4 * a * spec.vertices))
    P, F = mesh_domain(outer, holes, h)
    used = np.unique(F)
    remap = np.full(P.shape[0], -1)
    remap[used] = np.arange(used.size)
    P, F = P[used], remap[F]
    F = np.where((signed_areas(P, F) < 0)[:, None], F[:, [0, 2, 1]], F)
    z = height(P[:, 0], P[:, 1], seed) if spec.lifted else np.zeros(P.shape[0])
    return np.column_stack([P, z]).astype(np.float64), F.astype(np.int64), spec


def family(count: int, start: int = 0):
    """Yield (V, F, spec) for seeds start … start + count − 1."""
    for seed in range(start, start + count):
        yield family_surface(seed)
