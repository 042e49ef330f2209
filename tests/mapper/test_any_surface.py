"""Any valid sheet maps bijectively: hole chords split at validation, folds untangled with the
loops on their circles, a clean one-line error otherwise; the generated hard family."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from poricov.mapper.chords import split_boundary_chords
from poricov.mapper.circles import CircleDomain
from poricov.mapper.family import TIGHT_GAP, family_surface, surface_spec
from poricov.mapper.inverse import InverseMap
from poricov.mapper.mesh_io import write_mesh
from poricov.mapper.quality import signed_areas
from poricov.mapper.reference import reference_map
from poricov.mapper.untangle import loops_in_order, untangle
from poricov.mapper.validate import validate_mesh, validate_mesh_report
from tests.mapper.known_meshes import known_planar


def _assert_bijective(mesh, cmap):
    q = cmap.quality()
    assert q["flipped_faces"] == 0
    assert q["outer_circle_error"] <= 1e-9 and q["hole_circle_error_max"] <= 1e-9
    assert loops_in_order(mesh, cmap.W, cmap.domain)


def square_with_eared_hole():
    """A 5 × 5-cell grid of the unit square with a hole of 2 × 2 cells cut out, except the
    triangle (a, b, c) of its first cell: an ear, with edges b–c and c–a on the hole loop and
    a–b (shared with the cell below) a chord of it."""
    n = 6
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="xy")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)]) / (n - 1)
    idx = lambda i, j: j * n + i  # noqa: E731
    F = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            if 2 <= i <= 3 and 2 <= j <= 3:
                if (i, j) == (2, 2):
                    F.append((a, b, c))  # the ear
                continue
            F += [(a, b, c), (a, c, d)]
    return V, np.array(F)


def test_a_hole_ear_is_split_and_mapped():
    V, F = square_with_eared_hole()
    mesh, report = validate_mesh_report(V, F)
    assert report["inserted_vertices"] >= 1 and mesh.n_holes == 1
    assert np.array_equal(mesh.vertices[: V.shape[0]], V)  # the input's vertices never move
    hole = np.zeros(mesh.n_vertices, bool)
    hole[mesh.holes[0]] = True
    assert not np.any(hole[mesh.faces].all(axis=1))  # no face has all corners on the hole loop
    p = mesh.parents
    assert np.allclose(mesh.vertices[V.shape[0]:], 0.5 * (V[p[:, 0]] + V[p[:, 1]]))
    cmap = reference_map(mesh)
    _assert_bijective(mesh, cmap)
    # τ at every input vertex, and τ⁻¹ of an input vertex's image is that vertex
    assert cmap.W.shape == (mesh.n_vertices, 2) and mesh.n_input_vertices == V.shape[0]
    back = InverseMap(mesh, cmap.W).to_surface(cmap.W[: V.shape[0]] * (1 - 1e-12))
    assert np.nanmax(np.abs(back - V)) < 1e-6


def test_split_boundary_chords_by_hand():
    V, F = square_with_eared_hole()
    a, b = 2 * 6 + 2, 2 * 6 + 3  # grid vertices (2, 2) and (3, 2): the ear's inner edge
    loops = validate_mesh(V, F).loops  # no vertex dropped, so these are indices into V
    outer, hole = loops
    V2, F2, parents = split_boundary_chords(V, F, [outer, hole])
    # the ear's chord, and the bridges of the one cell between the hole (x, y ≤ 0.8) and the
    # outer edges x = 1 and y = 1: each joins a hole vertex to an outer one
    assert [a, b] in parents.tolist()
    bridges = [p for p in parents.tolist() if p != [a, b]]
    assert bridges and all(np.isin(p, hole).sum() == 1 and np.isin(p, outer).sum() == 1 for p in bridges)
    assert all(np.isclose(V[p, :2], 1.0).any() for p in bridges)
    assert np.allclose(V2[V.shape[0]:], 0.5 * (V[parents[:, 0]] + V[parents[:, 1]]))
    area = lambda P, T: 0.5 * np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]])[:, 2]  # noqa: E731
    assert np.isclose(area(V2, F2).sum(), area(V, F).sum()) and np.all(area(V2, F2) > 0)
    split = np.zeros(F.shape[0], bool)
    for u, w in parents:
        split |= np.isin(F, [u]).any(axis=1) & np.isin(F, [w]).any(axis=1)
    assert np.array_equal(F2[: np.count_nonzero(~split)], F[~split])  # untouched faces first, in order
    same = split_boundary_chords(V, F, [outer[:0], hole[:1]])  # no loop with two ends of an edge
    assert same[0] is V and same[1] is F and same[2].shape == (0, 2)


def two_holes_one_triangle_apart():
    """A 7 × 4-cell grid of a 7 × 4 rectangle with two 2 × 2-cell holes cut out at columns 1–2
    and 4–5: between them one column of cells, whose every edge crossing it joins the two holes'
    loops (bridges)."""
    nx, ny = 8, 5
    x, y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float), indexing="xy")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(nx * ny)])
    idx = lambda i, j: j * nx + i  # noqa: E731
    F = []
    for j in range(ny - 1):
        for i in range(nx - 1):
            if 1 <= j <= 2 and (1 <= i <= 2 or 4 <= i <= 5):
                continue
            a, b, c, d = idx(i, j), idx(i + 1, j), idx(i + 1, j + 1), idx(i, j + 1)
            F += [(a, b, c), (a, c, d)]
    return V, np.array(F)


def _bridges(mesh):
    """Interior edges joining two different loops, one of them a hole."""
    loop_of = np.full(mesh.n_vertices, -1)
    for j, lp in enumerate(mesh.loops):
        loop_of[lp] = j
    F = mesh.faces
    a, b = F.ravel(), F[:, [1, 2, 0]].ravel()
    key = np.minimum(a, b) * mesh.n_vertices + np.maximum(a, b)
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    return int(np.count_nonzero((cnt[inv] == 2) & (loop_of[a] >= 0) & (loop_of[b] >= 0) & (loop_of[a] != loop_of[b])))


def test_bridges_between_holes_are_split_by_hand():
    V, F = two_holes_one_triangle_apart()
    mesh = validate_mesh(V, F)
    n0 = mesh.n_input_vertices
    assert n0 == np.unique(F).size  # the holes' centre vertices are unused and dropped
    loop_of = np.full(mesh.n_vertices, -1)
    for j, lp in enumerate(mesh.loops):
        loop_of[lp] = j
    # the column between the holes has 3 horizontal edges and 2 diagonals joining the two loops;
    # every split edge joined two different loops, at least one a hole
    lo = loop_of[mesh.parents]
    between = np.count_nonzero((lo[:, 0] > 0) & (lo[:, 1] > 0))
    assert between == 5 and np.all((lo >= 0).all(axis=1) & (lo[:, 0] != lo[:, 1]) & (lo.max(axis=1) > 0))
    assert _bridges(mesh) == 0
    area = lambda P, T: 0.5 * np.cross(P[T[:, 1]] - P[T[:, 0]], P[T[:, 2]] - P[T[:, 0]])[:, 2]  # noqa: E731
    assert np.isclose(area(mesh.vertices, mesh.faces).sum(), area(V, F).sum())
    assert np.all(area(mesh.vertices, mesh.faces) > 0)
    _assert_bijective(mesh, reference_map(mesh))


@pytest.mark.parametrize("seed", [7, 31])
def test_touching_holes_map_patch_by_patch(seed):
    """Holes 0.02 apart on a coarse sheet: bridges split, every hole's patch an annulus, and the
    patch pipeline ends at the reference map."""
    from poricov.mapper.patches.pipeline import run_pipeline

    V, F, spec = family_surface(seed)
    assert spec.touching
    mesh = validate_mesh(V, F)
    assert mesh.parents.shape[0] > 0 and _bridges(mesh) == 0
    cmap, report = run_pipeline(mesh)
    _assert_bijective(mesh, cmap)
    assert report["distance_to_reference"] <= 1e-6


def test_untangling_a_folded_map_keeps_the_boundary_on_its_circles():
    known = known_planar(vertices=1200)
    mesh = validate_mesh(known.vertices, known.faces)
    W = known.uv.copy()
    rng = np.random.default_rng(3)
    inner = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices)
    pick = rng.choice(inner, 25, replace=False)
    W[pick] += rng.normal(size=(25, 2)) * 0.06
    assert np.count_nonzero(signed_areas(W, mesh.faces) <= 0) > 10
    domain = CircleDomain(known.centers, known.radii)
    W2, left = untangle(mesh, W, domain)
    assert left == 0 and np.all(signed_areas(W2, mesh.faces) > 0)
    assert loops_in_order(mesh, W2, domain)
    r = np.linalg.norm(W2[mesh.outer], axis=1)
    assert np.max(np.abs(r - 1)) <= 1e-12
    for h, c, rad in zip(mesh.holes, known.centers, known.radii):
        assert np.max(np.abs(np.linalg.norm(W2[h] - c, axis=1) - rad)) <= 1e-12


def test_poricov_map_refuses_a_degenerate_face_in_one_line(tmp_path):
    V, F = square_with_eared_hole()
    V = np.vstack([V, V[0] + [0.5, 0, 0], V[0] + [1.0, 0, 0]])
    n = V.shape[0]
    F = np.vstack([F, [[0, n - 2, n - 1]]])  # three collinear vertices: zero area, dangling
    path = tmp_path / "degenerate.obj"
    write_mesh(path, V, F)
    p = subprocess.run([sys.executable, "-m", "poricov.runtime.cli", "map", str(path)], capture_output=True, text=True)
    assert p.returncode == 2
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "degenerate" in lines[0]
    assert "Traceback" not in p.stderr and p.stdout == ""


def test_an_unembeddable_map_is_a_clean_error_naming_faces_and_hole(monkeypatch):
    from poricov.mapper import untangle as U
    from poricov.mapper.errors import EmbeddingError

    V, F = family_surface(7)[:2]
    mesh = validate_mesh(V, F)
    monkeypatch.setattr(U, "untangle", lambda m, W, d, rings=U.RINGS: (W * [[1.0, -1.0]], 1))  # mirrored: all folded
    with pytest.raises(EmbeddingError, match=r"faces \(e\.g\. faces \[\d+.*next to hole \d") as info:
        reference_map(mesh)
    assert "\n" not in str(info.value) and info.value.count == mesh.n_faces


def test_family_spec_is_deterministic_and_covers_the_hard_cases():
    specs = [surface_spec(s) for s in range(50)]
    assert {s.outer for s in specs} == {"square", "wavy", "elongated"}
    assert {len(s.holes) for s in specs} >= {0, 1, 2, 12}
    assert {h for s in specs for h in s.holes} == {"blob", "crescent", "slot", "star"}
    assert any(s.touching for s in specs) and any(s.near_edge for s in specs) and any(s.lifted for s in specs)
    assert min(s.vertices for s in specs) >= 1000 and max(s.vertices for s in specs) >= 20000
    V1, F1, _ = family_surface(11)
    V2, F2, _ = family_surface(11)
    assert V1.tobytes() == V2.tobytes() and F1.tobytes() == F2.tobytes()


def test_family_sheet_has_tight_gaps_and_ears():
    V, F, spec = family_surface(7)
    assert spec.touching and spec.near_edge
    mesh = validate_mesh(V, F)
    loops = mesh.loops
    d_edge = min(np.min(np.linalg.norm(V[h][:, None, :2] - V[loops[0]][None, :, :2], axis=2)) for h in mesh.holes)
    d_pair = min(np.min(np.linalg.norm(V[a][:, None, :2] - V[b][None, :, :2], axis=2))
                 for i, a in enumerate(mesh.holes) for b in mesh.holes[i + 1:])
    assert d_edge < 2.5 * TIGHT_GAP and d_pair < 2.5 * TIGHT_GAP
    # ears: faces with two edges on one boundary loop (here from the star's notches and corners)
    loop_of = np.full(mesh.n_vertices, -1)
    for j, lp in enumerate(mesh.loops):
        loop_of[lp] = j
    Fi = F  # the input faces
    lo = loop_of[Fi]
    assert np.any((lo[:, 0] >= 0) & (lo[:, 0] == lo[:, 1]) & (lo[:, 1] == lo[:, 2]))


@pytest.mark.parametrize("seed", [0, 1, 7, 11, 16])
def test_family_sample_maps_bijectively(seed):
    V, F, spec = family_surface(seed)
    mesh = validate_mesh(V, F)
    assert mesh.n_holes == len(spec.holes)
    _assert_bijective(mesh, reference_map(mesh))


def test_extend_vertex_values_halves_the_edge():
    V, F = square_with_eared_hole()
    mesh = validate_mesh(V, F)
    vals = np.arange(V.shape[0], dtype=float)
    ext = mesh.extend_vertex_values(vals)
    assert ext.shape == (mesh.n_vertices,)
    assert np.allclose(ext[V.shape[0]:], vals[mesh.parents].mean(axis=1))
    with pytest.raises(ValueError, match="one value per input vertex"):
        mesh.extend_vertex_values(vals[:-1])
