"""Untangling: remove the folds of a circle-domain map with every boundary vertex on its circle.

Ours, not the paper's: the harmonic extension of circle boundary data can fold faces (a harmonic
map onto a non-convex target is not injective in general, DESIGN.md §3). We use the untangling
of Garanzha, Kaporin, Kudryavtseva, Protais, Ray and Sokolov, "Foldover-free maps in 50 lines of
code" (ACM TOG 40(4), SIGGRAPH 2021): minimise, for a decreasing sequence of ε,

    F_ε(u) = Σ_f a_f [ (1 − θ) tr(J_fᵀ J_f) / χ(det J_f, ε) + θ (det² J_f + 1) / χ(det J_f, ε) ],
    χ(D, ε) = (D + √(ε² + D²)) / 2,

J_f the Jacobian of face f from its S triangle (scaled to the map's local size) to its image.
χ > 0 for every D, so F_ε is finite on folded maps; as ε → 0 it becomes a barrier that is
infinite on folds. Their ε rule (below, `_next_eps`) makes every stage decrease ε while the
minimal det J stays ≤ 0, and the limit of the stages is foldover-free whenever a foldover-free
map with the same constraints exists (their §3). The unknowns are the interior positions and,
for boundary vertices, one angle on their circle (the circles themselves stay fixed), so the
boundary never leaves its circles. Each stage minimises F_ε from the last iterate by projected
Newton (each face's 4×4 Hessian in J clamped to positive semi-definite, Armijo backtracking; the
paper uses L-BFGS, which stalls here where the map's scale spans orders of magnitude). The work
is done on a band of faces around the folds, widened (RINGS) when a band is not enough.

Termination: every Newton iteration is one sparse solve and a backtracking search of at most
40 halvings, at most NEWTON_ITER per stage, MAX_STAGES stages per band (fewer when STALL stages
in a row do not raise the minimal det J) and len(RINGS) bands —
so untangle always returns, with the number of faces still folded (0 on success).
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .circles import CircleDomain
from .laplacian import face_areas
from .mesh import SurfaceMesh
from .quality import signed_areas
from .refine import corner_chain, reference_gradients

# Weight of the area term (θ of the paper; their 2-D code uses 1/128).
THETA = 1.0 / 128
# Bands tried in turn: faces within this many vertex rings of a fold (None = the whole mesh).
RINGS = (3, 8, 20, None)
# ε stages per band, Newton iterations per stage, and stages without progress before a band is
# given up (for a wider one).
MAX_STAGES = 30
NEWTON_ITER = 20
STALL = 4


def _vertex_adjacency(F: np.ndarray, n: int) -> sp.csr_matrix:
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    return ((A + A.T) > 0).astype(np.float64).tocsr()


def _chi(D: np.ndarray, eps: float) -> np.ndarray:
    return 0.5 * (D + np.sqrt(eps * eps + D * D))


def _next_eps(eps: float, E_prev: float, E: float, D_min: float) -> float:
    """The paper's ε update: σ = max(1 − E/E_prev, 1/10), μ = (1 − σ) χ(D_min, ε);
    ε ← 2 √(μ (μ − D_min)) while D_min < μ, else a tiny ε (the map is already untangled)."""
    sigma = max(1.0 - E / E_prev, 0.1) if E_prev > 0 else 0.1
    mu = (1.0 - sigma) * float(_chi(np.array(D_min), eps))
    if D_min < mu:
        return 2.0 * np.sqrt(max(mu * (mu - D_min), 0.0))
    return 1e-13


class _Band:
    """The unknowns of one band: interior vertices (x, y) and boundary vertices (angle φ)."""

    def __init__(self, mesh: SurfaceMesh, W: np.ndarray, domain: CircleDomain, free: np.ndarray, G, scale):
        n = mesh.n_vertices
        self.W = W.copy()
        loop_of = np.full(n, -1)
        for j, lp in enumerate(mesh.loops):
            loop_of[lp] = j
        centers = np.vstack([np.zeros((1, 2)), domain.centers])
        radii = np.concatenate([[1.0], domain.radii])
        self.inner = free[loop_of[free] < 0]
        self.bnd = free[loop_of[free] >= 0]
        self.c = centers[loop_of[self.bnd]]
        self.R = radii[loop_of[self.bnd]]
        rel = W[self.bnd] - self.c
        self.phi0 = np.arctan2(rel[:, 1], rel[:, 0])
        moving = np.zeros(n, bool)
        moving[free] = True
        self.faces = np.flatnonzero(moving[mesh.faces].any(axis=1))
        self.F = mesh.faces[self.faces]
        self.G = G[self.faces]
        self.scale = scale[self.faces]
        self.a = face_areas(mesh.vertices, mesh.faces)[self.faces]
        self.a = self.a / self.a.mean()
        ni = self.inner.size
        self.x0 = np.concatenate([W[self.inner, 0], W[self.inner, 1], self.phi0])
        self.ni = ni
        self._index(n)
        # consecutive loop vertices with one of them moving: their order must be kept
        pairs, sign, cen = [], [], []
        for j, lp in enumerate(mesh.loops):
            lp = np.asarray(lp)
            nxt = np.roll(lp, -1)
            on = moving[lp] | moving[nxt]
            pairs.append(np.column_stack([lp[on], nxt[on]]))
            sign.append(np.full(int(on.sum()), 1.0 if j == 0 else -1.0))
            cen.append(np.repeat(centers[j][None], int(on.sum()), axis=0))
        self._pairs = np.vstack(pairs).astype(np.int64)
        self._pair_sign = np.concatenate(sign)
        c = np.vstack(cen)
        ang = [np.arctan2(W[self._pairs[:, i], 1] - c[:, 1], W[self._pairs[:, i], 0] - c[:, 0]) for i in (0, 1)]
        self._gap0 = np.mod(self._pair_sign * (ang[1] - ang[0]), 2 * np.pi)  # in (0, 2π) when in order
        self._dphi = np.zeros(n)

    def positions(self, x: np.ndarray) -> np.ndarray:
        W = self.W
        ni = self.ni
        W[self.inner, 0] = x[:ni]
        W[self.inner, 1] = x[ni : 2 * ni]
        phi = x[2 * ni :]
        W[self.bnd, 0] = self.c[:, 0] + self.R * np.cos(phi)
        W[self.bnd, 1] = self.c[:, 1] + self.R * np.sin(phi)
        return W

    def jacobians(self, W: np.ndarray) -> np.ndarray:
        """(f, 4) scaled J = (a, b, c, d) of the band's faces."""
        wx, wy = W[self.F, 0], W[self.F, 1]
        s = 1.0 / self.scale
        return np.column_stack([
            np.einsum("ij,ij->i", wx, self.G[:, :, 0]) * s, np.einsum("ij,ij->i", wx, self.G[:, :, 1]) * s,
            np.einsum("ij,ij->i", wy, self.G[:, :, 0]) * s, np.einsum("ij,ij->i", wy, self.G[:, :, 1]) * s])

    def min_det(self, x: np.ndarray) -> float:
        q = self.jacobians(self.positions(x))
        return float(np.min(q[:, 0] * q[:, 3] - q[:, 1] * q[:, 2]))

    def energy(self, x: np.ndarray, eps: float) -> float:
        """F_ε at x, or +∞ if a boundary vertex would pass its neighbour on the loop."""
        W = self.positions(x)
        if self._pairs.size:
            self._dphi[self.bnd] = x[2 * self.ni :] - self.phi0
            d = self._dphi[self._pairs]
            if np.any(self._gap0 + self._pair_sign * (d[:, 1] - d[:, 0]) <= 0):
                return np.inf
        q = self.jacobians(W)
        D = q[:, 0] * q[:, 3] - q[:, 1] * q[:, 2]
        T = np.einsum("ij,ij->i", q, q)
        chi = _chi(D, eps)
        return float(np.sum(self.a * ((1 - THETA) * T + THETA * (D * D + 1)) / chi))

    def gradient_hessian(self, x: np.ndarray, eps: float):
        """Gradient and PSD-projected Hessian of F_ε in the band's unknowns x."""
        W = self.positions(x)
        q = self.jacobians(W)
        a, b, c, d = q.T
        D = a * d - b * c
        T = np.einsum("ij,ij->i", q, q)
        r = np.sqrt(eps * eps + D * D)
        chi = 0.5 * (D + r)
        c1 = chi / r  # χ'
        c2 = eps * eps / (2 * r**3)  # χ''
        N = (1 - THETA) * T + THETA * (D * D + 1)
        dD = np.column_stack([d, -c, -b, a])
        dN = 2 * (1 - THETA) * q + 2 * THETA * D[:, None] * dD
        g4 = dN / chi[:, None] - (N * c1 / chi**2)[:, None] * dD
        DD = np.einsum("fi,fj->fij", dD, dD)
        H4 = (2 * (1 - THETA) / chi)[:, None, None] * np.eye(4)[None] + (2 * THETA / chi)[:, None, None] * (
            DD + D[:, None, None] * _D2[None])
        cross = np.einsum("fi,fj->fij", dN, dD)
        H4 -= (c1 / chi**2)[:, None, None] * (cross + cross.transpose(0, 2, 1))
        H4 -= (N / chi**2)[:, None, None] * (c2[:, None, None] * DD + c1[:, None, None] * _D2[None])
        H4 += (2 * N * c1**2 / chi**3)[:, None, None] * DD
        lam, vec = np.linalg.eigh(H4)
        H4 = np.einsum("fij,fj,fkj->fik", vec, np.maximum(lam, 0.0), vec)
        w = self.a / self.scale
        g4 = g4 * w[:, None]
        H4 = H4 * (w / self.scale)[:, None, None]
        g6, H6 = corner_chain(self.G, g4, H4)
        # chain to x: each corner coordinate is an unknown (interior) or R(−sin φ, cos φ) dφ
        col, val = self._corner_columns(x)
        on = col >= 0
        g = np.bincount(col[on], (g6 * val)[on], self.size)
        rows = np.repeat(col, 6, axis=1).ravel()
        cols = np.tile(col, (1, 6)).ravel()
        vals = (H6 * val[:, :, None] * val[:, None, :]).ravel()
        keep = (rows >= 0) & (cols >= 0)
        Hs = sp.coo_matrix((vals[keep], (rows[keep], cols[keep])), shape=(self.size, self.size)).tocsc()
        return g, Hs

    def _corner_columns(self, x: np.ndarray):
        """(f, 6) unknown index (−1 for fixed) and derivative of each corner coordinate."""
        col = self._col.copy()
        val = np.where(col >= 0, 1.0, 0.0)
        phi = x[2 * self.ni :]
        isb = self._bpos >= 0
        k = self._bpos[isb]
        # x-coordinates are columns 0..2, y 3..5; boundary corners depend on φ only
        xs = np.zeros_like(val)
        xs[isb] = np.where(self._is_y[isb], self.R[k] * np.cos(phi[k]), -self.R[k] * np.sin(phi[k]))
        val[isb] = xs[isb]
        return col, val

    def _index(self, n: int) -> None:
        """Corner-coordinate → unknown tables (built once per band)."""
        ni, nb = self.inner.size, self.bnd.size
        self.size = 2 * ni + nb
        vi = np.full(n, -1)
        vi[self.inner] = np.arange(ni)
        vb = np.full(n, -1)
        vb[self.bnd] = np.arange(nb)
        Fi, Fb = vi[self.F], vb[self.F]
        colx = np.where(Fi >= 0, Fi, np.where(Fb >= 0, 2 * ni + Fb, -1))
        coly = np.where(Fi >= 0, ni + Fi, np.where(Fb >= 0, 2 * ni + Fb, -1))
        self._col = np.concatenate([colx, coly], axis=1)
        self._bpos = np.concatenate([Fb, Fb], axis=1)
        self._is_y = np.concatenate([np.zeros_like(Fb, bool), np.ones_like(Fb, bool)], axis=1)


_D2 = np.array([[0.0, 0, 0, 1], [0, 0, -1, 0], [0, -1, 0, 0], [1, 0, 0, 0]])  # ∇² det J


def local_scale(mesh: SurfaceMesh, W: np.ndarray) -> np.ndarray:
    """(m,) per face the length scale of the map around it: √(mapped area / S area) summed over
    the faces at each corner (unsigned, so folded faces count), averaged over the corners."""
    aS = face_areas(mesh.vertices, mesh.faces)
    aW = np.abs(signed_areas(W, mesh.faces))
    n = mesh.n_vertices
    F = mesh.faces.ravel()
    ratio = np.bincount(F, np.repeat(aW, 3), n) / np.maximum(np.bincount(F, np.repeat(aS, 3), n), 1e-300)
    s = np.sqrt(ratio)[mesh.faces].mean(axis=1)
    return np.maximum(s, 1e-12 * s.max())


def _minimise(band: _Band, x: np.ndarray, eps: float) -> tuple[np.ndarray, float]:
    """Projected Newton with Armijo backtracking on F_ε from x; returns (x, F_ε(x))."""
    E = band.energy(x, eps)
    for _ in range(NEWTON_ITER):
        g, H = band.gradient_hessian(x, eps)
        shift = 1e-10 * max(float(H.diagonal().max()), 1e-300)
        try:
            step = -spla.splu(H + sp.identity(H.shape[0], format="csc") * shift, permc_spec="MMD_AT_PLUS_A",
                              diag_pivot_thresh=0.0, options=dict(SymmetricMode=True)).solve(g)
        except RuntimeError:  # singular: fall back to steepest descent
            step = -g / max(float(np.abs(H.diagonal()).max()), 1e-300)
        slope = float(g @ step)
        if slope >= 0:
            step, slope = -g, -float(g @ g)
        t = 1.0
        while t > 1e-12:
            E_new = band.energy(x + t * step, eps)
            if E_new <= E + 1e-4 * t * slope:
                break
            t *= 0.5
        else:
            break
        x = x + t * step
        done = E - E_new <= 1e-9 * abs(E)
        E = E_new
        if done:
            break
    return x, E


def _untangle_band(band: _Band) -> np.ndarray:
    """The ε stages of the paper on one band; stops as soon as no face of the band is folded."""
    x = band.x0.copy()
    D_min = band.min_det(x)
    eps = float(np.sqrt(1e-12 + 0.04 * min(D_min, 0.0) ** 2))
    E_prev = band.energy(x, eps)
    best, stalled = D_min, 0
    for _ in range(MAX_STAGES):
        x, E = _minimise(band, x, eps)
        D_min = band.min_det(x)
        if D_min > 0:
            break
        # a band whose worst face has not improved for STALL stages needs more room (a wider band)
        stalled = 0 if D_min > best + 1e-3 * abs(best) else stalled + 1
        best = max(best, D_min)
        if stalled >= STALL:
            break
        eps = _next_eps(eps, E_prev, E, D_min)
        E_prev = band.energy(x, eps)
    return x


def untangle(mesh: SurfaceMesh, W: np.ndarray, domain: CircleDomain, rings=RINGS) -> tuple[np.ndarray, int]:
    """Return (W', folded faces left). Boundary vertices stay on the circles of `domain`
    (outer = unit circle); only vertices of faces near a fold move. rings : the bands tried."""
    F = mesh.faces
    W = np.array(W, dtype=np.float64)
    folded = signed_areas(W, F) <= 0
    if not folded.any():
        return W, 0
    G = reference_gradients(mesh.vertices, F)
    A = _vertex_adjacency(F, mesh.n_vertices)
    for r in rings:
        scale = local_scale(mesh, W)
        if r is None:
            free = np.arange(mesh.n_vertices)
        else:
            near = np.zeros(mesh.n_vertices, bool)
            near[F[folded].ravel()] = True
            for _ in range(r):
                near |= (A @ near.astype(np.float64)) > 0
            free = np.flatnonzero(near)
        band = _Band(mesh, W, domain, free, G, scale)
        x = _untangle_band(band)
        W_new = band.positions(x).copy()
        left = signed_areas(W_new, F) <= 0
        if left.sum() <= folded.sum():
            W, folded = W_new, left
        if not folded.any():
            return W, 0
    return W, int(folded.sum())


def loops_in_order(mesh: SurfaceMesh, W: np.ndarray, domain: CircleDomain) -> bool:
    """Whether every loop runs once around its circle, in order (outer counter-clockwise, holes
    clockwise): each angular gap to the next vertex positive and the gaps summing to 2π."""
    centers = np.vstack([np.zeros((1, 2)), domain.centers])
    for j, lp in enumerate(mesh.loops):
        rel = W[lp] - centers[j]
        phi = np.arctan2(rel[:, 1], rel[:, 0])
        sign = 1.0 if j == 0 else -1.0
        gaps = np.mod(sign * (np.roll(phi, -1) - phi), 2 * np.pi)
        if np.any(gaps <= 0) or abs(gaps.sum() - 2 * np.pi) > 1e-6:
            return False
    return True


def circles_apart(domain: CircleDomain) -> bool:
    """Every hole circle strictly inside the unit disk and apart from the others."""
    c, r = domain.centers, domain.radii
    if np.any(np.hypot(c[:, 0], c[:, 1]) + r >= 1):
        return False
    d = np.linalg.norm(c[:, None] - c[None, :], axis=2) - r[:, None] - r[None, :]
    return bool(np.all(d[np.triu_indices(len(r), 1)] > 0))


def untangled_map(mesh: SurfaceMesh, cmap, rings=RINGS):
    """The CircleMap cmap untangled, checked to be a bijection onto the circle domain (its
    polygonal image): every face positively oriented, every loop once around its circle in
    order, the circles disjoint — then the covering multiplicity of a point is the winding
    number of the boundary around it, 1 on Ξ and 0 in the holes. Raises EmbeddingError (a
    ValueError) naming the folded faces and the hole nearest to them if that cannot be had."""
    from .conformal import CircleMap
    from .errors import EmbeddingError, examples_text, plural

    W, left = untangle(mesh, cmap.W, cmap.domain, rings)
    if left == 0 and loops_in_order(mesh, W, cmap.domain) and circles_apart(cmap.domain):
        return CircleMap(W, cmap.domain, cmap.energy, cmap.iterations)
    bad = np.flatnonzero(signed_areas(W, mesh.faces) <= 0)
    where = "the boundary order" if bad.size == 0 else f"{plural(bad.size, 'face')} (e.g. faces {examples_text(bad)})"
    hole = ""
    if mesh.n_holes and bad.size:
        p = mesh.vertices[mesh.faces[bad]].mean(axis=1).mean(axis=0)
        d = [np.min(np.linalg.norm(mesh.vertices[h] - p, axis=1)) for h in mesh.holes]
        hole = f" next to hole {int(np.argmin(d))} (boundary loop {int(np.argmin(d)) + 1} by decreasing length)"
    raise EmbeddingError(
        f"No bijective map could be found: {where}{hole} stay folded with every boundary loop on "
        f"its circle; refine the mesh there (split long or sliver triangles between boundary "
        f"loops) and map it again.", count=int(bad.size), examples=bad[:5].tolist())
