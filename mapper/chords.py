"""Split the chords and bridges of a mesh's boundary: interior edges whose two ends lie on the
boundary, either on the same hole loop (a chord) or on two different loops, one of them a hole
(a bridge).

Ours (DESIGN.md §3). When every loop is pinned to a circle, a hole chord becomes a chord of its
hole's circle, inside the hole's disk, so no map onto Ξ keeps all its faces' orientation; an
"ear" on a hole (a face with two edges on the loop) has all three corners on the circle and
folds into the hole. A bridge is a gap one triangle wide between a hole and another loop (holes
0.02 apart on a coarse mesh): every face across it touches both loops, so no patch of the
decomposition (poricov.mapper.patches.decomposition) can be an annulus around either hole
without cutting the other's, and the map has no free vertex there to bend. Splitting the edge at
its midpoint (a point of S: the input's vertices never move) puts a free interior vertex on it.
The new vertex is interior and each of its four edges has it as an end, so a split makes no new
chord or bridge: the refinement ends after exactly as many splits as there were such edges.
Chords of the outer loop are left alone: inside the unit disk they embed (an outer ear becomes a
thin triangle on the circle, as a corner must).
"""
from __future__ import annotations

import numpy as np


def split_boundary_chords(V: np.ndarray, F: np.ndarray, loops) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V', F', parents): every hole chord and bridge (module docstring) split at its midpoint.

    V : (n, 3) float, F : (m, 3) int consistently oriented, loops : boundary loops (index arrays),
    loops[0] the outer one.
    V' = V with the p new vertices appended (rows n … n + p − 1), parents (p, 2) int64 the ends
    of the edge each one halves; F' keeps the faces of F that touch no split edge in their order,
    then the split faces. With none, V' and F' are V and F (not copies).
    """
    n = V.shape[0]
    loop_of = np.full(n, -1, np.int64)
    for j, lp in enumerate(loops[1:]):
        loop_of[np.asarray(lp)] = j
    a, b = F.ravel(), F[:, [1, 2, 0]].ravel()  # half-edge 3f + i runs F[f, i] → F[f, i+1]
    on_loop = np.full(n, -1, np.int64)  # every loop: 0 the outer, j + 1 hole j
    for j, lp in enumerate(loops):
        on_loop[np.asarray(lp)] = j
    same = (loop_of[a] >= 0) & (loop_of[a] == loop_of[b])
    # a bridge: both ends on the boundary, on two different loops (at least one a hole)
    same |= (on_loop[a] >= 0) & (on_loop[b] >= 0) & (on_loop[a] != on_loop[b])
    key = np.minimum(a, b) * n + np.maximum(a, b)
    keys, inverse, counts = np.unique(key, return_inverse=True, return_counts=True)
    chord = same & (counts[inverse] == 2)
    if not chord.any():
        return V, F, np.zeros((0, 2), np.int64)
    chord_keys = np.unique(key[chord])
    p = chord_keys.size
    parents = np.column_stack([chord_keys // n, chord_keys % n]).astype(np.int64)
    mid_of = dict(zip(chord_keys.tolist(), range(n, n + p)))
    V2 = np.vstack([V, 0.5 * (V[parents[:, 0]] + V[parents[:, 1]])])
    # Each face is cut by the midpoints of its split edges: with c of them (1 ≤ c ≤ 3) into c + 1
    # triangles — fan the polygon (corners and midpoints in order) from a midpoint.
    hit = chord.reshape(-1, 3)
    touched = hit.any(axis=1)
    new_faces = []
    for f in np.flatnonzero(touched):
        poly = []
        for i in range(3):
            u, w = int(F[f, i]), int(F[f, (i + 1) % 3])
            poly.append(u)
            if hit[f, i]:
                poly.append(mid_of[min(u, w) * n + max(u, w)])
        # rotate so the polygon starts at a midpoint, then fan: every triangle has that midpoint
        start = next(i for i, v in enumerate(poly) if v >= n)
        poly = poly[start:] + poly[:start]
        new_faces.extend((poly[0], poly[i], poly[i + 1]) for i in range(1, len(poly) - 1))
    F2 = np.vstack([F[~touched], np.array(new_faces, np.int64)])
    return V2, F2, parents
