"""The one gate into the mapper: check a triangle mesh, repair what is safe, build a SurfaceMesh.

Safe repairs are dropping unused vertices, flipping faces to a consistent orientation and
splitting hole chords and bridges (edges no circle-domain map or patch decomposition can take); everything else raises a `poricov.mapper.errors.MeshError` subclass that says what to fix.
"""
from __future__ import annotations

import operator
import os

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import constants
from .errors import (
    BoundaryLoopError,
    DegenerateFacesError,
    GenusError,
    IndexOutOfRangeError,
    MultipleComponentsError,
    NoHoleError,
    NonFiniteVerticesError,
    NonManifoldEdgeError,
    NonManifoldVertexError,
    NonOrientableError,
    NonTriangleFacesError,
    VertexShapeError,
    examples_text,
    plural,
    verb,
)
from .chords import split_boundary_chords
from .mesh import SurfaceMesh


def validate_mesh(V: np.ndarray, F: np.ndarray, outer_loop: int | None = None, split_chords: bool = True) -> SurfaceMesh:
    """Check V : (n, 3) float and F : (m, 3) int and return them as a SurfaceMesh.

    See validate_mesh_report, which this calls and whose repair counts it discards.
    """
    return validate_mesh_report(V, F, outer_loop, split_chords)[0]


def load_mesh(path: str | os.PathLike, outer_loop: int | None = None) -> SurfaceMesh:
    """Read a mesh file (poricov.mapper.mesh_io.read_mesh) and validate it (validate_mesh)."""
    from .mesh_io import read_mesh

    V, F = read_mesh(path)
    return validate_mesh(V, F, outer_loop)


def validate_mesh_report(
    V: np.ndarray, F: np.ndarray, outer_loop: int | None = None, split_chords: bool = True
) -> tuple[SurfaceMesh, dict]:
    """Check, repair and wrap a mesh; also say what was repaired.

    V : (n, 3) float, F : (m, 3) int.
    outer_loop : which boundary loop is the outer boundary, as an index into the loops sorted by
        decreasing 3D length; None (default) takes the longest.

    Checks, in order (the first failure raises): shapes, finite coordinates, indices in range,
    degenerate faces (a repeated vertex, or area < DEGENERATE_AREA_REL × mean edge length²);
    then unused vertices are dropped (the others keep their order); then manifold edges
    (≤ 2 faces each), manifold vertices (one fan of faces each), orientation (faces are flipped
    to agree with the lowest-numbered face of their component), one component, at least one
    boundary loop (the outer one; k ≥ 0 holes), and genus 0 (χ = V − E + F = 1 − k for k holes).

    Face order is kept; a flipped face (a, b, c) becomes (a, c, b). Indices quoted in error
    messages are those of the caller's V and F.

    Then every hole chord (an interior edge with both ends on one hole loop, e.g. the inner edge
    of an ear) and every bridge (an interior edge from a hole loop to another loop) is split at
    its midpoint (poricov.mapper.chords): no map with the loops on circles can embed a chord,
    and no hole's patch can be an annulus across a bridge. The mesh's vertices are the kept
    input vertices, then the midpoints. split_chords=False skips this step (the checked,
    re-oriented input as it is: what the structural tests of validation look at).

    Returns (mesh, report) with report = {"inserted_vertices", "dropped_vertices",
    "flipped_faces", "n_vertices", "n_edges", "n_faces", "n_holes", "euler_characteristic"} (all
    ints; the counts other than inserted_vertices are those of the checked input).
    """
    if outer_loop is not None:
        outer_loop = operator.index(outer_loop)
    V = _coerce_vertices(V)
    F = _coerce_faces(F)
    _check_finite(V)
    _check_index_range(F, V.shape[0])
    _check_degenerate(V, F)

    # Drop unused vertices; `kept` maps new vertex indices back to the caller's for messages.
    used = np.zeros(V.shape[0], dtype=bool)
    used[F.ravel()] = True
    kept = np.flatnonzero(used)
    new_index = np.cumsum(used) - 1
    V = np.ascontiguousarray(V[kept])
    F = np.ascontiguousarray(new_index[F])
    n, m = V.shape[0], F.shape[0]

    # Half-edge h = 3f + i runs F[f, i] → F[f, (i + 1) % 3]; `edge_of[h]` is its undirected edge.
    he_from = F.ravel()
    he_to = F[:, [1, 2, 0]].ravel()
    key = np.minimum(he_from, he_to) * n + np.maximum(he_from, he_to)
    edge_keys, edge_of, edge_count = np.unique(key, return_inverse=True, return_counts=True)
    edge_of = edge_of.reshape(-1)
    n_edges = edge_keys.size
    _check_manifold_edges(edge_keys, edge_count, n, kept)

    by_edge = np.argsort(edge_of, kind="stable")
    first = np.concatenate(([0], np.cumsum(edge_count)[:-1]))
    interior = np.flatnonzero(edge_count == 2)
    h1, h2 = by_edge[first[interior]], by_edge[first[interior] + 1]
    boundary_he = by_edge[first[edge_count == 1]]
    same_direction = he_from[h1] == he_from[h2]

    _check_manifold_vertices(F, h1, h2, same_direction, kept)
    flip, component, n_components = _orientation(m, h1 // 3, h2 // 3, same_direction)
    if n_components > 1:
        sizes = np.sort(np.bincount(component))[::-1]
        raise MultipleComponentsError(
            f"The mesh has {n_components} separate pieces (edge-connected components) with "
            f"{_list_words(sizes)} faces; keep only the surface to map (usually the largest "
            f"piece) and delete the others.", count=n_components, examples=sizes[:5].tolist())
    F = F.copy()
    F[flip] = F[flip][:, [0, 2, 1]]

    # A flipped face's boundary half-edge now runs the other way.
    u, v = he_from[boundary_he], he_to[boundary_he]
    rev = flip[boundary_he // 3]
    u, v = np.where(rev, v, u), np.where(rev, u, v)
    loops = _boundary_loops(n, u, v)

    chi = n - n_edges + m
    _check_holes_and_genus(len(loops), chi)
    loops = _order_loops(V, loops, outer_loop)

    V2, F2, parents = split_boundary_chords(V, F, loops) if split_chords else (V, F, np.zeros((0, 2), np.int64))
    mesh = SurfaceMesh(vertices=V2, faces=F2, loops=tuple(loops), parents=parents)
    report = {
        "inserted_vertices": int(parents.shape[0]),
        "dropped_vertices": int(used.size - kept.size),
        "flipped_faces": int(np.count_nonzero(flip)),
        "n_vertices": n,
        "n_edges": int(n_edges),
        "n_faces": m,
        "n_holes": len(loops) - 1,
        "euler_characteristic": int(chi),
    }
    return mesh, report


# --------------------------------------------------------------------------------------------
# shapes and per-element checks


def _coerce_vertices(V) -> np.ndarray:
    try:
        V = np.array(V, dtype=np.float64)  # a copy: the SurfaceMesh must not alias the caller's V
    except (TypeError, ValueError) as exc:
        raise VertexShapeError(f"V must be an (n, 3) array of numbers, but it could not be read as one ({exc}).") from exc
    if V.ndim != 2 or V.shape[1] != 3:
        raise VertexShapeError(f"V has shape {V.shape} but must be (n, 3): one row of x, y, z per vertex; reshape it.")
    return V


def _coerce_faces(F) -> np.ndarray:
    try:
        arr = np.asanyarray(F)
    except ValueError:
        arr = None  # ragged nested lists
    if arr is None or (arr.dtype == object and arr.ndim == 1):
        try:
            sizes = np.array([len(f) for f in F])
        except TypeError as exc:
            raise NonTriangleFacesError(f"F must be an (m, 3) array of vertex indices, but it is ragged and unreadable ({exc}).") from exc
        bad = np.flatnonzero(sizes != 3)
        raise NonTriangleFacesError(
            f"{plural(bad.size, 'face')} of {sizes.size} {verb(bad.size, 'is not a triangle', 'are not triangles')}"
            f" (sizes {examples_text(sizes[bad])}), e.g. faces {examples_text(bad)}; triangulate "
            f"them first.", count=int(bad.size), examples=bad[:5].tolist())
    if arr.ndim != 2 or arr.shape[1] != 3:
        if arr.ndim == 2:
            raise NonTriangleFacesError(
                f"F has shape {arr.shape}: all {plural(arr.shape[0], 'face')} have {arr.shape[1]} "
                f"vertices, not 3; triangulate them (each quad into two triangles) first.",
                count=int(arr.shape[0]))
        raise NonTriangleFacesError(f"F has shape {arr.shape} but must be (m, 3): one row of three vertex indices per triangle.")
    if arr.shape[0] == 0:
        raise NonTriangleFacesError("F has no faces (shape (0, 3)); a surface needs at least one triangle.", count=0)
    if arr.dtype == bool or not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise IndexOutOfRangeError(f"F has dtype {arr.dtype} but must hold integer vertex indices; convert it with F.astype(int).")
    if np.issubdtype(arr.dtype, np.floating):
        bad = np.flatnonzero(np.any(~np.isfinite(arr) | (arr != np.round(arr)), axis=1))
        if bad.size:
            raise IndexOutOfRangeError(
                f"{plural(bad.size, 'face')} {verb(bad.size, 'has', 'have')} vertex indices that are not "
                f"whole numbers, e.g. faces {examples_text(bad)}; F must hold integer indices.",
                count=int(bad.size), examples=bad[:5].tolist())
        # Out-of-int64 floats would wrap; clip them to an index that is out of range anyway.
        arr = np.clip(arr, -1, np.iinfo(np.int64).max // 2)
    return np.array(arr, dtype=np.int64)


def _check_finite(V: np.ndarray) -> None:
    bad = np.flatnonzero(~np.all(np.isfinite(V), axis=1))
    if bad.size:
        raise NonFiniteVerticesError(
            f"{plural(bad.size, 'vertex', 'vertices')} {verb(bad.size, 'has', 'have')} NaN or infinite "
            f"coordinates, e.g. vertices {examples_text(bad)}; fix or remove them (and their faces).",
            count=int(bad.size), examples=bad[:5].tolist())


def _check_index_range(F: np.ndarray, n: int) -> None:
    bad = np.flatnonzero(np.any((F < 0) | (F >= n), axis=1))
    if bad.size:
        raise IndexOutOfRangeError(
            f"{plural(bad.size, 'face')} {verb(bad.size, 'uses', 'use')} vertex indices outside "
            f"[0, {n}) (there are {plural(n, 'vertex', 'vertices')}), e.g. faces {examples_text(bad)}; "
            f"indices are 0-based, so check for 1-based indices or a truncated V.",
            count=int(bad.size), examples=bad[:5].tolist())


def _check_degenerate(V: np.ndarray, F: np.ndarray) -> None:
    a, b, c = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    ab, bc, ca = b - a, c - b, a - c
    mean_edge = float(sum(np.sqrt(np.einsum("ij,ij->i", e, e)).sum() for e in (ab, bc, ca)) / (3 * F.shape[0]))
    cross = np.cross(ab, -ca)
    area = 0.5 * np.sqrt(np.einsum("ij,ij->i", cross, cross))
    repeated = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    # `area == 0` catches a mesh whose points all coincide (mean edge 0, threshold 0).
    flat = (area < constants.DEGENERATE_AREA_REL * mean_edge**2) | (area == 0)
    bad = np.flatnonzero(repeated | flat)
    if bad.size:
        n_rep = int(np.count_nonzero(repeated))
        raise DegenerateFacesError(
            f"{plural(bad.size, 'face')} {verb(bad.size)} degenerate (zero area: {n_rep} with a "
            f"repeated vertex, {bad.size - n_rep} with collinear vertices), e.g. faces "
            f"{examples_text(bad)}; remove them or collapse their short edges (e.g. MeshLab's "
            f"'Remove Zero Area Faces' and 'Merge Close Vertices').",
            count=int(bad.size), examples=bad[:5].tolist())


# --------------------------------------------------------------------------------------------
# topology


def _check_manifold_edges(edge_keys, edge_count, n, kept) -> None:
    bad = np.flatnonzero(edge_count > 2)
    if bad.size:
        pairs = [(int(kept[k // n]), int(kept[k % n])) for k in edge_keys[bad[:5]]]
        raise NonManifoldEdgeError(
            f"{plural(bad.size, 'edge')} {verb(bad.size)} shared by more than two faces "
            f"(non-manifold, up to {int(edge_count.max())} faces), e.g. edges "
            f"{examples_text(pairs, bad.size)}; delete the extra faces or "
            f"split the mesh there (e.g. MeshLab's 'Repair non Manifold Edges').",
            count=int(bad.size), examples=pairs)


def _check_manifold_vertices(F, h1, h2, same_direction, kept) -> None:
    """A vertex is manifold iff its corners, joined across the interior edges at it, form one fan."""
    m = F.shape[0]
    start1 = h1
    end1 = h1 - h1 % 3 + (h1 % 3 + 1) % 3
    start2 = h2
    end2 = h2 - h2 % 3 + (h2 % 3 + 1) % 3
    # Corner 3f + i sits at F[f, i]; the same vertex meets the shared edge at the matching end.
    a = np.concatenate((start1, end1))
    b = np.concatenate((np.where(same_direction, start2, end2), np.where(same_direction, end2, start2)))
    graph = coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(3 * m, 3 * m))
    n_fans, fan = connected_components(graph, directed=False)
    vertex_of_fan = np.empty(n_fans, dtype=np.int64)
    vertex_of_fan[fan] = F.ravel()
    fans_per_vertex = np.bincount(vertex_of_fan, minlength=int(F.max()) + 1)
    bad = np.flatnonzero(fans_per_vertex > 1)
    if bad.size:
        raise NonManifoldVertexError(
            f"{plural(bad.size, 'vertex', 'vertices')} {verb(bad.size)} non-manifold (the faces "
            f"around {'it' if bad.size == 1 else 'each'} form up to {int(fans_per_vertex.max())} fans "
            f"that touch only at the vertex, like a bow-tie), e.g. vertices "
            f"{examples_text(kept[bad])}; split each such vertex into one copy per fan or delete "
            f"the faces of all fans but one (e.g. MeshLab's 'Split Vertices on non Manifold Vertices').",
            count=int(bad.size), examples=kept[bad[:5]].tolist())


def _orientation(m, f1, f2, same_direction):
    """Which faces to flip so every interior edge is traversed once each way.

    Two faces sharing an edge in the same direction need opposite flips. Instead of a BFS,
    solve this with the orientation double cover: node f means "f kept", node f + m means
    "f flipped"; a component is orientable iff no f lies in the same cover component as f + m,
    and then "same cover component as (root kept)" is the unique answer that keeps the root,
    the lowest-numbered face of the component — the answer a BFS from the root would give.
    Returns (flip : (m,) bool, component : (m,) int, n_components).
    """
    n_components, component = connected_components(
        coo_matrix((np.ones(f1.size, dtype=np.int8), (f1, f2)), shape=(m, m)), directed=False)
    f2_kept = np.where(same_direction, f2 + m, f2)
    f2_flip = np.where(same_direction, f2, f2 + m)
    a = np.concatenate((f1, f1 + m))
    b = np.concatenate((f2_kept, f2_flip))
    _, cover = connected_components(
        coo_matrix((np.ones(a.size, dtype=np.int8), (a, b)), shape=(2 * m, 2 * m)), directed=False)
    contradictory = cover[:m] == cover[m:]
    if np.any(contradictory):
        bad = np.flatnonzero(contradictory)
        n_bad_components = np.unique(component[bad]).size
        raise NonOrientableError(
            f"The surface is not orientable: {plural(bad.size, 'face')} in "
            f"{plural(n_bad_components, 'component')} cannot be given consistent normals (the "
            f"mesh contains a Möbius-like band), e.g. faces {examples_text(bad)}; a non-orientable "
            f"surface cannot be mapped to a planar domain, so cut the band open or remesh it.",
            count=int(bad.size), examples=bad[:5].tolist())
    _, root = np.unique(component, return_index=True)  # lowest face index of each component
    flip = cover[:m] != cover[root[component]]
    return flip, component, n_components


def _boundary_loops(n: int, u: np.ndarray, v: np.ndarray) -> list[np.ndarray]:
    """Cycles of the boundary half-edges u → v, each starting at its smallest vertex.

    Manifold vertices and consistent orientation give each boundary vertex exactly one outgoing
    and one incoming boundary half-edge, so `nxt` is a permutation of the boundary vertices.
    """
    if u.size == 0:
        return []
    nxt = np.full(n, -1, dtype=np.int64)
    nxt[u] = v
    seen = np.zeros(n, dtype=bool)
    loops = []
    for s in np.sort(u).tolist():  # ascending, so each loop is entered at its smallest vertex
        if seen[s]:
            continue
        loop = [s]
        seen[s] = True
        x = int(nxt[s])
        while x != s:
            if x < 0 or seen[x]:  # cannot happen after the checks above; never loop forever
                raise RuntimeError("Internal error: the boundary half-edges do not form cycles.")
            loop.append(x)
            seen[x] = True
            x = int(nxt[x])
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def _check_holes_and_genus(n_loops: int, chi: int) -> None:
    genus = (2 - n_loops - chi) // 2  # χ = 2 − 2g − b for a connected orientable surface
    handles = f"; it also has genus {genus} (χ = {chi})" if genus else ""
    if n_loops == 0:
        raise NoHoleError(
            f"The surface is closed (it has 0 boundary loops){handles}; the mapper needs an outer "
            f"boundary — cut the surface open (e.g. remove one face).",
            count=0)
    if genus != 0:
        k = n_loops - 1
        raise GenusError(
            f"The surface has genus {genus} ({plural(genus, 'handle')}): χ = V − E + F = {chi}, but "
            f"a disk with {plural(k, 'hole')} has χ = 1 − k = {1 - k}; cut or fill the "
            f"{'handle' if genus == 1 else 'handles'} so the surface becomes a disk with holes.",
            count=int(genus))


def _order_loops(V: np.ndarray, loops: list[np.ndarray], outer_loop: int | None) -> list[np.ndarray]:
    lengths = np.array([np.linalg.norm(V[lp] - V[np.roll(lp, -1)], axis=1).sum() for lp in loops])
    order = np.argsort(-lengths, kind="stable")  # ties: smaller first vertex first
    outer = 0 if outer_loop is None else outer_loop
    if not 0 <= outer < len(loops):
        raise BoundaryLoopError(
            f"outer_loop={outer_loop} does not exist: the surface has {plural(len(loops), 'boundary loop')}, "
            f"numbered 0 to {len(loops) - 1} by decreasing 3D length ({_list_words(np.round(lengths[order], 6))}); "
            f"pass one of those numbers, or None for the longest.", count=len(loops))
    rest = [int(i) for i in order if i != order[outer]]
    return [loops[order[outer]]] + [loops[i] for i in rest]


def _list_words(values) -> str:
    vals = [str(x.item() if hasattr(x, "item") else x) for x in values]
    if len(vals) > 6:
        vals = vals[:5] + ["…"]
    return ", ".join(vals[:-1]) + " and " + vals[-1] if len(vals) > 1 else vals[0]
