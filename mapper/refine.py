"""Conformal refinement: minimise the per-face conformal distortion with boundary loops on circles.

Ours, not the paper's: the correction step DESIGN.md §3 asks for. The conformal energy E_C
(poricov.mapper.conformal) weighs each face's angle error by its mapped area, so faces that the map
shrinks — next to small or jagged holes — absorb most of the distortion. Starting from that map
(which must have no flipped face), we minimise

    E(u) = Σ_f a_f ( (1 + |μ_f|²) / (1 − |μ_f|²) − 1 ),     a_f = area_S(f) / mean area,

the conformal distortion of each face (= ‖J‖²_F / (2 det J) − 1), which depends on |μ| only, is
scale-invariant and is +∞ on degenerate faces — so a line search that keeps E finite never
flips a face. Variables: interior vertex positions, one angle per boundary vertex, centre and
radius per hole (the outer loop stays on the unit circle). Projected Newton: each face's 4×4
Hessian in J = (a, b; c, d) is clamped to positive semi-definite before assembly.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .circles import CircleDomain
from .conformal import CircleMap
from .laplacian import face_areas
from .mesh import SurfaceMesh


def corner_chain(G: np.ndarray, g4: np.ndarray, H4: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-face gradient (m, 4) and Hessian (m, 4, 4) in the Jacobian's entries q = (∂x/∂s,
    ∂x/∂t, ∂y/∂s, ∂y/∂t) carried to the face's six corner coordinates (x0, x1, x2, y0, y1, y2):
    q = Q x6 with Q = [[G0, 0], [G1, 0], [0, G0], [0, G1]], G (m, 3, 2) the reference gradients."""
    Q = np.zeros((G.shape[0], 4, 6))
    Q[:, 0, :3] = G[:, :, 0]
    Q[:, 1, :3] = G[:, :, 1]
    Q[:, 2, 3:] = G[:, :, 0]
    Q[:, 3, 3:] = G[:, :, 1]
    return np.einsum("fij,fi->fj", Q, g4), np.einsum("fij,fik,fkl->fjl", Q, H4, Q)


def reference_gradients(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m,3,2) G with J = Σ_j w_j ⊗ G[j] for each face (isometric local frame of the S face).

    V : (n,3) float, F : (m,3) int. G[f, j] is the gradient of the hat function of corner j on
    face f, so J_f = Wᵀ_f G_f is the Jacobian of the affine map from the S face to its image.
    """
    p0, p1, p2 = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    e1, e2 = p1 - p0, p2 - p0
    l1 = np.linalg.norm(e1, axis=1)
    t = e1 / l1[:, None]
    nrm = np.cross(e1, e2)
    s = np.cross(nrm / np.linalg.norm(nrm, axis=1)[:, None], t)
    Dm = np.zeros((F.shape[0], 2, 2))
    Dm[:, 0, 0] = l1
    Dm[:, 0, 1] = np.einsum("ij,ij->i", e2, t)
    Dm[:, 1, 1] = np.einsum("ij,ij->i", e2, s)
    Minv = np.linalg.inv(Dm)
    G = np.empty((F.shape[0], 3, 2))
    G[:, 0] = -(Minv[:, 0] + Minv[:, 1])
    G[:, 1] = Minv[:, 0]
    G[:, 2] = Minv[:, 1]
    return G


class _Distortion:
    def __init__(self, mesh: SurfaceMesh):
        self.F = mesh.faces
        self.n = mesh.n_vertices
        self.G = reference_gradients(mesh.vertices, mesh.faces)
        a = face_areas(mesh.vertices, mesh.faces)
        self.a = a / a.mean()
        # global coordinate index of the 6 local coordinates (x0, x1, x2, y0, y1, y2)
        self.idx = np.concatenate([self.F, self.F + self.n], axis=1)

    def jac(self, W: np.ndarray) -> np.ndarray:
        """(m,4) (a, b, c, d) = J rows of every face."""
        wx, wy = W[self.F, 0], W[self.F, 1]
        return np.column_stack(
            [
                np.einsum("ij,ij->i", wx, self.G[:, :, 0]),
                np.einsum("ij,ij->i", wx, self.G[:, :, 1]),
                np.einsum("ij,ij->i", wy, self.G[:, :, 0]),
                np.einsum("ij,ij->i", wy, self.G[:, :, 1]),
            ]
        )

    def energy(self, W: np.ndarray) -> float:
        q = self.jac(W)
        D = q[:, 0] * q[:, 3] - q[:, 1] * q[:, 2]
        if np.any(D <= 0):
            return np.inf
        N = np.einsum("ij,ij->i", q, q)
        return float(np.sum(self.a * (N / (2 * D) - 1.0)))

    def gradient_hessian(self, W: np.ndarray):
        """Gradient (2n,) and PSD-projected Hessian (2n, 2n) sparse in u = (x; y)."""
        q = self.jac(W)
        a, b, c, d = q.T
        D = a * d - b * c
        N = np.einsum("ij,ij->i", q, q)
        dN = 2 * q
        dD = np.column_stack([d, -c, -b, a])
        g4 = dN / (2 * D)[:, None] - (N / (2 * D**2))[:, None] * dD
        H4 = np.zeros((q.shape[0], 4, 4))
        H4 += (1.0 / D)[:, None, None] * np.eye(4)[None]
        H4 -= (np.einsum("fi,fj->fij", dN, dD) + np.einsum("fi,fj->fij", dD, dN)) / (2 * D**2)[:, None, None]
        Dpp = np.zeros((4, 4))
        Dpp[0, 3] = Dpp[3, 0] = 1.0
        Dpp[1, 2] = Dpp[2, 1] = -1.0
        H4 -= (N / (2 * D**2))[:, None, None] * Dpp[None]
        H4 += (N / D**3)[:, None, None] * np.einsum("fi,fj->fij", dD, dD)
        lam, vec = np.linalg.eigh(H4)
        H4 = np.einsum("fij,fj,fkj->fik", vec, np.maximum(lam, 1e-8), vec)
        g4 *= self.a[:, None]
        H4 *= self.a[:, None, None]
        g6, H6 = corner_chain(self.G, g4, H4)
        g = np.zeros(2 * self.n)
        np.add.at(g, self.idx.ravel(), g6.ravel())
        rows = np.repeat(self.idx, 6, axis=1).ravel()
        cols = np.tile(self.idx, (1, 6)).ravel()
        H = sp.coo_matrix((H6.ravel(), (rows, cols)), shape=(2 * self.n, 2 * self.n)).tocsr()
        return g, H


class _Parametrisation:
    """u(θ): interior coordinates free, boundary vertices on their loop's circle."""

    def __init__(self, mesh: SurfaceMesh):
        n = mesh.n_vertices
        self.n = n
        self.B = np.concatenate(mesh.loops)
        self.nB = self.B.size
        mask = np.zeros(n, bool)
        mask[self.B] = True
        self.I = np.flatnonzero(~mask)
        self.nI = self.I.size
        self.loop_of = np.concatenate([np.full(len(l), j) for j, l in enumerate(mesh.loops)])
        self.k = mesh.n_holes

    def pack(self, W: np.ndarray, domain: CircleDomain) -> np.ndarray:
        cx = np.concatenate([[0.0], domain.centers[:, 0]])[self.loop_of]
        cy = np.concatenate([[0.0], domain.centers[:, 1]])[self.loop_of]
        phi = np.arctan2(W[self.B, 1] - cy, W[self.B, 0] - cx)
        hp = np.column_stack([domain.centers, domain.radii]).ravel()
        return np.concatenate([W[self.I, 0], W[self.I, 1], phi, hp])

    def circles(self, theta):
        hp = theta[2 * self.nI + self.nB :].reshape(self.k, 3)
        cx = np.concatenate([[0.0], hp[:, 0]])[self.loop_of]
        cy = np.concatenate([[0.0], hp[:, 1]])[self.loop_of]
        R = np.concatenate([[1.0], hp[:, 2]])[self.loop_of]
        return cx, cy, R, hp

    def unpack(self, theta: np.ndarray) -> np.ndarray:
        W = np.empty((self.n, 2))
        W[self.I, 0] = theta[: self.nI]
        W[self.I, 1] = theta[self.nI : 2 * self.nI]
        phi = theta[2 * self.nI : 2 * self.nI + self.nB]
        cx, cy, R, _ = self.circles(theta)
        W[self.B, 0] = cx + R * np.cos(phi)
        W[self.B, 1] = cy + R * np.sin(phi)
        return W

    def jacobian(self, theta: np.ndarray) -> sp.csr_matrix:
        """(2n, n_θ) du/dθ."""
        n, nI, nB = self.n, self.nI, self.nB
        phi = theta[2 * nI : 2 * nI + nB]
        _, _, R, _ = self.circles(theta)
        c, s = np.cos(phi), np.sin(phi)
        rows, cols, vals = [self.I, n + self.I], [np.arange(nI), nI + np.arange(nI)], [np.ones(nI), np.ones(nI)]
        jphi = 2 * nI + np.arange(nB)
        rows += [self.B, n + self.B]
        cols += [jphi, jphi]
        vals += [-R * s, R * c]
        hole = self.loop_of > 0
        hb = self.B[hole]
        base = 2 * nI + nB + 3 * (self.loop_of[hole] - 1)
        rows += [hb, n + hb, hb, n + hb]
        cols += [base, base + 1, base + 2, base + 2]
        vals += [np.ones(hb.size), np.ones(hb.size), c[hole], s[hole]]
        return sp.coo_matrix(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(2 * n, theta.size)
        ).tocsr()


def refine_conformal(mesh: SurfaceMesh, cmap: CircleMap, max_iter: int = 30, rtol: float = 1e-5) -> CircleMap:
    """Projected-Newton refinement of a flip-free circle-domain map; returns a new CircleMap.

    The first outer boundary angle is held fixed (rotation gauge). Stops when the relative
    energy decrease of an iteration falls below rtol or after max_iter iterations.
    """
    dist = _Distortion(mesh)
    par = _Parametrisation(mesh)
    theta = par.pack(cmap.W, cmap.domain)
    E = dist.energy(par.unpack(theta))
    if not np.isfinite(E):
        raise ValueError("refine_conformal needs a map without flipped faces; untangle it first.")
    gauge = 2 * par.nI  # the first outer vertex's angle
    free = np.setdiff1d(np.arange(theta.size), [gauge])
    it = 0
    for it in range(1, max_iter + 1):
        W = par.unpack(theta)
        g_u, H_u = dist.gradient_hessian(W)
        T = par.jacobian(theta)[:, free]
        g = T.T @ g_u
        H = (T.T @ H_u @ T).tocsc()
        H = H + sp.diags(1e-9 * H.diagonal().max() + np.zeros(H.shape[0]))
        step = -spla.spsolve(H, g)
        t, accepted = 1.0, False
        gd = float(g @ step)
        while t > 1e-6:
            trial = theta.copy()
            trial[free] += t * step
            if np.all(par.circles(trial)[3][:, 2] > 0):
                E_new = dist.energy(par.unpack(trial))
                if E_new <= E + 1e-4 * t * gd:
                    accepted = True
                    break
            t *= 0.5
        if not accepted:
            break
        dE = E - E_new
        theta, E = trial, E_new
        if dE <= rtol * E:
            break
    W = par.unpack(theta)
    hp = par.circles(theta)[3]
    return CircleMap(W=W, domain=CircleDomain(hp[:, :2].copy(), hp[:, 2].copy()), energy=cmap.energy, iterations=cmap.iterations + it)
