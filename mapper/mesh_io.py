"""Triangle-mesh files in and out (OBJ, PLY, STL, OFF), kept apart from the numerics.

trimesh parses the files with `process=False`, but it silently triangulates polygons in every
format, so the polygon arity of each face is first read from the file itself and anything other
than a triangle is refused.
"""
from __future__ import annotations

import os
import re
import struct
from pathlib import Path

import numpy as np

from .errors import (
    IndexOutOfRangeError,
    MeshFileError,
    NonTriangleFacesError,
    VertexShapeError,
    examples_text,
    plural,
    verb,
)

SUPPORTED_FORMATS = ("obj", "ply", "stl", "off")

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}


def read_mesh(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a triangle mesh file as it is stored: no merging, reordering or triangulation.

    path : an .obj, .ply (ASCII or binary), .stl or .off file.
    Returns V : (n, 3) float64 and F : (m, 3) int64. Vertices keep the file's order, including
    vertices no face uses (validate_mesh drops them). STL stores no connectivity, so its
    triangle corners are merged where their coordinates are bit-identical.
    Raises MeshFileError (missing, unreadable, malformed, unsupported) or NonTriangleFacesError.
    """
    path = Path(path)
    fmt = _format_of(path)
    if not path.is_file():
        raise MeshFileError(f"No mesh file at '{path}'; check the path and that the file exists.")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise MeshFileError(f"The mesh file '{path}' could not be read ({exc}); check its permissions.") from exc

    arity = _face_arities(data, fmt, path)  # None for STL: triangles by definition
    if arity is not None:
        bad = np.flatnonzero(arity != 3)
        if bad.size:
            kinds = ", ".join(f"{plural(int(c), 'face')} with {s} vertices"
                              for s, c in zip(*np.unique(arity[bad], return_counts=True)))
            raise NonTriangleFacesError(
                f"{plural(bad.size, 'face')} of {arity.size} in '{path}' {verb(bad.size)} not "
                f"{'a triangle' if bad.size == 1 else 'triangles'} ({kinds}), e.g. faces "
                f"{examples_text(bad)}; triangulate the mesh (e.g. in MeshLab or Blender) and "
                f"save it again.", count=int(bad.size), examples=bad[:5].tolist())

    V, F = _load_with_trimesh(path, fmt)
    if fmt == "stl":
        V, F = _merge_identical_vertices(V, F)
    elif arity is not None and arity.size != F.shape[0]:
        raise MeshFileError(
            f"'{path}' declares {plural(arity.size, 'triangle')} but trimesh parsed "
            f"{F.shape[0]}; the file is probably malformed, re-export it.")
    if F.shape[0] == 0:
        raise MeshFileError(f"'{path}' contains no faces; a surface mesh needs triangles.")
    return V, F


def write_mesh(path: str | os.PathLike, V: np.ndarray, F: np.ndarray) -> None:
    """Write V : (n, 3) float and F : (m, 3) int to an .obj, .ply, .stl or .off file.

    OBJ and OFF are written with 17 significant digits and PLY as binary float64, so
    read_mesh(path) gives V and F back exactly. STL can hold neither float64 coordinates nor
    vertex indices: it stores float32 corner triangles, and unused vertices are lost.
    """
    path = Path(path)
    fmt = _format_of(path)
    V, F = _coerce_for_writing(V, F)
    try:
        if fmt == "obj":
            _write_obj(path, V, F)
        elif fmt == "off":
            _write_off(path, V, F)
        elif fmt == "ply":
            _write_ply(path, V, F)
        else:
            import trimesh

            mesh = trimesh.Trimesh(vertices=V, faces=F, process=False, validate=False)
            path.write_bytes(trimesh.exchange.stl.export_stl(mesh))
    except OSError as exc:
        raise MeshFileError(f"The mesh file '{path}' could not be written ({exc}); check the folder exists and is writable.") from exc


# --------------------------------------------------------------------------------------------
# reading


def _format_of(path: Path) -> str:
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in SUPPORTED_FORMATS:
        raise MeshFileError(
            f"'{path}' has an unsupported extension '{path.suffix}'; use one of "
            f"{', '.join('.' + f for f in SUPPORTED_FORMATS)}.")
    return fmt


def _load_with_trimesh(path: Path, fmt: str) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    # maintain_order: otherwise trimesh's OBJ loader drops unused vertices and splits vertices
    # at texture seams, which would cut the surface open along fake boundaries.
    extra = {"maintain_order": True, "skip_materials": True} if fmt == "obj" else {}
    try:
        mesh = trimesh.load(str(path), file_type=fmt, process=False, force="mesh", **extra)
    except Exception as exc:  # trimesh raises many types for a bad file
        raise MeshFileError(f"'{path}' is not a readable {fmt.upper()} mesh ({type(exc).__name__}: {exc}); "
                            f"check the file or re-export it.") from exc
    V = np.asanyarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64).reshape(-1, 3)
    F = np.asanyarray(getattr(mesh, "faces", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    return np.ascontiguousarray(V), np.ascontiguousarray(F)


def _merge_identical_vertices(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge bit-identical corners, numbering the merged vertices by first use."""
    if V.shape[0] == 0:
        return V, F
    _, first, inverse = np.unique(V, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # unique rows sorted by first occurrence
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    return V[first[order]], rank[inverse.reshape(-1)][F]


def _face_arities(data: bytes, fmt: str, path: Path) -> np.ndarray | None:
    """Number of vertices of each face as stored in the file, or None for STL."""
    if fmt == "stl":
        return None
    try:
        if fmt == "obj":
            return _obj_arities(data)
        if fmt == "off":
            return _off_arities(data)
        return _ply_arities(data)
    except (ValueError, IndexError, struct.error) as exc:
        raise MeshFileError(f"'{path}' is not a well-formed {fmt.upper()} file ({exc}); "
                            f"check the file or re-export it.") from exc


def _obj_arities(data: bytes) -> np.ndarray:
    text = data.decode("latin-1").replace("\\\r\n", " ").replace("\\\n", " ")
    counts = [len(line.split()) - 1 for line in text.splitlines()
              if line.lstrip()[:2] in ("f ", "f\t")]
    return np.asarray(counts, dtype=np.int64)


def _off_arities(data: bytes) -> np.ndarray:
    lines = [ln.split("#", 1)[0].strip() for ln in data.decode("latin-1").splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines or not re.match(r"^[A-Z0-9]*OFF", lines[0]):
        raise ValueError("no OFF header")
    rest = lines[0].split()[1:]  # counts may share the header line
    body = lines[1:]
    if not rest:
        rest, body = body[0].split(), body[1:]
    n_vertices, n_faces = int(rest[0]), int(rest[1])
    face_lines = body[n_vertices:n_vertices + n_faces]
    if len(face_lines) != n_faces:
        raise ValueError(f"the header declares {n_faces} faces but {len(face_lines)} face lines follow")
    return np.asarray([int(ln.split(None, 1)[0]) for ln in face_lines], dtype=np.int64)


def _ply_header(data: bytes) -> tuple[str, list[tuple[str, int, list[tuple]]], int]:
    """(format, [(element, count, [(name, dtype) or (name, count_dtype, item_dtype)])], body offset)."""
    match = re.search(rb"end_header[ \t]*\r?\n", data)
    if not data.startswith(b"ply") or match is None:
        raise ValueError("no PLY header")
    fmt, elements = None, []
    for line in data[:match.start()].decode("latin-1").splitlines()[1:]:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format":
            fmt = words[1]
        elif words[0] == "element":
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if words[1] == "list":
                elements[-1][2].append((words[4], _PLY_TYPES[words[2]], _PLY_TYPES[words[3]]))
            else:
                elements[-1][2].append((words[2], _PLY_TYPES[words[1]]))
    if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
        raise ValueError(f"unknown PLY format {fmt!r}")
    return fmt, elements, match.end()


def _ply_index_property(props: list[tuple]) -> int:
    lists = [i for i, p in enumerate(props) if len(p) == 3]
    named = [i for i in lists if props[i][0] in ("vertex_indices", "vertex_index")]
    if not (named or lists):
        raise ValueError("the face element has no list of vertex indices")
    return (named or lists)[0]


def _ply_arities(data: bytes) -> np.ndarray:
    fmt, elements, offset = _ply_header(data)
    if "face" not in [e[0] for e in elements]:
        return np.zeros(0, dtype=np.int64)
    if fmt == "ascii":
        return _ply_ascii_arities(data[offset:], elements)
    return _ply_binary_arities(data, offset, elements, "<" if fmt == "binary_little_endian" else ">")


def _ply_ascii_arities(body: bytes, elements) -> np.ndarray:
    lines = [ln for ln in body.decode("latin-1").splitlines() if ln.strip()]
    start = 0
    for name, count, props in elements:
        if name == "face":
            break
        start += count  # one element item per line
    _, n_faces, props = next(e for e in elements if e[0] == "face")
    face_lines = lines[start:start + n_faces]
    if len(face_lines) != n_faces:
        raise ValueError(f"the header declares {n_faces} faces but {len(face_lines)} face lines follow")
    target = _ply_index_property(props)
    if target == 0:
        return np.asarray([int(ln.split(None, 1)[0]) for ln in face_lines], dtype=np.int64)
    out = np.empty(n_faces, dtype=np.int64)
    for f, ln in enumerate(face_lines):
        words, pos = ln.split(), 0
        for i, p in enumerate(props):
            if i == target:
                out[f] = int(words[pos])
                break
            pos += 1 + (int(words[pos]) if len(p) == 3 else 0)
    return out


def _ply_binary_arities(data: bytes, offset: int, elements, endian: str) -> np.ndarray:
    for name, count, props in elements:
        if all(len(p) == 2 for p in props):
            offset += count * np.dtype([(p[0], endian + p[1]) for p in props]).itemsize
            if name == "face":
                raise ValueError("the face element has no list of vertex indices")
            continue
        arities, offset = _ply_binary_list_counts(data, offset, count, props, endian,
                                                  _ply_index_property(props) if name == "face" else 0)
        if name == "face":
            return arities
    raise AssertionError("unreachable: the face element exists")


def _ply_binary_list_counts(data: bytes, offset: int, count: int, props, endian: str, target: int):
    """List lengths of property `target` in `count` items from `offset`, and the offset after them.

    Fast path: if every item has the list lengths of the first item, the element is a fixed-stride
    record array and all lengths are checked at once; otherwise walk item by item.
    """
    if count == 0:
        return np.zeros(0, dtype=np.int64), offset

    def item_layout(pos: int) -> tuple[list[int], int]:
        lengths = []
        for p in props:
            if len(p) == 3:
                c = np.dtype(endian + p[1])
                n = int(np.frombuffer(data, dtype=c, count=1, offset=pos)[0])
                lengths.append(n)
                pos += c.itemsize + n * np.dtype(p[2]).itemsize
            else:
                lengths.append(-1)
                pos += np.dtype(p[1]).itemsize
        return lengths, pos

    lengths, end = item_layout(offset)
    stride = end - offset
    if offset + count * stride <= len(data):
        fields, ok = [], True
        for p, n in zip(props, lengths):
            if len(p) == 3:
                fields += [(p[0] + "#n", endian + p[1]), (p[0], endian + p[2], (n,))]
            else:
                fields.append((p[0], endian + p[1]))
        records = np.frombuffer(data, dtype=np.dtype(fields), count=count, offset=offset)
        for p, n in zip(props, lengths):
            if len(p) == 3 and not np.all(records[p[0] + "#n"] == n):
                ok = False
        if ok:
            return np.full(count, lengths[target], dtype=np.int64), offset + count * stride
    out = np.empty(count, dtype=np.int64)
    pos = offset
    for i in range(count):
        lengths, pos = item_layout(pos)
        out[i] = lengths[target]
    return out, pos


# --------------------------------------------------------------------------------------------
# writing


def _coerce_for_writing(V, F) -> tuple[np.ndarray, np.ndarray]:
    try:
        V = np.asanyarray(V, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise VertexShapeError(f"V must be an (n, 3) array of numbers ({exc}).") from exc
    if V.ndim != 2 or V.shape[1] != 3:
        raise VertexShapeError(f"V has shape {V.shape} but must be (n, 3); pass one row of x, y, z per vertex.")
    try:
        F = np.asanyarray(F)
    except ValueError as exc:
        raise NonTriangleFacesError(f"F is ragged ({exc}); pass an (m, 3) array of triangles.") from exc
    if F.ndim != 2 or F.shape[1] != 3:
        raise NonTriangleFacesError(f"F has shape {F.shape} but must be (m, 3); triangulate the faces first.")
    if F.size and not np.issubdtype(F.dtype, np.integer):
        raise IndexOutOfRangeError(f"F has dtype {F.dtype} but must hold integer vertex indices.")
    F = F.astype(np.int64, copy=False)
    bad = np.flatnonzero(np.any((F < 0) | (F >= V.shape[0]), axis=1))
    if bad.size:
        raise IndexOutOfRangeError(
            f"{plural(bad.size, 'face')} {verb(bad.size, 'uses', 'use')} vertex indices outside "
            f"[0, {V.shape[0]}), e.g. faces {examples_text(bad)}; fix F before writing it.",
            count=int(bad.size), examples=bad[:5].tolist())
    return V, F


def _write_obj(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    with open(path, "w", encoding="ascii") as fh:
        np.savetxt(fh, V, fmt="v %.17g %.17g %.17g")
        np.savetxt(fh, F + 1, fmt="f %d %d %d")


def _write_off(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    with open(path, "w", encoding="ascii") as fh:
        fh.write(f"OFF\n{V.shape[0]} {F.shape[0]} 0\n")
        np.savetxt(fh, V, fmt="%.17g %.17g %.17g")
        np.savetxt(fh, F, fmt="3 %d %d %d")


def _write_ply(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment poricov poricov.mapper.mesh_io\n"
        f"element vertex {V.shape[0]}\nproperty double x\nproperty double y\nproperty double z\n"
        f"element face {F.shape[0]}\nproperty list uchar int vertex_indices\nend_header\n"
    )
    faces = np.empty(F.shape[0], dtype=[("n", "u1"), ("v", "<i4", (3,))])
    faces["n"] = 3
    faces["v"] = F
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        fh.write(np.ascontiguousarray(V, dtype="<f8").tobytes())
        fh.write(faces.tobytes())
