"""The in-process reference simulation end to end on a small scenario (coarse cost table)."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from poricov.agent.planning import anchor_of, anchored
from poricov.agent.scenario import scenario_from_dict
from poricov.agent.swarm import ControlParams, balanced_phases, initial_state, remove_agents, swarm_round
from poricov.agent.world import COARSE, build_world
from poricov.mapper.reference import reference_map
from poricov.runtime.setup.prepare import scenario_mesh
from poricov.runtime.sim.simulate import simulate

SMALL = dict(agents=4, iterations=120, faults=[dict(at_iteration=80, kind="kill", agents=[2])],
             gains=dict(K_star=3, T_eps=10), surface=dict(generator=dict(vertices=1000)))


@pytest.fixture(scope="module")
def run():
    scenario = scenario_from_dict(SMALL)
    cmap = reference_map(scenario_mesh(scenario))
    world = build_world(scenario, cmap, resolution=COARSE)
    report, trace = simulate(scenario, cmap, world)
    return scenario, cmap, world, report, trace


def test_phases_follow_the_paper_table(run):
    scenario, _, world, report, _ = run
    names = [p["name"] for p in report["phases"]]
    assert names == ["nominal", "pre-fault", "post-fault"]
    nominal, pre, post = report["phases"]
    assert nominal["agents"] == pre["agents"] == 4 and post["agents"] == 3
    assert post["m_bar"] == pytest.approx(world.total_mass / 3)
    for p in (nominal, post):
        assert p["iterations"] is not None, p
        assert p["imbalance"] <= 1.005
    assert report["ids"] == [1, 3, 4]


def test_workloads_sum_to_the_total_every_round(run):
    _, _, world, report, _ = run
    sums = np.array([sum(m) for m in report["history"]["m"]])
    assert np.allclose(sums, world.total_mass, rtol=1e-12)


def test_cost_never_increases_once_partition_converged(run):
    """Once the bars stop (|Δψ| < 1e-7 per round), each agent's backtracked step cannot raise
    its own Ĵ_i, so J = Σ Ĵ_i is non-increasing (the discrete dJ/dt ≤ 0)."""
    _, _, _, report, trace = run
    recs = trace.records[:80]
    moving = [np.abs(recs[t + 1].psi - recs[t].psi).max() > 1e-7 for t in range(len(recs) - 1)]
    start = max(t for t, mv in enumerate(moving) if mv) + 1
    assert start < 70, "the partition should settle well before the fault"
    J = np.array([r.cost for r in recs[start:]])
    assert np.all(np.diff(J) <= 1e-12 * J[:-1])
    assert J[0] > J[-1]


def test_safety_holds(run):
    scenario, _, _, report, _ = run
    s = report["safety"]
    assert s["min_hole_clearance"] > 0
    assert s["min_outer_clearance"] > 0
    assert s["min_agent_distance"] > 2 * scenario.metric.r_a
    assert s["outside_steps"] == 0


def test_iss_bound_holds_and_failed_bar_is_gone(run):
    _, _, _, report, trace = run
    t = report["theorem_3_1"]
    assert t["final_error_norm"] <= t["ultimate_bound"]
    assert trace.ids[79] == (1, 2, 3, 4) and trace.ids[80] == (1, 3, 4)
    assert len(trace.records[80].psi) == 3


def test_deterministic(run):
    scenario, cmap, world, report, _ = run
    again, _ = simulate(scenario, cmap, world)
    assert again["history"]["psi"] == report["history"]["psi"]
    assert again["positions_xi"] == report["positions_xi"]


def test_balanced_phases_split_nominal_mass_evenly(run):
    _, _, world, _, _ = run
    psi = balanced_phases(world, 0.3, 5)
    w = world.workload.cumulative_mass(np.unwrap(psi))
    assert np.allclose(np.diff(w), world.total_mass / 5, rtol=1e-6)


def test_anchor_is_nearest_and_keeps_ring_order(run):
    _, _, world, _, _ = run
    s0 = initial_state(world, 4, seed=3, r_a=0.02)
    for k in range(1, 9):
        s, a, phase = anchored(s0, k, 8)
        assert a == anchor_of(s0.psi, phase)
        assert s.psi[a] == pytest.approx(phase)
        order = np.argsort(np.mod(s.psi - s.psi[0], 2 * np.pi))
        assert list(order) == [0, 1, 2, 3]


def test_removing_agents_relinks_the_ring(run):
    _, _, world, _, _ = run
    s0 = initial_state(world, 4, seed=3, r_a=0.02)
    s1 = remove_agents(s0, (2, 3))
    assert s1.ids == (1, 4) and np.array_equal(s1.psi, s0.psi[[0, 3]])
    nxt, rec = swarm_round(world, s1, ControlParams(0.2, 0.12, 1.0, 0.02))
    assert rec.m.sum() == pytest.approx(world.total_mass)
    with pytest.raises(ValueError, match="survive"):
        remove_agents(s0, (1, 2, 3, 4))


def test_cli_refuses_too_many_agents():
    out = subprocess.run([sys.executable, "-m", "poricov.runtime.cli", "simulate", "--agents", "200", "--set", "faults=[]", "--json"],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 2
    assert "exceeds N_max" in out.stderr and "agents" in out.stderr


def test_cli_refuses_unknown_scenario_key():
    out = subprocess.run([sys.executable, "-m", "poricov.runtime.cli", "simulate", "--set", "gains.k_spi=0.3"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert "k_spi" in out.stderr


def test_bench_runtime_refuses_a_swarm_without_a_peer():
    """One agent has no peer message on its round's path: nothing to measure (it used to print
    a negative overhead)."""
    out = subprocess.run([sys.executable, "-m", "poricov.runtime.cli", "bench-runtime", "--agents", "1"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "--agents ≥ 2" in out.stderr and "got 1" in out.stderr
