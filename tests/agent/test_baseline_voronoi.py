"""Euclidean-Voronoi Lloyd baseline (Fig. 9): hand cases, exact projection, and its failures."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.baseline_voronoi import (
    EuclideanVoronoiBaseline,
    closest_points_on_mesh,
    run_voronoi_baseline,
    sample_surface_points,
)
from tests.agent.grids import grid
from tests.meshtools import boundary_loops

# --------------------------------------------------------------------------------------------
# Synthetic surfaces


def holed_bump(n: int = 24, holes=((10, 10, 4),), bump: float = 0.6, width: float = 0.5):
    """[-1, 1]² grid of n × n cells with square holes (i0, j0, size in cells), lifted onto
    z = bump · exp(−(x² + y²)/width). Returns V, F and the hole loops (outer loop left out)."""
    removed = np.zeros((n, n), bool)
    for i0, j0, s in holes:
        removed[i0:i0 + s, j0:j0 + s] = True
    P, F = grid(n, n, 2.0, 2.0, removed)
    P = P - 1.0
    V = np.column_stack([P, bump * np.exp(-(P[:, 0] ** 2 + P[:, 1] ** 2) / width)])
    loops = boundary_loops(F)
    outer = int(np.argmax([np.ptp(P[l], axis=0).sum() for l in loops]))
    return V, F, [l for k, l in enumerate(loops) if k != outer]


def u_fold(gap: float = 0.3, height: float = 2.0, nu: int = 60, nv: int = 10):
    """A strip bent into a U in the xz-plane: arms x = ∓gap/2 of the given height joined by a
    half circle below z = 0; y ∈ [0, 1]. No holes."""
    rad = gap / 2
    P, F = grid(nu, nv, 2 * height + np.pi * rad, 1.0)
    u, y = P[:, 0], P[:, 1]
    x, z = np.empty_like(u), np.empty_like(u)
    left, right = u <= height, u >= height + np.pi * rad
    mid = ~left & ~right
    x[left], z[left] = -rad, height - u[left]
    ang = np.pi + (u[mid] - height) / rad
    x[mid], z[mid] = rad * np.cos(ang), rad * np.sin(ang)
    x[right], z[right] = rad, u[right] - height - np.pi * rad
    return np.column_stack([x, y, z]), F


def uniform(p: np.ndarray) -> np.ndarray:
    return np.ones(p.shape[0])


FIVE_HOLES = ((5, 5, 4), (5, 20, 5), (19, 6, 4), (20, 20, 4), (13, 13, 3))

# --------------------------------------------------------------------------------------------
# Closest points


def _closest_reference(p, a, b, c):
    """Independent reference: projection onto the plane if inside, else the best of the 3 edges."""
    n = np.cross(b - a, c - a)
    n = n / np.linalg.norm(n)
    x = p - np.dot(p - a, n) * n
    m = np.column_stack([b - a, c - a])
    st, *_ = np.linalg.lstsq(m, x - a, rcond=None)
    if st[0] >= 0 and st[1] >= 0 and st.sum() <= 1:
        return x
    best = None
    for s0, s1 in ((a, b), (b, c), (c, a)):
        t = np.clip(np.dot(p - s0, s1 - s0) / np.dot(s1 - s0, s1 - s0), 0, 1)
        q = s0 + t * (s1 - s0)
        if best is None or np.linalg.norm(p - q) < np.linalg.norm(p - best):
            best = q
    return best


def test_closest_point_on_a_triangle_matches_an_independent_reference_in_every_region():
    rng = np.random.default_rng(0)
    for _ in range(300):
        tri = rng.normal(size=(3, 3))
        p = rng.normal(size=3) * 2
        got, dist, face = closest_points_on_mesh(tri, np.array([[0, 1, 2]]), p[None])
        want = _closest_reference(p, *tri)
        np.testing.assert_allclose(got[0], want, atol=1e-10)
        assert abs(dist[0] - np.linalg.norm(p - want)) < 1e-10 and face[0] == 0


def test_closest_point_on_a_flat_mesh_by_hand():
    P, F = grid(4, 4, 2.0, 2.0)
    V = np.column_stack([P - 1.0, np.zeros(len(P))])
    q = np.array([[0.3, -0.2, 0.7], [2.0, 0.5, 0.0], [1.5, 1.5, 1.0]])
    got, dist, _ = closest_points_on_mesh(V, F, q, chunk=10)  # tiny chunks exercise the loop
    np.testing.assert_allclose(got, [[0.3, -0.2, 0.0], [1.0, 0.5, 0.0], [1.0, 1.0, 0.0]], atol=1e-14)
    np.testing.assert_allclose(dist, [0.7, 1.0, np.sqrt(0.5 + 1.0)], atol=1e-14)


# --------------------------------------------------------------------------------------------
# Lloyd: hand cases


def test_one_generator_on_a_flat_square_goes_to_its_centre_with_cost_8_3():
    P, F = grid(20, 20, 2.0, 2.0)
    V = np.column_stack([P - 1.0, np.zeros(len(P))])
    r = run_voronoi_baseline(V, F, [], uniform, np.array([[0.3, 0.2, 0.5]]))
    np.testing.assert_allclose(r.generators, [[0.0, 0.0, 0.0]], atol=1e-12)
    assert r.converged and abs(r.cost - 8.0 / 3.0) < 1e-12  # ∫_{[-1,1]²} (x² + y²) dA
    assert r.history[0].generators[0, 2] == 0.0  # the start was projected onto S


def test_two_generators_on_a_flat_square_split_it_in_halves_with_cost_5_3():
    P, F = grid(20, 20, 2.0, 2.0)
    V = np.column_stack([P - 1.0, np.zeros(len(P))])
    r = run_voronoi_baseline(V, F, [], uniform, np.array([[-0.3, 0.1, 0.0], [0.4, -0.2, 0.0]]))
    np.testing.assert_allclose(r.generators, [[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]], atol=1e-12)
    assert abs(r.cost - 5.0 / 3.0) < 1e-12  # 2 ∫_0^1 ∫_{-1}^1 ((x − ½)² + y²)
    assert r.disconnected_cells == () and r.centroids_off_surface == () and r.centroids_in_hole == ()


def test_density_weights_the_centroid():
    P, F = grid(20, 20, 2.0, 2.0)
    V = np.column_stack([P - 1.0, np.zeros(len(P))])
    b = EuclideanVoronoiBaseline(V, F, [], lambda p: 1.0 + p[:, 0])  # mass leans to +x
    c = b.centroids(np.zeros(F.shape[0], dtype=int), np.zeros((1, 3)))
    # x̄ = ∫ x (1 + x) / ∫ (1 + x) = (2 · 2/3) / 4 = 1/3
    np.testing.assert_allclose(c, [[1.0 / 3.0, 0.0, 0.0]], atol=1e-12)
    assert abs(b.cell_masses(np.zeros(F.shape[0], dtype=int), 1)[0] - 4.0) < 1e-12


# --------------------------------------------------------------------------------------------
# Lloyd on a bumpy surface with holes: what the paper's Fig. 9 shows


def test_single_cell_contains_the_central_hole_and_its_centroid_falls_in_it():
    V, F, holes = holed_bump(24, holes=((10, 10, 4),))
    r = run_voronoi_baseline(V, F, holes, uniform, np.array([[0.5, 0.5, 0.0]]))
    assert r.cells_with_hole == (0,) and r.hole_cell == (0,)
    assert r.centroids_in_hole == (0,) and r.centroids_off_surface == (0,)
    # by symmetry the centroid is on the z axis, over the hole; Lloyd parks the agent on its rim
    np.testing.assert_allclose(r.centroids[0, :2], 0.0, atol=1e-12)
    assert _distance_to_polyline(r.generators[0], V[holes[0]]) < 1e-12
    assert abs(max(abs(r.generators[0, 0]), abs(r.generators[0, 1])) - 1.0 / 6.0) < 1e-12


def test_lloyd_cost_never_increases_and_failures_show_up():
    V, F, holes = holed_bump(30, holes=FIVE_HOLES)
    base = EuclideanVoronoiBaseline(V, F, holes, lambda p: 1.0 + p[:, 0] ** 2)
    seen_hole_cell = seen_in_hole = seen_disconnected = False
    for n in (2, 3, 4, 6):
        for seed in range(3):
            r = base.run(sample_surface_points(V, F, n, seed))
            costs = np.array([h.cost for h in r.history])
            assert r.converged and r.iterations == len(r.history) - 1
            assert np.all(np.diff(costs) <= 1e-12 * costs[0]), costs
            assert costs[-1] < costs[0]
            assert r.cost == costs[-1]
            seen_hole_cell |= bool(r.cells_with_hole)
            seen_in_hole |= bool(r.centroids_in_hole)
            seen_disconnected |= bool(r.disconnected_cells)
            # every flagged centroid in a hole ends with its generator on that hole's rim
            for i in r.centroids_in_hole:
                d = min(_distance_to_polyline(r.generators[i], V[h]) for h in holes)
                assert d < 1e-9
    assert seen_hole_cell and seen_in_hole and seen_disconnected


def _distance_to_polyline(p, loop):
    a, b = loop, np.roll(loop, -1, axis=0)
    t = np.clip(np.einsum("ek,ek->e", p - a, b - a) / np.einsum("ek,ek->e", b - a, b - a), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * (b - a) - p, axis=1)))


def test_euclidean_cells_are_disconnected_across_a_fold():
    # the top of the left arm is closer in R³ to the top of the right arm than the bottom is
    V, F = u_fold(gap=0.3, height=2.0)
    base = EuclideanVoronoiBaseline(V, F, [], np.ones(len(V)))
    g = np.array([[-0.15, 0.5, 1.8], [0.0, 0.5, -0.15]])
    labels = base.assign(g)
    assert base.disconnected_cells(labels) == (0,)
    r = base.run(g)
    assert r.disconnected_cells == (0,)
    assert 0 in r.centroids_off_surface  # its centroid hangs in the gap between the arms
    # a genuinely connected labelling is not flagged
    assert base.disconnected_cells(np.zeros(F.shape[0], dtype=int)) == ()


def test_hole_rule_is_all_rim_faces_in_one_cell():
    V, F, holes = holed_bump(24, holes=((10, 10, 4),))
    base = EuclideanVoronoiBaseline(V, F, holes, uniform)
    all_one = np.zeros(F.shape[0], dtype=int)
    assert base.hole_cells(all_one) == (0,)
    # a split through the hole (by x of the face centroid) leaves it in no single cell
    cx = V[F].mean(axis=1)[:, 0]
    assert base.hole_cells((cx > 0).astype(int)) == (-1,)
    # a split far from the hole keeps it whole in one cell
    assert base.hole_cells((cx > 0.7).astype(int)) == (0,)


def test_main_cost_callable_is_evaluated_on_every_assignment():
    V, F, holes = holed_bump(16, holes=((6, 6, 3),))
    calls = []

    def main_cost(labels, generators):
        calls.append((labels.copy(), generators.copy()))
        return float(np.bincount(labels, minlength=generators.shape[0]).max())

    r = run_voronoi_baseline(V, F, holes, uniform, sample_surface_points(V, F, 3, 1), main_cost=main_cost)
    assert len(calls) == len(r.history)
    for (labels, gens), h in zip(calls, r.history):
        assert labels.shape == (F.shape[0],) and np.array_equal(gens, h.generators)
        assert h.main_cost == float(np.bincount(labels, minlength=3).max())
    assert r.main_cost == r.history[-1].main_cost
    assert run_voronoi_baseline(V, F, holes, uniform, sample_surface_points(V, F, 3, 1)).main_cost is None


def test_from_surface_mesh_uses_its_holes():
    from poricov.mapper.mesh import SurfaceMesh

    V, F, holes = holed_bump(16, holes=((6, 6, 3),))
    outer = [l for l in boundary_loops(F) if not any(np.array_equal(l, h) for h in holes)][0]
    mesh = SurfaceMesh(vertices=V, faces=F, loops=(outer, *holes))
    base = EuclideanVoronoiBaseline.from_mesh(mesh, uniform)
    assert base.hole_cells(np.zeros(F.shape[0], dtype=int)) == (0,)


def test_max_iter_zero_records_only_the_start_and_bad_inputs_raise():
    V, F, holes = holed_bump(16, holes=((6, 6, 3),))
    r = run_voronoi_baseline(V, F, holes, uniform, sample_surface_points(V, F, 3, 0), max_iter=0)
    assert r.iterations == 0 and len(r.history) == 1 and not r.converged
    with pytest.raises(ValueError, match="not a boundary edge"):
        EuclideanVoronoiBaseline(V, F, [np.array([0, 1, 2, 50])], uniform)
    with pytest.raises(ValueError, match="max_iter"):
        run_voronoi_baseline(V, F, holes, uniform, np.zeros((1, 3)), max_iter=-1)


def test_sample_surface_points_lie_on_the_surface_and_are_reproducible():
    V, F, _ = holed_bump(16, holes=((6, 6, 3),))
    p = sample_surface_points(V, F, 50, seed=4)
    assert np.array_equal(p, sample_surface_points(V, F, 50, seed=4))
    _, d, _ = closest_points_on_mesh(V, F, p)
    assert d.max() < 1e-12
