"""Algorithm 3's script: the patch pipeline as ONE script that a single process
(pipeline.run_pipeline, through LocalExchange) and a swarm of agents (poricov.agent.patch_map_phase)
both run — every step split into per-patch work, done only by the patch's owner, and exchanges,
done through an `Exchange`.

Who does what (the same code path either way):
  owner of a patch  : its local disk map, its private-block factorisation and Schur complement
                      onto its boundary + interface unknowns (Laplacian and each Gauss–Newton
                      matrix of the angle correction), its reduced right-hand sides and harmonic
                      back-substitution, its per-patch partial sums of the area-balancing and the
                      angle-correction objectives; the owner of a piece (an annulus patch, a ring
                      of disk patches around a hole, a free disk patch) its annulus map, its
                      interface values and its rows of the global-welding normal equations.
  every participant : the small global steps, from interface-sized data every participant has
                      received: the assembled interface matrix Σ_p S_p and its Cholesky solve,
                      the similarity least squares (CG on the gathered normal equations), the
                      circle fits of eq. tbm, the Nelder–Mead of eq. tfm (each evaluation one
                      exchange of per-patch sums), the boundary Newton on the Dirichlet-to-
                      Neumann matrix, untangling and the normalisation. They are deterministic
                      functions of identical inputs, so every participant computes the same bits
                      — a coordinator that computes them and broadcasts the result would send
                      exactly these numbers one round later.
Exchanges (`Exchange.exchange`) return every slot's records sorted by sender, as
poricov.mapper.patches.messages.Ledger.exchange does, so sums are taken in one order whatever the
arrival order. `Exchange.replicate` hands the patch owners' solution pieces (back-substituted
private unknowns, welded piece maps) to every participant, which the global steps above need;
in one process it is free (nothing is counted), over a network it is a real exchange.
`Exchange.local_only` counts what a separate interface solver would send back (in one process)
and costs nothing where every participant solves the interface system itself.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, Sequence

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.optimize import minimize

from poricov.mapper.circles import CircleDomain, fit_circle
from poricov.mapper.conformal import LARGE_MESH_VERTICES, CircleMap, circle_map_from_theta
from poricov.mapper.initial_guess import filled_disk_start
from poricov.mapper.laplacian import face_areas
from poricov.mapper.mesh import SurfaceMesh
from poricov.mapper.normalize import Normalisation, circle_image, disk_automorphism, normalise_rotation
from poricov.mapper.quality import flipped_faces, map_quality
from poricov.mapper.errors import EmbeddingError
from poricov.mapper.reference import BALANCED_RINGS, moved_by
from poricov.mapper.untangle import untangled_map
from . import correction
from .decomposition import TYPE_ANNULUS, Decomposition
from .welding_options import LARGE, SMALL, area_centroid as _area_centroid
from .local_maps import (SchwarzSmoother, _halves, annulus_map, annulus_solve_sizes, conformal_map, conformal_solve_size,
                         disk_map, record_solve)
from .messages import InterfaceSolution, InterfaceValues, Ledger, PartialSums, SchurContribution, sorted_by_sender
from .schur import DecomposedSystem, _PatchFactor, laplacian_pieces, solve_inputs
from .welding import distributed_similarities, fit_disk_automorphism, normal_equations, solve_similarities


@dataclass(frozen=True)
class Block:
    """A solution piece handed to every participant (Exchange.replicate).

    sender : patch or piece id.  values : float64, int64 or complex128 array of any shape.
    """

    sender: int
    values: np.ndarray


class Exchange(Protocol):
    """How the script's participants talk. One process: LocalExchange; agents: a network one."""

    virtual: Ledger | None
    """Where exchanges that every participant computes locally are counted (None: nowhere)."""

    def owns(self, patch: int) -> bool:
        """Does this participant do patch `patch`'s per-patch work?"""

    def exchange(self, stage: str, messages: list, slots: Sequence[int], owners: Sequence[int], rounds: int = 1) -> list:
        """Send this participant's records (one or more per slot it owns), receive every slot's;
        returns all records sorted by sender. owners[slot] is the patch whose owner sends it."""

    def replicate(self, stage: str, blocks: list[Block], slots: Sequence[int], owners: Sequence[int]) -> dict[int, np.ndarray]:
        """Every slot's Block values, from their owners (slot → values)."""

    def local_only(self, stage: str, messages: list, rounds: int = 1) -> list:
        """Messages a separate interface solver would send (counted in one process only)."""


class LocalExchange:
    """One process plays every patch; exchanges are counted in `ledger` (run_pipeline)."""

    def __init__(self, ledger: Ledger):
        self.ledger = ledger
        self.virtual = ledger

    def owns(self, patch: int) -> bool:
        return True

    def exchange(self, stage, messages, slots, owners, rounds=1):
        return self.ledger.exchange(stage, messages, rounds=rounds)

    def replicate(self, stage, blocks, slots, owners):
        return {b.sender: b.values for b in blocks}

    def local_only(self, stage, messages, rounds=1):
        return self.ledger.exchange(stage, messages, rounds=rounds)


class OwnedSystem(DecomposedSystem):
    """poricov.mapper.patches.schur.DecomposedSystem where a participant factorises only the patches it
    owns (patch_mats[p] may be None for the others): the Schur complements and reduced
    right-hand sides travel through `ex`, the interface solve is done by every participant, and
    the back-substituted private unknowns of every patch are replicated. Same arithmetic in the
    same order as DecomposedSystem, so the same bits."""

    def __init__(self, n: int, patch_dofs, patch_mats, ex: Exchange, kept: np.ndarray | None = None,
                 stage: str = "schur", shift: np.ndarray | None = None):
        self.ex = ex
        shared = self.shared = self._layout(n, patch_dofs, kept)
        self.ledger = None
        self.stage = stage
        P = len(self.patch_dofs)
        self.slots = list(range(P))
        if shift is not None:
            shift = np.asarray(shift, dtype=float)
            patch_mats = [None if A is None else A + sp.diags(np.where(shared[d], 0.0, shift[d]))
                          for d, A in zip(self.patch_dofs, patch_mats)]
        self.factors = [_PatchFactor(p, d, A, shared[d]) if ex.owns(p) else None
                        for p, (d, A) in enumerate(zip(self.patch_dofs, patch_mats))]
        msgs = [SchurContribution(f.id, f.dofs[f.S_idx], f.S, np.zeros((f.S_idx.size, 0))) for f in self.factors if f is not None]
        msgs = ex.exchange(stage + ": Schur complements", msgs, self.slots, self.slots)
        self.sigma = self._assemble_matrix(sorted_by_sender(msgs))
        if shift is not None:
            self.sigma[np.diag_indices_from(self.sigma)] += shift[self.gamma]
        self._chol = {}

    def _private(self, p: int) -> np.ndarray:
        d = self.patch_dofs[p]
        return d[~self.shared[d]]

    def _shared_dofs(self, p: int) -> np.ndarray:
        d = self.patch_dofs[p]
        return d[self.shared[d]]

    @property
    def largest_patch_unknowns(self) -> int:
        return max(int(self._private(p).size) for p in self.slots)

    def solve(self, b: np.ndarray, fixed: np.ndarray | None = None, fixed_values: np.ndarray | None = None,
              order: list[int] | None = None) -> np.ndarray:
        """As DecomposedSystem.solve (x with (A x)_i = b_i off `fixed`, x_fixed = fixed_values)."""
        B, vec, c, fpos, xf = solve_inputs(b, fixed, fixed_values, self.gamma_pos)
        msgs, y = [], {}
        for p in (self.slots if order is None else order):
            f = self.factors[p]
            if f is None:
                continue
            local = B[f.dofs] * (self.owner[f.dofs] == p)[:, None]
            y[p] = f.solve_private(local[f.P_idx])
            g = local[f.S_idx] - (f.A_SP @ y[p] if f.P_idx.size else 0.0)
            msgs.append(SchurContribution(p, f.dofs[f.S_idx], np.zeros((0, 0)), np.asarray(g)))
        msgs = self.ex.exchange(self.stage + ": reduced right-hand sides", msgs, self.slots, self.slots)
        G = np.zeros((self.gamma.size, c))
        for m in sorted_by_sender(msgs):
            G[self.gamma_pos[m.dofs]] += m.rhs
        free = np.setdiff1d(np.arange(self.gamma.size), fpos)
        key = fpos.tobytes()
        if key not in self._chol:
            self._chol[key] = sla.cho_factor(self.sigma[np.ix_(free, free)], check_finite=False)
        xg = np.zeros((self.gamma.size, c))
        xg[fpos] = xf
        xg[free] = sla.cho_solve(self._chol[key], G[free] - self.sigma[np.ix_(free, fpos)] @ xf, check_finite=False)
        back = [InterfaceSolution(p, self._shared_dofs(p), xg[self.gamma_pos[self._shared_dofs(p)]]) for p in self.slots]
        back = self.ex.local_only(self.stage + ": interface solution", back)
        x = np.zeros((self.n, c))
        x[self.gamma] = xg
        mine = []
        for m in sorted(back, key=lambda m: m.receiver):
            f = self.factors[m.receiver]
            if f is not None and f.P_idx.size:
                rhs = B[f.dofs[f.P_idx]] - f.A_PS @ m.values
                x[f.dofs[f.P_idx]] = f.solve_private(rhs)
            if f is not None:
                mine.append(Block(f.id, x[f.dofs[f.P_idx]]))
        got = self.ex.replicate(self.stage + ": private solution", mine, self.slots, self.slots)
        for p in self.slots:
            if self.factors[p] is None:
                x[self._private(p)] = np.asarray(got[p]).reshape(-1, c)
        return x[:, 0] if vec else x


def decomposition(mesh: SurfaceMesh, n_patches: int | None, n_agents: int | None, correct: bool | None = None) -> Decomposition:
    """Step 1 as run_pipeline does it: cells that even out the unknowns of the largest per-patch
    solve (balance.largest_solve_weights: the free-boundary local maps' 2 per vertex, boundary
    included, below LARGE_MESH_VERTICES; else the angle correction's when it runs, else the
    Laplacian's inner ones). A disk (k = 0) is one Type I patch unless n_patches asks for more:
    steps 2–5 are then its disk map, and the correction ends at the reference map as for k ≥ 1
    (correction.match_gauge matches the disk's three pinned outer angles)."""
    from .balance import largest_solve_weights
    from .decomposition import decompose

    if correct is None:
        correct = mesh.n_vertices < LARGE_MESH_VERTICES
    opt = _options(mesh)
    free_boundary = bool(opt["schwarz"]) or "conformal" in (opt["free_disk"], opt["hole_piece"])
    weight = largest_solve_weights(mesh.n_vertices, mesh.boundary_vertices, free_boundary, correct)
    return decompose(mesh, n_patches, n_agents, vertex_weight=weight)


# -- the paper's steps 1–5 ------------------------------------------------------------------
def _options(mesh: SurfaceMesh) -> dict:
    """SMALL / LARGE: what steps 2–5 weld and rectify (run_pipeline's choice)."""
    return SMALL if mesh.n_vertices < LARGE_MESH_VERTICES else LARGE


def interface_weights(V: np.ndarray, edges: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """ds(p): half the length of the interface edges at each interface vertex."""
    w = np.zeros(vertices.size)
    if edges.size:
        length = np.linalg.norm(V[edges[:, 0]] - V[edges[:, 1]], axis=1)
        for k in range(2):
            np.add.at(w, np.searchsorted(vertices, edges[:, k]), 0.5 * length)
    return np.where(w > 0, w, 1e-12)


def shared_edges(F_a: np.ndarray, F_b: np.ndarray) -> np.ndarray:
    def edges(F):
        e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        return {tuple(x) for x in e.tolist()}

    common = edges(F_a) & edges(F_b)
    return np.array(sorted(common), dtype=np.int64).reshape(-1, 2)


class Piece:
    """ϖ: an annulus patch, a welded ring of disk patches around one hole, or a free disk patch.
    Its owner is the owner of its first patch."""

    def __init__(self, pid, patches, mesh, hole):
        self.id = pid
        self.patches = [p.id for p in patches]
        self.hole = hole
        self.faces = np.concatenate([p.faces for p in patches])
        self.vertices = np.unique(mesh.faces[self.faces])
        self.F = np.searchsorted(self.vertices, mesh.faces[self.faces])
        self.f = None  # (n_piece,) complex local map
        self.r = 0.0

    @property
    def lead(self) -> int:
        return self.patches[0]


def pieces_of(mesh: SurfaceMesh, dec: Decomposition) -> list[Piece]:
    pieces = []
    for j in range(mesh.n_holes):
        ring = sorted([p for p in dec.patches if p.hole == j], key=lambda p: p.order)
        pieces.append(Piece(len(pieces), ring, mesh, j))
    for p in dec.patches:
        if p.hole < 0:
            pieces.append(Piece(len(pieces), [p], mesh, -1))
    return pieces


def _piece_loops(pc):
    from .decomposition import boundary_loops

    loops, _ = boundary_loops(pc.F)
    return loops


def area_balancing(W: np.ndarray, mesh: SurfaceMesh, dec: Decomposition, ex: Exchange,
                   face_images: np.ndarray | None = None) -> complex:
    """ς* of eq. tfm (as poricov.mapper.normalize.area_balancing_parameter reads it), each objective
    evaluation one exchange of the owners' per-patch sums (Σ w, Σ w l, Σ w l²), l taken about
    the weighted mean c of its ς = 0 values (every participant holds the full images, so the
    same c). About 0, Σ w l² − (Σ w l)² / Σ w cancels digits the reference's two-pass variance
    keeps, and the Nelder–Mead stops where the objective is flat to rounding, so those digits
    move ς: on family sheet f083 2e-8 from the reference's ς about 0 (the end map 1.9e-6 from
    the reference map), 4e-9 about c (5e-8)."""
    F, V = mesh.faces, mesh.vertices
    Z = (W[:, 0] + 1j * W[:, 1])[F] if face_images is None else face_images
    zc = Z.mean(axis=1)
    a_img = 0.5 * np.abs(((Z[:, 1] - Z[:, 0]).conj() * (Z[:, 2] - Z[:, 0])).imag)
    a_src = face_areas(V, F)
    log_ratio = np.log(np.maximum(a_img, 1e-300) / a_src)
    w = a_src / a_src.sum()
    c = float(np.sum(w * log_ratio))
    faces_of = [p.faces for p in dec.patches]
    slots = list(range(len(faces_of)))

    def objective(p):
        s = complex(p[0], p[1])
        if abs(s) >= 0.98:
            return 1e6 * (1 + abs(s))
        msgs = []
        for pid, fs in enumerate(faces_of):
            if not ex.owns(pid):
                continue
            l = log_ratio[fs] - c + 2 * np.log((1 - abs(s) ** 2) / np.abs(1 - np.conj(s) * zc[fs]) ** 2)
            msgs.append(PartialSums(pid, np.array([np.sum(w[fs]), np.sum(w[fs] * l), np.sum(w[fs] * l * l)])))
        msgs = ex.exchange("area balancing (eq. tfm)", msgs, slots, slots)
        tot = np.zeros(3)
        for m in sorted_by_sender(msgs):
            tot += m.values
        return float(tot[2] - tot[1] ** 2 / tot[0])

    best = minimize(objective, x0=[0.0, 0.0], method="Nelder-Mead", options=dict(xatol=1e-9, fatol=1e-14, maxiter=2000))
    return complex(best.x[0], best.x[1])


def paper_map(mesh: SurfaceMesh, dec: Decomposition, ex: Exchange, system: DecomposedSystem, report: dict,
              bound: float | None = None):
    """Steps 2–5 of the paper: the rectified harmonic map τ (n, 2) and its circle domain.

    bound : the most unknowns a local solve may have besides its interface ones (map_surface:
            1/M of the reference's largest solve). A piece whose free-boundary conformal map
            (SMALL) would have more is solved in two halves through their Schur
            complement (local_maps.conformal_map parts: the same map to rounding), and a patch
            whose Schwarz solve would have more is swept in two halves
            (local_maps.SchwarzSmoother); those pieces (by lead patch) and patches are
            reported in local_bound_fallbacks. Needed where the patches'
            private vertices are more than half the reference's unknowns, 2 (n − |Γ|) > 2n − b
            + 3k − 3 (|Γ| vertices shared by patches, b boundary vertices, k holes): then some
            patch has more than 1/M of them and 2 unknowns per vertex exceed the bound —
            alex_3 at M = 3 (n = 13969, b = 636, |Γ| = 249: 27440 > 27308). Likewise a hole's
            single annulus patch whose angle (or harmonic-measure) solve would exceed it is
            solved in two halves (local_maps.annulus_map angle_parts / measure_parts; listed
            under pieces): the angle solve counts the hole loop too, which the reference's
            Laplacian does not — at 200k, M = 6, 33,328 private unknowns = 1.0071 × (n − b)/M
            (local_maps.annulus_solve_sizes)."""
    V = mesh.vertices
    patches = dec.patches
    # step 2: local maps (owners)
    h = {}
    for p in patches:
        if p.kind == TYPE_ANNULUS or not ex.owns(p.id):
            continue
        h[p.id] = disk_map(V[p.vertices], p.F, p.loops[0])
    pieces = pieces_of(mesh, dec)
    kslots = [pc.id for pc in pieces]
    kowners = [pc.lead for pc in pieces]
    # step 3: local partial welding around each non-star-shaped hole (eq. lwe, eq. unim):
    # the owner of v sends its disk map on γ_uv, the owner of u fits Θ_uv (reported), the
    # fitted maps themselves are not needed later: the ring's annulus map is its own (below)
    lwe = []
    for pc in pieces:
        if len(pc.patches) < 2:
            continue
        thetas = []
        for u, v in zip(pc.patches[:-1], pc.patches[1:]):
            itf = [i for i in dec.interfaces if {i.u, i.v} == {u, v}][0]
            lu = itf.local_u if itf.u == u else itf.local_v
            lv = itf.local_v if itf.u == u else itf.local_u
            w = interface_weights(V, itf.edges, itf.vertices)
            mine = []
            if ex.owns(v):
                mine = [InterfaceValues(v, u, itf.vertices, np.column_stack([h[v][lv].real, h[v][lv].imag]), w)]
            msg = ex.exchange("local welding (eq. lwe)", mine, [v], {v: v})[0]
            if ex.owns(u):
                phi, a, res = fit_disk_automorphism(h[u][lu], msg.values[:, 0] + 1j * msg.values[:, 1], msg.weights)
                thetas.append((phi, a))
                lwe.append(res / max(w.sum(), 1e-300))
    report["lwe_mean_residual"] = float(np.mean(lwe)) if lwe else 0.0
    # step 2/3 (§3.C): annulus maps of every hole's piece (a ring's patch by patch), by piece
    # owners; what is welded and how it is rectified: SMALL / LARGE
    opt = _options(mesh)
    sizes: dict = {}
    # a local solve's interface unknowns: those at vertices its patch shares with another patch
    members = np.zeros(mesh.n_vertices, np.int64)
    for p in patches:
        members[p.vertices] += 1
    shared = members > 1
    for p in patches:  # the disk maps h above: the patch's boundary fixed, interface included
        if p.kind != TYPE_ANNULUS:
            record_solve(sizes, p.vertices.size - len(p.loops[0]), 0)
    fallbacks: dict = dict(pieces=[], schwarz=[])

    def conformal(pid, verts, F_local):
        """The piece's free-boundary conformal map; in two halves (Schur) above the bound."""
        parts = None
        if bound is not None:
            unknowns, interface = conformal_solve_size(V[verts], F_local, shared[verts])
            if unknowns - interface > bound:
                fallbacks["pieces"].append(int(pid))
                parts = _halves(V[verts], F_local, np.arange(F_local.shape[0]))
        return conformal_map(V[verts], F_local, stats=sizes, shared=shared[verts], parts=parts)
    for pc in pieces:
        if not ex.owns(pc.lead):
            continue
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
            by_halves = {}
            if bound is not None and len(parts) == 1:
                # a hole's single annulus patch: a solve above the bound goes in two halves
                whole = annulus_solve_sizes(pc.vertices.size, inner[0], outer[0], shared[pc.vertices])
                over = [k for k, (unknowns, interface) in whole.items() if unknowns - interface > bound]
                if over:
                    fallbacks["pieces"].append(int(pc.lead))
                    halves = _halves(V[pc.vertices], pc.F, np.arange(pc.F.shape[0]))
                    by_halves = {k + "_parts": halves for k in over}
            pc.f, pc.r = annulus_map(V[pc.vertices], pc.F, inner[0], outer[0], parts=parts, stats=sizes,
                                     shared=shared[pc.vertices], **by_halves)
            if opt["hole_piece"] == "conformal" and len(pc.patches) == 1:
                pc.f = conformal(pc.lead, pc.vertices, pc.F)
        elif opt["free_disk"] == "conformal":
            p = patches[pc.patches[0]]
            pc.f, pc.r = conformal(p.id, p.vertices, p.F), 0.0
        else:
            pc.f, pc.r = h[pc.patches[0]], 0.0
    moduli = {pc.id: pc.r for pc in pieces if pc.hole >= 0 and ex.owns(pc.lead)}
    if opt["ring"] == "split":  # each disk of a ring its own piece
        split = []
        for pc in pieces:
            if len(pc.patches) > 1:
                for pid in pc.patches:
                    q = Piece(len(split), [patches[pid]], mesh, pc.hole)
                    if ex.owns(q.lead):
                        q.f, q.r = conformal(q.lead, q.vertices, q.F), 0.0
                    split.append(q)
            else:
                pc.id = len(split)
                split.append(pc)
        pieces = split
        kslots = [pc.id for pc in pieces]
        kowners = [pc.lead for pc in pieces]
    # step 4: global partial welding (eq. eg): piece owners send their interface values
    pairs = {pc.id: [] for pc in pieces}
    sent = []
    for a in pieces:
        for b in pieces:
            if b.id <= a.id or not (ex.owns(a.lead) or ex.owns(b.lead)):
                continue
            common = np.intersect1d(a.vertices, b.vertices)
            if common.size == 0:
                continue
            edges = shared_edges(mesh.faces[a.faces], mesh.faces[b.faces])
            if edges.size == 0:
                continue
            common = np.unique(edges)
            w = interface_weights(V, edges, common)
            if ex.owns(a.lead):
                fa = a.f[np.searchsorted(a.vertices, common)]
                sent.append(InterfaceValues(a.id, b.id, common, np.column_stack([fa.real, fa.imag]), w))
            if ex.owns(b.lead):
                fb = b.f[np.searchsorted(b.vertices, common)]
                sent.append(InterfaceValues(b.id, a.id, common, np.column_stack([fb.real, fb.imag]), w))
    for m in ex.exchange("global welding (eq. eg): interface values", sent, kslots, kowners):
        own = pieces[m.receiver]
        if not ex.owns(own.lead):
            continue
        mine = own.f[np.searchsorted(own.vertices, m.vertices)]
        pairs[m.receiver].append((m.sender, mine, m.values[:, 0] + 1j * m.values[:, 1], m.weights))
    rows = ex.exchange("global welding (eq. eg): normal equations",
                       [normal_equations(pc.id, pairs[pc.id]) for pc in pieces if ex.owns(pc.lead)], kslots, kowners)
    T, cg_iters = distributed_similarities(rows, len(pieces), ex.virtual)
    T_direct = solve_similarities(rows, len(pieces))
    report["eg_distributed_vs_direct"] = float(np.abs(T - T_direct).max())
    report["eg_cg_iterations"] = int(cg_iters)
    mine = [Block(pc.id, T[pc.id, 0] * pc.f + T[pc.id, 1]) for pc in pieces if ex.owns(pc.lead)]
    got = ex.replicate("global welding: welded piece maps", mine, kslots, kowners)
    g = {k: np.asarray(v) for k, v in got.items()}
    report["annulus_moduli"] = [float(r) for _, r in sorted(moduli.items())]  # this participant's pieces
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
        # Schwarz sweeps (pipeline, ours): multiplicative, so patch after patch on the welded
        # map every participant holds — played by every participant alike (counted in one
        # process only), the same bits
        smoother = SchwarzSmoother(V, mesh.faces, dec.patches, overlap=1, bound=bound)
        fallbacks["schwarz"] = smoother.split
        z = smoother.sweep(z, opt["schwarz"], ex.virtual)
        Z = z[mesh.faces]
        smoother.record(sizes)
    # the largest local solve, interface included, and the largest once its interface unknowns
    # are taken off (with that solve's interface unknowns)
    report["local_largest_solve_unknowns"] = int(sizes["largest_solve_unknowns"])
    report["local_largest_private_unknowns"] = int(sizes["largest_private_unknowns"])
    report["local_interface_unknowns"] = int(sizes["interface_unknowns"])
    report["local_bound_fallbacks"] = dict(pieces=sorted(set(fallbacks["pieces"])), schwarz=list(fallbacks["schwarz"]))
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
    s = area_balancing(W0, mesh, dec, ex, face_images=Z)  # eq. tfm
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


# -- step 6 (ours): the correction -----------------------------------------------------------
def correct_angles(mesh: SurfaceMesh, dec: Decomposition, cmap: CircleMap, ex: Exchange, stats: dict):
    """poricov.mapper.angle_correction.correct_map with each Gauss–Newton matrix built and
    factorised by the patches' owners (their corners' share H_p) and each objective a sum of the
    owners' per-patch sums."""
    from poricov.mapper.angle_correction import ANGLE_BARRIER, L1_SMOOTHING, correct_map

    corners_of = [(3 * p.faces[:, None] + np.arange(3)).ravel() for p in dec.patches]
    slots = list(range(len(corners_of)))
    stats.setdefault("lm_largest_patch_unknowns", 0)
    stats.setdefault("lm_interface_unknowns", 0)

    def objective_sum(term):
        msgs = [PartialSums(p, np.atleast_1d(np.asarray(np.sum(term[c]), float)))
                for p, c in enumerate(corners_of) if ex.owns(p)]
        msgs = ex.exchange("angle correction: objective sums", msgs, slots, slots)
        tot = np.zeros_like(msgs[0].values)
        for m in sorted_by_sender(msgs):
            tot = tot + m.values
        return float(tot[0])

    def factor(Jt, h_alpha, lam):
        dofs, mats = [], []
        for p, c in enumerate(corners_of):
            Jp = Jt[c]
            d = np.unique(Jp.indices)
            dofs.append(d)
            if ex.owns(p):
                Jp = Jp[:, d]
                mats.append((Jp.T @ sp.diags(h_alpha[c]) @ Jp).tocsr())
            else:
                mats.append(None)
        n = Jt.shape[1]
        # the global diagonal Σ_p diag(H_p), summed in ascending patch id
        got = ex.replicate("angle correction: Gauss–Newton diagonals",
                           [Block(p, A.diagonal()) for p, A in enumerate(mats) if A is not None], slots, slots)
        diag = np.zeros(n)
        for p, d in enumerate(dofs):
            diag[d] += mats[p].diagonal() if mats[p] is not None else np.asarray(got[p])
        shift = lam * diag + 1e-14 * diag.max()
        system = OwnedSystem(n, dofs, mats, ex, stage="angle correction: Gauss–Newton solve", shift=shift)
        stats["lm_largest_patch_unknowns"] = max(stats["lm_largest_patch_unknowns"], system.largest_patch_unknowns)
        stats["lm_interface_unknowns"] = max(stats["lm_interface_unknowns"], system.interface_unknowns)
        return system.solve

    return correct_map(mesh, cmap, 8, 4, 1e-4, L1_SMOOTHING, ANGLE_BARRIER, factor=factor, objective_sum=objective_sum)


def reference_largest_solve(mesh: SurfaceMesh, correct: bool) -> int:
    """Unknowns of the reference mapper's largest sparse solve: its angle-correction Gauss–Newton
    system when that runs (2 (n − b) + b + 3k − 3), else its interior Dirichlet factorisation
    (n − b); b boundary vertices, k holes."""
    n, b = mesh.n_vertices, mesh.boundary_vertices.size
    return int(2 * (n - b) + b + 3 * mesh.n_holes - 3 if correct else n - b)


def map_surface(mesh: SurfaceMesh, dec: Decomposition, ex: Exchange, start: str = "paper",
                correct: bool | None = None, progress=None):
    """Algorithm 3 patch by patch, then the correction (run_pipeline's steps) through `ex`.

    Returns (W (n, 2), CircleDomain, Normalisation, CircleMap energy/iterations, report fields,
    the Laplacian system). Every participant returns the same bits.
    """
    from poricov.mapper.conformal import _initial_theta, _theta_from_map

    say = progress or (lambda stage, frac: None)
    report: dict = {}
    V, F = mesh.vertices, mesh.faces
    B = mesh.boundary_vertices
    dofs, mats = laplacian_pieces(V, F, dec)
    mats = [A if ex.owns(p) else None for p, A in enumerate(mats)]
    system = OwnedSystem(mesh.n_vertices, dofs, mats, ex, kept=B, stage="laplacian")
    report["patch_factor_seconds"] = [f.seconds for f in system.factors if f is not None]
    if correct is None:
        correct = mesh.n_vertices < LARGE_MESH_VERTICES
    # no local solve larger than 1/M of the reference's largest solve besides its interface
    report["reference_largest_solve_unknowns"] = reference = reference_largest_solve(mesh, correct)
    tau, domain = paper_map(mesh, dec, ex, system, report, bound=reference / dec.n_patches)
    say("paper steps 1-5", 1.0)
    prob = correction.DecomposedBoundaryProblem(mesh, system, barrier=1e-6)
    ex.local_only("boundary problem: S gathered", [], rounds=0)
    theta_guess = _initial_theta(prob, filled_disk_start(prob))
    theta, report["correction_start"] = theta_guess, "filled-disk"
    if start == "paper":
        try:
            tau_g, domain_g = correction.match_gauge(tau, domain, theta_guess, prob)
            theta_paper = correction.theta_from_boundary(prob, tau_g, domain_g)
            E_paper = prob.energy(theta_paper) if correction.valid_circles(domain_g) else np.inf
        except (RuntimeError, ValueError, ZeroDivisionError):  # no circle domain to match: the guess
            E_paper = np.inf
        E_guess = prob.energy(theta_guess)
        report["correction_start_energy"] = dict(paper=float(E_paper), filled_disk=float(E_guess))
        if np.isfinite(E_paper):
            theta, report["correction_start"] = theta_paper, "paper"
    theta, E, iters = correction.boundary_solve(prob, theta)
    report["paper_start_stalled"] = bool(report["correction_start"] == "paper"
                                         and not E <= report["correction_start_energy"]["filled_disk"])
    if report["paper_start_stalled"]:
        # the Newton from the paper's map stalled above where the reference's guess starts (a
        # basin the guess avoids, family sheet f099): the reference's start instead
        theta, E, iters = correction.boundary_solve(prob, theta_guess)
        report["correction_start"] = "filled-disk"
    first = circle_map_from_theta(prob, theta, E, iters)
    s = area_balancing(first.W, mesh, dec, ex)
    moved = moved_by(first, s)
    theta, E, iters2 = correction.boundary_solve(prob, _theta_from_map(prob, moved.W, moved.domain))
    cmap = circle_map_from_theta(prob, theta, E, iters + iters2)
    say("boundary problem", 1.0)
    # untangling (poricov.mapper.untangle, the reference's own) on the full map every participant
    # holds: local to the bands around folds, a deterministic function of identical inputs; the
    # balanced gauge is given up for the initial one as poricov.mapper.reference does
    try:
        cmap = untangled_map(mesh, cmap, rings=BALANCED_RINGS)
    except (EmbeddingError, np.linalg.LinAlgError):
        s = 0j
        try:
            cmap = untangled_map(mesh, first)
        except np.linalg.LinAlgError as exc:  # the untangling's Hessian overflowed on this start
            raise EmbeddingError(f"the patch pipeline's boundary map with {dec.n_patches} patches could not be "
                                 f"untangled ({exc}); map with another patch count (--patches) or the reference "
                                 f"mapper (--pipeline reference).") from None
    stats: dict = dict(lm_largest_patch_unknowns=0, lm_interface_unknowns=0)
    if correct:
        cmap = correct_angles(mesh, dec, cmap, ex, stats)
    say("angle correction", 1.0)
    W, dom, rot = normalise_rotation(cmap.W, cmap.domain, int(mesh.outer[0]))
    if flipped_faces(W, F):
        raise RuntimeError("normalisation flipped a face.")
    report.update(stats)
    report["angle_correction"] = bool(correct)
    report["newton_iterations"] = int(cmap.iterations)
    return W, dom, Normalisation(s, rot), cmap, report, system


def patch_map(mesh: SurfaceMesh, n_patches: int | None = None, n_agents: int | None = None, start: str = "paper",
              correct: bool | None = None):
    """The agents' script played by one process (LocalExchange): the τ a swarm of n_agents
    computes between them, as a poricov.mapper.reference.ConformalMap, and the Ledger of its exchanges.
    run_pipeline's τ (it runs this script too)."""
    from poricov.mapper.reference import ConformalMap

    ledger = Ledger()
    dec = decomposition(mesh, n_patches, n_agents, correct)
    W, dom, norm, _, _, _ = map_surface(mesh, dec, LocalExchange(ledger), start, correct)
    return ConformalMap(mesh, W, dom, norm, 0.0), ledger
