"""The built-in poriferous surface: determinism, size, topology, hole shapes, triangle quality."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import cdist, pdist

import poricov.mapper.surface as surface
from poricov.mapper.surface import (CCurve, RadialCurve, generate_surface, is_star_shaped, surface_height,
                            surface_holes, surface_outline, write_surface)
from tests.meshtools import corner_angles_deg as corner_angles


def topology(F: np.ndarray, n: int) -> dict:
    """Counts worked out from the faces alone (independent of the code under test)."""
    e = np.sort(F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    edges, per_edge = np.unique(e, axis=0, return_counts=True)
    directed = F[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    bnd = edges[per_edge == 1]
    bverts = np.unique(bnd)
    bdeg = np.bincount(bnd.ravel(), minlength=n)[bverts]
    g = coo_matrix((np.ones(len(bnd)), (bnd[:, 0], bnd[:, 1])), shape=(n, n))
    _, lab = connected_components(g, directed=False)
    loops = len(np.unique(lab[bverts]))
    allg = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    components, _ = connected_components(allg, directed=False)
    return dict(
        max_faces_per_edge=int(per_edge.max()),
        directed_unique=len(np.unique(directed, axis=0)) == len(directed),
        euler=n - len(edges) + len(F),
        loops=loops,
        boundary_degree_two=bool(np.all(bdeg == 2)),
        components=components,
        unreferenced=int(n - len(np.unique(F))),
    )


def signed_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    p = V[F][:, :, :2]
    a, b = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    return 0.5 * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])


@pytest.fixture(scope="module")
def default_surface():
    return generate_surface()


# --- determinism and size -----------------------------------------------------------------


def test_same_arguments_give_identical_arrays():
    v1, f1 = generate_surface(holes=4, vertices=3000, seed=7)
    v2, f2 = generate_surface(holes=4, vertices=3000, seed=7)
    assert v1.dtype == np.float64 and f1.dtype == np.int64
    assert v1.shape[1] == 3 and f1.shape[1] == 3
    assert v1.tobytes() == v2.tobytes() and f1.tobytes() == f2.tobytes()


def test_seed_changes_the_holes_slightly():
    a, b = surface_holes(4, seed=0), surface_holes(4, seed=1)
    shift = [np.linalg.norm(x.mean(axis=0) - y.mean(axis=0)) for x, y in zip(a, b)]
    assert max(shift) > 1e-3  # different …
    assert max(shift) < 0.2  # … but only slightly
    assert not np.array_equal(generate_surface(seed=0)[0], generate_surface(seed=1)[0])


@pytest.mark.parametrize("vertices", [2000, 20000])
def test_vertex_count_within_ten_percent(vertices):
    v, _ = generate_surface(vertices=vertices)
    assert abs(v.shape[0] - vertices) <= 0.10 * vertices


def test_default_is_about_the_papers_size(default_surface):
    v, _ = default_surface
    assert abs(v.shape[0] - 1844) <= 0.10 * 1844


# --- topology -----------------------------------------------------------------------------


@pytest.mark.parametrize("holes", [1, 3, 4, 5])
def test_topology_is_a_disk_with_holes(holes):
    v, f = generate_surface(holes=holes)
    t = topology(f, v.shape[0])
    assert t["max_faces_per_edge"] <= 2
    assert t["directed_unique"]  # consistently oriented
    assert t["euler"] == 1 - holes
    assert t["loops"] == holes + 1
    assert t["boundary_degree_two"]  # no pinched boundary vertex
    assert t["components"] == 1
    assert t["unreferenced"] == 0
    area = signed_areas(v, f)
    assert np.all(area > 1e-6 * np.mean(area))  # ccw from +z and none degenerate
    assert len(surface_holes(holes)) == holes


def test_faces_are_ccw_and_nondegenerate_in_3d(default_surface):
    v, f = default_surface
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    assert np.all(n[:, 2] > 0)  # a height field: every normal has an upward component
    assert np.linalg.norm(n, axis=1).min() > 1e-3 * np.linalg.norm(n, axis=1).mean()


# --- geometry -----------------------------------------------------------------------------


def test_surface_is_a_curved_height_field(default_surface):
    v, _ = default_surface
    np.testing.assert_array_equal(v[:, 2], surface_height(v[:, 0], v[:, 1]))
    assert np.ptp(v[:, 2]) > 0.2
    # moderate slope: finite differences of h stay below 1 everywhere on the sheet
    e = 1e-6
    gx = (surface_height(v[:, 0] + e, v[:, 1]) - surface_height(v[:, 0] - e, v[:, 1])) / (2 * e)
    gy = (surface_height(v[:, 0], v[:, 1] + e) - surface_height(v[:, 0], v[:, 1] - e)) / (2 * e)
    assert np.hypot(gx, gy).max() < 0.8


def test_outer_boundary_is_irregular_not_round_nor_square():
    outer = surface_outline()
    r = np.hypot(outer[:, 0], outer[:, 1])
    assert r.max() / r.min() > 1.1  # not a circle
    # smooth: turning angle between consecutive edges of 512 samples stays small (a square
    # would turn by 90° at its corners)
    e = np.roll(outer, -1, axis=0) - outer
    turn = np.abs(np.angle((e[1:, 0] + 1j * e[1:, 1]) / (e[:-1, 0] + 1j * e[:-1, 1])))
    assert np.degrees(turn).max() < 5.0


def test_boundary_vertices_lie_on_the_outline_and_holes(default_surface):
    v, f = default_surface
    e = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    edges, count = np.unique(e, axis=0, return_counts=True)
    b = np.unique(edges[count == 1])
    curves = np.vstack([surface_outline(samples=20000)] + surface_holes(samples=20000))
    d = cdist(v[b, :2], curves).min(axis=1)
    assert d.max() < 1e-3  # dense polygons approximate the curves to ~1e-4
    interior = np.setdiff1d(np.arange(v.shape[0]), b)
    h = np.median(np.linalg.norm(v[edges[:, 0], :2] - v[edges[:, 1], :2], axis=1))
    assert cdist(v[interior, :2], curves).min() > 0.25 * h  # no vertex crowds a boundary


@pytest.mark.parametrize("holes", [3, 4, 5])
def test_hole_sizes_are_clearly_different(holes):
    diameters = np.sort([pdist(h).max() for h in surface_holes(holes)])[::-1]
    assert np.all(diameters[1:] / diameters[:-1] < 0.9)


@pytest.mark.parametrize("holes", [1, 3, 4, 5])
def test_holes_are_well_separated(holes):
    hs = surface_holes(holes, samples=1024)
    outer = surface_outline(holes, samples=4096)
    largest = max(pdist(h).max() for h in hs) / 2  # ≤ the largest circumradius
    gaps = [cdist(h, outer).min() for h in hs]
    gaps += [cdist(a, b).min() for i, a in enumerate(hs) for b in hs[i + 1:]]
    assert min(gaps) >= 1.5 * largest


@pytest.mark.parametrize("holes,seed", [(3, 0), (4, 0), (4, 1), (5, 0), (6, 2)])
def test_exactly_one_hole_is_not_star_shaped(holes, seed):
    star = [is_star_shaped(h) for h in surface_holes(holes, seed)]
    assert star.count(False) == 1


@pytest.mark.parametrize("holes", [1, 2])
def test_few_holes_are_all_star_shaped(holes):
    assert all(is_star_shaped(h) for h in surface_holes(holes))


def test_min_angle_of_default_surface(default_surface):
    v, f = default_surface
    assert corner_angles(v, f).min() > 20.0
    flat = np.column_stack([v[:, :2], np.zeros(len(v))])
    assert corner_angles(flat, f).min() > 25.0


@pytest.mark.parametrize("holes,vertices,seed", [(1, 1000, 3), (5, 20000, 1)])
def test_min_angle_elsewhere(holes, vertices, seed):
    v, f = generate_surface(holes, vertices, seed)
    assert corner_angles(v, f).min() > 20.0


# --- is_star_shaped -----------------------------------------------------------------------


def test_star_shaped_square_and_c():
    square = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], float)
    assert is_star_shaped(square)
    assert is_star_shaped(square[::-1])  # orientation does not matter
    # a C: the notch's edges y = 1 (inner side below) and y = 2 (inner side above) conflict
    c = np.array([[0, 0], [3, 0], [3, 1], [1, 1], [1, 2], [3, 2], [3, 3], [0, 3]], float)
    assert not is_star_shaped(c)
    assert not is_star_shaped(c[::-1])


def test_star_shaped_is_not_a_convexity_test():
    t = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    star = np.column_stack([np.cos(t), np.sin(t)]) * np.where(np.arange(10) % 2, 0.4, 1.0)[:, None]
    assert is_star_shaped(star)  # non-convex, yet the centre sees every edge
    ell = np.array([[0, 0], [3, 0], [3, 1], [1, 1], [1, 3], [0, 3]], float)
    assert is_star_shaped(ell)


def test_c_curve_kernel_empties_as_the_c_closes():
    # a kernel point x needs x·u(θ) ≥ ρ − w along the inner arc, θ ∈ [−span, span]: possible
    # for a short arc, impossible once the arc exceeds a half turn
    open_c = CCurve((0.0, 0.0), 1.0, 0.3, np.deg2rad(30.0))(np.arange(400) / 400)
    closed_c = CCurve((0.0, 0.0), 1.0, 0.3, np.deg2rad(110.0))(np.arange(400) / 400)
    assert is_star_shaped(open_c)
    assert not is_star_shaped(closed_c)


def test_curves_are_ccw_closed_and_arc_length_for_c():
    c = CCurve((0.2, -0.1), 0.5, 0.1, np.deg2rad(130.0), axis=0.4)
    p = c(np.arange(2000) / 2000)
    assert surface._polygon_area(p) > 0
    steps = np.linalg.norm(np.diff(np.vstack([p, p[:1]]), axis=0), axis=1)
    assert steps.max() / steps.min() < 1.01  # equal steps in t are equal steps in length
    r = RadialCurve((0.0, 0.0), 2.0, ((3, 0.1, 0.0),))
    np.testing.assert_allclose(r(np.array([0.0]))[0], [2.2, 0.0])


# --- the stitched triangulation equals one global Delaunay --------------------------------


def test_stitched_lattice_triangulation_equals_global_delaunay(monkeypatch):
    v1, f1 = generate_surface(holes=4, vertices=6000, seed=2)
    monkeypatch.setattr(surface, "_all_empty", lambda *a: False)  # force the global Delaunay
    v2, f2 = generate_surface(holes=4, vertices=6000, seed=2)
    np.testing.assert_array_equal(v1, v2)
    key = lambda f: np.unique(np.sort(f, axis=1), axis=0)  # noqa: E731
    np.testing.assert_array_equal(key(f1), key(f2))


# --- arguments and output -----------------------------------------------------------------


@pytest.mark.parametrize("kwargs", [dict(holes=0), dict(holes=2.5), dict(vertices=0),
                                    dict(holes=12, vertices=1000)])
def test_bad_arguments_raise_value_error(kwargs):
    with pytest.raises(ValueError):
        generate_surface(**kwargs)


def test_write_surface_round_trip(tmp_path):
    v, f = generate_surface(holes=3, vertices=1200)
    for name, expect in (("s.ply", "s.ply"), ("s.obj", "s.obj"), ("plain", "plain.ply")):
        path = write_surface(tmp_path / name, holes=3, vertices=1200)
        assert path == tmp_path / expect and path.exists()
        m = trimesh.load(path, process=False)
        np.testing.assert_allclose(m.vertices, v, atol=1e-6)
        np.testing.assert_array_equal(m.faces, f)
