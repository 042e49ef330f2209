"""Control law of eq. (u) in Ξ and the guarded forward-Euler step (agent/control.py)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.agent.control import control_velocity, feasible_clearance, safe_step
from poricov.agent.cost import CostModel, centroid
from poricov.agent.geodesic import DistanceTable
from poricov.agent.length_metric import LengthMetric
from poricov.mapper.circles import CircleDomain

DOMAIN = CircleDomain(np.array([[0.35, 0.2], [-0.3, -0.3]]), np.array([0.15, 0.12]))
R_A = 0.02
NO_NEIGHBOURS = np.zeros((0, 2))


def _quadrature(metric: LengthMetric, h: float) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(-1 + h / 2, 1, h)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    p = np.column_stack([xx.ravel(), yy.ravel()])
    p = p[metric.clearance(p) > 0]
    th = np.arctan2(p[:, 1], p[:, 0])
    return p, (np.exp(np.sin(th) ** 2 + np.cos(th)) + 0.01 * np.hypot(p[:, 0], p[:, 1])) * h * h


def _sectors(points: np.ndarray, n: int, phase: float = 0.3) -> np.ndarray:
    th = np.mod(np.arctan2(points[:, 1], points[:, 0]) - phase, 2 * np.pi)
    return np.minimum((th / (2 * np.pi) * n).astype(int), n - 1)


@pytest.fixture(scope="module")
def model() -> CostModel:
    met = LengthMetric(DOMAIN, mu=30.0)
    q, w = _quadrature(met, 0.03)
    return CostModel(DistanceTable.build(met, q, grid_step=0.03, lattice_step=0.06), w)


def test_control_velocity_is_the_metric_scaled_negative_gradient():
    met = LengthMetric(DOMAIN, mu=30.0)
    p = np.array([0.0, 0.6])
    g = np.array([0.3, -0.4])
    sigma = met.sigma0(p[None])[0]
    np.testing.assert_allclose(control_velocity(p, g, NO_NEIGHBOURS, met, 0.12), -0.12 * g / (1 + sigma) ** 2)
    nb = np.array([[0.0, 0.68]])
    sig_i = sigma + 1 / np.expm1(30 * (0.08 - 2 * R_A))
    np.testing.assert_allclose(control_velocity(p, g, nb, met, 0.12, R_A), -0.12 * g / (1 + sig_i) ** 2)
    # the inverse metric vanishes on ∂F_i: in a neighbour's collision disk the input is zero
    assert np.all(control_velocity(p, g, np.array([[0.0, 0.63]]), met, 0.12, R_A) == 0)
    with pytest.raises(ValueError):
        control_velocity(p, g, NO_NEIGHBOURS, met, 0.0)


def test_velocity_points_out_of_every_boundary_in_the_thin_layer(model):
    """Within s ≤ 0.1/μ of a hole or the unit circle u has a non-negative (here: positive) normal
    component into Ξ for every sector, whatever side the sector's mass lies on."""
    met = model.table.metric
    q = model.table.quad_points
    labels = _sectors(q, 6)
    members = [labels == k for k in range(6)] + [np.ones(len(q), bool)]
    boundaries = [(c, r, 1.0) for c, r in zip(DOMAIN.centers, DOMAIN.radii)] + [(np.zeros(2), 1.0, -1.0)]
    n_checked = 0
    for s in (1e-5, 1e-4, 1e-3, 3e-3):
        for c, r, sign in boundaries:
            for a in np.linspace(0, 2 * np.pi, 48, endpoint=False):
                radial = np.array([np.cos(a), np.sin(a)])
                p = c + (r + sign * s) * radial
                if met.clearance(p[None])[0] < 0.999 * s:
                    continue
                inward = sign * radial                  # the normal pointing into Ξ
                for member in members:
                    _, g = model.agent_cost_gradient(p, member)
                    u = control_velocity(p, g, NO_NEIGHBOURS, met, 0.12)
                    assert u @ inward > 0
                    n_checked += 1
    assert n_checked > 3000


def test_safe_step_clips_a_step_that_would_enter_a_hole():
    c, r = DOMAIN.centers[0], DOMAIN.radii[0]
    p = c + np.array([r + 0.01, 0.0])
    u = np.array([-5.0, 0.0])                               # straight into the hole, far too long
    new = safe_step(p, u, 1.0, DOMAIN, NO_NEIGHBOURS, R_A)
    assert feasible_clearance(new, DOMAIN, NO_NEIGHBOURS, R_A) == pytest.approx(0.6 * 0.01)
    # far from every boundary the guard is inactive: plain forward Euler
    p = np.array([0.0, 0.55])
    u = np.array([0.01, -0.02])
    np.testing.assert_array_equal(safe_step(p, u, 0.5, DOMAIN, NO_NEIGHBOURS, R_A), p + 0.5 * u)


@settings(max_examples=300, deadline=None)
@given(px=st.floats(-1, 1), py=st.floats(-1, 1), ux=st.floats(-1e3, 1e3), uy=st.floats(-1e3, 1e3),
       dt=st.floats(0, 10), nb=st.lists(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), max_size=4))
def test_safe_step_never_leaves_the_feasible_set(px, py, ux, uy, dt, nb):
    p = np.array([px, py])
    neighbours = np.array(nb, dtype=float).reshape(-1, 2)
    c = feasible_clearance(p, DOMAIN, neighbours, R_A)
    if c <= 0:
        with pytest.raises(ValueError):
            safe_step(p, np.array([ux, uy]), dt, DOMAIN, neighbours, R_A)
        return
    new = safe_step(p, np.array([ux, uy]), dt, DOMAIN, neighbours, R_A)
    assert np.linalg.norm(new - p) <= 0.4 * c + 1e-15
    assert DOMAIN.contains(new[None])[0] and np.linalg.norm(new) < 1.0
    assert feasible_clearance(new, DOMAIN, neighbours, R_A) >= 0.6 * c - 1e-12


@settings(max_examples=200, deadline=None)
@given(gap=st.floats(1e-6, 0.2), a1=st.floats(0, 2 * np.pi), a2=st.floats(0, 2 * np.pi),
       speed=st.floats(0, 100))
def test_two_agents_stepping_together_keep_their_distance(gap, a1, a2, speed):
    """Both agents step from the same snapshot (lockstep), each clipped to 0.4 × its clearance."""
    p1 = np.array([0.0, 0.6])
    p2 = p1 + (2 * R_A + gap) * np.array([1.0, 0.0])
    u1 = speed * np.array([np.cos(a1), np.sin(a1)])
    u2 = speed * np.array([np.cos(a2), np.sin(a2)])
    n1 = safe_step(p1, u1, 1.0, DOMAIN, p2[None], R_A)
    n2 = safe_step(p2, u2, 1.0, DOMAIN, p1[None], R_A)
    assert np.linalg.norm(n1 - n2) - 2 * R_A >= 0.2 * gap - 1e-12


def test_single_agent_converges_to_the_centroid_of_a_fixed_sector(model):
    met = model.table.metric
    labels = _sectors(model.table.quad_points, 6)
    for k, start in [(0, np.array([0.1, 0.1])), (3, np.array([-0.15, 0.05])), (4, np.array([-0.6, -0.2]))]:
        member = labels == k
        target, J_star = centroid(model, member)
        p = start.copy()
        costs, speeds = [], []
        for _ in range(2000):
            J, g = model.agent_cost_gradient(p, member)
            u = control_velocity(p, g, NO_NEIGHBOURS, met, k_p=0.12)
            costs.append(J)
            speeds.append(np.linalg.norm(u))
            if speeds[-1] < 1e-9:
                break
            p = safe_step(p, u, 1.0, DOMAIN, NO_NEIGHBOURS, R_A)
        costs = np.array(costs)
        assert np.all(np.diff(costs) <= 1e-14 * costs[0])          # J decreases monotonically
        assert min(speeds) < 1e-9
        first_small = int(np.argmax(np.array(speeds) < 1e-3))
        assert 0 < first_small < 300                                 # |u| ≤ 1e-3 within 300 steps
        assert np.linalg.norm(p - target) < 1e-6
        assert costs[-1] == pytest.approx(J_star, rel=1e-9)


def test_agent_approaching_a_fixed_neighbour_never_enters_its_collision_disk(model):
    """A neighbour parked at the centroid: the agent's flow stops short of it (σ_ij slows it and the
    guard clips it), even with a large gain."""
    met = model.table.metric
    labels = _sectors(model.table.quad_points, 6)
    member = labels == 0
    target, _ = centroid(model, member)
    neighbour = target[None]
    p = target + np.array([-0.3, -0.2])
    assert met.clearance(p[None])[0] > 0
    for _ in range(500):
        _, g = model.agent_cost_gradient(p, member)
        u = control_velocity(p, g, neighbour, met, k_p=2.0, r_a=R_A)
        p = safe_step(p, u, 1.0, DOMAIN, neighbour, R_A)
        assert np.linalg.norm(p - target) > 2 * R_A
    assert np.linalg.norm(p - target) < 2 * R_A + 0.05            # it did come close


class _CountingCost(CostModel):
    """The real CostModel, counting the Ĵ_i evaluations agent_motion's step check makes."""

    def __init__(self, base: CostModel) -> None:
        super().__init__(base.table, base.weights)
        self.evaluations = 0

    def agent_cost(self, p, member):
        self.evaluations += 1
        return super().agent_cost(p, member)


def _world_of(model: CostModel):
    from poricov.agent.world import World

    return World(domain=DOMAIN, workload=None, metric=model.table.metric, cost=model,
                 quad_points=model.table.quad_points, rho_hat=None)


def test_agent_motion_holds_at_its_centroid_without_trying_a_step(model):
    """At the centroid the step's first-order decrease is below Ĵ_i's rounding: the agent holds
    without evaluating Ĵ_i (before RESOLVABLE_DECREASE it tried and refused all 30 halvings)."""
    from poricov.agent.swarm import ControlParams, agent_motion

    labels = _sectors(model.table.quad_points, 3)
    star, _ = centroid(model, labels == 0)
    counting = _CountingCost(model)
    p = np.array([star, [-0.7, 0.1], [0.1, -0.75]])
    new, u, J = agent_motion(_world_of(counting), 0, p, labels, ControlParams(k_psi=1.0, k_p=0.12, dt=0.1, r_a=R_A))
    assert np.array_equal(new, star)
    assert counting.evaluations == 0
    assert J == pytest.approx(model.agent_cost(star, labels == 0))


def test_agent_motion_away_from_its_centroid_steps_downhill(model):
    from poricov.agent.swarm import ControlParams, agent_motion

    labels = _sectors(model.table.quad_points, 3)
    member = labels == 0
    p = np.array([[0.55, 0.45], [-0.7, 0.1], [0.1, -0.75]])
    counting = _CountingCost(model)
    new, u, J = agent_motion(_world_of(counting), 0, p, labels, ControlParams(k_psi=1.0, k_p=0.12, dt=0.1, r_a=R_A))
    assert counting.evaluations >= 1
    assert np.linalg.norm(new - p[0]) > 1e-6
    assert model.agent_cost(new, member) < J


@settings(max_examples=200, deadline=None)
@given(depth=st.floats(1e-6, 2 * R_A * 0.999), angle=st.floats(0, 2 * np.pi))
def test_two_overlapping_agents_step_out_of_each_others_disks(depth, angle):
    """Async rounds can leave two agents inside each other's collision disks (each moved on a stale
    position of the other); escape_step from the same snapshot parts them: the gap grows by twice
    the step, to ≥ 0 when the overlap fits in 0.4 × their clearance to the holes and ∂Ξ."""
    from poricov.agent.control import escape_step

    p1 = np.array([0.0, 0.6])
    p2 = p1 + (2 * R_A - depth) * np.array([np.cos(angle), np.sin(angle)])
    assert feasible_clearance(p1, DOMAIN, p2[None], R_A) < 0
    n1, n2 = escape_step(p1, DOMAIN, p2[None], R_A), escape_step(p2, DOMAIN, p1[None], R_A)
    d0, d1 = np.linalg.norm(p1 - p2), np.linalg.norm(n1 - n2)
    assert d1 > d0
    assert DOMAIN.contains(np.array([n1, n2])).all() and max(np.linalg.norm(n1), np.linalg.norm(n2)) < 1.0
    room = min(feasible_clearance(q, DOMAIN, np.zeros((0, 2)), R_A) for q in (p1, p2))
    if depth <= 0.4 * room:
        assert d1 >= 2 * R_A - 1e-12


def test_escape_step_refuses_a_position_outside_xi():
    from poricov.agent.control import escape_step

    with pytest.raises(ValueError, match="outside"):
        escape_step(DOMAIN.centers[0], DOMAIN, np.array([[0.36, 0.2]]), R_A)


def test_agent_motion_inside_a_neighbours_disk_steps_out_instead_of_raising(model):
    from poricov.agent.swarm import ControlParams, agent_motion

    labels = _sectors(model.table.quad_points, 3)
    p = np.array([[0.0, 0.6], [0.0 + R_A, 0.6], [0.1, -0.75]])  # agents 0 and 1 overlap by R_A
    new, u, _ = agent_motion(_world_of(model), 0, p, labels, ControlParams(k_psi=1.0, k_p=0.12, dt=0.1, r_a=R_A))
    assert np.array_equal(u, np.zeros(2))
    assert np.linalg.norm(new - p[1]) > np.linalg.norm(p[0] - p[1])  # away from agent 1
