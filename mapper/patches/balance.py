"""Balanced admissible cells for step 1 (ours, on top of the paper's geodesic Voronoi cells).

The paper's cells are geodesic Voronoi cells of the hole loops (annuli, Type II) plus point
generators (disks, Type I); their sizes are whatever the geometry gives. Here every cell gets
about 1/M of the unknowns while staying admissible:

1. seeds: the faces touching each hole's loop (pockets they enclose filled), split by arc for a
   hole that is not star-shaped; one face at every point generator;
2. additive offsets (capacity duals of the weighted Voronoi assignment) found on the per-generator
   geodesic distance fields, so that argmin_g d_g(f) + o_g gives each cell ~1/M of the weight;
3. region growing in that priority order that only ever adds a face when doing so keeps the
   cell's topology (the face meets the cell in one arc of one or two edges: a disk stays a disk,
   an annulus an annulus, no pinched vertices) and keeps the union of a hole's L disk cells an
   annulus, with a capacity of 1/M of the weight (faces that only full cells can reach go to them
   afterwards, still topology-preserving);
4. diffusion load balancing: the least-squares flows between adjacent cells that even out the
   weights, carried out by moving border faces under the same topology rule (for removal: the
   face leaves its cell in one arc, no vertex is split).
Every step is deterministic (ties broken by face and generator id). The result is re-checked by
the caller (poricov.mapper.patches.decomposition._build_patches).
"""
from __future__ import annotations

import heapq

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

# offset iterations of step 2 (vectorised argmin over the distance fields, cheap)
OFFSET_ROUNDS = 120
# diffusion rounds of step 4
DIFFUSE_ROUNDS = 30


class Stuck(ValueError):
    """The growth could not place every face without breaking a cell's topology."""


def face_neighbours(F: np.ndarray) -> np.ndarray:
    """(m, 3) face across edge i = (F[f, i], F[f, i+1]) of every face, −1 on the mesh boundary."""
    m = F.shape[0]
    he = np.stack([F, np.roll(F, -1, axis=1)], axis=2).reshape(-1, 2)  # (3m, 2), row 3f+i = edge i
    n = int(F.max()) + 1
    key = he[:, 0].astype(np.int64) * n + he[:, 1]
    rev = he[:, 1].astype(np.int64) * n + he[:, 0]
    order = np.argsort(key)
    pos = np.searchsorted(key[order], rev)
    pos = np.minimum(pos, key.size - 1)
    hit = key[order][pos] == rev
    nb = np.full(3 * m, -1, np.int64)
    nb[hit] = order[pos[hit]] // 3
    return nb.reshape(m, 3)


def vertex_weights(n: int, boundary: np.ndarray) -> np.ndarray:
    """Unknowns a vertex brings to the largest per-patch solve: 2 inside (the angle correction's
    two coordinates; the Laplacian's one), 1 on the boundary (one angle)."""
    w = np.full(n, 2.0)
    w[boundary] = 1.0
    return w


def largest_solve_weights(n: int, boundary: np.ndarray, free_boundary: bool, angle_correction: bool) -> np.ndarray:
    """Unknowns a vertex brings to the largest per-patch solve of the pipeline, which the cells
    even out (poricov.mapper.patches.algorithm3.decomposition):

    free_boundary    : steps 2–5 run free-boundary conformal maps of the pieces and Schwarz
                       sweeps on E_C (welding_options.SMALL): 2 per vertex, boundary included. That
                       solve dominates the angle correction's (2 inside, 1 on the boundary) and
                       the Laplacian's (1 inside) on every patch, so evening it out bounds all.
    angle_correction : else the angle correction's Gauss–Newton solve (vertex_weights);
    neither          : the Laplacian's interior unknowns (1 inside, 0 on the boundary).

    Balanced on the angle correction's count instead, a patch with many boundary vertices gets
    more vertices, and its free-boundary solves (boundary counted twice) reached 1.010–1.023 ×
    1/M of the reference's largest solve without their interface on peaks_7 and lion_5; with
    these weights 0.974–0.995 (alex_3 at M = 3 aside: see poricov.mapper.patches.algorithm3.paper_map)."""
    if free_boundary:
        return np.full(n, 2.0)
    w = vertex_weights(n, boundary)
    return w if angle_correction else np.where(w > 1.5, 1.0, 0.0)


def face_weights(F: np.ndarray, vweight: np.ndarray) -> np.ndarray:
    """Each vertex's weight shared out equally among its faces; Σ_f = Σ_v."""
    nf = np.bincount(F.ravel(), minlength=vweight.size).astype(float)
    return (vweight / np.maximum(nf, 1))[F].sum(axis=1)


def _fill_pockets(F: np.ndarray, nb: np.ndarray, inside: np.ndarray, boundary_vertex: np.ndarray) -> np.ndarray:
    """`inside` plus every edge-connected component of its complement that touches no mesh
    boundary vertex (a pocket the face set encloses)."""
    out = np.flatnonzero(~inside)
    if out.size == 0:
        return inside
    pos = np.full(F.shape[0], -1, np.int64)
    pos[out] = np.arange(out.size)
    a = np.repeat(out, 3)
    b = nb[out].ravel()
    keep = (b >= 0) & (pos[np.maximum(b, 0)] >= 0)
    A = sp.coo_matrix((np.ones(int(keep.sum())), (pos[a[keep]], pos[b[keep]])), shape=(out.size, out.size))
    ncomp, comp = connected_components(A, directed=False)
    touches = np.zeros(ncomp, bool)
    np.logical_or.at(touches, comp, boundary_vertex[F[out]].any(axis=1))
    res = inside.copy()
    res[out[~touches[comp]]] = True
    return res


def seeds(mesh, gens, D: np.ndarray, nb: np.ndarray) -> np.ndarray:
    """(m,) seed label of every face (−1: free). Hole cells: the faces touching the hole's loop,
    pockets filled, split among a non-star-shaped hole's arcs by nearest arc; point generators:
    the lowest-id free face at the vertex."""
    F = mesh.faces
    m = F.shape[0]
    bv = np.zeros(mesh.n_vertices, bool)
    bv[mesh.boundary_vertices] = True
    lab = np.full(m, -1, np.int64)
    by_hole: dict[int, list[int]] = {}
    for i, (_, hole, _) in enumerate(gens):
        if hole >= 0:
            by_hole.setdefault(hole, []).append(i)
    for hole, ids in sorted(by_hole.items()):
        on = np.zeros(mesh.n_vertices, bool)
        on[mesh.holes[hole]] = True
        ring = on[F].any(axis=1)
        others = bv & ~on
        ring = _fill_pockets(F, nb, ring, others)
        fs = np.flatnonzero(ring)
        if np.any(lab[fs] >= 0):
            raise Stuck(f"the faces around hole {hole} touch another hole.")
        if len(ids) == 1:
            lab[fs] = ids[0]
        else:
            # nearest arc by the mean distance of the face's corners, ties to the lower order
            cost = np.stack([D[i][F[fs]].mean(axis=1) for i in ids])
            lab[fs] = np.asarray(ids)[np.argmin(cost, axis=0)]
            for i in ids:  # an arc's own hole edges stay with it
                vs = gens[i][0]
                own = np.isin(F[fs], vs).sum(axis=1) >= 2
                lab[fs[own]] = i
    # faces per vertex, lowest id first
    order = np.argsort(F.ravel(), kind="stable")
    vstart = np.searchsorted(F.ravel()[order], np.arange(mesh.n_vertices + 1))
    for i, (vs, hole, _) in enumerate(gens):
        if hole >= 0:
            continue
        v = int(vs[0])
        cand = np.sort(order[vstart[v] : vstart[v + 1]] // 3)
        cand = cand[lab[cand] < 0]
        if cand.size == 0:
            raise Stuck(f"point generator {i} sits on a seeded face.")
        lab[cand[0]] = i
    return lab


def offsets(cost: np.ndarray, fw: np.ndarray, seed: np.ndarray, scale: float, rounds: int = OFFSET_ROUNDS) -> np.ndarray:
    """(k,) additive offsets o with argmin_g cost[g, f] + o_g (seeded faces fixed) giving every
    cell about Σw/k of the face weight fw; the most even of the rounds is kept."""
    k = cost.shape[0]
    free = seed < 0
    cf, wf = cost[:, free], fw[free]
    base = np.bincount(seed[~free], weights=fw[~free], minlength=k)
    target = fw.sum() / k
    off = np.zeros(k)
    best, best_worst = off.copy(), np.inf
    # Rprop: one step size per cell, grown while its excess keeps its sign, halved on a flip
    step = np.full(k, 0.05 * scale)
    prev = np.zeros(k)
    for _ in range(rounds):
        lab = np.argmin(cf + off[:, None], axis=0)
        W = base + np.bincount(lab, weights=wf, minlength=k)
        worst = W.max() / target
        if worst < best_worst:
            best, best_worst = off.copy(), worst
        r = np.sign(np.round(W / target - 1.0, 4))
        flip = r * prev < 0
        step = np.where(flip, 0.5 * step, np.where(r * prev > 0, 1.2 * step, step))
        prev = r
        off = off + step * r
        off -= off.min()
    return best


class _Regions:
    """Face labels with per-vertex counts of each cell's faces (and of each group's: the L disk
    cells of one hole form a group whose union must stay an annulus)."""

    def __init__(self, F, nb, lab, group, n, boundary):
        star = np.bincount(np.asarray(F).ravel(), minlength=n)
        star[np.asarray(boundary, dtype=np.int64)] = -1  # a boundary vertex's fan never closes
        self.star = star.tolist()  # faces around each vertex (−1 on the boundary)
        self.F = F.tolist()
        self.nb = nb.tolist()
        self.lab = lab.tolist()
        self.group = list(group)
        self.k = len(group)
        self.ng = max(group) + 1 if group else 0
        self.multi = [sum(1 for g in group if g == G) > 1 for G in range(self.ng)]
        self.vc = [dict() for _ in range(n)]  # vertex -> {cell: faces}
        self.vg = [dict() for _ in range(n)]  # vertex -> {group: faces}
        for f, g in enumerate(self.lab):
            if g >= 0:
                self._count(f, g, 1)

    def _count(self, f, g, s):
        G = self.group[g]
        for v in self.F[f]:
            d = self.vc[v]
            d[g] = d.get(g, 0) + s
            if d[g] == 0:
                del d[g]
            e = self.vg[v]
            e[G] = e.get(G, 0) + s
            if e[G] == 0:
                del e[G]

    def _glab(self, h):
        g = self.lab[h]
        return -1 if g < 0 else self.group[g]

    def _can_add(self, f, g, G, use_group):
        Ff, nbf = self.F[f], self.nb[f]
        if use_group:
            e = [i for i in range(3) if nbf[i] >= 0 and self._glab(nbf[i]) == G]
            vset = self.vg
            key = G
        else:
            e = [i for i in range(3) if nbf[i] >= 0 and self.lab[nbf[i]] == g]
            vset = self.vc
            key = g
        if len(e) == 2:
            return True
        if len(e) != 1:
            return False
        c = Ff[(e[0] + 2) % 3]
        return key not in vset[c]

    def can_add(self, f, g):
        G = self.group[g]
        if not self._can_add(f, g, G, False):
            return False
        return not self.multi[G] or self._can_add(f, g, G, True)

    def _can_remove(self, f, g, G, use_group):
        Ff, nbf = self.F[f], self.nb[f]
        if use_group:
            e = [i for i in range(3) if nbf[i] >= 0 and self._glab(nbf[i]) == G]
            vset, key = self.vg, G
        else:
            e = [i for i in range(3) if nbf[i] >= 0 and self.lab[nbf[i]] == g]
            vset, key = self.vc, g
        if len(e) == 1:
            c = Ff[(e[0] + 2) % 3]
            return vset[c].get(key, 0) == 1  # f is the cell's only face at c
        if len(e) == 2:
            i, j = e
            b = Ff[(i + 1) % 3] if (i + 1) % 3 == j else Ff[i]  # the vertex the two edges share
            # b must be inside the cell: every face around it in the cell (then removing f
            # leaves one fan); count faces of the cell at b against b's face count
            return self._interior(b, key, use_group)
        return False

    def _interior(self, b, key, use_group):
        vset = self.vg if use_group else self.vc
        return vset[b].get(key, 0) == self.star[b]

    def can_remove(self, f, to=-1):
        """Whether f can leave its cell (and its group, unless `to` is in the same group)."""
        g = self.lab[f]
        G = self.group[g]
        if not self._can_remove(f, g, G, False):
            return False
        if not self.multi[G] or (to >= 0 and self.group[to] == G):
            return True
        return self._can_remove(f, g, G, True)

    def set(self, f, g):
        old = self.lab[f]
        if old >= 0:
            self._count(f, old, -1)
        self.lab[f] = g
        self._count(f, g, 1)


def grow(F, nb, seed_lab, group, cost_of, fw, cap, n, boundary):
    """Topology-preserving region growing from `seed_lab` in priority order cost_of(g, f).

    Faces a full cell (weight ≥ cap) would take are held back until no cell below capacity can
    reach more; then they go to whoever can take them, in priority order. Raises Stuck if a face
    cannot be placed."""
    R = _Regions(F, nb, seed_lab, group, n, boundary)
    k = len(group)
    W = np.bincount(seed_lab[seed_lab >= 0], weights=fw[seed_lab >= 0], minlength=k).tolist()
    fwl = fw.tolist()
    heap = []
    lab = R.lab
    nbl = R.nb

    def push_around(f, g):
        for h in nbl[f]:
            if h >= 0 and lab[h] < 0:
                heapq.heappush(heap, (cost_of(g, h), h, g))

    for f in range(len(lab)):
        if lab[f] >= 0:
            push_around(f, lab[f])
    held = []
    for capped in (True, False):
        if not capped:
            for item in held:
                heapq.heappush(heap, item)
            held = []
        while heap:
            item = heapq.heappop(heap)
            _, f, g = item
            if lab[f] >= 0:
                continue
            if capped and W[g] + fwl[f] > cap:
                held.append(item)
                continue
            if not R.can_add(f, g):
                continue
            R.set(f, g)
            W[g] += fwl[f]
            push_around(f, g)
    left = sum(1 for g in lab if g < 0)
    if left:
        raise Stuck(f"{left} faces could not join a cell without changing its topology.")
    return R, np.asarray(W)


def _can_move(R: _Regions, f: int, q: int) -> bool:
    """Whether face f can leave its cell for the neighbouring cell q, both keeping their topology."""
    g = R.lab[f]
    if not R.can_remove(f, q):
        return False
    R.lab[f] = -1
    R._count(f, g, -1)
    ok = R.can_add(f, q)
    R.lab[f] = g
    R._count(f, g, 1)
    return ok


def _move(R: _Regions, fw, cost_of, locked, u: int, v: int, amount: float, border) -> float:
    """Move about `amount` of weight from cell u to its neighbour v, faces nearest v first (by
    cost_of(v, f) − cost_of(u, f)), the border advancing into u; returns the weight moved."""
    lab, nb = R.lab, R.nb
    heap = [(cost_of(v, f) - cost_of(u, f), f) for f in border]
    heapq.heapify(heap)
    moved = 0.0
    while heap and moved < amount:
        _, f = heapq.heappop(heap)
        if lab[f] != u or fw[f] > 2 * (amount - moved) + 1e-12:
            continue
        if not _can_move(R, f, v):
            continue
        R.set(f, v)
        moved += fw[f]
        for h in nb[f]:
            if h >= 0 and lab[h] == u and not locked[h]:
                heapq.heappush(heap, (cost_of(v, h) - cost_of(u, h), h))
    return moved


def diffuse(R: _Regions, fw: np.ndarray, cost_of, target: float, locked: np.ndarray,
            rounds: int = DIFFUSE_ROUNDS, tol: float = 1e-3) -> np.ndarray:
    """Diffusion load balancing of the cells (ours): the flows x_uv = φ_u − φ_v on the cell
    adjacency graph with L φ = W − target (the least-squares flow that evens the weights) are
    carried out by moving border faces (topology kept on both sides), repeated until every cell
    is within tol of target or nothing moves. Returns the cell weights."""
    k = R.k
    fwl = fw.tolist()
    nb = np.asarray(R.nb)
    for _ in range(rounds):
        lab = np.asarray(R.lab)
        W = np.bincount(lab, weights=fw, minlength=k)
        if W.max() <= target * (1 + tol):
            break
        fs, us, vs = [], [], []
        for i in range(3):
            h = nb[:, i]
            ok = (h >= 0) & ~locked
            ok[ok] = lab[h[ok]] != lab[ok]
            f = np.flatnonzero(ok)
            fs.append(f); us.append(lab[f]); vs.append(lab[h[f]])
        fs, us, vs = np.concatenate(fs), np.concatenate(us), np.concatenate(vs)
        A = np.zeros((k, k))
        A[us, vs] = 1.0
        A = np.maximum(A, A.T)
        L = np.diag(A.sum(axis=1)) - A
        phi = np.linalg.lstsq(L, W - target, rcond=None)[0]
        flows = sorted(((phi[u] - phi[v], u, v) for u in range(k) for v in range(k) if A[u, v] and phi[u] > phi[v]),
                       key=lambda t: (-t[0], t[1], t[2]))
        key = us * k + vs
        order = np.lexsort((fs, key))
        key_s, f_s = key[order], fs[order]
        total = 0.0
        for x, u, v in flows:
            lo, hi = np.searchsorted(key_s, [u * k + v, u * k + v + 1])
            border = np.unique(f_s[lo:hi]).tolist()
            total += _move(R, fwl, cost_of, locked, u, v, x, border)
        if total == 0.0:
            break
    return np.bincount(np.asarray(R.lab), weights=fw, minlength=k)


def balanced_labels(mesh, G, gens, vweight: np.ndarray | None = None) -> np.ndarray:
    """(m,) face labels of balanced admissible cells for the generators `gens` (see module doc).
    Raises Stuck when the growth cannot keep every cell's topology."""
    F = mesh.faces
    n, k = mesh.n_vertices, len(gens)
    nb, seed, cost, group = _cells(mesh, G, gens)
    vw = vertex_weights(n, mesh.boundary_vertices) if vweight is None else np.asarray(vweight, float)
    fw = face_weights(F, vw)
    from poricov.mapper.laplacian import face_areas

    scale = float(np.sqrt(face_areas(mesh.vertices, F).sum() / k))
    off = offsets(cost, fw, seed, scale)
    pri = (cost + off[:, None]).tolist()
    cost_of = lambda g, f: pri[g][f]
    cap = fw.sum() / k
    R, W = grow(F, nb, seed, group, cost_of, fw, cap, n, mesh.boundary_vertices)
    diffuse(R, fw, cost_of, cap, seed >= 0)
    return np.asarray(R.lab, dtype=np.int64)


def grown_labels(mesh, G, gens) -> np.ndarray:
    """(m,) face labels of the geodesic Voronoi cells grown under the same topology rule (steps 1
    and 3 without offsets or capacity): every face joins, nearest generator first, a cell that
    stays a disk or an annulus around its hole — the plain cells, whose faces take the majority
    label of their vertices, come apart between holes 0.02 apart. Raises Stuck as grow does."""
    F = mesh.faces
    nb, seed, cost, group = _cells(mesh, G, gens)
    pri = cost.tolist()
    fw = np.ones(F.shape[0])
    R, _ = grow(F, nb, seed, group, lambda g, f: pri[g][f], fw, np.inf, mesh.n_vertices, mesh.boundary_vertices)
    return np.asarray(R.lab, dtype=np.int64)


def _cells(mesh, G, gens):
    """What growing cells for `gens` starts from: (face neighbours, seed faces, (k, m) cost of
    each face to each generator — the mean of its vertices' graph distances —, cell group of
    each generator: the generators of one hole share its annulus). Raises Stuck when the edge
    graph is not connected."""
    F = mesh.faces
    D = np.stack([dijkstra(G, indices=np.asarray(vs), min_only=True) for vs, _, _ in gens])
    if not np.all(np.isfinite(D)):
        raise Stuck("the mesh edge graph is not connected.")
    nb = face_neighbours(F)
    seed = seeds(mesh, gens, D, nb)
    cost = np.zeros((len(gens), F.shape[0]))
    for c in range(3):
        cost += D[:, F[:, c]]
    cost /= 3.0
    group, gid = [], {}
    for vs, hole, _ in gens:
        key = ("h", hole) if hole >= 0 else ("p", len(group))
        gid.setdefault(key, len(gid))
        group.append(gid[key])
    return nb, seed, cost, group
