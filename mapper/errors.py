"""Why a mesh was refused: one exception class per problem, all `ValueError`s through `MeshError`.

Messages are full sentences that say what is wrong, how many elements are affected, and what to do.
"""
from __future__ import annotations

from collections.abc import Iterable

import numpy as np

# How many offending indices a message quotes before "…".
N_EXAMPLES = 5


class MeshError(ValueError):
    """A mesh that cannot be mapped.

    count    : how many elements (faces, vertices, edges, loops…) have the problem, or None.
    examples : up to N_EXAMPLES of their indices (or index pairs), for the message and for callers.
    """

    def __init__(self, message: str, *, count: int | None = None, examples: Iterable = ()) -> None:
        super().__init__(message)
        self.count = count
        self.examples = tuple(examples)


class NonTriangleFacesError(MeshError):
    """F is not (m, 3), or a file holds polygons other than triangles."""


class VertexShapeError(MeshError):
    """V is not an (n, 3) array of numbers."""


class NonFiniteVerticesError(MeshError):
    """Some vertex coordinates are NaN or infinite."""


class IndexOutOfRangeError(MeshError):
    """Some face indices are negative, not integers, or ≥ the number of vertices."""


class DegenerateFacesError(MeshError):
    """Some faces repeat a vertex or have (relative) zero area."""


class NonManifoldEdgeError(MeshError):
    """Some edges are shared by more than two faces."""


class NonManifoldVertexError(MeshError):
    """Some vertices join two or more fans of faces that share no edge (bow-ties)."""


class NonOrientableError(MeshError):
    """The face orientations cannot be made consistent (a Möbius-like band)."""


class MultipleComponentsError(MeshError):
    """The faces form more than one edge-connected piece."""


class NoHoleError(MeshError):
    """The surface has no boundary loop (it is closed): there is no outer boundary to map to the unit circle."""


class GenusError(MeshError):
    """The Euler characteristic is not 1 − k for k holes: the surface has handles."""


class MeshFileError(MeshError):
    """A mesh file is missing, unreadable, malformed, or of an unsupported format."""


class BoundaryLoopError(MeshError):
    """The caller asked for an outer boundary loop that does not exist."""


class EmbeddingError(MeshError):
    """A valid mesh whose faces no circle-domain map found could embed (names faces and hole)."""


def plural(count: int, singular: str, plural_form: str | None = None) -> str:
    """'1 face' / '12 faces'."""
    word = singular if count == 1 else (plural_form or singular + "s")
    return f"{count} {word}"


def verb(count: int, singular: str = "is", plural_form: str = "are") -> str:
    return singular if count == 1 else plural_form


def examples_text(items: Iterable, total: int | None = None) -> str:
    """'[3, 17, 40]', or '[3, 17, 40, 41, 55, …]' when there are more than N_EXAMPLES.

    total : how many items there are, when `items` holds only the first few.
    """
    seq = list(items)
    shown = [_plain(x) for x in seq[:N_EXAMPLES]]
    tail = ", …" if max(len(seq), total or 0) > N_EXAMPLES else ""
    return "[" + ", ".join(str(x) for x in shown) + tail + "]"


def _plain(x):
    """numpy scalars/arrays → Python ints/tuples so messages read '3' and '(3, 4)', not 'np.int64(3)'."""
    arr = np.asarray(x)
    if arr.ndim == 0:
        return arr.item()
    return tuple(int(v) for v in arr.reshape(-1))
