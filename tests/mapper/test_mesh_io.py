"""read_mesh / write_mesh: exact round trips, polygons refused instead of split, bad files refused."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from poricov.mapper.errors import IndexOutOfRangeError, MeshError, MeshFileError, NonTriangleFacesError
from poricov.mapper.mesh_io import read_mesh, write_mesh
from poricov.mapper.validate import load_mesh, validate_mesh


def annulus_mesh():
    """3 × 3 grid without its middle square, with irrational-looking float64 coordinates."""
    xs, ys = np.meshgrid(np.arange(4.0), np.arange(4.0))
    rng = np.random.default_rng(7)
    V = np.column_stack((xs.ravel(), ys.ravel(), np.zeros(16))) + rng.normal(scale=0.1, size=(16, 3))
    V *= np.pi / 3
    faces = []
    for j in range(3):
        for i in range(3):
            if (i, j) != (1, 1):
                a = 4 * j + i
                faces += [(a, a + 1, a + 5), (a, a + 5, a + 4)]
    return V, np.array(faces, dtype=np.int64)


SQUARE_AND_TRIANGLE = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0]], float)


# --------------------------------------------------------------------------------------------
# round trips


@pytest.mark.parametrize("ext", ["obj", "ply", "off"])
def test_round_trip_is_exact(tmp_path, ext):
    V, F = annulus_mesh()
    V = np.vstack((V, [[1e-300, -2.5e300, 1 / 3]]))  # an unused vertex with awkward numbers
    path = tmp_path / f"annulus.{ext}"
    write_mesh(path, V, F)
    V2, F2 = read_mesh(path)
    assert V2.dtype == np.float64 and F2.dtype == np.int64
    assert V2.shape == V.shape and F2.shape == F.shape
    assert np.array_equal(V2, V)  # bit-exact, including the unused vertex
    assert np.array_equal(F2, F)


def test_round_trip_stl(tmp_path):
    V, F = annulus_mesh()
    path = tmp_path / "annulus.stl"
    write_mesh(path, V, F)
    V2, F2 = read_mesh(path)
    # STL stores float32 corners; read_mesh merges identical corners back into 16 vertices.
    assert V2.shape == (16, 3) and F2.shape == F.shape
    assert np.allclose(V2[F2], V[F], rtol=0, atol=1e-6)
    assert not np.array_equal(V2[F2], V[F])  # float32: it is really the STL path
    mesh = validate_mesh(V2, F2)
    assert mesh.n_holes == 1 and mesh.n_input_vertices == 16


@pytest.mark.parametrize("ext", ["obj", "ply", "off", "stl"])
def test_load_mesh_from_every_format(tmp_path, ext):
    V, F = annulus_mesh()
    path = tmp_path / f"a.{ext}"
    write_mesh(path, V, F)
    mesh = load_mesh(path)
    assert mesh.n_holes == 1
    assert len(mesh.outer) == 12 and len(mesh.holes[0]) == 4


def test_write_refuses_bad_arrays(tmp_path):
    V, F = annulus_mesh()
    with pytest.raises(NonTriangleFacesError):
        write_mesh(tmp_path / "a.obj", V, np.zeros((2, 4), dtype=int))
    with pytest.raises(IndexOutOfRangeError, match=r"^1 face uses"):
        write_mesh(tmp_path / "a.obj", V, np.vstack((F, [[0, 1, 16]])))
    with pytest.raises(MeshFileError, match="unsupported extension"):
        write_mesh(tmp_path / "a.vtk", V, F)
    assert not (tmp_path / "a.obj").exists()


# --------------------------------------------------------------------------------------------
# polygons are refused, never triangulated


def test_quad_obj_is_refused(tmp_path):
    path = tmp_path / "quad.obj"
    path.write_text("# one quad, one triangle\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 2 0 0\n"
                    "f 1 2 3 4\nf 2/1 5/1 3/1\n")
    with pytest.raises(NonTriangleFacesError, match=r"^1 face of 2 .* is not a triangle \(1 face with 4 vertices\), e\.g\. faces \[0\]") as info:
        read_mesh(path)
    assert info.value.count == 1


def test_polygon_obj_counts_each_arity(tmp_path):
    path = tmp_path / "poly.obj"
    lines = ["v %d %d 0" % (i, i * i) for i in range(6)]
    lines += ["f 1 2 3", "f 1 2 3 4", "f 1 2 3 4 5", "  f 2 3 4 5", "f 1 2 3 4 5 6", "f 1 2 \\", " 3"]
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(NonTriangleFacesError, match=r"^4 faces of 6 .* are not triangles \(2 faces with 4 vertices, 1 face with 5 vertices, 1 face with 6 vertices\), e\.g\. faces \[1, 2, 3, 4\]"):
        read_mesh(path)


def test_quad_off_is_refused(tmp_path):
    path = tmp_path / "quad.off"
    path.write_text("OFF\n# comment\n5 3 0\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n2 0 0\n"
                    "4 0 1 2 3\n3 1 4 2\n4 0 1 2 3 255 0 0\n")
    with pytest.raises(NonTriangleFacesError, match=r"^2 faces of 3 .* are not triangles .* e\.g\. faces \[0, 2\]") as info:
        read_mesh(path)
    assert info.value.count == 2


def test_off_with_counts_on_the_header_line(tmp_path):
    path = tmp_path / "tri.off"
    path.write_text("OFF 3 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")
    V, F = read_mesh(path)
    assert V.shape == (3, 3) and F.tolist() == [[0, 1, 2]]


PLY_HEADER = ("ply\nformat {fmt} 1.0\nelement vertex 5\nproperty float x\nproperty float y\n"
              "property float z\nelement face {m}\n{face_props}end_header\n")


def test_quad_ascii_ply_is_refused(tmp_path):
    path = tmp_path / "quad.ply"
    body = "\n".join(" ".join(map(str, v)) for v in SQUARE_AND_TRIANGLE)
    path.write_text(PLY_HEADER.format(fmt="ascii", m=2, face_props="property list uchar int vertex_indices\n")
                    + body + "\n3 1 4 2\n4 0 1 2 3\n")
    with pytest.raises(NonTriangleFacesError, match=r"^1 face of 2 .* e\.g\. faces \[1\]"):
        read_mesh(path)


def _binary_ply(path, faces, fmt="binary_little_endian", flags=False):
    e = "<" if fmt == "binary_little_endian" else ">"
    props = ("property uchar flags\n" if flags else "") + "property list uchar int vertex_indices\n"
    data = PLY_HEADER.format(fmt=fmt, m=len(faces), face_props=props).encode()
    data += b"".join(struct.pack(e + "3f", *v) for v in SQUARE_AND_TRIANGLE)
    for f in faces:
        data += (struct.pack("B", 7) if flags else b"") + struct.pack(e + "B%di" % len(f), len(f), *f)
    path.write_bytes(data)


@pytest.mark.parametrize("faces, bad", [
    ([(1, 4, 2), (0, 1, 2, 3)], "1 face of 2"),                # mixed: trimesh cannot even parse it
    ([(0, 1, 2, 3), (1, 4, 2, 0)], "2 faces of 2"),            # all quads: trimesh splits them silently
    ([(0, 1, 2, 3), (1, 4, 2), (0, 1, 2, 3, 4)], "2 faces of 3"),  # sizes that sum like 3 × 4
])
@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
@pytest.mark.parametrize("flags", [False, True])
def test_quad_binary_ply_is_refused(tmp_path, faces, bad, fmt, flags):
    path = tmp_path / "quad.ply"
    _binary_ply(path, faces, fmt, flags)
    with pytest.raises(NonTriangleFacesError, match="^" + bad):
        read_mesh(path)


@pytest.mark.parametrize("fmt", ["binary_little_endian", "binary_big_endian"])
def test_binary_ply_triangles_are_read(tmp_path, fmt):
    path = tmp_path / "tri.ply"
    _binary_ply(path, [(0, 1, 2), (1, 4, 2)], fmt)
    V, F = read_mesh(path)
    assert np.array_equal(V, SQUARE_AND_TRIANGLE) and F.tolist() == [[0, 1, 2], [1, 4, 2]]


def test_obj_texture_seams_do_not_split_vertices(tmp_path):
    # trimesh's default OBJ loader would duplicate vertex 2 (two texture coordinates), which
    # would cut the surface open along a fake boundary edge.
    path = tmp_path / "uv.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\nvt 0.5 0.5\n"
                    "f 1/1 2/2 3/3\nf 2/5 4/4 3/3\n")
    V, F = read_mesh(path)
    assert V.shape == (4, 3) and F.tolist() == [[0, 1, 2], [1, 3, 2]]


# --------------------------------------------------------------------------------------------
# bad files


def test_missing_file(tmp_path):
    with pytest.raises(MeshFileError, match="No mesh file at"):
        read_mesh(tmp_path / "nothing.obj")


def test_unsupported_extension(tmp_path):
    path = tmp_path / "mesh.xyz"
    path.write_text("0 0 0\n")
    with pytest.raises(MeshFileError, match=r"unsupported extension '\.xyz'; use one of \.obj, \.ply, \.stl, \.off"):
        read_mesh(path)


@pytest.mark.parametrize("name, content", [
    ("garbage.ply", b"this is not a ply file\n"),
    ("garbage.off", b"hello\n1 2\n"),
    ("short.off", b"OFF\n3 2 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"),
    ("garbage.stl", b"solid x\nfacet nonsense\n"),
])
def test_unparseable_files(tmp_path, name, content):
    path = tmp_path / name
    path.write_bytes(content)
    with pytest.raises(MeshFileError):
        read_mesh(path)


def test_truncated_binary_ply(tmp_path):
    path = tmp_path / "cut.ply"
    V, F = annulus_mesh()
    write_mesh(path, V, F)
    path.write_bytes(path.read_bytes()[:-7])
    with pytest.raises(MeshFileError):
        read_mesh(path)


def test_obj_without_faces(tmp_path):
    path = tmp_path / "points.obj"
    path.write_text("v 0 0 0\nv 1 0 0\n")
    with pytest.raises(MeshFileError, match="no faces"):
        read_mesh(path)


def test_file_errors_are_mesh_errors():
    assert issubclass(MeshFileError, MeshError) and issubclass(MeshFileError, ValueError)
