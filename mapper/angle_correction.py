"""Corner-angle correction of a circle-domain map: move all vertices, boundary angles and hole
circles to minimise the mean corner-angle distortion, keeping every boundary loop on its circle.

Ours, not the paper's: the final correction DESIGN.md §3 asks for. E_C (poricov.mapper.conformal)
weighs each face's error by its mapped area, so the faces the map shrinks — the first rings
around small, jagged holes — carry most of the distortion. Here the measured quantity itself is
the objective: with α_c the mapped and α̂_c the surface angle of corner c,

    E(θ) = Σ_c √((α_c − α̂_c)² + ε²)  +  β Σ_c (α̂_c/α_c − log(α̂_c/α_c) − 1),

a smoothed L1 norm of the angle errors (the mean distortion is their L1 norm) plus a barrier
that is 0 at α_c = α̂_c and +∞ as any angle closes, so no face degenerates or flips. θ = interior
positions, one angle per boundary vertex, centre and radius per hole (outer = unit circle),
as in poricov.mapper.refine. Minimised by Levenberg–Marquardt on the IRLS (Gauss–Newton) model of E:
each iteration is one sparse SPD solve, its factorisation reused for a few chord iterations.
Gauge: the first outer angle (rotation) and the first hole's centre (the remaining disk
automorphisms) stay where the input has them; E itself then picks the rest of the boundary data.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import qdldl

from .circles import CircleDomain
from .conformal import CircleMap
from .laplacian import cotangent_laplacian
from .mesh import SurfaceMesh
from .quality import corner_angles

# Smoothing of |r| in radians (≈ 0.57°): below it the L1 term turns quadratic. Measured on the
# shared meshes: 0.005 gives the lowest mean on alex_3 (by 0.007°) but raises the std and max
# on lion_5 (L1 gathers the error into fewer corners); 0.02–0.05 keep std and max down at
# +0.01–0.03° of mean. 0.01 is the compromise.
L1_SMOOTHING = 0.01
# Weight of the angle barrier, in radians of L1 error per unit of the barrier. Weaker (0.01)
# lets corners close to < 0.1° and the steps stall against near-flips; 0.03–0.1 all give the
# same distortion within 0.01° on the shared meshes.
ANGLE_BARRIER = 0.05
# Levenberg–Marquardt damping (relative to the diagonal): start, floor, and growth on a rejected step.
_LM_START = 1e-5
_LM_FLOOR = 1e-8
_LM_GROWTH = 8.0
_LM_MAX_TRIES = 6
# Step fractions tried before the damping is raised (each avoids a refactorisation).
_STEP_FRACTIONS = (1.0, 0.5, 0.25)
# An interior vertex's mapped angle sum must be 2π; positive faces alone only guarantee 2πk.
_ANGLE_SUM_TOL = np.pi / 2


class _CircleCoordinates:
    """θ ↔ mapped vertices W: interior (x, y) free, boundary vertices on their loop's circle.

    θ = (x_I, y_I, φ_B, (cx, cy, R) per hole). φ is unwrapped along each loop so the loop's
    order can be checked as positive gaps. `free` drops the gauge coordinates.
    """

    def __init__(self, mesh: SurfaceMesh):
        n = mesh.n_vertices
        self.n = n
        self.B = np.concatenate(mesh.loops)
        self.nB = self.B.size
        is_b = np.zeros(n, bool)
        is_b[self.B] = True
        self.I = np.flatnonzero(~is_b)
        self.nI = self.I.size
        self.k = mesh.n_holes
        self.loop_of = np.concatenate([np.full(len(l), j) for j, l in enumerate(mesh.loops)])
        self.sign = np.where(self.loop_of == 0, 1.0, -1.0)  # outer counter-clockwise, holes clockwise
        self.next = np.empty(self.nB, np.int64)
        self.wrap = np.zeros(self.nB)
        off = 0
        for loop in mesh.loops:
            idx = off + np.arange(len(loop))
            self.next[idx] = np.roll(idx, -1)
            self.wrap[idx[-1]] = self.sign[idx[-1]] * 2 * np.pi
            off += len(loop)
        self.phi0 = 2 * self.nI
        self.hp0 = self.phi0 + self.nB
        self.size = self.hp0 + 3 * self.k
        gauge = [self.phi0] + ([self.hp0, self.hp0 + 1] if self.k else [])
        self.free = np.setdiff1d(np.arange(self.size), gauge)
        self.free_index = np.full(self.size, -1)
        self.free_index[self.free] = np.arange(self.free.size)

    def pack(self, W: np.ndarray, domain: CircleDomain) -> np.ndarray:
        cx = np.concatenate([[0.0], domain.centers[:, 0]])[self.loop_of]
        cy = np.concatenate([[0.0], domain.centers[:, 1]])[self.loop_of]
        phi = np.arctan2(W[self.B, 1] - cy, W[self.B, 0] - cx)
        # Unwrap along each loop by its turning sense: every gap taken in [0, 2π), so a loop that
        # winds more than once shows up as a non-positive closing gap (boundary_in_order).
        off = 0
        for j in range(self.k + 1):
            size = int(np.count_nonzero(self.loop_of == j))
            sl = slice(off, off + size)
            sgn = self.sign[off]
            gaps = np.mod(sgn * np.diff(phi[sl]), 2 * np.pi)
            phi[sl] = phi[off] + sgn * np.concatenate([[0.0], np.cumsum(gaps)])
            off += size
        hp = np.column_stack([domain.centers, domain.radii]).ravel()
        return np.concatenate([W[self.I, 0], W[self.I, 1], phi, hp])

    def holes(self, theta: np.ndarray) -> np.ndarray:
        """(k, 3) hole (cx, cy, R)."""
        return theta[self.hp0 :].reshape(self.k, 3)

    def circles(self, theta: np.ndarray):
        hp = self.holes(theta)
        cx = np.concatenate([[0.0], hp[:, 0]])[self.loop_of]
        cy = np.concatenate([[0.0], hp[:, 1]])[self.loop_of]
        R = np.concatenate([[1.0], hp[:, 2]])[self.loop_of]
        return cx, cy, R

    def unpack(self, theta: np.ndarray) -> np.ndarray:
        W = np.empty((self.n, 2))
        W[self.I, 0] = theta[: self.nI]
        W[self.I, 1] = theta[self.nI : self.phi0]
        phi = theta[self.phi0 : self.hp0]
        cx, cy, R = self.circles(theta)
        W[self.B, 0] = cx + R * np.cos(phi)
        W[self.B, 1] = cy + R * np.sin(phi)
        return W

    def domain(self, theta: np.ndarray) -> CircleDomain:
        hp = self.holes(theta)
        return CircleDomain(hp[:, :2].copy(), hp[:, 2].copy())

    def boundary_in_order(self, theta: np.ndarray) -> bool:
        """Every loop turns once around its circle with its vertices in order, and every hole
        circle lies inside the unit disk, apart from the others."""
        phi = theta[self.phi0 : self.hp0]
        if np.any(self.sign * (phi[self.next] + self.wrap - phi) <= 0):
            return False
        hp = self.holes(theta)
        c, r = hp[:, :2], hp[:, 2]
        if np.any(r <= 0) or np.any(np.hypot(c[:, 0], c[:, 1]) + r >= 1):
            return False
        d = np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1))
        gap = d - r[:, None] - r[None, :]
        return bool(np.all(gap[np.triu_indices(self.k, 1)] > 0))

    def jacobian(self, theta: np.ndarray) -> sp.csr_matrix:
        """(2n, n_free) du/dθ restricted to the free coordinates, u = (x; y)."""
        n, nI, nB = self.n, self.nI, self.nB
        phi = theta[self.phi0 : self.hp0]
        _, _, R = self.circles(theta)
        c, s = np.cos(phi), np.sin(phi)
        rows = [self.I, n + self.I, self.B, n + self.B]
        cols = [np.arange(nI), nI + np.arange(nI), self.phi0 + np.arange(nB), self.phi0 + np.arange(nB)]
        vals = [np.ones(nI), np.ones(nI), -R * s, R * c]
        hole = self.loop_of > 0
        hb = self.B[hole]
        base = self.hp0 + 3 * (self.loop_of[hole] - 1)
        rows += [hb, n + hb, hb, n + hb]
        cols += [base, base + 1, base + 2, base + 2]
        vals += [np.ones(hb.size), np.ones(hb.size), c[hole], s[hole]]
        rows, cols, vals = np.concatenate(rows), self.free_index[np.concatenate(cols)], np.concatenate(vals)
        keep = cols >= 0
        return sp.csr_matrix((vals[keep], (rows[keep], cols[keep])), shape=(2 * n, self.free.size))


class _MappedAngles:
    """Signed mapped corner angles α (3m,), corner k of face f at 3f + k, and their (3m, 2n)
    Jacobian in u = (x; y), for faces F (m, 3) of a mesh with n vertices.

    With edges E_0 = p_1 − p_0, E_1 = p_2 − p_1, E_2 = p_0 − p_2, every corner's cross product
    is twice the face's signed area, so α_k = atan2(2 A, −E_k·E_{k+2}) > 0 for all three
    corners exactly when the face keeps its orientation. α_k = arg(p_{k+2} − p_k) − arg(p_{k+1}
    − p_k) and ∇ arg z = G(z) = (−z_y, z_x)/|z|², so ∂α_k/∂p_k = G_k + G_{k+2},
    ∂α_k/∂p_{k+1} = −G_k, ∂α_k/∂p_{k+2} = −G_{k+2} with G_j = G(E_j).
    """

    def __init__(self, F: np.ndarray, n: int):
        self.F = F
        m = F.shape[0]
        k = np.arange(3)
        vid = np.stack([F[:, k], F[:, (k + 1) % 3], F[:, (k + 2) % 3]], axis=2)  # (m, corner, 3)
        # Each row has six distinct columns (x then y of p_k, p_{k+1}, p_{k+2}): CSR written directly.
        self.cols = np.concatenate([vid, vid + n], axis=2).ravel()
        self.indptr = np.arange(0, 18 * m + 1, 6)
        self.shape = (3 * m, 2 * n)

    def _edges(self, W):
        P0, P1, P2 = W[self.F[:, 0]], W[self.F[:, 1]], W[self.F[:, 2]]
        return P1 - P0, P2 - P1, P0 - P2

    def angles(self, W: np.ndarray) -> np.ndarray:
        E = self._edges(W)
        area2 = E[0][:, 0] * E[1][:, 1] - E[0][:, 1] * E[1][:, 0]
        dots = [-np.einsum("md,md->m", E[j], E[(j + 2) % 3]) for j in range(3)]
        return np.arctan2(area2[:, None], np.column_stack(dots)).ravel()

    def jacobian(self, W: np.ndarray) -> sp.csr_matrix:
        E = self._edges(W)
        G = [np.column_stack([-e[:, 1], e[:, 0]]) / np.einsum("md,md->m", e, e)[:, None] for e in E]
        d = np.empty((self.F.shape[0], 3, 2, 3))  # (face, corner, xy, vertex k/k+1/k+2)
        for j in range(3):
            g_self, g_next, g_prev = G[j] + G[(j + 2) % 3], -G[j], -G[(j + 2) % 3]
            for c in range(2):
                d[:, j, c, 0], d[:, j, c, 1], d[:, j, c, 2] = g_self[:, c], g_next[:, c], g_prev[:, c]
        return sp.csr_matrix((d.ravel(), self.cols, self.indptr), shape=self.shape)


class _SPDFactoriser:
    """Factorises the damped Gauss–Newton matrices with a sparse LDLᵀ (qdldl: AMD ordering, no
    pivoting, exact for SPD). The sparsity pattern never changes between iterations, so after
    the first factorisation only the numeric one is redone (qdldl's update keeps the ordering
    and the elimination tree)."""

    def __init__(self):
        self._solver = None
        self._pattern: tuple[np.ndarray, np.ndarray] | None = None

    def factor(self, A: sp.spmatrix):
        """A solve function x = A⁻¹ b for the SPD matrix A."""
        upper = sp.triu(A, format="csc")
        upper.sort_indices()
        pattern = (upper.indptr, upper.indices)
        if self._solver is not None and all(np.array_equal(a, b) for a, b in zip(pattern, self._pattern)):
            self._solver.update(upper, upper=True)
        else:
            self._solver = qdldl.Solver(upper, upper=True)
            self._pattern = pattern
        solver = self._solver
        return lambda b: solver.solve(np.asarray(b, dtype=float))


def conformal_energy(mesh: SurfaceMesh, W: np.ndarray) -> float:
    """E_C = E_D − A of mapped vertices W (n, 2) (poricov.mapper.conformal's energy)."""
    L = cotangent_laplacian(mesh.vertices, mesh.faces)
    T = W[mesh.faces]
    u, v = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    area = 0.5 * np.sum(u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])
    return float(0.5 * (W[:, 0] @ (L @ W[:, 0]) + W[:, 1] @ (L @ W[:, 1])) - area)


def correct_map(
    mesh: SurfaceMesh,
    cmap: CircleMap,
    iterations: int = 8,
    refactor_every: int = 4,
    rtol: float = 1e-4,
    smoothing: float = L1_SMOOTHING,
    barrier: float = ANGLE_BARRIER,
    *,
    factor=None,
    objective_sum=None,
) -> CircleMap:
    """Lower the corner-angle distortion of a flip-free circle-domain map; returns a new CircleMap.

    mesh : the validated SurfaceMesh S; cmap : its map (no flipped face, boundary on the circles
    of cmap.domain — the output of poricov.mapper.untangle).
    iterations : Levenberg–Marquardt iterations.
    refactor_every : the Gauss–Newton matrix (size ≈ 2·n_vertices) is rebuilt and factorised on
                     every refactor_every-th iteration; the ones between are chord steps with
                     the last factorisation (a back-substitution, ~20× cheaper). A chord step
                     that does not lower E is retried with a fresh factorisation.
    rtol : stop early when an iteration lowers E by less than this fraction.
    smoothing, barrier : ε and β of the objective (module docstring).
    factor : optional factor(Jt, h_alpha, lam) -> solve, the damped Gauss–Newton solve
             (H = Jtᵀ diag(h_alpha) Jt + lam·diag(H)); default one global SPD factorisation.
             The patch pipeline passes a per-patch (interface Schur complement) one.
    objective_sum : optional objective_sum(per-corner terms) -> E (default the plain sums);
             the patch pipeline reduces per-patch partial sums.

    Every accepted iterate has all faces positively oriented, every interior vertex's angle sum
    2π and every loop in order on its circle, so the result is a flip-free map with its boundary
    exactly on the circles of the returned domain (outer = unit circle). The rotation and the
    first hole's centre are kept. Raises ValueError on a map with a flipped face.
    """
    if iterations < 0:
        raise ValueError(f"iterations must be ≥ 0, got {iterations}.")
    F = mesh.faces
    interior_corner = ~np.isin(F, mesh.boundary_vertices).ravel()
    corner_vertex = F.ravel()
    target = corner_angles(mesh.vertices, F).ravel()
    coords = _CircleCoordinates(mesh)
    mapped = _MappedAngles(F, mesh.n_vertices)
    eps2 = smoothing**2

    def evaluate(theta):
        """(E, r, α) at θ, or (inf, None, None) if θ is not a valid embedding."""
        if not coords.boundary_in_order(theta):
            return np.inf, None, None
        alpha = mapped.angles(coords.unpack(theta))
        if np.any(alpha <= 0):  # a non-positive corner ⇔ a degenerate or flipped face
            return np.inf, None, None
        sums = np.bincount(corner_vertex[interior_corner], alpha[interior_corner], mesh.n_vertices)[coords.I]
        if np.any(np.abs(sums - 2 * np.pi) > _ANGLE_SUM_TOL):
            return np.inf, None, None
        r = alpha - target
        q = target / alpha
        if objective_sum is not None:
            return objective_sum(np.sqrt(r * r + eps2) + barrier * (q - np.log(q) - 1)), r, alpha
        return float(np.sum(np.sqrt(r * r + eps2)) + barrier * np.sum(q - np.log(q) - 1)), r, alpha

    theta = coords.pack(cmap.W, cmap.domain)
    E, r, alpha = evaluate(theta)
    if not np.isfinite(E):
        raise ValueError("correct_map needs a flip-free map with its loops in order on their circles; untangle it first.")
    if factor is None:
        factoriser = _SPDFactoriser()

        def factor(Jt, h_alpha, lam):
            H = (Jt.T @ sp.diags(h_alpha) @ Jt).tocsr()
            diag = H.diagonal()
            return factoriser.factor(H + sp.diags(lam * diag + 1e-14 * diag.max()))

    lam = _LM_START
    solve = None  # the current factorisation, kept for chord steps
    it = 0
    for it in range(1, iterations + 1):
        # IRLS model of E: |r| ≈ w r²/2 with w = 1/√(r² + ε²); barrier: its gradient and
        # (clamped) second derivative in α. Both chained through J = dα/dθ.
        w = 1.0 / np.sqrt(r * r + eps2)
        g_alpha = w * r + barrier * (1.0 / alpha - target / alpha**2)
        T = coords.jacobian(theta)
        J = mapped.jacobian(coords.unpack(theta))
        g = T.T @ (J.T @ g_alpha)
        fresh = False
        accepted = False
        for _ in range(_LM_MAX_TRIES + 1):
            if solve is None or (not fresh and (it - 1) % refactor_every == 0):
                # Gauss–Newton matrix at θ; between refactorisations, chord steps reuse it.
                h_alpha = w + barrier * np.maximum(2 * target / alpha**3 - 1.0 / alpha**2, 0.0)
                solve = factor((J @ T).tocsr(), h_alpha, lam)
                fresh = True
            step = -solve(g)
            for t in _STEP_FRACTIONS:
                trial = theta.copy()
                trial[coords.free] += t * step
                E_new, r_new, alpha_new = evaluate(trial)
                if E_new < E:
                    accepted = True
                    break
            if accepted:
                break
            if fresh:
                lam *= _LM_GROWTH
            fresh = False
            solve = None
        if not accepted:
            it -= 1
            break
        if fresh:
            lam = max(lam / 4, _LM_FLOOR)
        decrease = E - E_new
        theta, E, r, alpha = trial, E_new, r_new, alpha_new
        if decrease <= rtol * E:
            break
    W = coords.unpack(theta)
    return CircleMap(W=W, domain=coords.domain(theta), energy=conformal_energy(mesh, W), iterations=cmap.iterations + it)
