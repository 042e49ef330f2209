"""validate_mesh: every refusal with its count, the two repairs, and the boundary loops."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.mapper import constants
from poricov.mapper.errors import (
    BoundaryLoopError,
    DegenerateFacesError,
    GenusError,
    IndexOutOfRangeError,
    MeshError,
    MultipleComponentsError,
    NoHoleError,
    NonFiniteVerticesError,
    NonManifoldEdgeError,
    NonManifoldVertexError,
    NonOrientableError,
    NonTriangleFacesError,
    VertexShapeError,
)
from poricov.mapper.validate import load_mesh, validate_mesh, validate_mesh_report

SHARED_MESHES = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"


# --------------------------------------------------------------------------------------------
# hand-built meshes


def grid(nx: int, ny: int, removed=()):
    """Unit-square grid on z = 0, nx × ny squares, two counter-clockwise triangles per square.

    removed : (i, j) squares left out (holes). Vertex (i, j) has index j (nx + 1) + i.
    Unused vertices are not removed here.
    """
    xs, ys = np.meshgrid(np.arange(nx + 1.0), np.arange(ny + 1.0))
    V = np.column_stack((xs.ravel(), ys.ravel(), np.zeros(xs.size)))
    faces = []
    for j in range(ny):
        for i in range(nx):
            if (i, j) in removed:
                continue
            a, b = j * (nx + 1) + i, j * (nx + 1) + i + 1
            c, d = b + nx + 1, a + nx + 1
            faces += [(a, b, c), (a, c, d)]
    return V, np.array(faces, dtype=np.int64)


def annulus():
    """3 × 3 grid without its middle square: 12 outer boundary vertices, a 4-vertex hole."""
    return grid(3, 3, removed={(1, 1)})


def two_holes():
    """6 × 4 grid with a 1-square hole at (1, 1) and a 2-square hole at (3, 1)–(4, 1)."""
    return grid(6, 4, removed={(1, 1), (3, 1), (4, 1)})


def signed_area(P: np.ndarray) -> float:
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def directed_edges(F: np.ndarray) -> set[tuple[int, int]]:
    return {(int(a), int(b)) for f in F for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}


def loop_edges(loop: np.ndarray) -> set[tuple[int, int]]:
    return {(int(a), int(b)) for a, b in zip(loop, np.roll(loop, -1))}


# --------------------------------------------------------------------------------------------
# a case worked out by hand


def test_annulus_loops_by_hand():
    V, F = annulus()
    mesh, report = validate_mesh_report(V, F, split_chords=False)
    assert mesh.n_holes == 1
    # Outer boundary: the 12 vertices of the 4 × 4 lattice's rim, starting at vertex 0, CCW.
    assert mesh.outer.tolist() == [0, 1, 2, 3, 7, 11, 15, 14, 13, 12, 8, 4]
    # Hole: vertices 5, 6, 9, 10 walked with the surface on the left, i.e. clockwise.
    assert mesh.holes[0].tolist() == [5, 9, 10, 6]
    assert signed_area(V[mesh.outer]) == pytest.approx(9.0)
    assert signed_area(V[mesh.holes[0]]) == pytest.approx(-1.0)
    assert report == {"inserted_vertices": 0, "dropped_vertices": 0, "flipped_faces": 0, "n_vertices": 16, "n_edges": 32,
                      "n_faces": 16, "n_holes": 1, "euler_characteristic": 0}
    assert np.array_equal(mesh.faces, F) and np.array_equal(mesh.vertices, V)
    assert mesh.vertices.dtype == np.float64 and mesh.faces.dtype == np.int64


def test_loops_follow_face_half_edges_and_orientation():
    V, F = two_holes()
    mesh = validate_mesh(V, F)
    assert mesh.n_holes == 2
    half_edges = directed_edges(mesh.faces)
    reverse = {(b, a) for a, b in half_edges}
    for loop in mesh.loops:
        assert loop[0] == loop.min()
        e = loop_edges(loop)
        assert e <= half_edges  # b follows a only along a face's a → b ...
        assert not (e & reverse)  # ... whose twin is missing: a boundary edge
    assert signed_area(V[mesh.outer]) > 0
    assert all(signed_area(V[h]) < 0 for h in mesh.holes)
    # Holes after the outer loop in decreasing length: the 2-square hole (6 edges) first.
    assert [len(h) for h in mesh.holes] == [6, 4]
    # Every boundary vertex is in exactly one loop.
    bv = mesh.boundary_vertices
    assert len(set(bv.tolist())) == bv.size


def test_euler_characteristic_identity():
    for V, F in (annulus(), two_holes(), grid(5, 5, removed={(1, 1), (3, 3), (1, 3)})):
        mesh, report = validate_mesh_report(V, F, split_chords=False)
        E = len({tuple(sorted(e)) for e in directed_edges(mesh.faces)})
        assert report["n_edges"] == E
        assert mesh.n_vertices - E + mesh.n_faces == 1 - mesh.n_holes == report["euler_characteristic"]


def test_outer_loop_selection():
    V, F = grid(6, 4, removed={(1, 1), (3, 1), (4, 1)})
    default = validate_mesh(V, F)
    lengths = [len(lp) for lp in default.loops]  # unit edges: vertex count = 3D length
    assert lengths == [20, 6, 4]
    picked = validate_mesh(V, F, outer_loop=1)
    assert [len(lp) for lp in picked.loops] == [6, 20, 4]
    assert np.array_equal(picked.loops[0], default.loops[1])
    assert np.array_equal(picked.loops[1], default.loops[0])
    assert np.array_equal(validate_mesh(V, F, outer_loop=0).loops[0], default.loops[0])
    assert [len(lp) for lp in validate_mesh(V, F, outer_loop=2).loops] == [4, 20, 6]


def test_outer_loop_uses_3d_length_not_vertex_count():
    # Lift two hole vertices far up: the 4-vertex hole becomes longer in 3D than the 12-vertex rim.
    V, F = annulus()
    V = V.copy()
    V[[5, 6, 9, 10], 2] = [0.0, 50.0, 50.0, 0.0]
    mesh = validate_mesh(V, F)
    assert sorted(mesh.outer.tolist()) == [5, 6, 9, 10]


@pytest.mark.parametrize("bad", [2, 3, 17, -1])
def test_outer_loop_out_of_range(bad):
    V, F = annulus()
    with pytest.raises(BoundaryLoopError, match=r"2 boundary loops") as info:
        validate_mesh(V, F, outer_loop=bad)
    assert f"outer_loop={bad}" in str(info.value)


# --------------------------------------------------------------------------------------------
# repairs


def test_one_flipped_face_is_repaired_and_reported():
    V, F = annulus()
    G = F.copy()
    G[7] = G[7][[0, 2, 1]]
    mesh, report = validate_mesh_report(V, G, split_chords=False)
    assert report["flipped_faces"] == 1
    assert np.array_equal(mesh.faces, F)
    assert signed_area(V[mesh.outer]) > 0


def test_orientation_follows_lowest_index_face():
    V, F = annulus()
    G = F.copy()
    G[0] = G[0][[0, 2, 1]]  # face 0 is the reference, so all the others flip
    mesh, report = validate_mesh_report(V, G, split_chords=False)
    assert report["flipped_faces"] == len(F) - 1
    assert np.array_equal(mesh.faces[0], G[0])
    assert signed_area(V[mesh.outer]) < 0
    assert signed_area(V[mesh.holes[0]]) > 0


@settings(max_examples=40, deadline=None)
@given(st.data())
def test_random_flips_and_relabelling_are_undone(data):
    V, F = two_holes()
    n, m = len(V), len(F)
    perm = np.array(data.draw(st.permutations(range(n))))  # old vertex i → new perm[i]
    flips = data.draw(st.sets(st.integers(1, m - 1)))  # face 0 keeps its orientation
    W = np.empty_like(V)
    W[perm] = V
    G = perm[F]
    G[list(flips)] = G[list(flips)][:, [2, 1, 0]]
    mesh, report = validate_mesh_report(W, G, split_chords=False)
    assert report["flipped_faces"] == len(flips)
    assert directed_edges(mesh.faces) == directed_edges(perm[F])
    reference = validate_mesh(V, F, split_chords=False)
    assert [loop_edges(lp) for lp in mesh.loops] == [loop_edges(perm[lp]) for lp in reference.loops]


def test_unreferenced_vertices_are_dropped_keeping_order():
    V, F = annulus()
    # Insert unused vertices at the front, in the middle and at the end.
    W = np.vstack(([[9.0, 9.0, 9.0]], V[:8], [[7.0, 7.0, 7.0]], V[8:], [[5.0, 5.0, 5.0]]))
    G = np.where(F < 8, F + 1, F + 2)
    mesh, report = validate_mesh_report(W, G, split_chords=False)
    assert report["dropped_vertices"] == 3
    assert np.array_equal(mesh.vertices, V)
    assert np.array_equal(mesh.faces, F)
    assert mesh.outer.tolist() == validate_mesh(V, F, split_chords=False).outer.tolist()


def test_result_does_not_alias_inputs():
    V, F = annulus()
    mesh = validate_mesh(V, F, split_chords=False)
    V[0] = 100.0
    F[0] = [1, 2, 3]
    assert mesh.vertices[0, 0] == 0.0
    assert mesh.faces[0].tolist() == [0, 1, 5]


def test_accepts_lists_and_integral_float_faces():
    V, F = annulus()
    mesh = validate_mesh(V.tolist(), F.astype(np.float64), split_chords=False)
    assert np.array_equal(mesh.faces, F) and mesh.faces.dtype == np.int64


# --------------------------------------------------------------------------------------------
# refusals, each with its count


def test_errors_are_value_errors():
    for cls in (NonTriangleFacesError, VertexShapeError, NonFiniteVerticesError, IndexOutOfRangeError,
                DegenerateFacesError, NonManifoldEdgeError, NonManifoldVertexError, NonOrientableError,
                MultipleComponentsError, NoHoleError, GenusError, BoundaryLoopError):
        assert issubclass(cls, MeshError) and issubclass(cls, ValueError)


def test_quads_are_refused():
    V, _ = grid(2, 2)
    Q = np.array([[0, 1, 4, 3], [1, 2, 5, 4], [3, 4, 7, 6], [4, 5, 8, 7]])
    with pytest.raises(NonTriangleFacesError, match=r"all 4 faces have 4 vertices") as info:
        validate_mesh(V, Q)
    assert info.value.count == 4


def test_ragged_faces_are_refused_with_count():
    V, F = annulus()
    faces = F.tolist()
    faces[3] = faces[3] + [7]
    faces[9] = faces[9][:2]
    with pytest.raises(NonTriangleFacesError, match=r"^2 faces of 16 are not triangles") as info:
        validate_mesh(V, faces)
    assert info.value.examples == (3, 9)


def test_empty_faces_are_refused():
    V, _ = annulus()
    with pytest.raises(NonTriangleFacesError, match="no faces"):
        validate_mesh(V, np.zeros((0, 3), dtype=int))


def test_vertex_shape_is_checked():
    V, F = annulus()
    with pytest.raises(VertexShapeError, match=r"\(16, 2\)"):
        validate_mesh(V[:, :2], F)


def test_non_finite_vertices_with_count():
    V, F = annulus()
    V[[2, 11]] = [[np.nan, 0, 0], [0, np.inf, 0]]
    with pytest.raises(NonFiniteVerticesError, match=r"^2 vertices have NaN or infinite") as info:
        validate_mesh(V, F)
    assert info.value.examples == (2, 11)


def test_indices_out_of_range_with_count():
    V, F = annulus()
    F[[1, 4, 5]] = [[0, 1, 16], [-1, 2, 3], [0, 1, 99]]
    with pytest.raises(IndexOutOfRangeError, match=r"^3 faces use vertex indices outside \[0, 16\)") as info:
        validate_mesh(V, F)
    assert info.value.examples == (1, 4, 5)


def test_non_integer_indices_with_count():
    V, F = annulus()
    G = F.astype(float)
    G[6, 1] += 0.5
    with pytest.raises(IndexOutOfRangeError, match=r"^1 face has vertex indices that are not whole"):
        validate_mesh(V, G)


def test_degenerate_faces_with_count():
    V, F = annulus()
    extra = np.array([[0, 0, 5], [1, 2, 2], [0, 1, 2]])  # repeated, repeated, collinear (bottom row)
    with pytest.raises(DegenerateFacesError, match=r"^3 faces are degenerate \(zero area: 2 with a repeated vertex, 1 with collinear") as info:
        validate_mesh(V, np.vstack((F, extra)))
    assert info.value.examples == (16, 17, 18)


def test_degenerate_threshold_is_relative():
    V, F = annulus()
    # A sliver (0, 3, 16) over the bottom row, of height h: area 1.5 h against a mean edge ≈ 1.2.
    def with_sliver(h):
        return np.vstack((V, [[1.5, h, 0.0]])), np.vstack((F, [[0, 3, 16]]))

    with pytest.raises(DegenerateFacesError, match=r"^1 face is degenerate .* 0 with a repeated vertex, 1 with collinear") as info:
        validate_mesh(*with_sliver(0.1 * constants.DEGENERATE_AREA_REL))
    assert info.value.examples == (16,)
    # Ten times above the threshold it is not degenerate (it fails later: it touches the rim
    # only at vertices 0 and 3, which makes them bow-ties).
    with pytest.raises(NonManifoldVertexError, match=r"^2 vertices"):
        validate_mesh(*with_sliver(10 * constants.DEGENERATE_AREA_REL))
    # The threshold scales with the mesh: a valid mesh shrunk by 1e-9 stays valid.
    assert validate_mesh(V * 1e-9, F).n_holes == 1


def test_non_manifold_edges_with_count():
    V, F = annulus()
    # Fins on the rim edges 0–1 and 2–3 bring them to 2 faces (still manifold); two faces on
    # the interior edge 1–5 bring it to 4.
    W = np.vstack((V, [[0.5, 0.0, 1.0], [2.5, 0.0, 1.0], [1.0, 0.5, 1.0]]))
    fins = np.array([[1, 0, 16], [3, 2, 17], [1, 5, 18], [5, 1, 18]])
    with pytest.raises(NonManifoldEdgeError, match=r"^1 edge is shared by more than two faces \(non-manifold, up to 4 faces\)") as info:
        validate_mesh(W, np.vstack((F, fins)))
    assert info.value.examples == ((1, 5),)
    fins = np.array([[1, 0, 16], [0, 1, 17], [2, 3, 18], [3, 2, 18]])
    W = np.vstack((V, [[0.5, 0.0, 1.0], [0.5, 0.0, -1.0], [2.5, 0.0, 1.0]]))
    with pytest.raises(NonManifoldEdgeError, match=r"^2 edges are shared") as info:
        validate_mesh(W, np.vstack((F, fins)))
    assert info.value.count == 2


def bowtie():
    """Two annuli touching at one vertex: vertex 15 (corner (3, 3)) of the first is vertex 0 of the second."""
    V, F = annulus()
    W = np.vstack((V, V[1:] + [3.0, 3.0, 0.0]))
    G = np.where(F == 0, 15, F + 15)
    return W, np.vstack((F, G))


def test_non_manifold_vertex_with_count():
    V, F = bowtie()
    with pytest.raises(NonManifoldVertexError, match=r"^1 vertex is non-manifold") as info:
        validate_mesh(V, F)
    assert info.value.examples == (15,)
    # The quoted index is the caller's even when unused vertices shift the numbering.
    W = np.vstack(([[5.0, 5.0, 5.0]], V))
    with pytest.raises(NonManifoldVertexError) as info:
        validate_mesh(W, F + 1)
    assert info.value.examples == (16,)


def test_two_non_manifold_vertices():
    V, F = annulus()
    # A lifted copy of the annulus that shares only its corners 0 and 15 with the original:
    # no shared edge, so both corners are bow-ties.
    W = np.vstack((V, V[1:15] + [0.0, 0.0, 5.0]))
    inner = np.arange(1, 15) + 15  # copy of vertices 1..14 → 16..29
    remap = np.concatenate(([0], inner, [15]))
    with pytest.raises(NonManifoldVertexError, match=r"^2 vertices are non-manifold") as info:
        validate_mesh(W, np.vstack((F, remap[F][:, [0, 2, 1]])))
    assert info.value.examples == (0, 15)


def moebius(n: int = 8):
    theta = 2 * np.pi * np.arange(n) / n
    centre = np.column_stack((np.cos(theta), np.sin(theta), np.zeros(n)))
    across = np.column_stack((np.cos(theta) * np.cos(theta / 2), np.sin(theta) * np.cos(theta / 2), np.sin(theta / 2)))
    V = np.vstack((centre + 0.3 * across, centre - 0.3 * across))  # top 0..n-1, bottom n..2n-1
    top, bot = np.arange(n), np.arange(n) + n
    nt = np.roll(top, -1)
    nb = np.roll(bot, -1)
    nt[-1], nb[-1] = bot[0], top[0]  # the half twist
    F = np.vstack((np.column_stack((bot, nb, nt)), np.column_stack((bot, nt, top))))
    return V, F


def test_moebius_band_is_not_orientable():
    V, F = moebius(8)
    with pytest.raises(NonOrientableError, match=r"^The surface is not orientable: 16 faces in 1 component"):
        validate_mesh(V, F)


def test_untwisted_band_is_an_annulus():
    # The same strip without the twist is an orientable annulus (2 loops, 0 genus) and passes.
    n = 8
    theta = 2 * np.pi * np.arange(n) / n
    centre = np.column_stack((np.cos(theta), np.sin(theta), np.zeros(n)))
    V = np.vstack((centre * 1.3, centre * 0.7))
    top, bot = np.arange(n), np.arange(n) + n
    F = np.vstack((np.column_stack((bot, np.roll(bot, -1), np.roll(top, -1))),
                   np.column_stack((bot, np.roll(top, -1), top))))
    assert validate_mesh(V, F).n_holes == 1


def test_multiple_components_with_count():
    V, F = annulus()
    W = np.vstack((V, V + [10, 0, 0], V + [20, 0, 0]))
    G = np.vstack((F, F + 16, F[:4] + 32))
    with pytest.raises(MultipleComponentsError, match=r"^The mesh has 3 separate pieces .* with 16, 16 and 4 faces") as info:
        validate_mesh(W, G)
    assert info.value.count == 3


def test_two_components():
    V, F = annulus()
    with pytest.raises(MultipleComponentsError, match=r"^The mesh has 2 separate pieces .* with 16 and 16 faces") as info:
        validate_mesh(np.vstack((V, V + [0, 0, 1])), np.vstack((F, F + 16)))
    assert info.value.count == 2


def test_disk_is_a_circle_domain_with_no_hole():
    V, F = grid(3, 3)
    mesh = validate_mesh(V, F)
    assert mesh.n_holes == 0 and len(mesh.outer) == 12  # grid(3, 3): 4 × 4 vertices, 12 on the rim


def octahedron():
    V = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    F = np.array([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return V, F


def test_closed_surface_has_no_hole():
    with pytest.raises(NoHoleError, match=r"closed \(it has 0 boundary loops\); the mapper needs an outer boundary"):
        validate_mesh(*octahedron())


def torus(nu: int = 8, nv: int = 6, removed=()):
    u, v = np.meshgrid(2 * np.pi * np.arange(nu) / nu, 2 * np.pi * np.arange(nv) / nv, indexing="ij")
    V = np.column_stack((((2 + np.cos(v)) * np.cos(u)).ravel(), ((2 + np.cos(v)) * np.sin(u)).ravel(), np.sin(v).ravel()))
    idx = lambda i, j: (i % nu) * nv + (j % nv)  # noqa: E731
    faces = []
    for i in range(nu):
        for j in range(nv):
            if (i, j) in removed:
                continue
            faces += [(idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)), (idx(i, j), idx(i + 1, j + 1), idx(i, j + 1))]
    return V, np.array(faces)


def test_torus_with_holes_has_genus_one():
    V, F = torus(removed={(0, 0), (4, 3)})
    with pytest.raises(GenusError, match=r"^The surface has genus 1 \(1 handle\): χ = V − E \+ F = -2, but a disk with 1 hole has χ = 1 − k = 0") as info:
        validate_mesh(V, F)
    assert info.value.count == 1


def test_torus_with_one_boundary_loop_is_reported_with_its_genus():
    V, F = torus(removed={(0, 0)})
    with pytest.raises(GenusError, match=r"genus 1 \(1 handle\).*a disk with 0 holes"):
        validate_mesh(V, F)


def test_check_order_finite_before_degenerate():
    V, F = annulus()
    V[3] = np.nan
    with pytest.raises(NonFiniteVerticesError):
        validate_mesh(V, np.vstack((F, [[0, 0, 1]])))


# --------------------------------------------------------------------------------------------
# regression on the stored benchmark meshes


@pytest.mark.parametrize("name, n_vertices, n_holes",
                         [("peaks_7", 1850, 7), ("alex_3", 13969, 3), ("lion_5", 16655, 5), ("amoeba2", 7344, 1)])
def test_shared_meshes(name, n_vertices, n_holes):
    path = SHARED_MESHES / f"{name}.ply"
    if not path.is_file():
        pytest.skip(f"{path} is not available")
    mesh = load_mesh(path)
    assert (mesh.n_vertices, mesh.n_holes) == (n_vertices, n_holes)
    lengths = [np.linalg.norm(mesh.vertices[lp] - mesh.vertices[np.roll(lp, -1)], axis=1).sum() for lp in mesh.loops]
    assert lengths[0] == max(lengths) and lengths[1:] == sorted(lengths[1:], reverse=True)
    assert mesh.n_vertices - len({tuple(sorted(e)) for e in directed_edges(mesh.faces)}) + mesh.n_faces == 1 - n_holes
