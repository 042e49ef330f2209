"""Algorithm 3 run patch by patch through message-shaped interface data, and its benchmark.

Paper's steps: 1 decomposition (§3.A), 2 local disk/annulus maps (§3.C), 3 local partial welding
(eq. lwe), 4 global partial welding (eq. eg), 5 rectification (eqs. tbm, tfm, thm).
Ours: 6 correction (mapper.patches.correction) — the steps 1–5 map is the start and the source
of boundary data; the end result is the reference map, computed without any whole-mesh solve.
Every step is a function of one patch (or piece) and the messages its neighbours send; this
module plays all patches in one process and counts rounds and bytes in a Ledger.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from mapper.circles import CircleDomain, fit_circle
from mapper.conformal import LARGE_MESH_VERTICES, CircleMap
from mapper.mesh import SurfaceMesh
from mapper.normalize import Normalisation, circle_image, disk_automorphism, normalise_rotation
from mapper.quality import flipped_faces, map_quality

from . import correction
from .balance import vertex_weights
from .decomposition import TYPE_ANNULUS, Decomposition, decompose
from .local_maps import SchwarzSmoother, annulus_map, conformal_map, disk_map
from .messages import InterfaceValues, Ledger
from .schur import DecomposedSystem, laplacian_pieces
from .untangle import decomposed_untangle
from .welding import compose_ring, disk_automorphism as theta_map, distributed_similarities, fit_disk_automorphism
from .welding import normal_equations, solve_similarities

Progress = Callable[[str, float], None]

# What steps 2–5 weld and rectify. "paper" choices as the paper writes them; the others ours,
# measured on peaks_7, alex_3, lion_5 and the default surface, where the paper's choices leave
# 8–21° mean distortion and, at M = 6–12, hole circles that overlap (the correction then cannot
# start from them); ours give 4–10° and valid circles on all of those but lion_5 at M = 6.
# Below LARGE_MESH_VERTICES (module constant SMALL) / from it on (LARGE):
#   free_disk   "conformal": a disk patch of no hole is welded with its free-boundary conformal
#               map (local_maps.conformal_map); "disk": with its disk map h (D, arc length).
#   hole_piece  "conformal": an annulus patch is welded with its free-boundary conformal map (its
#               round annulus map and modulus still computed and reported); "annulus": with the
#               round annulus map (paper).
#   ring        "split": the L disks of a non-star-shaped hole weld as separate pieces with their
#               conformal maps (the ring's annulus map ϑ_k → f_k still computed, patch by patch,
#               for its modulus); "ring": as one piece with f_k (paper).
#   rectify     "area": each hole's circle the one of equal area at the loop's area centroid, the
#               outer loop scaled to area π about its centroid (a non-convex hole's least-squares
#               circle overlaps its neighbours); "fit": least-squares circles (eq. tbm as written).
#   schwarz     sweeps of multiplicative Schwarz on E_C after the welding (local_maps.
#               SchwarzSmoother; each patch solves for its own vertices, its one-ring held), which
#               smooth the seams the similarities leave.
# At 200k vertices the reference's largest solve is the Laplacian (one unknown per vertex), so a
# conformal map (two per vertex) would be twice 1/M of it: there the paper's maps are kept (the
# correction starts from them there).
SMALL = dict(free_disk="conformal", hole_piece="conformal", ring="split", rectify="area", schwarz=20)
LARGE = dict(free_disk="disk", hole_piece="annulus", ring="ring", rectify="area", schwarz=0)


def _conformal(V: np.ndarray, F: np.ndarray, sizes: dict) -> np.ndarray:
    """local_maps.conformal_map, its solve size (2 unknowns per vertex, 4 pinned) recorded."""
    sizes["largest_solve_unknowns"] = max(sizes.get("largest_solve_unknowns", 0), 2 * V.shape[0] - 4)
    return conformal_map(V, F)


def _area_centroid(p: np.ndarray) -> tuple[float, complex]:
    """Signed area and area centroid of the closed polygon p (complex vertices)."""
    q = np.roll(p, -1)
    cr = (p.conj() * q).imag
    a = 0.5 * cr.sum()
    return float(a), complex(((p + q) * cr).sum() / (6 * a))


def _interface_weights(V: np.ndarray, edges: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """ds(p): half the length of the interface edges at each interface vertex."""
    w = np.zeros(vertices.size)
    if edges.size:
        length = np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1)
        for k in range(2):
            np.add.at(w, np.searchsorted(vertices, edges[:, k]), 0.5 * length)
    return np.where(w > 0, w, 1e-12)


def _shared_edges(F_a: np.ndarray, F_b: np.ndarray) -> np.ndarray:
    def edges(F):
        e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        return {tuple(x) for x in e.tolist()}

    common = edges(F_a) & edges(F_b)
    return np.array(sorted(common), dtype=np.int64).reshape(-1, 2)


class _Piece:
    """ϖ: an annulus patch, a welded ring of disk patches around one hole, or a free disk patch."""

    def __init__(self, pid, patches, mesh, hole):
        self.id = pid
        self.patches = [p.id for p in patches]
        self.hole = hole
        self.faces = np.concatenate([p.faces for p in patches])
        self.vertices = np.unique(mesh.faces[self.faces])
        self.F = np.searchsorted(self.vertices, mesh.faces[self.faces])
        self.f = None  # (n_piece,) complex local map


def paper_map(mesh: SurfaceMesh, dec: Decomposition, ledger: Ledger, system: DecomposedSystem, report: dict) -> np.ndarray:
    """Steps 2–5 of the paper: the rectified harmonic map τ (n, 2) and its circle domain."""
    V, F = mesh.vertices, mesh.faces
    patches = dec.patches
    # step 2: local maps
    h = {}
    for p in patches:
        if p.kind == TYPE_ANNULUS:
            continue
        h[p.id] = disk_map(V[p.vertices], p.F, p.loops[0])
    # pieces
    pieces, piece_of_patch = [], np.full(len(patches), -1)
    for j in range(mesh.n_holes):
        ring = sorted([p for p in patches if p.hole == j], key=lambda p: p.order)
        pieces.append(_Piece(len(pieces), ring, mesh, j))
    for p in patches:
        if p.hole < 0:
            pieces.append(_Piece(len(pieces), [p], mesh, -1))
    for pc in pieces:
        piece_of_patch[pc.patches] = pc.id
    # step 3: local partial welding around each non-star-shaped hole (eq. lwe, eq. unim)
    lwe = []
    for pc in pieces:
        if len(pc.patches) < 2:
            continue
        thetas = []
        for u, v in zip(pc.patches[:-1], pc.patches[1:]):
            itf = [i for i in dec.interfaces if {i.u, i.v} == {u, v}][0]
            lu = itf.local_u if itf.u == u else itf.local_v
            lv = itf.local_v if itf.u == u else itf.local_u
            w = _interface_weights(V, itf.edges, itf.vertices)
            msg = InterfaceValues(v, u, itf.vertices, np.column_stack([h[v][lv].real, h[v][lv].imag]), w)
            msg = ledger.exchange("local welding (eq. lwe)", [msg])[0]
            phi, a, res = fit_disk_automorphism(h[u][lu], msg.values[:, 0] + 1j * msg.values[:, 1], msg.weights)
            thetas.append((phi, a))
            lwe.append(res / max(w.sum(), 1e-300))
        U = compose_ring(thetas)
        # ϑ_k: the welded ring. Its disks overlap in the plane (every Θ maps D onto D), so the
        # round annulus map f_k is computed on the ring's own mesh (an annulus), as for Type II.
        pc.U = {pid: theta_map(h[pid], *t) for pid, t in zip(pc.patches, U)}
    report["lwe_mean_residual"] = float(np.mean(lwe)) if lwe else 0.0
    # step 2/3 (§3.C): annulus maps of every hole's piece (a ring's patch by patch)
    opt = SMALL if mesh.n_vertices < LARGE_MESH_VERTICES else LARGE
    sizes: dict = {}
    for p in patches:  # the disk maps h above
        if p.kind != TYPE_ANNULUS:
            sizes["largest_solve_unknowns"] = max(sizes.get("largest_solve_unknowns", 0), p.vertices.size - len(p.loops[0]))
    for pc in pieces:
        if pc.hole >= 0:
            loops = _piece_loops(pc)
            hole_local = np.searchsorted(pc.vertices, mesh.holes[pc.hole])
            hole_set = set(hole_local.tolist())
            inner = [l for l in loops if set(l.tolist()) == hole_set]
            outer = [l for l in loops if set(l.tolist()) != hole_set]
            if len(inner) != 1 or len(outer) != 1:
                raise RuntimeError(f"piece {pc.id} is not an annulus around hole {pc.hole}.")
            parts, off = [], 0
            for pid in pc.patches:
                nf = patches[pid].faces.size
                parts.append(np.arange(off, off + nf))
                off += nf
            pc.f, pc.r = annulus_map(V[pc.vertices], pc.F, inner[0], outer[0], parts=parts, stats=sizes)
            if opt["hole_piece"] == "conformal" and len(pc.patches) == 1:
                pc.f = _conformal(V[pc.vertices], pc.F, sizes)
        elif opt["free_disk"] == "conformal":
            p = patches[pc.patches[0]]
            pc.f, pc.r = _conformal(V[p.vertices], p.F, sizes), 0.0
        else:
            pc.f, pc.r = h[pc.patches[0]], 0.0
    report["annulus_moduli"] = [float(pc.r) for pc in pieces if pc.hole >= 0]
    if opt["ring"] == "split":
        split = []
        for pc in pieces:
            if len(pc.patches) > 1:
                for pid in pc.patches:
                    q = _Piece(len(split), [patches[pid]], mesh, pc.hole)
                    q.f, q.r = _conformal(V[q.vertices], q.F, sizes), 0.0
                    split.append(q)
            else:
                pc.id = len(split)
                split.append(pc)
        pieces = split
    # step 4: global partial welding (eq. eg)
    pairs = {pc.id: [] for pc in pieces}
    sent = []
    for a in pieces:
        for b in pieces:
            if b.id <= a.id:
                continue
            common = np.intersect1d(a.vertices, b.vertices)
            if common.size == 0:
                continue
            edges = _shared_edges(mesh.faces[a.faces], mesh.faces[b.faces])
            if edges.size == 0:
                continue
            common = np.unique(edges)
            w = _interface_weights(V, edges, common)
            fa = a.f[np.searchsorted(a.vertices, common)]
            fb = b.f[np.searchsorted(b.vertices, common)]
            sent += [InterfaceValues(a.id, b.id, common, np.column_stack([fa.real, fa.imag]), w),
                     InterfaceValues(b.id, a.id, common, np.column_stack([fb.real, fb.imag]), w)]
    for m in ledger.exchange("global welding (eq. eg): interface values", sent):
        own = pieces[m.receiver]
        mine = own.f[np.searchsorted(own.vertices, m.vertices)]
        pairs[m.receiver].append((m.sender, mine, m.values[:, 0] + 1j * m.values[:, 1], m.weights))
    rows = ledger.exchange("global welding (eq. eg): normal equations",
                           [normal_equations(pc.id, pairs[pc.id]) for pc in pieces])
    T, cg_iters = distributed_similarities(rows, len(pieces), ledger)
    T_direct = solve_similarities(rows, len(pieces))
    report["eg_distributed_vs_direct"] = float(np.abs(T - T_direct).max())
    report["eg_cg_iterations"] = int(cg_iters)
    g = {pc.id: T[pc.id, 0] * pc.f + T[pc.id, 1] for pc in pieces}
    # per-face images from the face's own piece; per-vertex values averaged over pieces (by id)
    Z = np.zeros((mesh.n_faces, 3), complex)
    acc = np.zeros(mesh.n_vertices, complex)
    cnt = np.zeros(mesh.n_vertices)
    for pc in pieces:
        Z[pc.faces] = g[pc.id][pc.F]
        acc[pc.vertices] += g[pc.id]
        cnt[pc.vertices] += 1
    z = acc / cnt
    if opt["schwarz"]:
        smoother = SchwarzSmoother(V, F, dec.patches, overlap=1)
        z = smoother.sweep(z, opt["schwarz"], ledger)
        Z = z[F]
        sizes["largest_solve_unknowns"] = max(sizes["largest_solve_unknowns"], smoother.largest_solve_unknowns)
    report["local_largest_solve_unknowns"] = int(sizes["largest_solve_unknowns"])
    # step 5: rectification. Outer circle (ours: the paper leaves it implicit) → unit circle.
    if opt["rectify"] == "area":
        a0, c0 = _area_centroid(z[mesh.outer])
        r0 = np.sqrt(abs(a0) / np.pi)
    else:
        c0, r0 = fit_circle(np.column_stack([z[mesh.outer].real, z[mesh.outer].imag]))
        c0 = complex(*c0)
    z, Z = (z - c0) / r0, (Z - c0) / r0
    centers, radii = [], []
    for j, loop in enumerate(mesh.holes):
        gj = z[loop]
        if opt["rectify"] == "area":
            a, c = _area_centroid(gj)
            r = np.sqrt(abs(a) / np.pi)
        else:
            c, r = fit_circle(np.column_stack([gj.real, gj.imag]))
            c = complex(*c)
        z[loop] = c + r * (gj - c) / np.abs(gj - c)  # eq. tbm
        centers.append(c)
        radii.append(r)
    z[mesh.outer] = z[mesh.outer] / np.abs(z[mesh.outer])
    W0 = np.column_stack([z.real, z.imag])
    s = correction.decomposed_area_balancing(W0, mesh, dec, ledger, face_images=Z)  # eq. tfm
    report["paper_varsigma"] = [s.real, s.imag]
    B = mesh.boundary_vertices
    ell = disk_automorphism(z[B], s)
    circ = [circle_image(np.array([c.real, c.imag]), r, s) for c, r in zip(centers, radii)]
    domain = CircleDomain(np.array([c for c, _ in circ]).reshape(-1, 2), np.array([r for _, r in circ]))
    tau = system.solve(np.zeros((mesh.n_vertices, 2)), B, np.column_stack([ell.real, ell.imag]))  # eq. thm
    q = map_quality(mesh, tau, domain.centers, domain.radii)
    report["paper_flipped_faces"] = q["flipped_faces"]
    report["paper_angle_distortion_mean_deg"] = q["angle_distortion_mean_deg"]
    return tau, domain


def _piece_loops(pc):
    from .decomposition import boundary_loops

    loops, _ = boundary_loops(pc.F)
    return loops


def run_pipeline(mesh: SurfaceMesh, n_patches: int | None = None, progress: Progress | None = None,
                 n_agents: int | None = None, compare: bool = True, start: str = "paper",
                 correct_angles: bool | None = None):
    """Algorithm 3 patch by patch, then the correction; returns (ConformalMap, report fields).

    mesh      : validated SurfaceMesh.  n_patches : M (default: fewest admissible).
    n_agents  : N for the agent assignment (default M).
    compare   : also compute mapper.reference.reference_map and report distance_to_reference.
    correct_angles : the decomposed angle correction; default as mapper.reference.reference_map
                (on below LARGE_MESH_VERTICES vertices), and the reference is computed alike.
    start     : "paper" (the correction starts from the steps 1–5 map, unless its circles do not
                form a circle domain) or "free-boundary" (the reference's initial guess).
    Report: patches, pipeline_rounds, interface_bytes, distance_to_reference, largest patch and
    interface unknowns, per-stage rounds/bytes, the paper map's own flips and distortion.
    """
    from mapper.reference import ConformalMap

    t0 = time.perf_counter()
    say = progress or (lambda stage, frac: None)
    ledger = Ledger()
    report: dict = {}
    if correct_angles is None:
        correct_angles = mesh.n_vertices < LARGE_MESH_VERTICES
    # the cells even out the unknowns of the largest per-patch solve: the angle correction's
    # (2 per inner vertex, 1 per boundary vertex) when it runs, else the Laplacian's inner ones
    weight = vertex_weights(mesh.n_vertices, mesh.boundary_vertices)
    if not correct_angles:
        weight = np.where(weight > 1.5, 1.0, 0.0)
    dec = decompose(mesh, n_patches, n_agents, vertex_weight=weight)
    say("decomposition", 1.0)
    V, F = mesh.vertices, mesh.faces
    B = mesh.boundary_vertices
    dofs, mats = laplacian_pieces(V, F, dec)
    t1 = time.perf_counter()
    system = DecomposedSystem(mesh.n_vertices, dofs, mats, kept=B, ledger=ledger, stage="laplacian")
    report["patch_factor_seconds"] = [f.seconds for f in system.factors]
    tau, domain = paper_map(mesh, dec, ledger, system, report)
    say("paper steps 1-5", 1.0)
    # step 6 (ours)
    large = mesh.n_vertices >= LARGE_MESH_VERTICES
    prob = correction.DecomposedBoundaryProblem(mesh, system, barrier=1e-6)
    ledger.exchange("boundary problem: S gathered", [], rounds=0)
    from mapper.conformal import _initial_theta

    theta_guess = _initial_theta(prob, prob.free_boundary())
    theta, report["correction_start"] = theta_guess, "free-boundary"
    if start == "paper":
        # the steps 1–5 boundary data, in the gauge the Newton pins; used unless its circles are
        # not a circle domain (then the free-boundary guess, also from the decomposed S)
        try:
            tau_g, domain_g = correction.match_gauge(tau, domain, theta_guess, prob)
            theta_paper = correction.theta_from_boundary(prob, tau_g, domain_g)
            E_paper = prob.energy(theta_paper) if correction.valid_circles(domain_g) else np.inf
        except (RuntimeError, ValueError):
            E_paper = np.inf
        E_guess = prob.energy(theta_guess)
        report["correction_start_energy"] = dict(paper=float(E_paper), free_boundary=float(E_guess))
        if np.isfinite(E_paper):
            theta, report["correction_start"] = theta_paper, "paper"
    theta, E, iters = correction.boundary_solve(prob, theta, large)
    cmap = correction.circle_map_from_theta(prob, theta, E, iters)
    s = correction.decomposed_area_balancing(cmap.W, mesh, dec, ledger)
    zz = disk_automorphism(cmap.W[:, 0] + 1j * cmap.W[:, 1], s)
    circ = [circle_image(c, r, s) for c, r in zip(cmap.domain.centers, cmap.domain.radii)]
    dom = CircleDomain(np.array([c for c, _ in circ]).reshape(-1, 2), np.array([r for _, r in circ]))
    from mapper.conformal import _theta_from_map

    theta = _theta_from_map(prob, np.column_stack([zz.real, zz.imag]), dom)
    theta, E, iters2 = correction.boundary_solve(prob, theta, large)
    cmap = correction.circle_map_from_theta(prob, theta, E, iters + iters2)
    say("boundary problem", 1.0)
    W, left = decomposed_untangle(mesh, dec, cmap.W, ledger)
    if left:
        raise RuntimeError(f"{left} faces stay flipped after untangling; the map is not bijective.")
    cmap = CircleMap(W, cmap.domain, cmap.energy, cmap.iterations)
    stats: dict = dict(lm_largest_patch_unknowns=0, lm_interface_unknowns=0)
    if correct_angles:
        cmap = correction.decomposed_correct_map(mesh, dec, cmap, ledger, stats=stats)
    say("angle correction", 1.0)
    W, dom, rot = normalise_rotation(cmap.W, cmap.domain, int(mesh.outer[0]))
    if flipped_faces(W, F):
        raise RuntimeError("normalisation flipped a face.")
    result = ConformalMap(mesh, W, dom, Normalisation(s, rot), time.perf_counter() - t0)
    report.update(
        patches=dec.n_patches,
        patch_types=[int(p.kind) for p in dec.patches],
        pipeline_rounds=ledger.rounds,
        interface_bytes=ledger.nbytes,
        stages={k: dict(rounds=r, bytes=b) for k, (r, b) in ledger.by_stage.items()},
        largest_patch_unknowns=max(system.largest_patch_unknowns, stats["lm_largest_patch_unknowns"]),
        laplacian_largest_patch_unknowns=system.largest_patch_unknowns,
        laplacian_interface_unknowns=system.interface_unknowns,
        lm_largest_patch_unknowns=stats["lm_largest_patch_unknowns"],
        lm_interface_unknowns=stats["lm_interface_unknowns"],
        # the reference's largest sparse solve: its angle-correction Gauss–Newton system when
        # that runs, else its interior (Dirichlet) factorisation
        reference_largest_solve_unknowns=int(2 * (mesh.n_vertices - B.size) + B.size + 3 * mesh.n_holes - 3
                                             if correct_angles else mesh.n_vertices - B.size),
        angle_correction=bool(correct_angles),
        newton_iterations=int(cmap.iterations),
    )
    if compare:
        from mapper.reference import reference_map

        ref = reference_map(mesh, correct_angles=correct_angles)
        report["distance_to_reference"] = float(np.max(np.linalg.norm(result.W - ref.W, axis=1)))
    return result, report
