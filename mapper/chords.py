"""Split the loop chords of a mesh: interior edges whose two ends lie on the same boundary loop.

Ours (DESIGN.md §3). When every loop is pinned to a circle, such an edge becomes a chord of its
circle: inside the hole's disk for a hole loop, so its faces cannot all keep their orientation
in any map onto Ξ; an "ear" (a face with two edges on one loop) has all three corners on the
circle and collapses into a sliver on the outer circle or folds into a hole. Splitting the chord
at its midpoint (a point of S: the input's vertices never move) puts a free interior vertex on
it. The new vertex is interior and its four edges each have it as an end, so a split makes no
new chord: the refinement ends after exactly as many splits as there were chords.
"""
from __future__ import annotations

import numpy as np


def split_loop_chords(V: np.ndarray, F: np.ndarray, loops) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V', F', parents): every interior edge with both ends on one loop split at its midpoint.

    V : (n, 3) float, F : (m, 3) int consistently oriented, loops : boundary loops (index arrays).
    V' = V with the p new vertices appended (rows n … n + p − 1), parents (p, 2) int64 the ends
    of the edge each one halves; F' keeps the faces of F that touch no chord in their order, then
    the split faces. With no chord, V' and F' are V and F (not copies).
    """
    n = V.shape[0]
    loop_of = np.full(n, -1, np.int64)
    for j, lp in enumerate(loops):
        loop_of[np.asarray(lp)] = j
    a, b = F.ravel(), F[:, [1, 2, 0]].ravel()  # half-edge 3f + i runs F[f, i] → F[f, i+1]
    same = (loop_of[a] >= 0) & (loop_of[a] == loop_of[b])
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
    # Each face is cut by the midpoints of its chord edges: with c chords (1 ≤ c ≤ 3) into c + 1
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
