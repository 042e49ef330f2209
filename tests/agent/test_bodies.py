"""The robot models of poricov.agent.bodies: kinematics worked out by hand, limits, noise by seed,
disturbances by round, containment in Ξ."""
from __future__ import annotations

import math

import numpy as np
import pytest

from poricov.agent.bodies import (CONTAIN_MARGIN, IdealBody, IntegratorBody, UnicycleBody, body_at, body_model,
                                  contain, disturbance_effect, measure_body, move_body, noise_rng, unicycle_command,
                                  unicycle_motion, wrap_angle)
from poricov.agent.scenario import BodySpec, Disturbance
from poricov.mapper.circles import CircleDomain

# One hole of radius 0.2 at (0.5, 0): the unit disk minus it.
XI = CircleDomain(centers=np.array([[0.5, 0.0]]), radii=np.array([0.2]))


# -- ideal -------------------------------------------------------------------------------------
def test_ideal_body_goes_exactly_where_it_is_sent():
    b = IdealBody(XI).step(body_at([-0.3, 0.1]), [0.02, -0.01], 2.0)
    assert b.p.tolist() == [-0.3 + 0.04, 0.1 - 0.02]
    half = IdealBody(XI).step(body_at([-0.3, 0.1]), [0.02, -0.01], 2.0, speed=0.5)
    assert np.allclose(half.p, [-0.28, 0.09], atol=1e-15)


# -- integrator ----------------------------------------------------------------------------------
def test_integrator_saturates_at_v_max():
    m = IntegratorBody(XI, v_max=0.1, lag=0.0)
    b = m.step(body_at([-0.5, 0.0]), [3.0, 4.0], 1.0)  # |u| = 5, direction (0.6, 0.8)
    assert np.allclose(b.v, [0.06, 0.08], atol=1e-15)
    assert np.allclose(b.p, [-0.5 + 0.06, 0.08], atol=1e-12)
    slow = m.step(body_at([-0.5, 0.0]), [3.0, 4.0], 1.0, speed=0.5)
    assert np.allclose(slow.p, [-0.5 + 0.03, 0.04], atol=1e-12)


def test_integrator_lag_is_a_first_order_step_response():
    tau, w = 0.5, np.array([0.1, 0.0])
    m = IntegratorBody(XI, v_max=1.0, lag=tau)
    b = m.step(body_at([-0.6, 0.0]), w, tau)
    # v(τ) = w (1 − e^{−1}); p(τ) = p0 + w (τ − τ (1 − e^{−1}))
    assert b.v[0] == pytest.approx(0.1 * (1 - math.exp(-1)), abs=1e-14)
    assert b.p[0] == pytest.approx(-0.6 + 0.1 * (tau - tau * (1 - math.exp(-1))), abs=1e-14)
    # the same hold split in two steps lands in the same place (exact integration, no drift)
    two = m.step(m.step(body_at([-0.6, 0.0]), w, tau / 2), w, tau / 2)
    assert np.allclose(two.p, b.p, atol=1e-14) and np.allclose(two.v, b.v, atol=1e-14)


# -- unicycle ------------------------------------------------------------------------------------
def test_unicycle_command_limits_and_direction():
    rng = np.random.default_rng(3)
    for _ in range(500):
        th = rng.uniform(-4, 4)
        u = rng.normal(size=2) * rng.uniform(0, 2)
        v, w = unicycle_command(th, u, 0.2, 1.0)
        assert abs(v) <= 0.2 and abs(w) <= 1.0
        # v is |u| cos(heading error), clipped: it never drives against u
        assert v * (u[0] * math.cos(th) + u[1] * math.sin(th)) >= -1e-15
    assert unicycle_command(0.0, [0.0, 0.0], 0.2, 1.0) == (0.0, 0.0)
    assert unicycle_command(0.0, [0.05, 0.0], 0.2, 1.0) == (0.05, 0.0)       # aligned: straight
    assert unicycle_command(0.0, [-0.05, 0.0], 0.2, 1.0) == (-0.05, 0.0)     # behind: reverse, no turn
    v, w = unicycle_command(0.0, [0.0, 0.05], 0.2, 1.0)                        # to the left: turn in place
    assert abs(v) < 1e-17 and w == 1.0


def test_unicycle_motion_is_an_exact_arc():
    x, y, th = unicycle_motion(0.0, 0.0, 0.0, 0.1, 1.0, math.pi)    # half a circle of radius 0.1
    assert (x, y) == pytest.approx((0.0, 0.2), abs=1e-15) and abs(wrap_angle(th - math.pi)) < 1e-15
    x, y, th = unicycle_motion(0.1, 0.2, 0.3, 0.1, 0.0, 2.0)        # ω = 0: a segment
    assert (x, y, th) == pytest.approx((0.1 + 0.2 * math.cos(0.3), 0.2 + 0.2 * math.sin(0.3), 0.3), abs=1e-15)


def test_unicycle_drives_straight_at_the_speed_limit_when_aligned():
    m = UnicycleBody(XI, v_max=0.2, omega_max=1.0)
    b = m.step(body_at([-0.5, -0.5], heading=math.pi / 4), [1.0, 1.0], 1.0)
    assert np.allclose(b.p, [-0.5 + 0.2 / math.sqrt(2), -0.5 + 0.2 / math.sqrt(2)], atol=1e-12)
    assert b.heading == pytest.approx(math.pi / 4, abs=1e-12)


def test_unicycle_turns_at_omega_max_before_it_can_drive():
    m = UnicycleBody(XI, v_max=0.2, omega_max=1.0)
    start = body_at([-0.5, -0.3], heading=0.0)
    b = m.step(start, [0.0, 0.1], 0.5)            # u to the left: e = π/2, so v = 0 while |e| is large
    assert b.heading == pytest.approx(0.5, abs=1e-12)  # 0.5 time units at ω_max = 1
    assert np.linalg.norm(b.p - start.p) < 0.1 * 0.5  # turning first, so it lags the ideal body
    late = m.step(start, [0.0, 0.1], 4.0)         # long enough: it faces +y and has moved up
    assert late.heading == pytest.approx(math.pi / 2, abs=1e-3)
    assert late.p[1] > start.p[1] + 0.2


def test_body_model_from_spec():
    assert isinstance(body_model(BodySpec(), XI), IdealBody)
    m = body_model(BodySpec(model="unicycle", v_max=0.3, omega_max=2.0, noise_sigma=0.01), XI)
    assert isinstance(m, UnicycleBody) and (m.v_max, m.omega_max, m.noise_sigma) == (0.3, 2.0, 0.01)
    m = body_model(BodySpec(model="integrator", v_max=0.3, lag=0.25), XI)
    assert isinstance(m, IntegratorBody) and (m.v_max, m.lag) == (0.3, 0.25)


def test_bad_commands_are_refused():
    with pytest.raises(ValueError, match="finite"):
        IdealBody(XI).step(body_at([0, -0.5]), [np.nan, 0], 1.0)
    with pytest.raises(ValueError, match="dt"):
        UnicycleBody(XI).step(body_at([0, -0.5]), [0, 0], -1.0)


# -- containment -------------------------------------------------------------------------------
@pytest.mark.parametrize("model", [IdealBody(XI), IntegratorBody(XI, v_max=1.0, lag=0.0),
                                   UnicycleBody(XI, v_max=1.0, omega_max=10.0)])
def test_a_body_never_enters_a_hole_or_leaves_the_disk(model):
    b = body_at([0.1, 0.0])                   # heading 0: straight at the hole at (0.5, 0)
    b = model.step(b, [0.5, 0.0], 1.0)
    assert b.projections >= 1
    assert np.hypot(*(b.p - [0.5, 0.0])) == pytest.approx(0.2 + CONTAIN_MARGIN, abs=1e-12)
    out = model.step(body_at([-0.9, 0.0], heading=math.pi), [-0.5, 0.0], 1.0)
    assert np.hypot(*out.p) == pytest.approx(1 - CONTAIN_MARGIN, abs=1e-12) and out.projections >= 1


def test_contain_leaves_points_of_xi_alone():
    p = np.array([-0.2, 0.3])
    q, moved = contain(XI, p)
    assert not moved and q is p


# -- noise ---------------------------------------------------------------------------------------
def test_noise_is_reproducible_by_seed_agent_and_round():
    m = UnicycleBody(XI, noise_sigma=0.005)
    b = body_at([-0.2, 0.3])
    a1 = m.measured(b, noise_rng(7, 2, 40))
    assert np.array_equal(a1, m.measured(b, noise_rng(7, 2, 40)))      # same triple, same draw
    others = [m.measured(b, noise_rng(*k)) for k in ((8, 2, 40), (7, 3, 40), (7, 2, 41))]
    assert all(not np.array_equal(a1, o) for o in others)
    draws = np.array([m.measured(b, noise_rng(1, 1, t)) - b.p for t in range(4000)])
    assert np.std(draws) == pytest.approx(0.005, rel=0.05) and np.all(np.abs(draws.mean(axis=0)) < 5e-4)
    assert np.array_equal(IdealBody(XI).measured(b, noise_rng(7, 2, 40)), b.p)  # σ = 0: exact


# -- disturbances --------------------------------------------------------------------------------
PUSH = Disturbance(at_iteration=5, agent=2, kind="push", offset=(0.1, -0.05))
BLOCK = Disturbance(at_iteration=10, agent=1, kind="block", duration=3)
SLOW = Disturbance(at_iteration=20, agent=1, kind="slow", duration=2, factor=0.25)
ALL = (PUSH, BLOCK, SLOW)


def test_disturbance_effect_by_round():
    assert disturbance_effect(ALL, 2, 4) == (None, 1.0)
    push, speed = disturbance_effect(ALL, 2, 5)
    assert push.tolist() == [0.1, -0.05] and speed == 1.0
    assert disturbance_effect(ALL, 2, 6) == (None, 1.0)                 # a push is one round
    assert [disturbance_effect(ALL, 1, t)[1] for t in range(9, 15)] == [1.0, 0.0, 0.0, 0.0, 1.0, 1.0]
    assert [disturbance_effect(ALL, 1, t)[1] for t in (19, 20, 21, 22)] == [1.0, 0.25, 0.25, 1.0]
    assert disturbance_effect(ALL, 3, 10) == (None, 1.0)                # other agents untouched


def test_a_push_moves_the_body_and_the_measurement_of_that_round():
    m = IdealBody(XI)
    b = body_at([-0.3, 0.2])
    same, p = measure_body(m, b, 2, 4, ALL, seed=0)
    assert same is b and p.tolist() == [-0.3, 0.2]
    pushed, p = measure_body(m, b, 2, 5, ALL, seed=0)
    assert np.allclose(pushed.p, [-0.2, 0.15]) and np.array_equal(p, pushed.p)   # planned from where it is


def test_a_blocked_body_does_not_move_and_a_slowed_one_moves_less():
    m = IntegratorBody(XI, v_max=0.2, lag=0.0)
    b = body_at([-0.3, 0.2])
    assert np.array_equal(move_body(m, b, 1, 11, ALL, np.array([0.1, 0.0]), 1.0).p, b.p)
    free = move_body(m, b, 1, 13, ALL, np.array([0.1, 0.0]), 1.0)
    slowed = move_body(m, b, 1, 20, ALL, np.array([0.1, 0.0]), 1.0)
    assert free.p[0] - b.p[0] == pytest.approx(0.1) and slowed.p[0] - b.p[0] == pytest.approx(0.025)
