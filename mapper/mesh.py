"""The validated triangle mesh every mapper function takes: vertices, faces, boundary loops.

Built by `poricov.mapper.validate.validate_mesh` (never by hand outside tests), so its invariants hold.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SurfaceMesh:
    """A genus-0 triangle mesh with one outer boundary and k ≥ 1 holes.

    vertices : (n, 3) float64, finite, every vertex referenced by a face.
    faces    : (m, 3) int64, consistently oriented, manifold, non-degenerate.
    loops    : tuple of (b_j,) int64 arrays, loops[0] the outer boundary, loops[1:] the holes.
               Each loop follows the boundary half-edges of the faces (for a face (a, b, c)
               whose edge a→b is a boundary edge, b follows a), so the surface is on the left
               of every loop: the outer loop maps counter-clockwise, holes clockwise.
    """

    vertices: np.ndarray
    faces: np.ndarray
    loops: tuple[np.ndarray, ...]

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
