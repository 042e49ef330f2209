"""Coverage cost Ĵ_i, its gradient and the Riemannian centroid (agent/cost.py)."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.cost import CostModel, centroid
from poricov.agent.geodesic import DistanceTable
from poricov.agent.length_metric import LengthMetric
from poricov.mapper.circles import CircleDomain

TWO_HOLES = CircleDomain(np.array([[0.35, 0.2], [-0.3, -0.3]]), np.array([0.15, 0.12]))


def paper_density(points: np.ndarray) -> np.ndarray:
    """ρ(θ, r) = exp(sin²θ + cosθ) + 0.01 r (paper §5), in the polar coordinates of Ξ."""
    th = np.arctan2(points[:, 1], points[:, 0])
    return np.exp(np.sin(th) ** 2 + np.cos(th)) + 0.01 * np.hypot(points[:, 0], points[:, 1])


def cell_quadrature(metric: LengthMetric, h: float, density=paper_density) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(-1 + h / 2, 1, h)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    p = np.column_stack([xx.ravel(), yy.ravel()])
    p = p[metric.clearance(p) > 0]
    return p, density(p) * h * h


def angular_sectors(points: np.ndarray, n: int, phase: float = 0.3) -> np.ndarray:
    """(Q,) labels of n equal angular sectors about the origin (a stand-in for agent/partition.py)."""
    th = np.mod(np.arctan2(points[:, 1], points[:, 0]) - phase, 2 * np.pi)
    return np.minimum((th / (2 * np.pi) * n).astype(int), n - 1)


@pytest.fixture(scope="module")
def model() -> CostModel:
    met = LengthMetric(TWO_HOLES, mu=30.0)
    q, w = cell_quadrature(met, 0.03)
    table = DistanceTable.build(met, q, grid_step=0.03, lattice_step=0.06)
    return CostModel(table, w)


def _probe_points(metric: LengthMetric, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    p = rng.uniform(-1, 1, (50 * n, 2))
    c = metric.clearance(p)
    interior = p[c > 0.02][: n - 4]
    layer = p[(c > 0.002) & (c < 0.01)][:4]              # inside the barrier layer too
    return np.vstack([interior, layer])


def test_gradient_matches_central_differences(model):
    met = model.table.metric
    labels = angular_sectors(model.table.quad_points, 6)
    eps = 1e-6
    checked = 0
    for p in _probe_points(met, 14, seed=1):
        for member in [labels == k for k in range(6)] + [np.ones(model.table.n_quad, bool)]:
            J, g = model.agent_cost_gradient(p, member)
            assert J == pytest.approx(model.agent_cost(p, member), rel=1e-12)
            fd = np.array([(model.agent_cost(p + e, member) - model.agent_cost(p - e, member)) / (2 * eps)
                           for e in np.eye(2) * eps])
            assert np.linalg.norm(g - fd) <= 1e-5 * np.linalg.norm(g) + 1e-8
            checked += 1
    assert checked == 14 * 7


def test_cost_is_the_weighted_sum_of_squared_distances(model):
    p = np.array([0.1, 0.6])
    labels = angular_sectors(model.table.quad_points, 5)
    member = labels == 1
    d, grad_d = model.table.distances_and_gradients(p)
    J, g = model.agent_cost_gradient(p, member)
    assert J == pytest.approx(np.sum(model.weights[member] * d[member] ** 2), rel=1e-12)
    np.testing.assert_allclose(g, 2 * (model.weights[member] * d[member]) @ grad_d[member], rtol=1e-10)
    # mask and index array are the same sector
    assert model.agent_cost(p, np.flatnonzero(member)) == pytest.approx(J, rel=1e-14)
    assert model.agent_cost_gradient(p, np.zeros(model.table.n_quad, bool)) == (0.0, pytest.approx(np.zeros(2)))


def test_total_cost_adds_the_agents(model):
    met = model.table.metric
    labels = angular_sectors(model.table.quad_points, 4)
    pos = np.array([[0.5, 0.55], [-0.55, 0.4], [-0.5, -0.6], [0.45, -0.5]])
    assert np.all(met.clearance(pos) > 0)
    total = model.total_cost(pos, labels)
    assert total == pytest.approx(sum(model.agent_cost(p, labels == i) for i, p in enumerate(pos)), rel=1e-12)
    matrix = np.stack([labels == i for i in range(4)])
    assert model.total_cost(pos, matrix) == pytest.approx(total, rel=1e-12)
    assert sum(model.sector_mass(labels == i) for i in range(4)) == pytest.approx(model.weights.sum(), rel=1e-12)
    # agents placed in the wrong sectors cost more
    assert model.total_cost(pos[[2, 3, 0, 1]], labels) > 1.5 * total


def test_cost_refuses_points_outside_xi(model):
    member = np.ones(model.table.n_quad, bool)
    with pytest.raises(ValueError):
        model.agent_cost(TWO_HOLES.centers[0], member)        # inside a hole
    with pytest.raises(ValueError):
        model.agent_cost(np.array([1.0, 0.0]), member)         # on the unit circle
    with pytest.raises(ValueError):
        CostModel(model.table, model.weights[:-1])


def test_centroid_is_a_stationary_local_minimum(model):
    labels = angular_sectors(model.table.quad_points, 6)
    met = model.table.metric
    for k in range(6):
        member = labels == k
        c, Jc = centroid(model, member)
        J, g = model.agent_cost_gradient(c, member)
        assert met.clearance(c[None])[0] > 0.02
        assert np.linalg.norm(g) <= 1e-7 * (1 + J)
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            assert model.agent_cost(c + 0.01 * np.array([np.cos(a), np.sin(a)]), member) > Jc


def test_centroid_without_obstacles_is_the_euclidean_centroid():
    """No holes, σ ≡ 0: d̂ is Euclidean, so the centroid is the weighted mean of the sector's points.
    The grid's metrication (≤ 0.75%) is all that separates them."""
    disk = CircleDomain(np.zeros((0, 2)), np.zeros(0))
    met = LengthMetric(disk, mu=np.inf)
    q, w = cell_quadrature(met, 0.025, density=lambda p: np.ones(len(p)))
    table = DistanceTable.build(met, q, grid_step=0.04, lattice_step=0.08)
    cm = CostModel(table, w)
    for lo, hi in [(-np.pi / 6, np.pi / 6), (0.5, 2.5), (2.0, 5.0)]:
        th = np.mod(np.arctan2(q[:, 1], q[:, 0]) - lo, 2 * np.pi)
        member = th < hi - lo
        mean = (w[member, None] * q[member]).sum(0) / w[member].sum()
        c, _ = centroid(cm, member)
        assert np.linalg.norm(c - mean) < 2e-3
    # the exact centroid of a wedge of half-angle α is at 2 sin α / (3α) on its bisector
    th = np.arctan2(q[:, 1], q[:, 0])
    c, _ = centroid(cm, np.abs(th) < np.pi / 6)
    np.testing.assert_allclose(c, [2 * np.sin(np.pi / 6) / (3 * np.pi / 6), 0.0], atol=6e-3)


def test_centroid_of_a_ring_around_a_hole_stays_out_of_the_hole(model):
    """The Euclidean mean of a ring of points around a hole is the hole's centre; the Riemannian
    centroid (paper's green stars) must stay in Ξ, on the heavier side of the ring."""
    met = model.table.metric
    q = model.table.quad_points
    c0, r0 = TWO_HOLES.centers[0], TWO_HOLES.radii[0]
    member = np.linalg.norm(q - c0, axis=1) < r0 + 0.15
    w = model.weights[member]
    mean = (w[:, None] * q[member]).sum(0) / w.sum()
    assert np.linalg.norm(mean - c0) < r0                       # the Euclidean centroid is in the hole
    c, Jc = centroid(model, member, start=c0 + np.array([0.0, r0 + 0.07]))
    assert met.clearance(c[None])[0] > 0.02
    assert np.linalg.norm(model.agent_cost_gradient(c, member)[1]) <= 1e-7 * (1 + Jc)


def test_a_run_of_consecutive_columns_costs_what_its_indices_cost(model):
    """A sector whose quadrature points are consecutive columns is read as a slice of the table;
    cost and gradient equal those of the same sector given by its indices, and of the brute sum."""
    n = model.table.n_quad
    p = _probe_points(model.table.metric, 3, seed=4)[0]
    run = np.zeros(n, dtype=bool)
    run[100:400] = True
    assert model.columns(run) == slice(100, 400)
    scattered = run.copy()
    scattered[250] = False
    assert isinstance(model.columns(scattered), np.ndarray) and model.columns(scattered).size == 299
    idx = np.arange(100, 400)
    assert isinstance(model.columns(idx), np.ndarray)
    J, g = model.agent_cost_gradient(p, run)
    J_idx, g_idx = model.agent_cost_gradient(p, idx)
    assert J == pytest.approx(J_idx, rel=1e-13) and model.agent_cost(p, run) == pytest.approx(J, rel=1e-13)
    np.testing.assert_allclose(g, g_idx, rtol=1e-12, atol=1e-14)
    d = model.table.distances(p)[100:400]
    assert J == pytest.approx(float(np.sum(model.weights[100:400] * d * d)), rel=1e-12)
    assert model.agent_cost(p, np.zeros(n, dtype=bool)) == 0.0
