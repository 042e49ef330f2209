"""The validated triangle mesh every mapper function takes: vertices, faces, boundary loops.

Built by `poricov.mapper.validate.validate_mesh` (never by hand outside tests), so its invariants hold.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class SurfaceMesh:
    """A genus-0 triangle mesh with one outer boundary and k ≥ 0 holes.

    vertices : (n, 3) float64, finite, every vertex referenced by a face.
    faces    : (m, 3) int64, consistently oriented, manifold, non-degenerate.
    loops    : tuple of (b_j,) int64 arrays, loops[0] the outer boundary, loops[1:] the holes.
               Each loop follows the boundary half-edges of the faces (for a face (a, b, c)
               whose edge a→b is a boundary edge, b follows a), so the surface is on the left
               of every loop: the outer loop maps counter-clockwise, holes clockwise.
    parents  : (p, 2) int64: the last p vertices were inserted by validation (the midpoints of
               hole chords and bridges, poricov.mapper.chords), vertex n − p + i halving the edge
               parents[i]; the first n − p are the input's (unused ones dropped, order kept).
    """

    vertices: np.ndarray
    faces: np.ndarray
    loops: tuple[np.ndarray, ...]
    parents: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))

    @property
    def n_input_vertices(self) -> int:
        """How many vertices are the input's (the rest were inserted by validation)."""
        return int(self.vertices.shape[0] - self.parents.shape[0])

    def extend_vertex_values(self, values: np.ndarray) -> np.ndarray:
        """(n, …) per-vertex values from (n_input_vertices, …) ones: an inserted vertex gets the
        mean of its edge's ends (linear along the edge it halves)."""
        values = np.asarray(values)
        if values.shape[0] == self.n_vertices:
            return values
        if values.shape[0] != self.n_input_vertices:
            raise ValueError(f"expected one value per input vertex ({self.n_input_vertices}) or per mesh "
                             f"vertex ({self.n_vertices}), got {values.shape[0]}.")
        return np.concatenate([values, 0.5 * (values[self.parents[:, 0]] + values[self.parents[:, 1]])])

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def n_holes(self) -> int:
        return len(self.loops) - 1

    @property
    def outer(self) -> np.ndarray:
        return self.loops[0]

    @property
    def holes(self) -> tuple[np.ndarray, ...]:
        return self.loops[1:]

    @property
    def boundary_vertices(self) -> np.ndarray:
        return np.concatenate(self.loops)
