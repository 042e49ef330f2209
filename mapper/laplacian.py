"""The cotangent Laplacian and face areas of a triangle mesh, and its interior factorisation.

L is positive semi-definite: (L x)_i = Σ_j w_ij (x_i − x_j), w_ij = (cot α_ij + cot β_ij) / 2,
so ½ xᵀ L x is the Dirichlet energy ½ ∫ |∇x|² of the piecewise-linear function x.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


def face_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m,) unsigned areas of the faces of V (n,3) or (n,2), F (m,3)."""
    V = np.asarray(V, dtype=float)
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    if V.shape[1] == 2:
        return 0.5 * np.abs((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))
    return 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)


def cotangent_weights(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m,3) half-cotangents: entry [f, k] is ½ cot of the corner k, opposite edge (k+1, k+2)."""
    V = np.asarray(V, dtype=float)
    cots = np.empty((F.shape[0], 3))
    for k in range(3):
        p = V[F[:, k]]
        e1 = V[F[:, (k + 1) % 3]] - p
        e2 = V[F[:, (k + 2) % 3]] - p
        cross = np.cross(e1, e2)
        sin = np.linalg.norm(cross, axis=1) if cross.ndim == 2 else np.abs(cross)
        cots[:, k] = 0.5 * np.einsum("ij,ij->i", e1, e2) / sin
    return cots


def cotangent_laplacian(V: np.ndarray, F: np.ndarray, face_weights: np.ndarray | None = None) -> sp.csr_matrix:
    """(n,n) positive semi-definite cotangent Laplacian of V (n,3), F (m,3).

    face_weights : optional (m,) positive weights; face f's contribution is scaled by it
    (½ xᵀ L x = Σ_f w_f · ½ ∫_f |∇x|²).
    """
    n = np.asarray(V).shape[0]
    w = cotangent_weights(V, F)
    if face_weights is not None:
        w = w * np.asarray(face_weights, dtype=float)[:, None]
    i = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    j = np.concatenate([F[:, 2], F[:, 0], F[:, 1]])
    ww = np.concatenate([w[:, 0], w[:, 1], w[:, 2]])
    off = sp.coo_matrix((-ww, (i, j)), shape=(n, n))
    off = off + off.T
    diag = -np.asarray(off.sum(axis=1)).ravel()
    return (off + sp.diags(diag)).tocsr()


class InteriorSolver:
    """Factorisation of L restricted to the interior vertices (Dirichlet problem), built once.

    `solve(rhs)` returns L_II⁻¹ rhs for rhs (n_I,) or (n_I, k). The ordering and options are the
    ones measured in DESIGN.md §3 (symmetric mode makes MMD_AT_PLUS_A fast on mesh Laplacians).
    """

    def __init__(self, L: sp.csr_matrix, interior: np.ndarray):
        self.interior = np.asarray(interior)
        L_II = L[self.interior][:, self.interior].tocsc()
        self._lu = spla.splu(
            L_II,
            permc_spec="MMD_AT_PLUS_A",
            diag_pivot_thresh=0.0,
            options=dict(SymmetricMode=True),
        )

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self._lu.solve(np.asarray(rhs, dtype=float))
