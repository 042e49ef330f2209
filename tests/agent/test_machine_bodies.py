"""AgentMachines with robot bodies (poricov.agent.machine.body_loop) on the in-memory bus equal
`poricov simulate` with the same bodies round for round: a unicycle with seeded noise, a push and
a block, a kill — ψ, measured positions, workloads, J, the bodies' true positions and the report's
`bodies` section rebuilt from the agents' Metrics. Ideal bodies have no loop at all."""
from __future__ import annotations

import math

import numpy as np
import pytest

from poricov.agent.inmemory import InMemorySwarm
from poricov.agent.machine import AgentConfig, AgentMachine
from poricov.agent.map_phase import MapResult
from poricov.agent.scenario import scenario_from_dict
from poricov.agent.world import COARSE
from poricov.mapper.inverse import InverseMap
from poricov.protocol.messages import Command, Metrics, envelope
from poricov.runtime.setup.prepare import prepare
from poricov.runtime.sim.simulate import simulate
from poricov.runtime.swarm.report import swarm_report

SWARM = "membody"
BASE = dict(agents=4, iterations=50, surface=dict(generator=dict(holes=2, vertices=1000, seed=0)),
            gains=dict(K_star=3, T_eps=5.0))
UNICYCLE = dict(model="unicycle", v_max=0.2, omega_max=1.0, noise_sigma=0.005, seed=11)
DISTURBANCES = [dict(at_iteration=12, agent=3, kind="push", offset=[0.15, 0.0]),
                dict(at_iteration=20, agent=1, kind="block", duration=8),
                dict(at_iteration=5, agent=4, kind="slow", duration=10, factor=0.5)]
TOL = 1e-9


def scenario(faults=(), body=None, disturbances=()):
    return scenario_from_dict(dict(BASE, faults=list(faults), body=body or {}, disturbances=list(disturbances)))


@pytest.fixture(scope="module")
def shared():
    cmap, world = prepare(scenario(), resolution=COARSE)
    return cmap, world, MapResult(world, InverseMap(cmap.mesh, cmap.W).to_surface)


def run_bus(sc, result, seed=0, kill=None):
    bus = InMemorySwarm({i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=result,
                                                          keep_rounds=None))
                         for i in range(1, sc.agents + 1)}, seed=seed)
    bus.start()
    if kill is not None:
        agent, at = kill
        bus.command(agent, Command(envelope(SWARM, 0), action="fault", kind="kill", params={"at_round": at}))
    bus.run(until=lambda b: all(m.state in ("converged", "stopped") for m in b.machines.values()))
    return bus


def metric_rows(bus):
    return [dict(agent=src, round=msg.env.round, values=msg.values, t=now)
            for now, src, _, msg in bus.published if isinstance(msg, Metrics)]


def test_unicycle_with_noise_and_disturbances_equals_simulate(shared):
    cmap, world, result = shared
    sc = scenario([dict(at_iteration=30, agents=[2])], UNICYCLE, DISTURBANCES)
    report, trace = simulate(sc, cmap, world)
    bus = run_bus(sc, result, seed=5, kill=(2, 30))
    assert bus.states() == {1: "converged", 2: "stopped", 3: "converged", 4: "converged"}
    rows = metric_rows(bus)
    hist = {i: {h["round"]: h for h in m.history} for i, m in bus.machines.items()}
    for t, rec in enumerate(trace.records):
        J = 0.0
        for k, a in enumerate(trace.ids[t]):
            h = hist[a].get(t)
            if h is None:  # the kill's victim published round t's values, then parked
                assert a == 2 and t == 30
                J = math.nan
                continue
            assert h["ids"] == trace.ids[t]
            assert np.max(np.abs(h["psi"] - rec.psi)) <= TOL and np.max(np.abs(h["m"] - rec.m)) <= TOL
            # what the agent planned from (and published) is the simulator's measured position
            assert np.max(np.abs(h["p"] - trace.positions[t][k])) <= TOL, (t, a)
            assert abs(h["u"] - rec.u[k]) <= TOL
            J += h["J"]
        assert math.isnan(J) or abs(J - rec.cost) <= TOL, t
    survivors = [bus.machines[i] for i in (1, 3, 4)]
    assert np.allclose([m.p_own for m in survivors], report["positions_xi"], rtol=0, atol=TOL)
    sim_bodies = report["bodies"]
    assert np.allclose([m.body_loop.state.p for m in survivors], sim_bodies["positions_xi"], rtol=0, atol=TOL)
    # the run's report, rebuilt from the agents' Metrics, has the simulator's bodies section
    run_bodies = swarm_report(sc, cmap, world, rows)["bodies"]
    assert set(run_bodies) == set(sim_bodies)
    for k, v in sim_bodies.items():
        if isinstance(v, float):
            assert abs(v - run_bodies[k]) <= TOL, k
        elif k == "positions_xi":
            assert np.max(np.abs(np.array(v) - np.array(run_bodies[k]))) <= TOL
        elif k == "history":
            for kk, series in v.items():
                assert len(series) == len(run_bodies[k][kk]) == 50
                for x, y in zip(series, run_bodies[k][kk]):
                    assert np.max(np.abs(np.array(x) - np.array(y))) <= TOL, kk
        else:
            assert v == run_bodies[k], k
    assert sim_bodies["model"] == "unicycle" and len(sim_bodies["disturbances"]) == 3
    assert sim_bodies["max_tracking_error"] > 0.01  # the unicycle lags its plan: the loop is closed


def test_the_pushed_agent_plans_from_where_the_push_left_it(shared):
    cmap, world, result = shared
    push = dict(at_iteration=12, agent=3, kind="push", offset=[0.15, 0.0])
    sc = scenario((), dict(model="unicycle"), [push])
    bus = run_bus(sc, result, seed=2)
    h = {r["round"]: r for r in bus.machines[3].history}
    rows = {(msg.env.round): msg.values for _, src, _, msg in bus.published
            if isinstance(msg, Metrics) and src == 3 and "bx" in msg.values}
    for t in range(1, sc.iterations):
        body_before = np.array([rows[t - 1]["bx"], rows[t - 1]["by"]])
        expected = body_before + (np.array(push["offset"]) if t == 12 else 0.0)
        # noiseless: the agent plans from exactly where its body is, never from where it meant to be
        assert np.array_equal(h[t]["p"], expected), t
    target_11 = np.array([rows[11]["tx"], rows[11]["ty"]])
    assert np.linalg.norm(h[12]["p"] - target_11) > 0.1


def test_ideal_bodies_have_no_loop_and_the_machines_stay_bit_for_bit(shared):
    cmap, world, result = shared
    plain = run_bus(scenario(), result, seed=1)
    named = run_bus(scenario(body=dict(model="ideal", v_max=0.3)), result, seed=1)
    for i in range(1, 5):
        assert plain.machines[i].body_loop is None and named.machines[i].body_loop is None
        a, b = plain.machines[i].history, named.machines[i].history
        assert len(a) == len(b) == 50
        for x, y in zip(a, b):
            assert x["psi"].tobytes() == y["psi"].tobytes() and x["p"].tobytes() == y["p"].tobytes()
    report, _ = simulate(scenario(), cmap, world)
    assert "bodies" not in report
    assert not any("bx" in msg.values for *_, msg in plain.published if isinstance(msg, Metrics))


def test_async_rounds_with_bodies_cover(shared):
    """Async rounds on a timer: not the simulator's numbers, but the same closed loop — every
    agent's body ends near where it planned to be and the partition balances."""
    _, _, result = shared
    sc = scenario((), UNICYCLE, DISTURBANCES[:1])
    bus = InMemorySwarm({i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=result,
                                                     lockstep=False, round_period=0.01))
                         for i in range(1, 5)}, seed=4)
    bus.start()
    bus.run(until=lambda b: all(m.state in ("converged", "stopped") for m in b.machines.values()))
    assert bus.states() == {i: "converged" for i in range(1, 5)}
    for m in bus.machines.values():
        assert m.body_loop is not None and m.body_loop.measured_round == sc.iterations - 1
        assert np.linalg.norm(m.body_loop.state.p - m.p_own) < 0.1
    last = bus.machines[1].history[-1]
    assert last["m"].max() / last["m"].min() < 1.01
