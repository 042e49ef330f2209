"""Step 2 (paper §3.C and the Riemann maps h of §3.B): per-patch maps that see only the patch.

disk_map    : a Type I patch onto the unit disk, h: S_p → D — harmonic (cotangent) extension
              of the boundary placed on ∂D by arc length (a discrete Riemann map up to the
              boundary correspondence; ours: the arc-length correspondence).
annulus_map : a Type II patch (or a welded ring ϑ_k) onto r < |z| < 1 with its conformal
              modulus: u harmonic, 0 on the hole loop and 1 on the other, flux Q = uᵀLu gives
              log(1/r) = 2π/Q; the angle is the harmonic function with a 2π jump across a cut
              from loop to loop and natural (Neumann) boundary conditions, so
              z = exp((2π/Q)(u − 1) + iθ) (the discrete conjugate-harmonic construction).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components, dijkstra

from poricov.mapper.laplacian import cotangent_laplacian


def record_solve(stats: dict | None, unknowns: int, interface: int = 0) -> None:
    """Count one local solve in `stats` (steps 2–5's local maps and Schwarz sweeps):
    largest_solve_unknowns  the largest solve, its interface unknowns included;
    largest_private_unknowns / interface_unknowns  the largest solve once its interface unknowns
                            (those at vertices the patch shares with another patch) are taken
                            off, and the interface unknowns that solve has.
    The goal's "at most 1/M of the reference's largest solve (plus interface)" is the second."""
    if stats is None:
        return
    unknowns, interface = int(unknowns), int(interface)
    stats["largest_solve_unknowns"] = max(stats.get("largest_solve_unknowns", 0), unknowns)
    if unknowns - interface > stats.get("largest_private_unknowns", -1):
        stats["largest_private_unknowns"] = unknowns - interface
        stats["interface_unknowns"] = interface


def _solve_dirichlet(L, fixed, values):
    n = L.shape[0]
    free = np.setdiff1d(np.arange(n), fixed)
    x = np.zeros((n,) + np.shape(values)[1:])
    x[fixed] = values
    if free.size:
        lu = spla.splu(L[free][:, free].tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True))
        x[free] = lu.solve(np.ascontiguousarray(-(L[free][:, fixed] @ values)))
    return x


def disk_map(V: np.ndarray, F: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """(n,) complex h(p) of a disk patch: V (n,3), F (m,3) local, loop its boundary (ccw)."""
    P = V[loop]
    seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
    t = 2 * np.pi * np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
    L = cotangent_laplacian(V, F)
    x = _solve_dirichlet(L, np.asarray(loop), np.column_stack([np.cos(t), np.sin(t)]))
    return x[:, 0] + 1j * x[:, 1]


def _cut_offsets(F: np.ndarray, n: int, inner: np.ndarray, outer: np.ndarray, V: np.ndarray) -> np.ndarray:
    """(m, 3) offsets (0 or 1) of each face corner: 1 on the corners left of a cut path from the
    inner loop to the outer loop, so θ_corner = θ_vertex + 2π·offset is single-valued per face."""
    e = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    is_in = np.zeros(n, bool); is_in[inner] = True
    is_out = np.zeros(n, bool); is_out[outer] = True
    he = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    key = set((he[:, 0] * n + he[:, 1]).tolist())
    bnd_edge = np.array([(a * n + b not in key) or (b * n + a not in key) for a, b in e])
    w = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    src, dst, ww = [], [], []
    for (a, b), wt, bd in zip(e, w, bnd_edge):
        if bd:
            continue
        for s, t in ((a, b), (b, a)):
            if not is_out[s] and not is_in[t]:
                src.append(s); dst.append(t); ww.append(wt)
    src += [n] * inner.size; dst += list(inner); ww += [1e-300] * inner.size  # super-source
    G = sp.coo_matrix((ww, (src, dst)), shape=(n + 1, n + 1)).tocsr()
    d, pred = dijkstra(G, indices=n, return_predecessors=True)
    end = int(outer[np.argmin(d[outer])])
    if not np.isfinite(d[end]):
        raise ValueError("annulus_map: no path from the inner to the outer loop.")
    path = [end]
    while pred[path[-1]] != n:
        path.append(int(pred[path[-1]]))
    path = path[::-1]
    cut = set()
    for a, b in zip(path[:-1], path[1:]):
        cut.add((min(a, b), max(a, b)))
    # corners (f, slot) joined across every non-cut interior edge → connected components
    m = F.shape[0]
    corner = lambda f, s: 3 * f + s
    pos = {}
    for f in range(m):
        for s in range(3):
            pos[(f, int(F[f, s]))] = s
    edge_faces = {}
    for f in range(m):
        for s in range(3):
            a, b = int(F[f, s]), int(F[f, (s + 1) % 3])
            edge_faces.setdefault((min(a, b), max(a, b)), []).append(f)
    ra, rb = [], []
    for (a, b), fs in edge_faces.items():
        if len(fs) != 2 or (a, b) in cut:
            continue
        f, g = fs
        for v in (a, b):
            ra.append(corner(f, pos[(f, v)])); rb.append(corner(g, pos[(g, v)]))
    A = sp.coo_matrix((np.ones(len(ra)), (ra, rb)), shape=(3 * m, 3 * m))
    _, comp = connected_components(A, directed=False)
    # left side of the oriented cut a→b: the face holding half-edge a→b
    left = set()
    for a, b in zip(path[:-1], path[1:]):
        for f in edge_faces[(min(a, b), max(a, b))]:
            for s in range(3):
                if int(F[f, s]) == a and int(F[f, (s + 1) % 3]) == b:
                    left.add(int(comp[corner(f, s)]))
                    left.add(int(comp[corner(f, (s + 1) % 3)]))
    off = np.isin(comp, list(left)).reshape(m, 3).astype(float)
    on_path = np.zeros(n, bool); on_path[path] = True
    off[~on_path[F]] = 0.0
    return off


def annulus_map(V: np.ndarray, F: np.ndarray, inner: np.ndarray, outer: np.ndarray,
                parts: list | None = None, stats: dict | None = None,
                shared: np.ndarray | None = None, measure_parts: list | None = None,
                angle_parts: list | None = None) -> tuple[np.ndarray, float]:
    """((n,) complex f(p), r) of an annulus patch onto r < |z| < 1 (paper eq. annulus).

    V (n,3), F (m,3) local; inner : the hole loop (→ |z| = r), outer : the other loop (→ |z| = 1).
    r is the discrete conformal modulus exp(−2π/Q), Q the flux of the harmonic measure u.
    parts : for a welded ring ϑ_k, the (local) face ids of each of its patches: the two Laplace
            solves then go patch by patch (poricov.mapper.patches.schur), no solve larger than one
            patch's private block.
    stats : if given, this map's solves are counted in it (record_solve).
    shared : (n,) bool, the vertices the patch shares with other patches (for the interface
            unknowns of the angle solve, whose unknowns are all vertices but one).
    measure_parts, angle_parts : for a single patch (parts None or one part), (local) face ids
            of two or more parts of it (e.g. _halves): the harmonic measure's / the angle's
            solve then goes part by part through the interface Schur complement
            (poricov.mapper.patches.schur), each part factorising only its private unknowns — the same
            map to rounding, no solve larger than one part's private block (ours: the bound of
            algorithm3.paper_map; annulus_solve_sizes gives the whole solves' sizes to decide it).
    """
    n = V.shape[0]
    inner, outer = np.asarray(inner), np.asarray(outer)
    L = cotangent_laplacian(V, F)
    fixed = np.concatenate([inner, outer])
    system = None
    u_values = np.concatenate([np.zeros(inner.size), np.ones(outer.size)])
    if parts is not None and len(parts) > 1:
        system = _parts_system(V, F, parts, np.concatenate([fixed, [0]]), "ring annulus map")
        u = system.solve(np.zeros(n), fixed, u_values)
        # private blocks only; a ring patch meets the patches outside the ring on the outer loop,
        # which is fixed, so no interface unknown is in them
        record_solve(stats, system.largest_patch_unknowns, 0)
    else:
        if measure_parts is not None and len(measure_parts) > 1:
            by_parts = _parts_system(V, F, measure_parts, fixed, "annulus map by parts: harmonic measure")
            _record_parts(stats, by_parts, shared)
            u = by_parts.solve(np.zeros(n), fixed, u_values)
        else:
            u = _solve_dirichlet(L, fixed, u_values)
            record_solve(stats, *annulus_solve_sizes(n, inner, outer, shared)["measure"])  # both loops fixed
    Q = float(u @ (L @ u))
    s = 2 * np.pi / Q
    off = 2 * np.pi * _cut_offsets(F, n, inner, outer, V)
    # Dirichlet energy of θ with corner offsets: L θ = −r, r_a = Σ_edges w (o_a − o_b)
    from poricov.mapper.laplacian import cotangent_weights

    w = cotangent_weights(V, F)
    r = np.zeros(n)
    for k in range(3):
        i, j = (k + 1) % 3, (k + 2) % 3  # edge opposite corner k
        d = w[:, k] * (off[:, i] - off[:, j])
        np.add.at(r, F[:, i], d)
        np.add.at(r, F[:, j], -d)
    if system is not None:
        theta = system.solve(-r, np.array([0]), np.zeros(1))
    elif angle_parts is not None and len(angle_parts) > 1:
        # only vertex 0 kept: the interface system is the parts' cut (plus vertex 0)
        by_parts = _parts_system(V, F, angle_parts, np.array([0]), "annulus map by parts: angle")
        _record_parts(stats, by_parts, shared)
        theta = by_parts.solve(-r, np.array([0]), np.zeros(1))
    else:
        # θ: every vertex but vertex 0 (its Neumann loops free), interface vertices included
        record_solve(stats, *annulus_solve_sizes(n, inner, outer, shared)["angle"])
        free = np.arange(1, n)
        theta = np.zeros(n)
        lu = spla.splu(L[free][:, free].tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options=dict(SymmetricMode=True))
        theta[free] = lu.solve(-r[free])
    z = np.exp(s * (u - 1.0) + 1j * theta)
    # orientation: the patch's faces must keep their sense (θ might run clockwise)
    a, b, c = z[F[:, 0]], z[F[:, 1]], z[F[:, 2]]
    area = ((b - a).conj() * (c - a)).imag
    if np.sum(area < 0) > np.sum(area > 0):
        z = z.conj()
    return z, float(np.exp(-s))


def annulus_solve_sizes(n: int, inner: np.ndarray, outer: np.ndarray, shared: np.ndarray | None = None) -> dict:
    """(unknowns, interface unknowns) of annulus_map's two whole solves on one patch of n vertices:
    measure  the harmonic measure u, both loops fixed: n − |inner| − |outer|, no interface
             unknown (the loops are where a hole patch meets its neighbours);
    angle    θ, only vertex 0 fixed (natural boundary conditions on both loops): n − 1, of which
             those at `shared` vertices ((n,) bool) are interface unknowns — the hole loop's are
             not (it is surface boundary), so this solve has |inner| − 1 more private unknowns
             than the reference's Laplacian counts for the patch's vertices.

    Why the angle solve is split (algorithm3.paper_map): at 200k (welding_options.LARGE, no angle
    correction) the reference's largest solve is its Laplacian, n − b unknowns (b boundary
    vertices), and the cells are balanced on it, 1 per non-boundary vertex, so an annulus patch
    holds about (n − b)/M of them: its angle solve has those plus its hole loop minus one, and
    the 200k surface's largest at M = 6 was 33,328 private unknowns = 1.0071 ×
    (n − b)/M (0.9953 at M = 12). Solved in two halves (_halves) each half factorises about half
    of them, and the interface system is only the halves' cut."""
    inner, outer = np.asarray(inner), np.asarray(outer)
    angle_interface = 0 if shared is None else int(np.count_nonzero(np.asarray(shared, bool)[1:]))
    return dict(measure=(int(n - inner.size - outer.size), 0), angle=(int(n - 1), angle_interface))


def _parts_system(V: np.ndarray, F: np.ndarray, parts: list, kept: np.ndarray, stage: str):
    """The cotangent Laplacian of (V, F) as a DecomposedSystem over `parts` (local face ids)."""
    from .schur import DecomposedSystem

    dofs, mats = [], []
    for fs in parts:
        d = np.unique(F[fs])
        dofs.append(d)
        mats.append(cotangent_laplacian(V[d], np.searchsorted(d, F[fs])))
    return DecomposedSystem(V.shape[0], dofs, mats, kept=kept, stage=stage)


def _record_parts(stats: dict | None, system, shared: np.ndarray | None) -> None:
    """Count each part's private block (at shared vertices: interface unknowns) in stats."""
    at_shared = np.zeros(system.n, bool) if shared is None else np.asarray(shared, bool)
    for f in system.factors:
        record_solve(stats, f.P_idx.size, int(np.count_nonzero(at_shared[f.dofs[f.P_idx]])))


def conformal_map(V: np.ndarray, F: np.ndarray, stats: dict | None = None,
                  shared: np.ndarray | None = None, parts: list | None = None) -> np.ndarray:
    """(n,) complex free-boundary conformal map of a patch (any topology): the minimiser of the
    conformal energy E_C = E_D − A (least-squares conformal map) with two boundary vertices
    pinned at 0 and 1 (the first vertex of the longest loop and the one farthest from it).

    Ours, for step 2: the disk patches that belong to no hole (M above the admissible minimum)
    are mapped onto their own planar shape rather than onto D, so the similarities of step 4 can
    weld them (a disk map with arc-length boundary does not agree with its neighbours up to a
    similarity; the welding then shrinks it).

    stats, shared : if given, the solve is counted in stats (record_solve): 2n − 4 unknowns
    (both coordinates of every vertex, boundary included, but the 4 pinned values), of which the
    ones at `shared` vertices ((n,) bool: shared with other patches) are interface unknowns.

    parts : (local) face ids of two or more parts of the patch (e.g. _halves): the solve then
            goes part by part through the interface Schur complement (poricov.mapper.patches.schur),
            each part factorising only its private unknowns — the same map to rounding, no
            solve larger than one part's private block."""
    from .decomposition import boundary_loops

    n = V.shape[0]
    L = cotangent_laplacian(V, F)
    loops, _ = boundary_loops(F)
    pins = _conformal_pins(V, loops)
    rows, cols, vals = [], [], []
    for loop in loops:  # area form A = Σ_{a→b} ½ (x_a y_b − x_b y_a), surface on the left
        a, b = loop, np.roll(loop, -1)
        rows += [a, b]; cols += [b, a]; vals += [np.full(a.size, 0.5), np.full(a.size, -0.5)]
    P = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)).tocsr()
    H = sp.bmat([[L, -P], [P, L]]).tocsr()
    pv = np.array([0.0, 1.0, 0.0, 0.0])
    if parts is not None and len(parts) > 1:
        from .schur import DecomposedSystem

        dofs, mats = [], []
        for fs in parts:
            d = np.unique(F[fs])
            dofs.append(np.concatenate([d, n + d]))
            mats.append(conformal_energy_matrix(V[d], np.searchsorted(d, F[fs])))
        system = DecomposedSystem(2 * n, dofs, mats, kept=pins, stage="conformal map by parts")
        _record_parts(stats, system, None if shared is None else np.tile(np.asarray(shared, bool), 2))
        u = system.solve(np.zeros(2 * n), pins, pv)
        return u[:n] + 1j * u[n:]
    free = np.setdiff1d(np.arange(2 * n), pins)
    if stats is not None:
        record_solve(stats, *conformal_solve_size(V, F, shared, loops))
    u = np.zeros(2 * n)
    u[pins] = pv
    A = H[free][:, free].tocsc()
    lu = spla.splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    u[free] = lu.solve(-(H[free][:, pins] @ pv))
    return u[:n] + 1j * u[n:]


def _conformal_pins(V: np.ndarray, loops) -> np.ndarray:
    """conformal_map's 4 pinned unknowns: x and y of the first vertex of the longest loop and of
    the loop vertex farthest from it."""
    n = V.shape[0]
    longest = max(loops, key=len)
    p0 = int(longest[0])
    p1 = int(longest[np.argmax(np.linalg.norm(V[longest] - V[p0], axis=1))])
    return np.array([p0, p1, n + p0, n + p1])


def conformal_solve_size(V: np.ndarray, F: np.ndarray, shared: np.ndarray | None = None, loops=None) -> tuple[int, int]:
    """(unknowns, interface unknowns) of conformal_map's solve: 2n − 4, of which those at the
    `shared` vertices ((n,) bool) are interface unknowns."""
    from .decomposition import boundary_loops

    n = V.shape[0]
    if loops is None:
        loops, _ = boundary_loops(F)
    free = np.setdiff1d(np.arange(2 * n), _conformal_pins(V, loops))
    at_shared = np.zeros(2 * n, bool) if shared is None else np.tile(np.asarray(shared, bool), 2)
    return int(free.size), int(np.count_nonzero(at_shared[free]))


def _halves(V: np.ndarray, F: np.ndarray, faces: np.ndarray) -> list[np.ndarray]:
    """faces cut in two halves of equal face count across the principal axis of their centroids
    (sign fixed, ties by face id): deterministic."""
    c = V[F[faces]].mean(axis=1)
    _, _, vt = np.linalg.svd(c - c.mean(axis=0), full_matrices=False)
    axis = vt[0] * np.sign(vt[0][np.argmax(np.abs(vt[0]))])
    order = faces[np.lexsort((faces, (c - c.mean(axis=0)) @ axis))]
    k = order.size // 2
    return [np.sort(order[:k]), np.sort(order[k:])]


def conformal_energy_matrix(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """(2n, 2n) H with E_C(u) = E_D − A = ½ uᵀ H u, u = (x, y): the cotangent Laplacian on both
    coordinates and the signed area Σ_faces ½ (x_a y_b − x_b y_a) over each face's half-edges."""
    n = V.shape[0]
    L = cotangent_laplacian(V, F)
    a = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    b = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    P = sp.coo_matrix((np.full(a.size, 0.5), (a, b)), shape=(n, n)).tocsr()
    P = P - P.T  # x_Bᵀ P y_B = A with P[a, b] = ½ per half-edge, antisymmetrised
    return sp.bmat([[L, -P], [P, L]]).tocsr()


class SchwarzSmoother:
    """Overlapping multiplicative Schwarz sweeps on the free-boundary conformal energy (ours,
    after the global welding of step 4): each patch, grown by `overlap` rings of faces, minimises
    E_C over its vertices whose faces all lie in it, the rest held at the current map; patches go
    in ascending id, each seeing the latest values. Every subdomain factorises once. overlap = 1:
    a patch solves for exactly its own vertices (interface included), its one-ring held.

    Solve sizes: largest_solve_unknowns (2 per free vertex), and largest_private_unknowns with
    its interface_unknowns: the free vertices that are not the patch's own private vertices
    (shared with another patch, or another patch's) taken off; record(stats) counts them.
    bound : with overlap 1, a patch with more than bound/2 private vertices is swept as two
            halves (split across its principal axis; self.split lists them), so no sweep solve
            has more than about bound unknowns besides its interface ones."""

    def __init__(self, V: np.ndarray, F: np.ndarray, patches, overlap: int = 3, bound: float | None = None):
        n = V.shape[0]
        patches = list(patches)
        members = np.zeros(n, np.int64)
        for p in patches:
            members[np.unique(F[np.asarray(p.faces)])] += 1
        self.sizes: list[tuple[int, int]] = []  # per subdomain (unknowns, interface unknowns)
        vf_rows = np.repeat(np.arange(F.shape[0]), 3)
        VF = sp.coo_matrix((np.ones(vf_rows.size), (F.ravel(), vf_rows)), shape=(n, F.shape[0])).tocsr()
        self.subs = []
        self.split = []  # ids of the patches swept in halves
        parts = []
        for p in patches:
            faces = np.asarray(p.faces)
            own = np.zeros(n, bool)
            own[np.unique(F[faces])] = True
            private = own & (members == 1)
            # bound (overlap 1): a patch whose solve, interface taken off, would have more
            # unknowns (2 per private vertex) is swept as two halves, one after the other
            if bound is not None and overlap == 1 and 2 * np.count_nonzero(private) > bound:
                self.split.append(int(p.id))
                parts += [(f, private) for f in _halves(V, F, faces)]
            else:
                parts.append((faces, private))
        for faces, private in parts:
            for _ in range(overlap):
                mark = np.zeros(n)
                mark[np.unique(F[faces])] = 1.0
                faces = np.flatnonzero(VF.T @ mark > 0)
            verts = np.unique(F[faces])
            Fl = np.searchsorted(verts, F[faces])
            inside = np.zeros(F.shape[0], bool)
            inside[faces] = True
            # a vertex is free when every face at it is in the subdomain
            outside_faces = np.asarray(VF[verts] @ (~inside).astype(float)).ravel() > 0
            free = np.flatnonzero(~outside_faces)
            fixed = np.flatnonzero(outside_faces)
            H = conformal_energy_matrix(V[verts], Fl)
            ns = verts.size
            fr = np.concatenate([free, ns + free])
            fx = np.concatenate([fixed, ns + fixed])
            lu = spla.splu(H[fr][:, fr].tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                           options=dict(SymmetricMode=True))
            self.subs.append((verts, free, fixed, lu, H[fr][:, fx].tocsr()))
            self.sizes.append((2 * free.size, 2 * int(np.count_nonzero(~private[verts[free]]))))
        self.largest_solve_unknowns = max(u for u, _ in self.sizes)

    def record(self, stats: dict) -> None:
        """Count every subdomain solve in stats (record_solve)."""
        for unknowns, interface in self.sizes:
            record_solve(stats, unknowns, interface)

    def sweep(self, z: np.ndarray, sweeps: int = 1, ledger=None) -> np.ndarray:
        """z after `sweeps` sweeps; a subdomain's held values are what its neighbours send it
        (one round per subdomain solve, counted in `ledger` if given)."""
        from .messages import InterfaceValues

        z = np.array(z, dtype=complex, copy=True)
        for _ in range(sweeps):
            for sid, (verts, free, fixed, lu, H_fx) in enumerate(self.subs):
                zf = z[verts[fixed]]
                if ledger is not None:
                    ledger.exchange("Schwarz sweeps (ours): held values",
                                    [InterfaceValues(-1, sid, verts[fixed], np.column_stack([zf.real, zf.imag]), np.zeros(0))])
                u = lu.solve(-(H_fx @ np.concatenate([zf.real, zf.imag])))
                k = free.size
                z[verts[free]] = u[:k] + 1j * u[k:]
        return z
