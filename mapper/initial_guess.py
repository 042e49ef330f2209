"""A start for the boundary problem: the harmonic map of the mesh with its holes filled, the
outer loop on the unit circle at its harmonic-measure angles — from boundary-sized data.

Ours (DESIGN.md §3). The conformal map of a disk onto the unit disk sending z0 to 0 carries the
harmonic measure of z0 on the boundary to the uniform measure on the circle; the discrete
harmonic measure is the boundary flux of the Green's function. Filling each hole with a fan to a
cone vertex makes S a disk, so this fixes the outer correspondence from the whole sheet's
conformal structure, where arc length along a free-boundary map does not: on an elongated sheet
the ends crowd into arcs hundreds of times shorter than arc length gives them (measured on the
generated family, poricov.mapper.family seed 8: 96 → 11 boundary-Newton iterations; a 3-D
annulus, amoeba2: 200 iterations to E_C 5.0 → 10 to 0.025). The harmonic extension then places
the holes.

Everything is done on the boundary: with S = L_BB − L_BI L_II⁻¹ L_IB the Dirichlet-to-Neumann
matrix and the fans' Laplacian L_fan (hole-loop vertices and cones only), a harmonic u has
(L u)_B = S u_B + L_BI L_II⁻¹ f_I for interior load f, so the Green's function needs one interior
solve (`prob.interior_load`) and the rest are dense solves of size (hole vertices + k).
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

# Fluxes below this fraction of the mean (a discrete Green's function is not exactly positive
# with obtuse triangles) are raised to it, so the outer angles stay strictly increasing.
MIN_FLUX = 1e-3


def filled_disk_start(prob) -> np.ndarray:
    """(2 n_B,) boundary positions u_B = (x_B, y_B) in prob.B order: the outer loop on the unit
    circle (counter-clockwise, harmonic-measure angles seen from the vertex farthest from it),
    the hole loops where the harmonic extension over S with every hole filled by a fan to a cone
    vertex (each fan edge weighted by the median cotangent weight) puts them.

    prob : a boundary problem of poricov.mapper.conformal (S = prob.Hxx, loops, and
           prob.interior_load(f) = L_BI L_II⁻¹ f for an interior load f).
    """
    mesh = prob.mesh
    nB, k = prob.nB, prob.k
    S = prob.Hxx
    O = np.flatnonzero(prob.loop_of == 0)
    H = np.flatnonzero(prob.loop_of > 0)
    # The fans: cone j joined to every vertex of hole j, weight w; unknowns (B, cones).
    w = float(np.median(np.abs(S[S < 0]))) if np.any(S < 0) else 1.0
    M = np.zeros((nB + k, nB + k))
    M[:nB, :nB] = S
    for j in range(k):
        on = np.flatnonzero(prob.loop_of == j + 1)
        c = nB + j
        M[on, on] += w
        M[c, c] += w * on.size
        M[on, c] -= w
        M[c, on] -= w
    free = np.concatenate([H, nB + np.arange(k)])
    z0 = _farthest_from(mesh, mesh.outer)
    load = np.zeros(mesh.n_vertices)
    load[z0] = 1.0
    if z0 in set(prob.B.tolist()):
        h = np.zeros(nB + k)
        h[np.flatnonzero(prob.B == z0)[0]] = -1.0
    else:
        h = np.concatenate([prob.interior_load(load[prob.I]), np.zeros(k)])
    # Green's function: (M u + h)_free = 0 with u_O = 0; flux through outer vertex b: −(M u + h)_b.
    if free.size:
        cf = sla.cho_factor(M[np.ix_(free, free)], check_finite=False)
        u = np.zeros(nB + k)
        u[free] = sla.cho_solve(cf, -h[free], check_finite=False)
    else:
        u = np.zeros(nB + k)
    flux = -(M[O] @ u + h[O])
    flux = np.maximum(flux, MIN_FLUX * max(flux.mean(), 1e-300))
    phi = 2 * np.pi * (np.cumsum(flux) - 0.5 * flux) / flux.sum()
    X = np.zeros((nB + k, 2))
    X[O, 0], X[O, 1] = np.cos(phi), np.sin(phi)
    if free.size:
        X[free] = sla.cho_solve(cf, -(M[np.ix_(free, O)] @ X[O]), check_finite=False)
    return np.concatenate([X[:nB, 0], X[:nB, 1]])


def _farthest_from(mesh, loop: np.ndarray) -> int:
    """The vertex of S farthest (along edges) from the vertices of `loop`."""
    V, F = mesh.vertices, mesh.faces
    e = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)
    length = np.linalg.norm(V[e[:, 0]] - V[e[:, 1]], axis=1)
    n = mesh.n_vertices
    G = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    d = dijkstra(G, directed=False, indices=np.asarray(loop), min_only=True)
    d[np.asarray(loop)] = -1.0
    return int(np.argmax(d))
