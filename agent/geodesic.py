"""Geodesic distance d̂ of Ξ under the conformal metric (1 + σ_0)² |dξ|²: a masked-grid shortest-path
solver (GeodesicGrid), the per-map table D[s, q] it fills (DistanceTable), and the exact Euclidean
distance around one round hole (round_hole_distance) that the solver is checked against.

The metric is pulled back from S isometrically, so d̂(τ(p), τ(q)) = d_l(p, q) (eq. dl) exactly.

Discretisation:
- Grid nodes ξ = step·(i, j) inside Ξ; every node links to the nodes at offsets (a, b), |a|, |b| ≤
  stencil_radius, gcd(a, b) = 1, whose segment stays in Ξ. An edge weighs the metric length of
  its *straight segment*, ∫(1 + σ_0) ds, by Gauss–Legendre on two pieces split at the segment's
  point of least clearance with a geometric change of variable that integrates the (μ s)⁻¹
  boundary layer exactly. Every graph path is a real path, too long only by the stencil's
  angular resolution (≤ 1/cos(7.0°) − 1 = 0.75% for stencil_radius 4, ≤ 0.49% for 5).
- Near ∂Ξ geodesics bend on the scale 1/μ; refine_levels add finer nodes in that layer. With hard
  obstacles (μ = ∞) rim nodes on the hole circles let paths hug the holes.
- Sources link straight to every visible node within 2·link_radius local steps; a target reads
  Φ(q) + bilinear(D − Φ) over its grid cell (D − Φ is smooth up to ∂Ξ), or the minimum over its
  links near ∂Ξ.

Accuracy at the defaults (step 0.02, stencil 4, 1 refinement level; pairs with d̂ > 0.1), against
a step-0.005 stencil-6 reference, measured for μ = 30 on a 4-hole Ξ:
- both points ≥ 2/μ from ∂Ξ: −1.0% … +0.7%; anywhere: −1.1% … +3.5%; mean |error| 0.14%;
  sector costs Ĵ_i within 0.6%;
- σ ≡ 0, one round hole, against round_hole_distance: −0.6% … +0.7%;
- DistanceTable at off-lattice agent positions (lattice 0.04), both points ≥ 2/μ from ∂Ξ:
  99.9% of pairs within 0.65%, worst 1.4% (on cut loci, where d̂(·, q) has a kink).
tests/agent/test_length_metric.py asserts these with margins on smaller samples.
"""
from __future__ import annotations

import math
import threading
from math import gcd

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from poricov.agent.length_metric import LengthMetric, _as_points
from poricov.agent.segments import Runner, run_chunks, segment_metric_lengths, serial_runner

__all__ = ["GRID_STEP_DEFAULT", "LATTICE_STEP_DEFAULT", "LAYER_STENCIL_RADIUS_DEFAULT", "LINK_RADIUS_DEFAULT",
           "REFINE_LEVELS_DEFAULT", "STENCIL_RADIUS_DEFAULT", "DistanceTable", "GeodesicGrid", "SourceRows",
           "round_hole_distance", "segment_metric_lengths", "stencil_directions"]

GRID_STEP_DEFAULT = 0.02
STENCIL_RADIUS_DEFAULT = 4
LAYER_STENCIL_RADIUS_DEFAULT = None  # stencil of the refinement levels (None: stencil_radius)
LINK_RADIUS_DEFAULT = 4.0  # in grid steps (sources: twice that)
LATTICE_STEP_DEFAULT = 0.04
REFINE_LEVELS_DEFAULT = 1
_DIJKSTRA_CHUNK = 32


def stencil_directions(radius: int) -> np.ndarray:
    """(m, 2) int: primitive offsets (a, b), max(|a|, |b|) ≤ radius, gcd(a, b) = 1, one per ± pair."""
    if radius < 1:
        raise ValueError(f"stencil radius must be ≥ 1, got {radius}.")
    out = [(a, b) for a in range(0, radius + 1) for b in range(-radius, radius + 1)
           if (a > 0 or b > 0) and gcd(a, abs(b)) == 1]
    return np.array(out, dtype=int)



class GeodesicGrid:
    """Shortest paths of Ξ under (1 + σ_0)²|dξ|² on a masked grid graph; build once per metric.

    metric         : LengthMetric (holds the domain).
    step           : grid spacing in Ξ units (level 0, everywhere in Ξ).
    stencil_radius : edges to all primitive offsets with max(|a|, |b|) ≤ stencil_radius.
    layer_stencil_radius : the same for the edges of the refinement levels (None: stencil_radius).
                     Stencil 3 there saves 16 % of the edges and ~10 % of a Dijkstra, at a
                     worse error within the layer (docs/benchmarks.md): not the default.
    link_radius    : off-grid points link to graph nodes within link_radius × the local spacing.
    refine_levels  : boundary-layer levels: level ℓ adds the nodes of the step/2^ℓ grid whose
                     clearance is below layer_width/2^(ℓ−1), with stencil edges (offsets scaled by
                     step/2^ℓ) between them and to the nodes just outside the layer.
    layer_width    : default 2/μ. Near ∂Ξ the weight 1/(1 − e^{−μs}) bends geodesics on the
                     scale 1/μ (they meet ∂Ξ orthogonally), which straight edges of length ≥ step
                     cannot follow when μ·step ≳ 0.3.

    With hard obstacles (μ = ∞) shortest paths hug the holes, which grid nodes resolve only to
    O(step); there the graph gets rim nodes on the circles |ξ − ô_k| = r̂_k + δ_k instead, spaced
    so that the chord between neighbours clears the hole (δ_k = 2 × sagitta).
    """

    def __init__(self, metric: LengthMetric, step: float = GRID_STEP_DEFAULT,
                 stencil_radius: int = STENCIL_RADIUS_DEFAULT, link_radius: float = LINK_RADIUS_DEFAULT,
                 refine_levels: int = REFINE_LEVELS_DEFAULT, layer_width: float | None = None,
                 read_bilinear: bool = True, runner: Runner | None = None,
                 layer_stencil_radius: int | None = LAYER_STENCIL_RADIUS_DEFAULT) -> None:
        if not (0 < step <= 0.25):
            raise ValueError(f"GeodesicGrid step must lie in (0, 0.25], got {step}.")
        if not link_radius >= 1.5:
            raise ValueError(f"GeodesicGrid link_radius must be ≥ 1.5 grid steps, got {link_radius}.")
        if not (0 <= refine_levels <= 4):
            raise ValueError(f"GeodesicGrid refine_levels must lie in 0..4, got {refine_levels}.")
        self.metric = metric
        self.runner = runner or serial_runner
        self.step = float(step)
        self.stencil_radius = int(stencil_radius)
        self.layer_stencil_radius = int(stencil_radius if layer_stencil_radius is None else layer_stencil_radius)
        self.link_radius = float(link_radius)
        self.read_bilinear = bool(read_bilinear)
        if np.isinf(metric.mu):
            refine_levels = 0
        self.refine_levels = int(refine_levels)
        self.layer_width = float(layer_width) if layer_width is not None else (
            2.0 / metric.mu if np.isfinite(metric.mu) else 0.0)
        L = self.refine_levels
        self._fine = self.step / 2 ** L          # spacing of the integer lattice of all levels
        m = int(np.ceil(1.0 / self.step)) * 2 ** L
        self._m = m
        n_side = 2 * m + 1
        index = np.full((n_side, n_side), -1, dtype=np.int64)
        level_nodes = []                          # per level: (integer coords (n, 2) of its nodes)
        all_ij = []
        for lev in range(L + 1):
            k = 2 ** (L - lev)
            r = np.arange(-m, m + 1, k)
            ii, jj = np.meshgrid(r, r, indexing="ij")
            ij = np.column_stack([ii.ravel(), jj.ravel()])
            c = metric.clearance(ij * self._fine)
            keep = c > 0
            if lev > 0:
                keep &= c < self.layer_width / 2 ** (lev - 1)
            ij = ij[keep]
            level_nodes.append(ij)
            all_ij.append(ij)
        all_ij = np.unique(np.vstack(all_ij), axis=0)
        index[all_ij[:, 0] + m, all_ij[:, 1] + m] = np.arange(all_ij.shape[0])
        nodes = all_ij * self._fine
        self.nodes = nodes
        self.n_grid_nodes = int(nodes.shape[0])
        self._index = index
        # the finest level present at each lattice point: lets reads use the finest cell available
        self._level_index = []
        pairs = []                                # (src, dst) node indices of each offset's edges
        for lev, ij in enumerate(level_nodes):
            k = 2 ** (L - lev)
            member = np.zeros((n_side, n_side), dtype=bool)
            member[ij[:, 0] + m, ij[:, 1] + m] = True
            self._level_index.append(member)
            src_idx = index[ij[:, 0] + m, ij[:, 1] + m]
            # Level 0: the canonical half of the offsets gives every undirected edge once. Finer
            # levels also link their nodes to the coarser nodes just outside the layer, in the
            # opposite offsets too (those nodes emit no edges of this level): that glues the levels.
            offsets = stencil_directions(self.stencil_radius if lev == 0 else self.layer_stencil_radius)
            if lev > 0:
                offsets = np.vstack([offsets, -offsets])
            for da, db in offsets:
                canonical = da > 0 or (da == 0 and db > 0)
                i2 = ij[:, 0] + m + k * da
                j2 = ij[:, 1] + m + k * db
                ok = (i2 >= 0) & (i2 < n_side) & (j2 >= 0) & (j2 < n_side)
                ok[ok] &= index[i2[ok], j2[ok]] >= 0
                if not canonical:
                    ok[ok] &= ~member[i2[ok], j2[ok]]
                pairs.append((src_idx[ok], index[i2[ok], j2[ok]]))
        # one segment_metric_lengths per offset, its chunks spread by the runner
        lengths = run_chunks(metric, [(nodes[src], nodes[dst]) for src, dst in pairs], self.runner)
        rows = [src[vis] for (src, _), (_, vis) in zip(pairs, lengths)]
        cols = [dst[vis] for (_, dst), (_, vis) in zip(pairs, lengths)]
        wts = [w[vis] for w, vis in lengths]
        self._tree = cKDTree(nodes)
        if np.isinf(metric.mu) and metric.domain.n_holes:
            rim = self._rim_nodes()
            rim = rim[metric.clearance(rim) > 0]
            self.nodes = np.vstack([nodes, rim])
            self._tree = cKDTree(self.nodes)
            ri, rn, rw = self._links(rim)
            keep = rn != ri + self.n_grid_nodes  # no self loops
            ri, rn, rw = ri[keep] + self.n_grid_nodes, rn[keep], rw[keep]
            # rim–rim pairs appear once from each end: keep one (both directions are added later)
            sel = (rn < self.n_grid_nodes) | (ri < rn)
            rows.append(ri[sel])
            cols.append(rn[sel])
            wts.append(rw[sel])
        self._edges = (np.concatenate(rows), np.concatenate(cols), np.concatenate(wts))

    def local_spacing(self, points: np.ndarray) -> np.ndarray:
        """(n,) spacing of the finest level whose region contains each point."""
        h = np.full(points.shape[0], self.step)
        if self.refine_levels:
            c = self.metric.clearance(points)
            for lev in range(1, self.refine_levels + 1):
                h[c < self.layer_width / 2 ** (lev - 1)] = self.step / 2 ** lev
        return h

    def _rim_nodes(self) -> np.ndarray:
        dom = self.metric.domain
        out = []
        for c, r in zip(dom.centers, dom.radii):
            spacing = min(0.5 * self.step, 0.1 * r)
            n = max(int(np.ceil(2 * np.pi * r / spacing)), 16)
            delta = 2.0 * (2 * np.pi * r / n) ** 2 / (8 * r)
            th = 2 * np.pi * np.arange(n) / n
            out.append(c[None] + (r + delta) * np.column_stack([np.cos(th), np.sin(th)]))
        return np.vstack(out)

    @property
    def n_nodes(self) -> int:
        return int(self.nodes.shape[0])

    @property
    def n_edges(self) -> int:
        """Directed edges between graph nodes (each undirected edge counted twice)."""
        return 2 * int(self._edges[0].shape[0])

    def _links(self, points: np.ndarray, scale: float = 1.0,
               per_segment: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(point index, graph node, weight) of the visible links of each point within
        scale × link_radius × local spacing; every point needs one. per_segment: each link's
        weight depends on that link alone (segment_metric_lengths), not on the other points'."""
        r = scale * self.link_radius * self.local_spacing(points)
        near = self._tree.query_ball_point(points, r + 1e-12)
        pi = np.repeat(np.arange(points.shape[0]), [len(x) for x in near])
        node = np.fromiter((b for x in near for b in x), dtype=np.int64, count=len(pi))
        [(w, vis)] = run_chunks(self.metric, [(points[pi], self.nodes[node])], self.runner, per_segment)
        pi, node, w = pi[vis], node[vis], w[vis]
        linked = np.bincount(pi, minlength=points.shape[0]) > 0
        if not np.all(linked):
            bad = points[np.flatnonzero(~linked)[0]]
            raise ValueError(f"point {bad} has no visible graph node within {self.link_radius} steps: is it "
                             f"inside Ξ (clearance {self.metric.clearance(bad[None])[0]:.3g})? Refine the grid step.")
        return pi, node, w

    def _bilinear(self, points: np.ndarray) -> tuple[np.ndarray, "csr_matrix"]:
        """Which points sit in a cell (of the finest level available) whose 4 corners are nodes, and
        the (n_ok, g) bilinear weights."""
        m, n_side, L = self._m, 2 * self._m + 1, self.refine_levels
        n = points.shape[0]
        ok = np.zeros(n, dtype=bool)
        corners = np.full((n, 4), -1, dtype=np.int64)
        wts = np.zeros((n, 4))
        for lev in range(L, -1, -1):
            todo = np.flatnonzero(~ok)
            if todo.size == 0:
                break
            k = 2 ** (L - lev)
            u = points[todo] / (self._fine * k)
            i0 = np.floor(u).astype(np.int64)
            t = u - i0
            good = np.ones(todo.size, dtype=bool)
            cs = np.full((todo.size, 4), -1, dtype=np.int64)
            ws = np.zeros((todo.size, 4))
            for c, (da, db) in enumerate(((0, 0), (1, 0), (0, 1), (1, 1))):
                ia = (i0[:, 0] + da) * k + m
                ja = (i0[:, 1] + db) * k + m
                inside = (ia >= 0) & (ia < n_side) & (ja >= 0) & (ja < n_side)
                ia, ja = np.clip(ia, 0, n_side - 1), np.clip(ja, 0, n_side - 1)
                good &= inside & self._level_index[lev][ia, ja]
                cs[:, c] = self._index[ia, ja]
                ws[:, c] = (t[:, 0] if da else 1 - t[:, 0]) * (t[:, 1] if db else 1 - t[:, 1])
            sel = todo[good]
            ok[sel] = True
            corners[sel] = cs[good]
            wts[sel] = ws[good]
        kk = np.flatnonzero(ok)
        mat = csr_matrix((wts[kk].ravel(), (np.repeat(np.arange(len(kk)), 4), corners[kk].ravel())),
                         shape=(len(kk), self.n_nodes))
        return ok, mat

    def distances(self, sources: np.ndarray, targets: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """(m, n) grid-geodesic distances d̂(sources[a], targets[b]) for points of Ξ.

        out : optional (m, n) array (e.g. float32) filled in place, chunk by chunk; else float64.
        One Dijkstra per source on the graph. A target inside a grid cell with 4 node corners reads
        Φ(q) + bilinear(D − Φ) of its corners (D − Φ is smooth up to ∂Ξ); the others read the
        minimum over their links of D(node) + link. Targets within link_radius of the source also
        take the direct segment if it is shorter. Row a depends on sources[a] alone (the links
        and direct segments are integrated per segment): any subset of the sources, split in any
        calls, gives the same rows bit for bit.
        """
        return self.source_rows(sources, targets).fill(out)

    def source_rows(self, sources: np.ndarray, targets: np.ndarray) -> "SourceRows":
        """The rows of distances(sources, targets), to be computed block by block (SourceRows)."""
        src = _as_points(sources)
        tgt = _as_points(targets)
        for name, pts in (("source", src), ("target", tgt)):
            c = self.metric.clearance(pts)
            if np.any(c <= 0):
                raise ValueError(f"{name} point {pts[np.argmax(c <= 0)]} lies outside Ξ.")
        g, m, n = self.n_nodes, src.shape[0], tgt.shape[0]
        er, ec, ew = self._edges
        # Sources link twice as far: straight links are exact geodesic pieces wherever σ is
        # smooth, so the wider star removes most of the stencil's angular error near the source.
        si, sn, sw = self._links(src, scale=2.0, per_segment=True)
        rows = np.concatenate([er, ec, g + si])
        cols = np.concatenate([ec, er, sn])
        # A zero-length link (a source on a graph node) must survive as an explicit edge.
        wts = np.maximum(np.concatenate([ew, ew, sw]), 1e-300)
        graph = coo_matrix((wts, (rows, cols)), shape=(g + m, g + m)).tocsr()
        bil_ok, bil = self._bilinear(tgt) if self.read_bilinear else (np.zeros(n, bool), None)
        bil_idx = np.flatnonzero(bil_ok)
        lnk_idx = np.flatnonzero(~bil_ok)
        links = self._links(tgt[lnk_idx]) if len(lnk_idx) else None  # sorted by target index (query order)
        pairs = cKDTree(src).query_ball_tree(cKDTree(tgt), self.link_radius * self.step)
        pa = np.repeat(np.arange(m), [len(p) for p in pairs])
        pb = np.fromiter((b for p in pairs for b in p), dtype=np.int64, count=len(pa))
        direct_w = np.empty(0)
        if len(pa):
            [(direct_w, vis)] = run_chunks(self.metric, [(src[pa], tgt[pb])], self.runner, per_segment=True)
            pa, pb, direct_w = pa[vis], pb[vis], direct_w[vis]
        return SourceRows(self, graph, (m, n), bil_idx, bil, self.metric.barrier(tgt[bil_idx]), lnk_idx, links,
                          (pa, pb, direct_w))


class SourceRows:
    """The rows d̂(sources[a], targets) of one GeodesicGrid.distances call, computed on demand.

    The graph holds every source's links, but no edge enters a source node, so a source's
    Dijkstra sees its own links only; every read after it is per row. So any rows, in any blocks,
    by any runner, are the whole call's rows bit for bit.
    """

    def __init__(self, grid: GeodesicGrid, graph: csr_matrix, shape: tuple[int, int], bil_idx: np.ndarray,
                 bil: csr_matrix | None, bil_phi: np.ndarray, lnk_idx: np.ndarray, links, direct) -> None:
        self.grid, self.graph, self.shape = grid, graph, shape
        self._g = grid.n_nodes
        self._phi_nodes = grid.metric.barrier(grid.nodes)
        self._bil_idx, self._bil, self._bil_phi, self._lnk_idx = bil_idx, bil, bil_phi, lnk_idx
        n_links = 0
        if links is not None:
            ti, self._tn, self._tw = links
            self._starts = np.searchsorted(ti, np.arange(len(lnk_idx)))
            n_links = len(self._tn)
        self._pa, self._pb, self._pw = direct
        self._pstart = np.searchsorted(self._pa, np.arange(shape[0] + 1))
        # rows per Dijkstra call: bounded so that the link reads' (rows, n_links) gather stays small
        self.chunk = max(1, min(_DIJKSTRA_CHUNK, int(4_000_000 // max(n_links, 1))))

    def rows(self, idx: np.ndarray) -> np.ndarray:
        """(len(idx), n) float64: the rows idx (source indices) of the call."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        b = np.empty((idx.size, self.shape[1]))
        if idx.size == 0:
            return b
        g = self._g
        dg = dijkstra(self.graph, directed=True, indices=idx + g)[:, :g]
        if len(self._bil_idx):
            b[:, self._bil_idx] = (self._bil @ (dg - self._phi_nodes[None]).T).T + self._bil_phi[None]
        if len(self._lnk_idx):
            b[:, self._lnk_idx] = np.minimum.reduceat(dg[:, self._tn] + self._tw[None], self._starts, axis=1)
        lo, hi = self._pstart[idx], self._pstart[idx + 1]
        cnt = hi - lo
        if cnt.sum():
            k = np.repeat(np.arange(idx.size), cnt)
            e = np.repeat(lo - np.cumsum(cnt) + cnt, cnt) + np.arange(cnt.sum())
            np.minimum.at(b, (k, self._pb[e]), self._pw[e])
        return b

    def fill(self, out: np.ndarray | None = None, runner: Runner | None = None) -> np.ndarray:
        """All rows into out ((m, n), e.g. float32; default a new float64 array), in blocks of
        `chunk` rows computed by `runner` (default the grid's)."""
        m, n = self.shape
        if out is None:
            out = np.empty((m, n))
        elif out.shape != (m, n):
            raise ValueError(f"distances: out has shape {out.shape}, expected {(m, n)}.")
        jobs = [(lo, min(m, lo + self.chunk)) for lo in range(0, m, self.chunk)]
        dtype = out.dtype
        blocks = (runner or self.grid.runner)(lambda j: self.rows(np.arange(*j)).astype(dtype, copy=False), jobs)
        for (lo, hi), b in zip(jobs, blocks):
            out[lo:hi] = b
        return out


def round_hole_distance(p: np.ndarray, q: np.ndarray, center: np.ndarray, radius: float) -> np.ndarray:
    """Exact Euclidean shortest-path length from p to q (both (n, 2)) avoiding one open round hole.

    The straight segment when it misses the hole; otherwise the two tangent segments plus the
    shorter arc between the tangent points.
    """
    p = _as_points(p)
    q = _as_points(q)
    c = np.asarray(center, dtype=float).reshape(1, 2)
    r = float(radius)
    d = q - p
    l2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    t = np.clip(np.einsum("ij,ij->i", c - p, d) / l2, 0.0, 1.0)
    blocked = np.linalg.norm(p + t[:, None] * d - c, axis=1) < r
    out = np.linalg.norm(d, axis=1)
    a, b = p[blocked] - c, q[blocked] - c
    ra, rb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    theta = np.arccos(np.clip(np.einsum("ij,ij->i", a, b) / (ra * rb), -1.0, 1.0))
    arc = theta - np.arccos(np.clip(r / ra, -1, 1)) - np.arccos(np.clip(r / rb, -1, 1))
    out[blocked] = np.sqrt(np.maximum(ra * ra - r * r, 0)) + np.sqrt(np.maximum(rb * rb - r * r, 0)) + r * np.maximum(arc, 0)
    return out


class DistanceTable:
    """Precomputed d̂(P_s, q) from a lattice of agent positions P_s to the cost quadrature points q.

    Stored as D̃[s, q] = d̂(P_s, q) − Φ(P_s) (float32), Φ the closed-form barrier of the metric: D̃
    stays bounded up to ∂Ξ, so a Catmull-Rom (C¹) interpolation over the 4×4 lattice nodes around
    p gives d̂(p, q) ≈ Φ(p) + Σ c_s(p) D̃[s, q], and the exact ∇Φ (pointing into ∂Ξ, magnitude
    σ_0) carries the boundary blow-up, so ∇_p d̂ points away from Ξ within ~0.1/μ of ∂Ξ whatever
    the interpolant does there. Lattice nodes inside holes, outside the disk or closer than a
    quarter grid step to ∂Ξ get values extrapolated by a Gaussian-weighted linear fit of the valid
    nodes within 3 lattice steps. Within ~1/μ of ∂Ξ the lattice does not resolve D̃ (errors of a
    few percent there); elsewhere see the module docstring.

    Build cost: one Dijkstra per lattice node in Ξ (≈ 1600–1800 for lattice 0.04, ~7 ms each on
    the refined 0.02 grid), memory 4 bytes × rows × Q (≈ 100 MB for Q = 10⁴); a lazy table (build)
    runs a node's Dijkstra the first time a read needs its row. Per call: a 16-row gather, a
    (3, 16) @ (16, M) product and a few M-vectors.
    """

    def __init__(self, metric: LengthMetric, quad_points: np.ndarray, lattice_step: float,
                 half: int, node_row: np.ndarray, table: np.ndarray, valid: np.ndarray,
                 grid_step: float, stencil_radius: int, pending: "_PendingRows | None" = None) -> None:
        self.metric = metric
        self.quad_points = quad_points
        self.lattice_step = float(lattice_step)
        self._half = int(half)
        self._node_row = node_row
        self._table = table
        self._pending = pending
        self.valid_rows = valid
        self.grid_step = float(grid_step)
        self.stencil_radius = int(stencil_radius)

    @property
    def table(self) -> np.ndarray:
        """The whole (rows, Q) float32 table D̃ (a lazy table computes its missing rows first)."""
        if self._pending is not None:
            self._pending.ensure(np.arange(self._table.shape[0]))
            self._pending = None
        return self._table

    @property
    def rows_computed(self) -> int:
        """Rows of D̃ computed so far (all but a lazy table's unread ones)."""
        return self._table.shape[0] if self._pending is None else int(self._pending.done.sum())

    @property
    def n_quad(self) -> int:
        return int(self.quad_points.shape[0])

    @property
    def n_rows(self) -> int:
        return int(self._table.shape[0])

    @property
    def nbytes(self) -> int:
        return int(self._table.nbytes)

    @classmethod
    def build(cls, metric: LengthMetric, quad_points: np.ndarray, grid_step: float = GRID_STEP_DEFAULT,
              lattice_step: float = LATTICE_STEP_DEFAULT, stencil_radius: int = STENCIL_RADIUS_DEFAULT,
              link_radius: float = LINK_RADIUS_DEFAULT, refine_levels: int = REFINE_LEVELS_DEFAULT,
              grid: GeodesicGrid | None = None,
              box: tuple[float, float, float, float] | None = None,
              runner: Runner | None = None, lazy: bool = False) -> "DistanceTable":
        """Fill the table by one Dijkstra per valid lattice node (pass `grid` to reuse a built grid).

        quad_points : (Q, 2) points of Ξ where the cost integrand is sampled.
        box         : optional (xmin, xmax, ymin, ymax): only agent positions inside it are
                      supported (fewer rows, fewer Dijkstras), e.g. the region one agent can reach.
        runner      : where the grid's edges and the rows are computed when no grid is passed
                      (poricov.agent.segments.Runner; default here, one after the other). The
                      table is the same bit for bit whatever runs it.
        lazy        : run no Dijkstra here: a row is computed (here, in this process) the first
                      time a read needs it, the same bits as the full build's; `table` computes
                      the rest. For one process that reads only where its agents go.
        Cost: one Dijkstra per lattice node of Ξ (≈ π / lattice_step² of them).
        """
        q = _as_points(quad_points)
        if q.shape[0] == 0:
            raise ValueError("DistanceTable.build needs at least one quadrature point.")
        if not (0 < lattice_step <= 0.25):
            raise ValueError(f"lattice_step must lie in (0, 0.25], got {lattice_step}.")
        if grid is None:
            grid = GeodesicGrid(metric, step=grid_step, stencil_radius=stencil_radius, link_radius=link_radius,
                                refine_levels=refine_levels, runner=runner)
        elif grid.metric is not metric:
            raise ValueError("DistanceTable.build: the grid was built for another metric.")
        h = float(lattice_step)
        half = int(np.ceil(1.0 / h)) + 3
        ii, jj = np.meshgrid(np.arange(-half, half + 1), np.arange(-half, half + 1), indexing="ij")
        xy = np.column_stack([ii.ravel(), jj.ravel()]) * h
        needed = _distance_to_xi(metric, xy) <= 2.0 * np.sqrt(2.0) * h + 1e-12
        if box is not None:
            x0, x1, y0, y1 = (float(v) for v in box)
            if not (x0 < x1 and y0 < y1):
                raise ValueError(f"DistanceTable.build: box {box} must be (xmin, xmax, ymin, ymax) with min < max.")
            m = 2.0 * h + 1e-12
            needed &= (xy[:, 0] >= x0 - m) & (xy[:, 0] <= x1 + m) & (xy[:, 1] >= y0 - m) & (xy[:, 1] <= y1 + m)
        valid = needed & (metric.clearance(xy) >= 0.25 * grid.step)
        node_row = np.full(ii.shape, -1, dtype=np.int64)
        rows_xy = xy[needed]
        node_row.ravel()[needed] = np.arange(rows_xy.shape[0])
        valid_rows = valid[needed]
        vxy = rows_xy[valid_rows]
        if lazy:
            table = np.empty((rows_xy.shape[0], q.shape[0]), dtype=np.float32)
            pending = _PendingRows(table, valid_rows, grid.source_rows(vxy, q), metric.barrier(vxy).astype(np.float32),
                                   _linear_extrapolation(rows_xy[~valid_rows], vxy, h))
            return cls(metric, q, h, half, node_row, table, valid_rows, grid.step, grid.stencil_radius, pending)
        d = grid.distances(vxy, q, out=np.empty((vxy.shape[0], q.shape[0]), dtype=np.float32))
        if not np.all(np.isfinite(d)):
            raise ValueError("DistanceTable.build: some quadrature points are unreachable on the grid; refine it.")
        d -= metric.barrier(vxy).astype(np.float32)[:, None]
        table = np.empty((rows_xy.shape[0], q.shape[0]), dtype=np.float32)
        table[valid_rows] = d
        extrap = _linear_extrapolation(rows_xy[~valid_rows], vxy, h)
        inv = np.flatnonzero(~valid_rows)
        for lo in range(0, q.shape[0], 4096):
            sl = slice(lo, min(q.shape[0], lo + 4096))
            table[inv, sl] = extrap @ d[:, sl].astype(np.float64)
        del d
        return cls(metric, q, h, half, node_row, table, valid_rows, grid.step, grid.stencil_radius)

    # -- interpolation ------------------------------------------------------------------------------
    def _stencil(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Rows (16,) of the 4×4 lattice nodes around p and the (3, 16) weights of value, ∂x, ∂y."""
        ux = float(p[0]) / self.lattice_step + self._half
        uy = float(p[1]) / self.lattice_step + self._half
        i0, j0 = math.floor(ux), math.floor(uy)
        n_side = self._node_row.shape[0]
        if i0 < 1 or j0 < 1 or i0 + 2 >= n_side or j0 + 2 >= n_side:
            raise ValueError(f"point {p} is outside the distance table.")
        rows = self._node_row[i0 - 1:i0 + 3, j0 - 1:j0 + 3].ravel()
        if rows.min() < 0:
            raise ValueError(f"point {p} is too far from Ξ for the distance table.")
        wx, dx = _catmull_rom(ux - i0)
        wy, dy = _catmull_rom(uy - j0)
        h = self.lattice_step
        coef = np.array([[a * b for a in wx for b in wy],
                         [a * b / h for a in dx for b in wy],
                         [a * b / h for a in wx for b in dy]])
        return rows, coef

    def _check_point(self, p: np.ndarray) -> np.ndarray:
        p = np.asarray(p, dtype=float).reshape(2)
        if not (math.isfinite(p[0]) and math.isfinite(p[1])) or self.metric.clearance_at(p) <= 0:
            raise ValueError(f"agent position {p} is not in the interior of Ξ.")
        return p

    def interpolate_raw(self, p: np.ndarray, columns: np.ndarray | slice | None = None) -> tuple[np.ndarray, float, np.ndarray]:
        """(r (3, M), Φ(p), ∇Φ(p) (2,)) with d̂ = Φ + r[0] and ∇_p d̂ = ∇Φ + r[1:] on the columns
        (an index array, a slice, or None for all)."""
        p = self._check_point(p)
        rows, coef = self._stencil(p)
        if self._pending is not None:
            self._pending.ensure(rows)
        t = self._table
        if columns is None:
            block = np.take(t, rows, axis=0)
        elif isinstance(columns, slice):
            block = t[rows, columns]
        else:
            block = np.take(t.ravel(), rows[:, None] * t.shape[1] + columns[None])
        r = coef @ block.astype(np.float64)
        phi, gx, gy, _ = self.metric.barrier_and_gradient_at(p)
        return r, phi, np.array([gx, gy])

    def interpolate(self, p: np.ndarray, columns: np.ndarray | slice | None = None) -> tuple[np.ndarray, np.ndarray]:
        """d̂(p, q) (M,) and ∇_p d̂(p, q) (M, 2) for the quadrature columns given (all by default)."""
        r, phi, gphi = self.interpolate_raw(p, columns)
        return r[0] + phi, r[1:].T + gphi[None]

    def distances(self, p: np.ndarray) -> np.ndarray:
        """(Q,) d̂(p, q) for every quadrature point q (C¹ in p)."""
        return self.interpolate(p)[0]

    def distances_and_gradients(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Q,) d̂(p, q) and (Q, 2) ∇_p d̂(p, q)."""
        return self.interpolate(p)


class _PendingRows:
    """The rows of a lazy DistanceTable not computed yet. ensure(rows) computes the missing ones
    as DistanceTable.build does — valid rows by their Dijkstras (SourceRows, any subset gives the
    same bits) minus Φ in float32, extrapolated rows by the same sparse rows of the fit over the
    same float32 values — so the table holds the full build's bits wherever it was read."""

    def __init__(self, table: np.ndarray, valid_rows: np.ndarray, rows: SourceRows, phi32: np.ndarray,
                 extrap: csr_matrix) -> None:
        self.table, self._rows, self._phi32, self._extrap = table, rows, phi32, extrap
        self.done = np.zeros(valid_rows.shape[0], dtype=bool)
        self._valid = valid_rows
        self._valid_idx = np.flatnonzero(valid_rows)       # table row of valid row k
        self._inv_idx = np.flatnonzero(~valid_rows)        # table row of extrapolated row k
        self._pos = np.empty(valid_rows.shape[0], dtype=np.int64)   # k of each table row
        self._pos[self._valid_idx] = np.arange(self._valid_idx.size)
        self._pos[self._inv_idx] = np.arange(self._inv_idx.size)
        self._lock = threading.Lock()

    def ensure(self, rows: np.ndarray) -> None:
        """Compute the rows (table row indices) not computed yet."""
        rows = np.asarray(rows, dtype=np.int64)
        if self.done[rows].all():
            return
        with self._lock:
            miss = np.unique(rows[~self.done[rows]])
            inv = miss[~self._valid[miss]]
            val = self._pos[miss[self._valid[miss]]]
            e = self._extrap[self._pos[inv]] if inv.size else None
            if e is not None:
                deps = np.unique(e.indices)
                val = np.union1d(val, deps[~self.done[self._valid_idx[deps]]])
            for lo in range(0, val.size, self._rows.chunk):
                k = val[lo:lo + self._rows.chunk]
                b = self._rows.rows(k).astype(np.float32)
                if not np.all(np.isfinite(b)):
                    raise ValueError("DistanceTable: some quadrature points are unreachable on the grid; refine it.")
                b -= self._phi32[k][:, None]
                self.table[self._valid_idx[k]] = b
                self.done[self._valid_idx[k]] = True
            if e is not None:
                x = self.table[self._valid_idx[deps]].astype(np.float64)
                local = csr_matrix((e.data, np.searchsorted(deps, e.indices), e.indptr), shape=(inv.size, deps.size))
                self.table[inv] = local @ x
                self.done[inv] = True


def _catmull_rom(t: float) -> tuple[list[float], list[float]]:
    """Catmull-Rom weights of the nodes −1, 0, 1, 2 at t ∈ [0, 1) and their t-derivatives."""
    t2, t3 = t * t, t * t * t
    w = [0.5 * (-t3 + 2 * t2 - t), 0.5 * (3 * t3 - 5 * t2 + 2), 0.5 * (-3 * t3 + 4 * t2 + t), 0.5 * (t3 - t2)]
    dw = [0.5 * (-3 * t2 + 4 * t - 1), 0.5 * (9 * t2 - 10 * t), 0.5 * (-9 * t2 + 8 * t + 1), 0.5 * (3 * t2 - 2 * t)]
    return w, dw


def _distance_to_xi(metric: LengthMetric, xy: np.ndarray) -> np.ndarray:
    """(n,) how far each point is from Ξ (0 inside): depth into a hole or distance outside the disk."""
    s = metric.boundary_clearances(xy)
    return np.maximum(-s.min(axis=1), 0.0)


def _linear_extrapolation(targets: np.ndarray, valid: np.ndarray, h: float):
    """Sparse (t, v) matrix E: row a = weights of a Gaussian-weighted linear fit at targets[a]."""

    tree = cKDTree(valid)
    rows, cols, vals = [], [], []
    for a, x in enumerate(targets):
        for radius in (3.0, 4.0, 6.0, 9.0):
            nb = np.asarray(tree.query_ball_point(x, radius * h), dtype=np.int64)
            if nb.size >= 6:
                dx = valid[nb] - x[None]
                X = np.column_stack([np.ones(nb.size), dx / h])
                w = np.exp(-(np.linalg.norm(dx, axis=1) / (1.5 * h)) ** 2)
                A = X.T @ (w[:, None] * X)
                if np.linalg.cond(A) < 1e8:
                    coef = np.linalg.solve(A, X.T * w[None])[0]
                    break
        else:
            raise ValueError(f"cannot extrapolate the distance table to lattice node {x}.")
        rows.append(np.full(nb.size, a))
        cols.append(nb)
        vals.append(coef)
    if not rows:
        return csr_matrix((0, valid.shape[0]))
    return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(targets.shape[0], valid.shape[0]))
