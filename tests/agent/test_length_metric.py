"""Length metric σ_0 / σ_ij / Φ, the grid geodesic solver and the distance table.

Accuracy figures asserted here (defaults: step 0.02, stencil 4, one refinement level, lattice 0.04;
pairs with d̂ > 0.1):
- σ ≡ 0, one round hole, against the exact tangent-and-arc distance: |error| ≤ 1%.
- μ = 30, four holes, against a finer grid (step 0.01, stencil 6): ≤ 1% where both points lie
  ≥ 2/μ from ∂Ξ, ≤ 4% inside the boundary layer.
- The table's C¹ interpolation at off-lattice agent positions, same reference: 99th percentile
  ≤ 1%, max ≤ 2% (the excess sits on cut loci, where d̂ has a kink that a smooth interpolant
  rounds off).
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.agent.geodesic import (DistanceTable, GeodesicGrid, round_hole_distance, segment_metric_lengths,
                            stencil_directions)
from poricov.agent.length_metric import LengthMetric, _phi_of_clearance, _sigma_of_clearance
from poricov.mapper.circles import CircleDomain

ONE_HOLE = CircleDomain(np.array([[0.1, 0.05]]), np.array([0.25]))
FOUR_HOLES = CircleDomain(np.array([[0.45, 0.1], [-0.35, 0.4], [-0.3, -0.45], [0.25, -0.55]]),
                          np.array([0.15, 0.12, 0.14, 0.1]))


def _points_in(metric: LengthMetric, n: int, seed: int, min_clearance: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (20 * n, 2))
    return p[metric.clearance(p) > min_clearance][:n]


def _grid_points(metric: LengthMetric, h: float) -> np.ndarray:
    x = np.arange(-1 + h / 2, 1, h)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    p = np.column_stack([xx.ravel(), yy.ravel()])
    return p[metric.clearance(p) > 0]


# -- σ_0, σ_ij, Φ -----------------------------------------------------------------------------------

def test_sigma0_blows_up_at_every_boundary_and_is_finite_inside():
    met = LengthMetric(FOUR_HOLES, mu=30.0)
    s = np.array([0.3, 0.1, 0.03, 1e-2, 1e-3, 1e-5, 1e-8])
    for c, r in zip(FOUR_HOLES.centers, FOUR_HOLES.radii):
        for a in np.linspace(0, 2 * np.pi, 7, endpoint=False):
            n = np.array([np.cos(a), np.sin(a)])
            p = c[None] + (r + s[:, None]) * n[None]
            p = p[met.clearance(p) > 0]
            v = met.sigma0(p)
            assert np.all(np.isfinite(v)) and np.all(v > 0)
            assert np.all(np.diff(v[-4:]) > 0)           # grows towards the circle
            assert v[-1] > 1e6                           # ≈ 1/(μ s) = 3e6 at s = 1e-8
    outer = np.array([[1 - 1e-7, 0.0], [0.0, -(1 - 1e-7)]])
    assert np.all(met.sigma0(outer) > 1e5)
    # on or beyond ∂Ξ: +inf, not a negative value from the formula
    on = np.array([FOUR_HOLES.centers[0] + [FOUR_HOLES.radii[0], 0], FOUR_HOLES.centers[1], [1.0, 0.0], [1.2, 0.0]])
    assert np.all(np.isinf(met.sigma0(on)))
    # the paper's metric has no outer term: finite next to the unit circle
    paper = LengthMetric(FOUR_HOLES, mu=30.0, outer_term=False)
    assert np.all(np.isfinite(paper.sigma0(outer))) and np.all(paper.sigma0(outer) < 1e-3)
    assert np.all(paper.sigma0(outer) < met.sigma0(outer))


def test_sigma0_is_the_formula_and_its_gradient_matches_finite_differences():
    met = LengthMetric(ONE_HOLE, mu=25.0)
    p = _points_in(met, 40, seed=1, min_clearance=0.01)
    s_hole = np.linalg.norm(p - ONE_HOLE.centers[0], axis=1) - ONE_HOLE.radii[0]
    s_out = 1 - np.linalg.norm(p, axis=1)
    expect = 1 / np.expm1(25 * s_hole) + 1 / np.expm1(25 * s_out)
    np.testing.assert_allclose(met.sigma0(p), expect, rtol=1e-12)
    val, grad = met.sigma0_and_gradient(p)
    eps = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = eps
        fd = (met.sigma0(p + e) - met.sigma0(p - e)) / (2 * eps)
        np.testing.assert_allclose(grad[:, k], fd, rtol=1e-5, atol=1e-8)


def test_barrier_is_the_antiderivative_of_sigma():
    met = LengthMetric(FOUR_HOLES, mu=30.0)
    p = _points_in(met, 60, seed=2, min_clearance=0.002)
    phi, grad = met.barrier_and_gradient(p)
    eps = 1e-7
    for k in range(2):
        e = np.zeros(2)
        e[k] = eps
        fd = (met.barrier(p + e) - met.barrier(p - e)) / (2 * eps)
        np.testing.assert_allclose(grad[:, k], fd, rtol=1e-5, atol=1e-9)
    # dφ/ds = −σ(s) in one dimension, φ(∞) = 0
    s = np.geomspace(1e-4, 0.5, 50)
    h = 1e-4 * s
    dphi = (_phi_of_clearance(s + h, 30.0) - _phi_of_clearance(s - h, 30.0)) / (2 * h)
    np.testing.assert_allclose(dphi, -_sigma_of_clearance(s, 30.0), rtol=1e-6)
    assert _phi_of_clearance(np.array([5.0]), 30.0)[0] < 1e-60
    # single-point fast path agrees with the vector form
    for x in p[:10]:
        ph, gx, gy, sg = met.barrier_and_gradient_at(x)
        assert ph == pytest.approx(met.barrier(x[None])[0], rel=1e-12)
        assert sg == pytest.approx(met.sigma0(x[None])[0], rel=1e-12)
        np.testing.assert_allclose([gx, gy], met.barrier_and_gradient(x[None])[1][0], rtol=1e-12)
        assert met.clearance_at(x) == pytest.approx(met.clearance(x[None])[0], rel=1e-12)


def test_sigma_neighbours():
    met = LengthMetric(ONE_HOLE, mu=30.0)
    p = np.array([0.6, 0.0])
    assert met.sigma_neighbours(p, np.zeros((0, 2)), 0.02) == 0.0
    nb = np.array([[0.7, 0.0], [0.6, -0.2]])
    expect = 1 / np.expm1(30 * (0.1 - 0.04)) + 1 / np.expm1(30 * (0.2 - 0.04))
    assert met.sigma_neighbours(p, nb, 0.02) == pytest.approx(expect, rel=1e-12)
    assert np.isinf(met.sigma_neighbours(p, np.array([[0.63, 0.0]]), 0.02))   # inside 2 r_a
    assert met.sigma_agent(p, nb, 0.02) == pytest.approx(met.sigma0(p[None])[0] + expect, rel=1e-12)
    # the term is local: σ_ij < 0.01 beyond a gap of ln(101)/μ = 0.154 past 2 r_a
    assert met.sigma_neighbours(p, np.array([[0.6 + 0.04 + 0.155, 0.0]]), 0.02) < 0.01
    assert met.sigma_neighbours(p, np.array([[0.6 + 0.04 + 0.150, 0.0]]), 0.02) > 0.01


def test_hard_obstacle_limit_has_no_weight():
    met = LengthMetric(ONE_HOLE, mu=np.inf)
    p = _points_in(met, 20, seed=3)
    assert np.all(met.sigma0(p) == 0) and np.all(met.barrier(p) == 0)


# -- segments, exact references ---------------------------------------------------------------------

def test_segment_length_of_a_normal_segment_is_exact():
    """A radial segment from clearance a to b has metric length (b − a) + φ(a) − φ(b) exactly."""
    met = LengthMetric(ONE_HOLE, mu=30.0, outer_term=False)
    c, r = ONE_HOLE.centers[0], ONE_HOLE.radii[0]
    n = np.array([np.cos(2.0), np.sin(2.0)])
    for a, b in [(1e-5, 0.1), (1e-3, 0.02), (0.05, 0.4), (0.2, 0.21)]:
        length, vis = segment_metric_lengths(met, (c + (r + a) * n)[None], (c + (r + b) * n)[None])
        exact = (b - a) + _phi_of_clearance(np.array([a]), 30.0)[0] - _phi_of_clearance(np.array([b]), 30.0)[0]
        assert vis[0]
        assert length[0] == pytest.approx(exact, rel=2e-4)


def test_segment_visibility():
    met = LengthMetric(ONE_HOLE, mu=30.0)
    a = np.array([[-0.5, 0.05], [-0.5, 0.4], [0.5, 0.5]])
    b = np.array([[0.6, 0.05], [0.6, 0.4], [0.9, 0.9]])   # through the hole / above it / leaves the disk
    _, vis = segment_metric_lengths(met, a, b)
    assert vis.tolist() == [False, True, False]


def test_round_hole_distance_by_hand():
    c, r = np.zeros(2), 0.5
    # visible: straight segment
    assert round_hole_distance(np.array([[-1.0, 0.6]]), np.array([[1.0, 0.6]]), c, r)[0] == pytest.approx(2.0)
    # diametrically opposite at distance R: two tangents + the arc between the tangent points
    R = 1.0
    expect = 2 * np.sqrt(R * R - r * r) + r * (np.pi - 2 * np.arccos(r / R))
    assert round_hole_distance(np.array([[-R, 0.0]]), np.array([[R, 0.0]]), c, r)[0] == pytest.approx(expect)
    # symmetric
    p, q = np.array([[0.7, 0.2]]), np.array([[-0.6, -0.3]])
    assert round_hole_distance(p, q, c, r)[0] == pytest.approx(round_hole_distance(q, p, c, r)[0])


def test_stencil_directions():
    d = stencil_directions(4)
    assert len(d) == 24                                   # 48 directions, one per ± pair
    ang = np.sort(np.mod(np.arctan2(d[:, 1], d[:, 0]), np.pi))
    gaps = np.diff(np.concatenate([ang, [ang[0] + np.pi]]))
    assert np.degrees(gaps.max()) == pytest.approx(np.degrees(np.arctan(1 / 4)), abs=1e-9)   # 14.04°: ≤ 0.75%


# -- grid solver --------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def hard_one_hole():
    met = LengthMetric(ONE_HOLE, mu=np.inf)
    return met, GeodesicGrid(met)


def test_sigma_zero_distances_match_the_exact_ones_around_a_round_hole(hard_one_hole):
    met, grid = hard_one_hole
    src = _points_in(met, 16, seed=4)
    tgt = _points_in(met, 1500, seed=5)
    d = grid.distances(src, tgt)
    exact = np.array([round_hole_distance(np.repeat(s[None], len(tgt), 0), tgt, ONE_HOLE.centers[0], ONE_HOLE.radii[0])
                      for s in src])
    far = exact > 0.05
    rel = (d - exact)[far] / exact[far]
    assert np.max(np.abs(rel)) <= 0.01
    assert np.mean(np.abs(rel)) <= 0.004
    # the pairs whose shortest path wraps around the hole are covered too
    eu = np.linalg.norm(src[:, None] - tgt[None], axis=2)
    assert np.sum(exact > eu + 1e-3) > 500


def test_grid_distances_are_symmetric():
    met30 = LengthMetric(FOUR_HOLES, mu=30.0)
    grid = GeodesicGrid(met30)
    a = _points_in(met30, 12, seed=6, min_clearance=0.02)
    b = _points_in(met30, 12, seed=7, min_clearance=0.02)
    dab = grid.distances(a, b)
    dba = grid.distances(b, a)
    np.testing.assert_allclose(dab, dba.T, rtol=0.01)


def test_mu_sensitivity():
    """Distances fall monotonically as μ grows (σ(s; μ) decreases pointwise) towards the hard-obstacle
    distances. Measured on these pairs (default grid), d̂/d̂_∞ − 1: μ = 10 median 32% (max 46%),
    μ = 20: 6% (15%), μ = 30: 2.4% (10%), μ = 40: 1.3% (7%); μ = 20 → 40 moves d̂ by ≤ 8%."""
    pts_a = np.array([[-0.8, 0.0], [0.0, 0.8], [0.7, -0.2], [-0.1, -0.1]])
    pts_b = np.array([[0.8, 0.3], [0.0, -0.85], [-0.6, 0.6], [0.62, -0.72]])
    mus = [10.0, 20.0, 30.0, 40.0, np.inf]
    d = {mu: GeodesicGrid(LengthMetric(FOUR_HOLES, mu=mu), step=0.03, refine_levels=0).distances(pts_a, pts_b)
         for mu in mus}
    for lo, hi in zip(mus, mus[1:]):
        assert np.all(d[hi] <= d[lo] + 1e-12)
    excess = {mu: np.median(d[mu] / d[np.inf] - 1) for mu in mus[:-1]}
    assert excess[10.0] > 0.2 and excess[30.0] < 0.05 and excess[40.0] < excess[30.0] < excess[20.0]
    assert 0.02 < np.max(d[20.0] / d[40.0] - 1) < 0.15


# -- against a fine reference (μ = 30) ------------------------------------------------------------------

@pytest.fixture(scope="module")
def reference_four_holes():
    met = LengthMetric(FOUR_HOLES, mu=30.0)
    return met, GeodesicGrid(met, step=0.01, stencil_radius=6, layer_stencil_radius=6, refine_levels=1)


def test_grid_against_fine_reference(reference_four_holes):
    met, ref = reference_four_holes
    grid = GeodesicGrid(met)
    lattice = np.round(_points_in(met, 400, seed=8) / 0.04) * 0.04
    src = lattice[met.clearance(lattice) > 0.005][:8]
    tgt = _grid_points(met, 0.03)
    d = grid.distances(src, tgt)
    r = ref.distances(src, tgt)
    far = r > 0.1
    rel = (d - r) / r
    out = (met.clearance(src)[:, None] >= 2 / met.mu) & (met.clearance(tgt)[None] >= 2 / met.mu)
    assert np.max(np.abs(rel[far & out])) <= 0.01
    assert np.max(np.abs(rel[far])) <= 0.04
    assert np.mean(np.abs(rel[far])) <= 0.003


def test_table_interpolation_against_fine_reference(reference_four_holes):
    met, ref = reference_four_holes
    box = (-0.55, -0.15, 0.2, 0.6)                       # around the hole at (−0.35, 0.4)
    quad = _grid_points(met, 0.04)
    table = DistanceTable.build(met, quad, box=box)
    rng = np.random.default_rng(9)
    p = rng.uniform([box[0], box[2]], [box[1], box[3]], (60, 2))
    p = p[met.clearance(p) >= 2 / met.mu][:12]
    d = np.array([table.distances(x) for x in p])
    r = ref.distances(p, quad)
    far = (r > 0.1) & (met.clearance(quad)[None] >= 2 / met.mu)
    rel = np.abs(d - r)[far] / r[far]
    assert np.percentile(rel, 99) <= 0.01
    assert rel.max() <= 0.02
    with pytest.raises(ValueError):
        table.distances(np.array([0.5, -0.2]))          # outside the box


def test_table_is_symmetric_and_exact_on_lattice_nodes():
    met = LengthMetric(ONE_HOLE, mu=30.0)
    quad = _grid_points(met, 0.05)
    grid = GeodesicGrid(met, step=0.03)
    table = DistanceTable.build(met, quad, grid=grid, lattice_step=0.06)
    # at a valid lattice node the interpolant returns the stored grid distances
    node = np.array([0.48, -0.36])
    np.testing.assert_allclose(table.distances(node), grid.distances(node[None], quad)[0], rtol=2e-6)
    # d(q_a, q_b) ≈ d(q_b, q_a) through two interpolations
    idx = np.flatnonzero(met.clearance(quad) > 2 / met.mu)[::37][:20]
    m = np.array([table.distances(quad[i])[idx] for i in idx])
    far = m > 0.15
    assert np.max(np.abs(m - m.T)[far] / m[far]) <= 0.02


@pytest.fixture(scope="module")
def small_table() -> DistanceTable:
    met = LengthMetric(ONE_HOLE, mu=30.0)
    return DistanceTable.build(met, _grid_points(met, 0.1), grid_step=0.04, lattice_step=0.08)


@settings(max_examples=25, deadline=None)
@given(fx=st.floats(0.0, 1.0), fy=st.floats(0.0, 1.0))
def test_table_interpolant_is_c1(small_table, fx, fy):
    """Value and gradient are continuous across lattice cell edges (Catmull-Rom is C¹), and the
    gradient is the derivative of the value."""
    table = small_table
    h = table.lattice_step
    base = np.array([0.44, -0.36]) + h * np.array([fx, fy])
    for edge in (np.array([np.ceil(base[0] / h) * h, base[1]]), np.array([base[0], np.ceil(base[1] / h) * h])):
        d0, g0 = table.distances_and_gradients(edge - 1e-9)
        d1, g1 = table.distances_and_gradients(edge + 1e-9)
        np.testing.assert_allclose(d0, d1, atol=1e-7)
        np.testing.assert_allclose(g0, g1, atol=1e-5)
    d, g = table.distances_and_gradients(base)
    eps = 1e-6
    for k in range(2):
        e = np.zeros(2)
        e[k] = eps
        fd = (table.distances(base + e) - table.distances(base - e)) / (2 * eps)
        np.testing.assert_allclose(g[:, k], fd, atol=1e-5)



def test_table_reads_any_selection_of_columns_as_the_full_read(small_table):
    """A slice of columns, a run of consecutive ones, scattered, repeated or unordered columns
    all give the entries of the full read (to the rounding of the matrix product)."""
    p = np.array([0.47, -0.33])
    d_all, g_all = small_table.interpolate(p)
    n = small_table.n_quad
    for cols in (np.arange(10, 60), np.arange(n), np.array([4]), np.arange(0, n, 3), np.array([3, 3, 5]),
                 np.array([7, 2, 5]), np.array([5, 6, 6, 7]), np.array([], dtype=np.int64)):
        d, g = small_table.interpolate(p, cols)
        np.testing.assert_allclose(d, d_all[cols], rtol=1e-13, atol=1e-13)
        np.testing.assert_allclose(g, g_all[cols], rtol=1e-13, atol=1e-12)
    d, g = small_table.interpolate(p, slice(10, 60))
    np.testing.assert_allclose(d, d_all[10:60], rtol=1e-13, atol=1e-13)
    np.testing.assert_allclose(g, g_all[10:60], rtol=1e-13, atol=1e-12)


def test_the_refinement_levels_stencil_is_its_own_parameter():
    """layer_stencil_radius None is the level-0 stencil (the default, the same graph bit for bit);
    a smaller one drops only edges of the refinement level."""
    met = LengthMetric(FOUR_HOLES, mu=30.0)
    default = GeodesicGrid(met, step=0.04)
    same = GeodesicGrid(met, step=0.04, layer_stencil_radius=default.stencil_radius)
    lean = GeodesicGrid(met, step=0.04, layer_stencil_radius=3)
    assert default.layer_stencil_radius == default.stencil_radius
    for a, b in zip(default._edges, same._edges):
        assert np.array_equal(a, b)
    assert lean.n_nodes == default.n_nodes and lean._edges[0].size < default._edges[0].size
