"""Step 1 (paper §3.A): an admissible partition of S into M patches by geodesic Voronoi cells.

Generators: each star-shaped hole's boundary loop (its cell is an annulus, Type II); a hole that
is not star-shaped gets L ≥ 2 arcs of its loop as generators (L disk cells around it, Type I,
welded in step 3); extra point generators by farthest-point sampling bring the count up to M
(disk cells, Type I). A disk (no holes) has nothing to cut around: the fewest admissible is one
Type I patch, and further point generators start from the one farthest from its rim. Distances are graph geodesics on the mesh edges (scipy.sparse.csgraph).
Ours, not the paper's: the cells are balanced (poricov.mapper.patches.balance: capacity offsets on the
geodesic distance fields, then region growing and diffusion balancing that only ever move a face
when both cells keep their topology), so every patch's private unknowns are at most 1/M of the
whole; if that growth gets stuck, the Voronoi cells grown under the same topology rule without
balancing (holes 0.02 apart keep their annuli), and only if that is stuck too the plain cells
(faces take the majority label of their vertices, stray fragments merged into the neighbour
they touch most). Admissibility is *checked*
per patch (Euler characteristic, boundary loops, manifold vertices, and for a non-star-shaped
hole the union of its L disks an annulus around it) rather than assumed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, dijkstra

from poricov.mapper.mesh import SurfaceMesh

from .balance import balanced_labels, grown_labels

TYPE_DISK = 1
TYPE_ANNULUS = 2
# Arcs a non-star-shaped hole's loop is cut into (the paper: L = |V_k| ≥ 2).
DEFAULT_SPLIT = 2


@dataclass(frozen=True)
class Patch:
    """One patch S_p as a sub-mesh of S (global vertex ids kept for the correspondence).

    id       : patch id p.
    kind     : TYPE_DISK (I) or TYPE_ANNULUS (II).
    hole     : hole index j (mesh.loops[j + 1]) of a Type II patch or of a disk patch cut from
               a non-star-shaped hole's cell; −1 for a free disk patch.
    order    : position of a cut disk patch around its hole (0..L−1), else 0.
    faces    : (m_p,) int64 global face ids.
    vertices : (n_p,) int64 global vertex ids, ascending; local vertex i is vertices[i].
    F        : (m_p, 3) int64 faces in local indices.
    loops    : boundary loops in local indices, surface on the left; for Type II loops[0] is
               the hole loop and loops[1] the rest.
    """

    id: int
    kind: int
    hole: int
    order: int
    faces: np.ndarray
    vertices: np.ndarray
    F: np.ndarray
    loops: tuple

    def local(self, global_ids: np.ndarray) -> np.ndarray:
        """Local indices of global vertex ids (all must belong to the patch)."""
        idx = np.searchsorted(self.vertices, global_ids)
        if np.any(idx >= self.vertices.size) or np.any(self.vertices[np.minimum(idx, self.vertices.size - 1)] != global_ids):
            raise ValueError(f"vertices not in patch {self.id}")
        return idx


@dataclass(frozen=True)
class Interface:
    """γ_uv = ∂S_u ∩ ∂S_v (u < v): shared vertices with their local index in each patch.

    vertices : (q,) int64 global ids, ascending.  local_u, local_v : (q,) int64.
    edges    : (e, 2) int64 global vertex ids of the shared edges (the curve(s) themselves).
    """

    u: int
    v: int
    vertices: np.ndarray
    local_u: np.ndarray
    local_v: np.ndarray
    edges: np.ndarray


@dataclass(frozen=True)
class Decomposition:
    """The partition: patches, interfaces, adjacency, and the assignment of patches to agents.

    face_patch   : (m,) int64 patch of every face (each face in exactly one patch).
    patches      : tuple of Patch, by id.
    interfaces   : tuple of Interface, by (u, v).
    adjacency    : (E, 2) int64 pairs u < v of patches sharing at least one edge.
    star_shaped  : (k,) bool, which holes were treated as star-shaped.
    patch_agent  : (M,) int64 the agent that computes each patch.
    agent_patches: (N + 1,) int64 offsets into agent_order: agent a serves
                   agent_order[agent_patches[a]:agent_patches[a + 1]] (N > M: several agents
                   share a patch, the lowest-numbered computes it, the others mirror it).
    agent_order  : (·,) int64 patch ids.
    balanced     : whether the cells are the balanced ones (poricov.mapper.patches.balance) or, because
                   the balanced growth got stuck (or balance=False), the unbalanced Voronoi cells.
    """

    face_patch: np.ndarray
    patches: tuple
    interfaces: tuple
    adjacency: np.ndarray
    star_shaped: np.ndarray
    patch_agent: np.ndarray
    agent_patches: np.ndarray
    agent_order: np.ndarray
    balanced: bool = False

    @property
    def n_patches(self) -> int:
        return len(self.patches)


def edge_graph(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """(n, n) symmetric sparse matrix of Euclidean edge lengths."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    n = V.shape[0]
    G = sp.coo_matrix((w, (e[:, 0], e[:, 1])), shape=(n, n))
    return (G + G.T).tocsr()


def hole_is_star_shaped(V: np.ndarray, loop: np.ndarray) -> bool:
    """Whether the hole loop, projected on its best-fit plane, is a star-shaped polygon."""
    from poricov.mapper.surface import is_star_shaped

    P = V[loop] - V[loop].mean(axis=0)
    _, _, vt = np.linalg.svd(P, full_matrices=False)
    return is_star_shaped(P @ vt[:2].T)


def boundary_loops(F: np.ndarray) -> tuple[list[np.ndarray], bool]:
    """Boundary loops of a face set (vertex ids as in F, surface on the left) and whether every
    boundary vertex has exactly one outgoing boundary half-edge (else chaining is ambiguous)."""
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    n = int(F.max()) + 1 if F.size else 0
    key = he[:, 0] * n + he[:, 1]
    rev = he[:, 1] * n + he[:, 0]
    bnd = he[~np.isin(key, rev)]
    manifold = np.unique(bnd[:, 0]).size == bnd.shape[0]
    nxt = dict(zip(bnd[:, 0].tolist(), bnd[:, 1].tolist()))
    loops, seen = [], set()
    for start in sorted(nxt):
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.array(loop, dtype=np.int64))
    return loops, manifold


def patch_topology(F: np.ndarray) -> tuple[int, int, bool]:
    """(Euler characteristic, boundary loops, vertex-manifold and edge-connected) of a face set."""
    verts = np.unique(F)
    e = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    chi = verts.size - e.shape[0] + F.shape[0]
    loops, manifold = boundary_loops(F)
    ok = manifold and _face_components(F)[0] == 1
    # vertex-manifold interior: every vertex's faces form one fan (checked via loops count above
    # for boundary vertices; an interior vertex touching the boundary twice shows as non-manifold)
    return chi, len(loops), ok


def _face_components(F: np.ndarray) -> tuple[int, np.ndarray]:
    """Edge-connected components of a face set."""
    m = F.shape[0]
    a, b = _face_adjacency(F)
    A = sp.coo_matrix((np.ones(a.size), (a, b)), shape=(m, m))
    return connected_components(A, directed=False)


def _face_adjacency(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs (f, g) of faces sharing an edge."""
    m = F.shape[0]
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    fid = np.tile(np.arange(m), 3)
    key = np.sort(he, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    k = key[order]
    same = np.all(k[1:] == k[:-1], axis=1)
    return fid[order][:-1][same], fid[order][1:][same]


def _generators(mesh: SurfaceMesh, G, n_patches: int | None, star: np.ndarray, split: int):
    """Generator list: (vertex ids, hole, order) per generator."""
    gens = []
    for j, loop in enumerate(mesh.holes):
        if star[j]:
            gens.append((np.asarray(loop), j, 0))
        else:
            b = len(loop)
            cuts = np.linspace(0, b, split + 1).round().astype(int)
            for l in range(split):
                gens.append((np.asarray(loop[cuts[l] : cuts[l + 1]]), j, l))
    # a disk (no holes) is one Type I patch: nothing to cut around
    base = max(len(gens), 1)
    M = base if n_patches is None else int(n_patches)
    if M < base:
        raise ValueError(
            f"an admissible partition of this surface needs at least {base} patches "
            f"({mesh.n_holes} holes, {int(np.sum(~star))} of them not star-shaped and cut into {split}); got {M}."
        )
    if M > len(gens):
        # farthest from the hole loops; on a disk the first point is the farthest from its rim
        sources = np.concatenate([g[0] for g in gens]) if gens else np.asarray(mesh.outer)
        d = dijkstra(G, indices=sources, min_only=True)
        for _ in range(M - len(gens)):
            v = int(np.argmax(d))  # farthest point (ties: lowest id, deterministic)
            gens.append((np.array([v]), -1, 0))
            d = np.minimum(d, dijkstra(G, indices=[v], min_only=True))
    return gens


def _assign_faces(mesh: SurfaceMesh, G, gens, offsets: np.ndarray | None = None) -> np.ndarray:
    """Face labels of the (additively weighted) geodesic Voronoi cells: vertex v goes to the
    generator minimising offset_g + d(v, g); hole-loop vertices always to their own generator."""
    n = mesh.n_vertices
    k = len(gens)
    off = np.zeros(k) if offsets is None else np.asarray(offsets, float)
    off = off - off.min()
    scale = float(G.data.mean())
    # one super-node per generator, joined to its vertices by an edge of length offset (csgraph
    # drops explicit zeros, hence the tiny floor)
    rows = np.concatenate([np.full(len(g[0]), n + i) for i, g in enumerate(gens)])
    cols = np.concatenate([g[0] for g in gens])
    w = np.concatenate([np.full(len(g[0]), off[i] + 1e-12 * scale) for i, g in enumerate(gens)])
    Gs = sp.bmat([[G, None], [sp.coo_matrix((w, (rows - n, cols)), shape=(k, n)), sp.csr_matrix((k, k))]]).tocsr()
    d, _, sources = dijkstra(Gs, directed=True, indices=np.arange(n, n + k), min_only=True, return_predecessors=True)
    vlab = (sources[:n] - n).astype(np.int64)
    d = d[:n]
    for i, (vs, hole, _) in enumerate(gens):
        if hole >= 0:
            vlab[vs] = i
            d[vs] = 0.0
    F = mesh.faces
    fl = vlab[F]
    face = np.where(fl[:, 1] == fl[:, 2], fl[:, 1], fl[:, 0])  # majority of the three labels
    allbad = (fl[:, 0] != fl[:, 1]) & (fl[:, 1] != fl[:, 2]) & (fl[:, 0] != fl[:, 2])
    nearest = fl[np.arange(F.shape[0]), np.argmin(d[F], axis=1)]
    return np.where(allbad, nearest, face).astype(np.int64)


def _merge_fragments(F: np.ndarray, face_label: np.ndarray, keep_faces: dict, fa, fb) -> np.ndarray:
    """Give every edge-connected fragment of a cell but its main one to the neighbour it touches most."""
    lab = face_label.copy()
    for _ in range(50):
        changed = False
        for c in np.unique(lab):
            idx = np.flatnonzero(lab == c)
            ncomp, comp = _face_components(F[idx])
            if ncomp == 1:
                continue
            sizes = np.bincount(comp)
            main = int(np.argmax(sizes))
            if c in keep_faces:  # the component holding the generator's own faces
                hit = np.isin(idx, keep_faces[c])
                if hit.any():
                    main = int(np.bincount(comp[hit], minlength=ncomp).argmax())
            for k in range(ncomp):
                if k == main:
                    continue
                frag = idx[comp == k]
                inf = np.zeros(lab.size, bool)
                inf[frag] = True
                nb = np.concatenate([lab[fb[inf[fa] & ~inf[fb]]], lab[fa[inf[fb] & ~inf[fa]]]])
                nb = nb[nb != c]
                if nb.size:
                    lab[frag] = np.bincount(nb).argmax()
                    changed = True
        if not changed:
            break
    return lab


def decompose(
    mesh: SurfaceMesh,
    n_patches: int | None = None,
    n_agents: int | None = None,
    split: int = DEFAULT_SPLIT,
    star_shaped: np.ndarray | None = None,
    balance: bool = True,
    vertex_weight: np.ndarray | None = None,
) -> Decomposition:
    """Admissible geodesic-Voronoi partition of a validated mesh (paper §3.A).

    n_patches   : M (default: the fewest admissible — one per star-shaped hole, `split` per other;
                  on a disk, k = 0, one Type I patch).
    n_agents    : N (default M); patches are dealt to agents in BFS order of the adjacency graph,
                  contiguous runs of about equal face count; with N > M agents share patches.
    split       : L ≥ 2, disk patches around a hole that is not star-shaped.
    star_shaped : (k,) bool override of the star-shapedness test.
    balance     : balanced admissible cells (poricov.mapper.patches.balance, ours): every cell about 1/M
                  of the unknowns, grown so each stays a disk or an annulus around its hole.
                  False, or if that growth gets stuck: the Voronoi cells grown under the same
                  topology rule without balancing (balance.grown_labels); if that is stuck
                  too, the plain cells.
    vertex_weight : (n,) weight per vertex the balance evens out (default 1 each, the vertex
                  count: keeps the private Schur blocks — Laplacian or angle correction — and the
                  local maps' solves, interface included, nearest 1/M, measured on peaks_7,
                  alex_3, lion_5 and the 200k surface; balance.vertex_weights gives the angle
                  correction's unknowns, 2 inside and 1 on the boundary).
    Raises ValueError if a cell comes out neither a disk nor an annulus around one hole.
    """
    if split < 2:
        raise ValueError(f"a non-star-shaped hole is cut into L ≥ 2 patches, got split={split}.")
    V, F = mesh.vertices, mesh.faces
    G = edge_graph(V, F)
    star = (np.array([hole_is_star_shaped(V, l) for l in mesh.holes], bool) if star_shaped is None
            else np.asarray(star_shaped, bool))
    gens = _generators(mesh, G, n_patches, star, split)
    fa, fb = _face_adjacency(F)
    # the faces on a generator's own hole edges anchor its main component
    keep = {}
    for i, (vs, hole, _) in enumerate(gens):
        if hole >= 0:
            keep[i] = np.flatnonzero(np.isin(F, vs).sum(axis=1) >= 2)
    patches, balanced = None, False
    if balance:
        try:
            weight = np.ones(mesh.n_vertices) if vertex_weight is None else vertex_weight
            label = balanced_labels(mesh, G, gens, weight)
            patches = _build_patches(mesh, gens, label, star)
            balanced = True
        except ValueError:
            patches = None  # the plain cells below (checked there)
    if patches is None:
        try:
            label = grown_labels(mesh, G, gens)
            patches = _build_patches(mesh, gens, label, star)
        except ValueError:
            patches = None  # the plain cells below (checked there)
    if patches is None:
        label = _merge_fragments(F, _assign_faces(mesh, G, gens), keep, fa, fb)
        patches = _build_patches(mesh, gens, label, star)
    interfaces, adjacency = _interfaces(F, label, patches, fa, fb)
    M = len(patches)
    N = M if n_agents is None else int(n_agents)
    if N < 1:
        raise ValueError(f"need at least one agent, got {N}.")
    patch_agent, agent_patches, agent_order = _assign_agents(patches, adjacency, N)
    return Decomposition(label, tuple(patches), interfaces, adjacency, star, patch_agent, agent_patches, agent_order,
                         balanced)


def _build_patches(mesh, gens, label, star):
    F = mesh.faces
    patches = []
    for i, (vs, hole, order) in enumerate(gens):
        faces = np.flatnonzero(label == i)
        if faces.size == 0:
            raise ValueError(f"generator {i} got an empty cell; use fewer patches.")
        verts = np.unique(F[faces])
        Fl = np.searchsorted(verts, F[faces])
        chi, nloops, ok = patch_topology(Fl)
        loops, _ = boundary_loops(Fl)
        if hole >= 0 and star[hole]:
            kind = TYPE_ANNULUS
            hole_set = set(np.searchsorted(verts, mesh.holes[hole]).tolist())
            inner = [l for l in loops if set(l.tolist()) == hole_set]
            if not (ok and chi == 0 and nloops == 2 and len(inner) == 1):
                raise ValueError(f"patch {i} (hole {hole}) is not an annulus around its hole "
                                 f"(χ={chi}, {nloops} boundary loops); try another patch count.")
            loops = inner + [l for l in loops if set(l.tolist()) != hole_set]
        else:
            kind = TYPE_DISK
            if not (ok and chi == 1 and nloops == 1):
                raise ValueError(f"patch {i} is not a disk (χ={chi}, {nloops} boundary loops); "
                                 f"try another patch count.")
        patches.append(Patch(i, kind, hole, order, faces, verts, Fl, tuple(loops)))
    for j in np.flatnonzero(~np.asarray(star, bool)):
        # the L disk cells of a non-star-shaped hole weld into one annulus around it (step 3)
        faces = np.concatenate([p.faces for p in patches if p.hole == j])
        verts = np.unique(F[faces])
        Fl = np.searchsorted(verts, F[faces])
        chi, nloops, ok = patch_topology(Fl)
        loops, _ = boundary_loops(Fl)
        hole_set = set(np.searchsorted(verts, mesh.holes[j]).tolist())
        if not (ok and chi == 0 and nloops == 2 and any(set(l.tolist()) == hole_set for l in loops)):
            raise ValueError(f"the disk patches around hole {j} do not form an annulus around it "
                             f"(χ={chi}, {nloops} boundary loops); try another patch count.")
    return patches


def _interfaces(F, label, patches, fa, fb):
    cross = label[fa] != label[fb]
    a, b = fa[cross], fb[cross]
    pairs = np.sort(np.column_stack([label[a], label[b]]), axis=1)
    # the shared edge of faces a and b
    out = []
    adjacency = np.unique(pairs, axis=0) if pairs.size else np.zeros((0, 2), np.int64)
    for u, v in adjacency:
        shared = np.intersect1d(patches[u].vertices, patches[v].vertices)
        sel = (pairs[:, 0] == u) & (pairs[:, 1] == v)
        edges = []
        for f, g in zip(a[sel], b[sel]):
            e = np.intersect1d(F[f], F[g])
            edges.append(e)
        edges = np.array(edges, dtype=np.int64).reshape(-1, 2)
        out.append(Interface(int(u), int(v), shared, patches[u].local(shared), patches[v].local(shared), edges))
    return tuple(out), adjacency.astype(np.int64)


def _assign_agents(patches, adjacency, N):
    M = len(patches)
    A = sp.coo_matrix((np.ones(len(adjacency)), (adjacency[:, 0], adjacency[:, 1])), shape=(M, M)) if len(adjacency) else sp.coo_matrix((M, M))
    A = (A + A.T).tocsr()
    order, seen = [], np.zeros(M, bool)
    for s in range(M):  # BFS from the lowest id in each component, neighbours ascending
        if seen[s]:
            continue
        queue, seen[s] = [s], True
        while queue:
            p = queue.pop(0)
            order.append(p)
            for q in sorted(A.indices[A.indptr[p] : A.indptr[p + 1]].tolist()):
                if not seen[q]:
                    seen[q] = True
                    queue.append(q)
    order = np.array(order, dtype=np.int64)
    if N >= M:
        served = [[int(order[a % M])] for a in range(N)]
    else:
        w = np.array([patches[p].faces.size for p in order], float)
        cum = np.cumsum(w) / w.sum()
        agent_of = np.minimum((np.concatenate([[0.0], cum[:-1]]) * N + 1e-9).astype(int), N - 1)
        # every agent at least one patch: fix empty agents by shifting the cut points
        agent_of = np.maximum.accumulate(np.minimum(agent_of, np.arange(M)))
        agent_of = np.minimum(agent_of, N - (M - np.arange(M)))
        agent_of = np.maximum(agent_of, 0)
        served = [[int(p) for p in order[agent_of == a]] for a in range(N)]
    patch_agent = np.full(M, -1, np.int64)
    for a, ps in enumerate(served):
        for p in ps:
            if patch_agent[p] < 0:
                patch_agent[p] = a
    offsets = np.cumsum([0] + [len(s) for s in served]).astype(np.int64)
    return patch_agent, offsets, np.array([p for s in served for p in s], dtype=np.int64)
