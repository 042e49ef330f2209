"""The closed-loop round of poricov.agent.bodies on a small World: ideal bodies reproduce
poricov.agent.swarm.swarm_round, every plan starts from the body's measured position, one agent's
share equals the whole swarm's, and seeded noise replays exactly."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.bodies import (IdealBody, UnicycleBody, body_model, coupled_round, measured_agent_round,
                                  remove_bodies, start_bodies)
from poricov.agent.scenario import BodySpec, Disturbance, scenario_from_dict
from poricov.agent.swarm import ControlParams, initial_state, remove_agents, swarm_round
from poricov.agent.world import COARSE
from poricov.runtime.setup.prepare import prepare

BASE = dict(agents=4, iterations=60, surface=dict(generator=dict(holes=2, vertices=1000, seed=0)),
            gains=dict(K_star=3, T_eps=5.0), faults=[])


@pytest.fixture(scope="module")
def setup():
    sc = scenario_from_dict(BASE)
    _, world = prepare(sc, resolution=COARSE)
    g = ControlParams(sc.gains.k_psi, sc.gains.k_p, sc.dt, sc.metric.r_a)
    return world, g, initial_state(world, sc.agents, 0, sc.metric.r_a)


def _run(world, g, state, model, disturbances=(), seed=0, rounds=40, kill_at=None):
    bs = start_bodies(state)
    out = []
    for t in range(rounds):
        if t == kill_at:
            bs = remove_bodies(bs, (2,))
        bs, rec, brec = coupled_round(world, bs, g, model, disturbances, seed)
        out.append((rec, brec))
    return bs, out


def test_ideal_bodies_are_the_open_loop_swarm(setup):
    world, g, state = setup
    bs, out = _run(world, g, state, IdealBody(world.domain), rounds=40, kill_at=25)
    s = state
    for t in range(40):
        if t == 25:
            s = remove_agents(s, (2,))
        s, rec = swarm_round(world, s, g)
        assert np.max(np.abs(out[t][0].psi - rec.psi)) < 1e-12 and abs(out[t][0].cost - rec.cost) < 1e-12
    assert np.max(np.abs(bs.positions - s.p)) < 1e-12 and bs.swarm.ids == s.ids == (1, 3, 4)
    assert max(float(b.tracking_error.max()) for _, b in out) < 1e-12


def test_every_plan_starts_from_the_measured_position(setup):
    world, g, state = setup
    push = Disturbance(at_iteration=10, agent=3, kind="push", offset=(0.0, 0.15))
    model = UnicycleBody(world.domain, v_max=0.2, omega_max=1.0)
    bs, out = _run(world, g, state, model, (push,), rounds=12)
    k = bs.swarm.ids.index(3)
    before, at = out[9][1], out[10][1]
    # round 10 planned from where the push left the body, not from where round 9 sent it
    assert np.allclose(at.measured[k], before.actual[k] + [0.0, 0.15], atol=1e-12)
    assert np.hypot(*(at.measured[k] - before.targets[k])) > 0.1
    # and every round plans from the body's position, never from the last target (σ = 0 here)
    for t in range(1, 12):
        assert np.array_equal(out[t][1].measured[np.arange(4) != k], out[t - 1][1].actual[np.arange(4) != k])


def test_a_blocked_agent_is_planned_where_it_is_stuck(setup):
    world, g, state = setup
    block = Disturbance(at_iteration=0, agent=1, kind="block", duration=8)
    _, out = _run(world, g, state, UnicycleBody(world.domain), (block,), rounds=12)
    k = 0  # agent 1 is first in ring order here
    assert all(np.array_equal(out[t][1].measured[k], state.p[k]) for t in range(9))
    assert out[0][1].tracking_error[k] > 0            # it was sent somewhere and did not go
    assert not np.array_equal(out[11][1].actual[k], state.p[k])  # free again, it moves


def test_one_agents_share_is_the_swarms_round_bit_for_bit(setup):
    world, g, state = setup
    model = UnicycleBody(world.domain, noise_sigma=0.005)
    bs = start_bodies(state)
    for _ in range(5):
        bs, _, _ = coupled_round(world, bs, g, model, (), 3)
    nxt, rec, brec = coupled_round(world, bs, g, model, (), 3)
    for i in range(4):
        m, target, u, J_i, psi, sep = measured_agent_round(world, i, bs.swarm.psi, brec.measured, g)
        assert np.array_equal(m, rec.m) and np.array_equal(psi, nxt.swarm.psi)
        assert np.array_equal(target, brec.targets[i]) and float(np.hypot(*u)) == rec.u[i] and not sep


def test_seeded_noise_replays_exactly_and_the_seed_matters(setup):
    world, g, state = setup
    spec = BodySpec(model="unicycle", noise_sigma=0.005)
    model = body_model(spec, world.domain)
    a, _ = _run(world, g, state, model, seed=11, rounds=15)
    b, _ = _run(world, g, state, model, seed=11, rounds=15)
    c, _ = _run(world, g, state, model, seed=12, rounds=15)
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.swarm.p, b.swarm.p)
    assert not np.array_equal(a.positions, c.positions)


def test_overlapping_measurements_step_apart_instead_of_failing(setup):
    world, g, state = setup
    p = state.p.copy()
    p[1] = p[0] + [g.r_a, 0.0]  # agents 1 and 2 measured 1 r_a apart: inside each other's disks
    s = type(state)(state.ids, state.psi, p, 0)
    nxt, _, brec = coupled_round(world, start_bodies(s), g, IdealBody(world.domain))
    assert set(brec.separated) == {1, 2}
    assert np.hypot(*(nxt.positions[0] - nxt.positions[1])) == pytest.approx(2 * g.r_a * 1.05, rel=1e-9)


def test_bodies_summary_reports_the_worst_tracking_error(setup):
    from poricov.agent.bodies import bodies_summary

    world, g, state = setup
    block = Disturbance(at_iteration=0, agent=1, kind="block", duration=3)
    _, out = _run(world, g, state, UnicycleBody(world.domain), (block,), rounds=6)
    s = bodies_summary(BodySpec(model="unicycle"), (block,), [b for _, b in out])
    assert s["model"] == "unicycle" and s["max_tracking_error"] == max(float(b.tracking_error.max()) for _, b in out) > 0
    assert s["disturbances"] == [dict(at_iteration=0, agent=1, kind="block", end=3)]
