"""Planar triangle grids for the agent tests (no tests here)."""
from __future__ import annotations

import numpy as np


def grid(nu: int, nv: int, lu: float = 1.0, lv: float = 1.0, removed: np.ndarray | None = None):
    """Planar grid (u, v) ∈ [0, lu] × [0, lv] of nu × nv cells, two CCW triangles per cell, minus the
    `removed` cells ((nu, nv) bool); unused vertices dropped. Returns (P (n, 2), F (m, 3))."""
    us, vs = np.linspace(0, lu, nu + 1), np.linspace(0, lv, nv + 1)
    U, W = np.meshgrid(us, vs, indexing="ij")
    P = np.column_stack([U.ravel(), W.ravel()])
    idx = lambda i, j: i * (nv + 1) + j  # noqa: E731
    F = []
    for i in range(nu):
        for j in range(nv):
            if removed is not None and removed[i, j]:
                continue
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            F += [[a, b, c], [a, c, d]]
    F = np.array(F)
    used = np.unique(F)
    remap = -np.ones(P.shape[0], dtype=int)
    remap[used] = np.arange(used.size)
    return P[used], remap[F]
