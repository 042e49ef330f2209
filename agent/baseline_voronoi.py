"""The paper's Fig. 9 baseline: Lloyd coverage on S with *Euclidean* Voronoi cells in R³.

It ignores the holes, which is the point: it exhibits cells spanning holes, cells split in
pieces, and centroids off the surface or over a hole, and reports its cost next to ours.

Discretisation. Every face f carries its quadrature moments (6-point rule): mass M_f = ∫_f ρ dA,
first moment ∫_f ρ q dA and the ρ-weighted face centroid g_f = ∫_f ρ q dA / M_f (the plain
centroid when ρ is constant on f). A face belongs to the generator nearest to g_f in R³; a
cell's centroid is Σ_f M_f g_f / Σ_f M_f; the new generator is the closest point of S to it.
With this choice both Lloyd half-steps minimise the same quantity, since
∫_f |p − q|² ρ dA = M_f |p − g_f|² + const(f), so the cost J = Σ_i ∫_{cell i} |p_i − q|² ρ dA
(evaluated with the same quadrature) never increases.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from poricov.agent.density import SurfaceDensity, face_quadrature

MainCost = Callable[[np.ndarray, np.ndarray], float]
"""main_cost(labels (m,) int, generators (N, 3)) -> the main method's cost J of that assignment."""

OFF_SURFACE_REL = 0.5
"""A centroid farther than OFF_SURFACE_REL × mean edge length from S is 'off the surface'."""

ON_RIM_REL = 1e-9
"""Distances equal within ON_RIM_REL × mean edge length count as equal (projection onto a rim)."""


# --------------------------------------------------------------------------------------------
# Geometry


def closest_points_on_mesh(V: np.ndarray, F: np.ndarray, points: np.ndarray, chunk: int = 250_000
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact closest points of a triangle mesh to query points (brute force over all faces).

    V : (n, 3) float, F : (m, 3) int, points : (q, 3). Returns (closest (q, 3), distance (q,),
    face (q,)). Per point–triangle pair it uses the Voronoi-region test of Ericson, Real-Time
    Collision Detection §5.1.5, vectorised; `chunk` bounds the number of pairs held at once.
    """
    V = np.asanyarray(V, dtype=float)
    F = np.asanyarray(F, dtype=np.int64)
    P = np.asanyarray(points, dtype=float).reshape(-1, 3)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    out = np.empty((P.shape[0], 3))
    dist = np.empty(P.shape[0])
    face = np.empty(P.shape[0], dtype=np.int64)
    step = max(1, chunk // max(1, F.shape[0]))
    for s in range(0, P.shape[0], step):
        q = P[s:s + step]
        x = _closest_on_triangles(q[:, None, :], a[None], b[None], c[None])  # (s, m, 3)
        d2 = np.einsum("smk,smk->sm", x - q[:, None, :], x - q[:, None, :])
        j = np.argmin(d2, axis=1)
        rows = np.arange(q.shape[0])
        out[s:s + step] = x[rows, j]
        dist[s:s + step] = np.sqrt(d2[rows, j])
        face[s:s + step] = j
    return out, dist, face


def _closest_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("...k,...k->...", ab, ap)
    d2 = np.einsum("...k,...k->...", ac, ap)
    bp = p - b
    d3 = np.einsum("...k,...k->...", ab, bp)
    d4 = np.einsum("...k,...k->...", ac, bp)
    cp = p - c
    d5 = np.einsum("...k,...k->...", ab, cp)
    d6 = np.einsum("...k,...k->...", ac, cp)
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    with np.errstate(divide="ignore", invalid="ignore"):
        v_ab = d1 / (d1 - d3)
        w_ac = d2 / (d2 - d6)
        w_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        denom = 1.0 / (va + vb + vc)
        v_in, w_in = vb * denom, vc * denom
    # barycentric weights on (b, c); the weight of a is 1 − v − w. Regions in Ericson's order.
    region_a = (d1 <= 0) & (d2 <= 0)
    region_b = (d3 >= 0) & (d4 <= d3)
    region_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    region_c = (d6 >= 0) & (d5 <= d6)
    region_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    region_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    conds = [region_a, region_b, region_ab, region_c, region_ac, region_bc]
    v = np.select(conds, [0.0, 1.0, v_ab, 0.0, 0.0, 1.0 - w_bc], default=v_in)
    w = np.select(conds, [0.0, 0.0, 0.0, 1.0, w_ac, w_bc], default=w_in)
    return a + v[..., None] * ab + w[..., None] * ac


def _point_segment_distance(p: np.ndarray, s0: np.ndarray, s1: np.ndarray) -> np.ndarray:
    """(q,) distance from each of the (q, 3) points to the nearest of the (e, 3)→(e, 3) segments."""
    d = s1 - s0
    dd = np.maximum(np.einsum("ek,ek->e", d, d), np.finfo(float).tiny)
    t = np.clip(np.einsum("qek,ek->qe", p[:, None, :] - s0[None], d) / dd, 0.0, 1.0)
    x = s0[None] + t[..., None] * d[None]
    return np.sqrt(np.min(np.einsum("qek,qek->qe", x - p[:, None, :], x - p[:, None, :]), axis=1))


def sample_surface_points(V: np.ndarray, F: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """n area-uniform random points on the mesh, reproducible from `seed`: (n, 3)."""
    V = np.asanyarray(V, dtype=float)
    F = np.asanyarray(F, dtype=np.int64)
    rng = np.random.default_rng(seed)
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
    f = rng.choice(F.shape[0], size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u[flip], v[flip] = 1 - u[flip], 1 - v[flip]
    a, b, c = V[F[f, 0]], V[F[f, 1]], V[F[f, 2]]
    return a + u[:, None] * (b - a) + v[:, None] * (c - a)


# --------------------------------------------------------------------------------------------
# Results


@dataclass(frozen=True, eq=False)
class VoronoiIteration:
    """One Lloyd iteration: the cells of `generators` and what is wrong with them.

    cost      : J = Σ_i ∫_{cell i} |p_i − q|² ρ dA_S (Euclidean R³) of these cells and generators.
    main_cost : the main method's cost of the same assignment, if a `main_cost` callable was given.
    The four tuples hold cell (generator) indices, 0-based, sorted.
    """

    iteration: int
    generators: np.ndarray
    cost: float
    main_cost: float | None
    disconnected_cells: tuple[int, ...]
    cells_with_hole: tuple[int, ...]
    centroids_off_surface: tuple[int, ...]
    centroids_in_hole: tuple[int, ...]


@dataclass(frozen=True, eq=False)
class VoronoiBaselineResult:
    """The Lloyd run and its final partition.

    generators   : (N, 3) final generators (on S).
    labels       : (m,) cell of every face.
    centroids    : (N, 3) Euclidean ρ-centroids of the final cells (generally off S).
    centroid_distance : (N,) distance of each centroid from S.
    hole_cell    : per hole, the cell that contains it whole, or −1.
    converged    : the assignment stopped changing (then generators are a Lloyd fixed point).
    iterations   : Lloyd updates performed; history has iterations + 1 records (0 = the start).
    """

    generators: np.ndarray
    labels: np.ndarray
    centroids: np.ndarray
    centroid_distance: np.ndarray
    cost: float
    main_cost: float | None
    disconnected_cells: tuple[int, ...]
    cells_with_hole: tuple[int, ...]
    hole_cell: tuple[int, ...]
    centroids_off_surface: tuple[int, ...]
    centroids_in_hole: tuple[int, ...]
    converged: bool
    iterations: int
    history: tuple[VoronoiIteration, ...]


@dataclass(frozen=True, eq=False)
class CellDiagnostics:
    """What the baseline gets wrong for one assignment (see EuclideanVoronoiBaseline.diagnose)."""

    centroids: np.ndarray
    projections: np.ndarray
    centroid_distance: np.ndarray
    disconnected_cells: tuple[int, ...]
    cells_with_hole: tuple[int, ...]
    hole_cell: tuple[int, ...]
    centroids_off_surface: tuple[int, ...]
    centroids_in_hole: tuple[int, ...]


# --------------------------------------------------------------------------------------------
# The baseline


class EuclideanVoronoiBaseline:
    """Euclidean-Voronoi Lloyd on a surface mesh with holes; the per-mesh work is done once here.

    V : (n, 3) float, F : (m, 3) int, holes : the hole boundary loops (vertex index arrays; for a
    SurfaceMesh, `mesh.holes`), rho : per-vertex values (n,) or a callable on (q, 3) points.

    Rules, precisely:
    - disconnected cell: its faces form more than one edge-connected component.
    - cell with a hole: every boundary edge of some hole loop belongs to a face of the cell, i.e.
      the cell rims the whole hole, so it wraps around it and is not simply connected.
    - centroid off the surface: farther than `off_surface_tol` (default OFF_SURFACE_REL × mean
      edge length) from S.
    - centroid in a hole: it is not on S, and its closest point of S lies on a hole's boundary
      (the distance to the hole rim equals the distance to S within ON_RIM_REL × mean edge):
      it projects into the hole, and Lloyd parks the generator on the obstacle's edge.
    """

    def __init__(self, V: np.ndarray, F: np.ndarray, holes: Sequence[np.ndarray], rho: SurfaceDensity,
                 off_surface_tol: float | None = None):
        V = np.asanyarray(V, dtype=float)
        F = np.asanyarray(F, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or F.ndim != 2 or F.shape[1] != 3:
            raise ValueError(f"need V (n, 3) and F (m, 3), got {V.shape} and {F.shape}.")
        self.V, self.F = V, F
        pts, vals, wa = face_quadrature(V, F, rho, rule=6)
        self._qpts, self._qw = pts, vals * wa  # (m, 6, 3), (m, 6): ρ-weighted quadrature
        self.face_mass = self._qw.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            g = np.einsum("mk,mkd->md", self._qw, pts) / self.face_mass[:, None]
        self.face_points = np.where(self.face_mass[:, None] > 0, g, pts.mean(axis=1))
        """(m, 3) ρ-weighted face centroids: the points that are assigned to generators."""

        edges = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        self.mean_edge = float(np.mean(np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1)))
        self.off_surface_tol = OFF_SURFACE_REL * self.mean_edge if off_surface_tol is None else float(off_surface_tol)
        key = edges[:, 0] * V.shape[0] + edges[:, 1]
        order = np.argsort(key, kind="stable")
        ks = key[order]
        same = np.flatnonzero(ks[1:] == ks[:-1])
        fi = order // 3
        self._face_pairs = np.column_stack([fi[same], fi[same + 1]])  # faces sharing an edge
        uniq, counts = np.unique(key, return_counts=True)
        on_boundary = np.isin(key, uniq[counts == 1])
        edge_face = dict(zip(key[on_boundary].tolist(), (np.flatnonzero(on_boundary) // 3).tolist()))
        self.holes = tuple(np.asarray(h, dtype=np.int64).reshape(-1) for h in holes)
        self._hole_faces = []
        self._rims = []
        for k, loop in enumerate(self.holes):
            if loop.size < 3:
                raise ValueError(f"hole {k} has {loop.size} vertices; a boundary loop needs at least 3.")
            a, b = loop, np.roll(loop, -1)
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            keys = (lo * V.shape[0] + hi).tolist()
            missing = [kk for kk in keys if kk not in edge_face]
            if missing:
                e = missing[0]
                raise ValueError(
                    f"hole {k}: edge ({e // V.shape[0]}, {e % V.shape[0]}) of its loop is not a boundary edge of the mesh."
                )
            self._hole_faces.append(np.array([edge_face[kk] for kk in keys], dtype=np.int64))
            self._rims.append((V[a], V[b]))

    @classmethod
    def from_mesh(cls, mesh, rho: SurfaceDensity, off_surface_tol: float | None = None) -> "EuclideanVoronoiBaseline":
        """Build from a poricov.mapper.mesh.SurfaceMesh (its loops[1:] are the holes)."""
        return cls(mesh.vertices, mesh.faces, mesh.holes, rho, off_surface_tol)

    # -- the two Lloyd half-steps --------------------------------------------------------------

    def assign(self, generators: np.ndarray) -> np.ndarray:
        """(m,) index of the generator nearest (R³) to each face point; ties go to the lower index."""
        p = np.asarray(generators, dtype=float).reshape(-1, 3)
        d2 = np.sum((self.face_points[:, None, :] - p[None, :, :]) ** 2, axis=2)
        return np.argmin(d2, axis=1)

    def cost(self, labels: np.ndarray, generators: np.ndarray) -> float:
        """J = Σ_i ∫_{cell i} |p_i − q|² ρ dA_S, Euclidean in R³, by the 6-point rule per face."""
        p = np.asarray(generators, dtype=float).reshape(-1, 3)[np.asarray(labels)]
        diff = self._qpts - p[:, None, :]
        return float(np.sum(self._qw * np.einsum("mkd,mkd->mk", diff, diff)))

    def cell_masses(self, labels: np.ndarray, n_cells: int) -> np.ndarray:
        """(N,) workload ∫_{cell i} ρ dA_S of each cell."""
        return np.bincount(np.asarray(labels), weights=self.face_mass, minlength=n_cells)

    def centroids(self, labels: np.ndarray, generators: np.ndarray) -> np.ndarray:
        """(N, 3) ρ-weighted Euclidean centroids of the cells; an empty cell keeps its generator."""
        p = np.asarray(generators, dtype=float).reshape(-1, 3)
        labels = np.asarray(labels)
        mass = self.cell_masses(labels, p.shape[0])
        first = np.stack(
            [np.bincount(labels, weights=self.face_mass * self.face_points[:, d], minlength=p.shape[0]) for d in range(3)],
            axis=1,
        )
        out = p.copy()
        ok = mass > 0
        out[ok] = first[ok] / mass[ok, None]
        return out

    # -- what goes wrong ------------------------------------------------------------------------

    def disconnected_cells(self, labels: np.ndarray) -> tuple[int, ...]:
        """Cells whose faces form more than one edge-connected component."""
        labels = np.asarray(labels)
        m = labels.size
        keep = labels[self._face_pairs[:, 0]] == labels[self._face_pairs[:, 1]]
        pr = self._face_pairs[keep]
        g = sp.csr_array((np.ones(pr.shape[0]), (pr[:, 0], pr[:, 1])), shape=(m, m))
        _, comp = connected_components(g, directed=False)
        pieces = np.unique(np.column_stack([labels, comp]), axis=0)
        cells, count = np.unique(pieces[:, 0], return_counts=True)
        return tuple(int(c) for c in cells[count > 1])

    def hole_cells(self, labels: np.ndarray) -> tuple[int, ...]:
        """Per hole, the cell owning every face on its rim (the cell contains the hole), else −1."""
        labels = np.asarray(labels)
        out = []
        for faces in self._hole_faces:
            owners = np.unique(labels[faces])
            out.append(int(owners[0]) if owners.size == 1 else -1)
        return tuple(out)

    def diagnose(self, labels: np.ndarray, generators: np.ndarray) -> CellDiagnostics:
        """Centroids, their projections onto S, and the four failure lists for one assignment."""
        c = self.centroids(labels, generators)
        proj, dist, _ = closest_points_on_mesh(self.V, self.F, c)
        eps = ON_RIM_REL * self.mean_edge
        if self._rims:
            rim = np.min(np.stack([_point_segment_distance(c, s0, s1) for s0, s1 in self._rims], axis=1), axis=1)
            in_hole = (dist > eps) & (rim <= dist + eps)
        else:
            in_hole = np.zeros(c.shape[0], dtype=bool)
        hole_cell = self.hole_cells(labels)
        return CellDiagnostics(
            centroids=c,
            projections=proj,
            centroid_distance=dist,
            disconnected_cells=self.disconnected_cells(labels),
            cells_with_hole=tuple(sorted({h for h in hole_cell if h >= 0})),
            hole_cell=hole_cell,
            centroids_off_surface=tuple(int(i) for i in np.flatnonzero(dist > self.off_surface_tol)),
            centroids_in_hole=tuple(int(i) for i in np.flatnonzero(in_hole)),
        )

    # -- Lloyd ----------------------------------------------------------------------------------

    def run(self, generators: np.ndarray, max_iter: int = 200, main_cost: MainCost | None = None
            ) -> VoronoiBaselineResult:
        """Lloyd from `generators` (N, 3), first projected onto S, until the cells stop changing.

        Record k holds the cells of generators p_k, their cost J(cells_k, p_k), and diagnostics
        of those cells' centroids; p_{k+1} is the projection of those centroids onto S. J is
        non-increasing over the records.
        """
        if int(max_iter) != max_iter or max_iter < 0:
            raise ValueError(f"max_iter must be an integer >= 0, got {max_iter!r}.")
        p = np.asarray(generators, dtype=float).reshape(-1, 3)
        if p.shape[0] < 1 or not np.all(np.isfinite(p)):
            raise ValueError(f"need at least one finite generator, got shape {p.shape}.")
        p, _, _ = closest_points_on_mesh(self.V, self.F, p)
        history: list[VoronoiIteration] = []
        prev = None
        converged = False
        k = 0
        while True:
            labels = self.assign(p)
            diag = self.diagnose(labels, p)
            cost = self.cost(labels, p)
            main = None if main_cost is None else float(main_cost(labels, p.copy()))
            history.append(
                VoronoiIteration(
                    iteration=k,
                    generators=p.copy(),
                    cost=cost,
                    main_cost=main,
                    disconnected_cells=diag.disconnected_cells,
                    cells_with_hole=diag.cells_with_hole,
                    centroids_off_surface=diag.centroids_off_surface,
                    centroids_in_hole=diag.centroids_in_hole,
                )
            )
            if prev is not None and np.array_equal(labels, prev):
                converged = True
                break
            if k >= max_iter:
                break
            prev = labels
            p = diag.projections
            k += 1
        return VoronoiBaselineResult(
            generators=p,
            labels=labels,
            centroids=diag.centroids,
            centroid_distance=diag.centroid_distance,
            cost=cost,
            main_cost=main,
            disconnected_cells=diag.disconnected_cells,
            cells_with_hole=diag.cells_with_hole,
            hole_cell=diag.hole_cell,
            centroids_off_surface=diag.centroids_off_surface,
            centroids_in_hole=diag.centroids_in_hole,
            converged=converged,
            iterations=k,
            history=tuple(history),
        )


def run_voronoi_baseline(V: np.ndarray, F: np.ndarray, holes: Sequence[np.ndarray], rho: SurfaceDensity,
                         generators: np.ndarray, *, max_iter: int = 200, main_cost: MainCost | None = None,
                         off_surface_tol: float | None = None) -> VoronoiBaselineResult:
    """One-shot Euclidean-Voronoi Lloyd (Fig. 9 baseline); see EuclideanVoronoiBaseline."""
    return EuclideanVoronoiBaseline(V, F, holes, rho, off_surface_tol).run(generators, max_iter, main_cost)
