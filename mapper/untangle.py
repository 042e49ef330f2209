"""Untangling: move interior vertices of flipped faces until no face is flipped.

Ours, not the paper's. The harmonic extension of circle boundary data can fold a few faces
next to jagged boundaries (a harmonic map onto a non-convex target is not injective in
general, DESIGN.md §3). Each sweep moves the interior vertices of flipped faces, and their
one-ring, to the uniform (Tutte) average of their neighbours — inside the kernel of a
star-shaped one-ring — until no face is flipped or the sweeps run out.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .mesh import SurfaceMesh


def signed_area(W: np.ndarray, F: np.ndarray) -> np.ndarray:
    a, b, c = W[F[:, 0]], W[F[:, 1]], W[F[:, 2]]
    return 0.5 * ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0]))


def untangle(mesh: SurfaceMesh, W: np.ndarray, max_sweeps: int = 200) -> tuple[np.ndarray, int]:
    """Return (W', flipped faces left). Boundary vertices never move."""
    F = mesh.faces
    n = mesh.n_vertices
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    A = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    A = ((A + A.T) > 0).astype(float).tocsr()
    movable = np.ones(n, bool)
    movable[mesh.boundary_vertices] = False
    W = W.copy()
    bad = np.flatnonzero(signed_area(W, F) <= 0)
    for _ in range(max_sweeps):
        if bad.size == 0:
            break
        region = np.zeros(n, bool)
        region[F[bad].ravel()] = True
        region |= (A @ region.astype(float)) > 0  # and their one-ring
        region &= movable
        idx = np.flatnonzero(region)
        for v in idx:  # Gauss–Seidel: each vertex sees its neighbours' latest positions
            nb = A.indices[A.indptr[v] : A.indptr[v + 1]]
            W[v] = W[nb].mean(axis=0)
        bad = np.flatnonzero(signed_area(W, F) <= 0)
    return W, int(bad.size)
