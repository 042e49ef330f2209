"""Real agent processes over Zenoh in lockstep with unicycle bodies and seeded noise equal
`poricov simulate` with the same bodies — ψ, measured positions, workloads, J to 1e-9 at every
round, a push, a block and a real SIGKILL included — and the run's report has the simulator's
`bodies` section. Small: 3 agents, 40 rounds, the COARSE World prepared once."""
from __future__ import annotations

import json
import signal

import numpy as np
import pytest

from poricov.agent.world import COARSE
from poricov.runtime.setup.prepare import prepare, prepare_run
from poricov.runtime.setup.scenario_file import load_scenario
from poricov.runtime.sim.simulate import simulate
from poricov.runtime.swarm.report import metric_rows_from_run, report_builder, run_verdict, trace_from_metrics
from poricov.runtime.swarm.supervisor import run_swarm
from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit

OVERRIDES = ["agents=3", "iterations=40", "surface.generator.vertices=1000", "gains.K_star=2", "gains.T_eps=5",
             'faults=[{at_iteration=25, kind="kill", agents=[2]}]',
             'body.model="unicycle"', "body.v_max=0.2", "body.omega_max=1.0", "body.noise_sigma=0.005", "body.seed=3",
             'disturbances=[{at_iteration=8, agent=3, kind="push", offset=[0.15, 0.05]},'
             ' {at_iteration=12, agent=1, kind="block", duration=6}]']
TOL = 1e-9
PORT = 18400


def _close(a, b, what):
    if isinstance(a, dict):
        assert set(a) == set(b), what
        for k in a:
            _close(a[k], b[k], f"{what}.{k}")
    elif isinstance(a, (list, tuple)) and a and isinstance(a[0], (dict, str, list, tuple)):
        assert len(a) == len(b), what
        for k, (x, y) in enumerate(zip(a, b)):
            _close(x, y, f"{what}[{k}]")
    elif isinstance(a, (float, list, tuple)) and not isinstance(a, bool):
        x, y = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        assert x.shape == y.shape and (x.size == 0 or np.max(np.abs(x - y)) <= TOL), what
    else:
        assert a == b, what


def test_lockstep_swarm_with_unicycle_bodies_equals_simulate(tmp_path):
    scenario = load_scenario(None, OVERRIDES)
    cmap, world = prepare(scenario, resolution=COARSE)
    report, trace = simulate(scenario, cmap, world)
    swarm = f"lsb{PORT}"
    with time_limit(240):
        scenario_path = tmp_path / "scenario.json"
        scenario_path.write_text(json.dumps(scenario.to_dict()))
        options = {"lockstep": "1", "resolution": "coarse"}
        options.update(prepare_run(scenario, tmp_path, resolution=COARSE, workers=1)[2])
        r = run_swarm(swarm=swarm, out=tmp_path, n_agents=3, scenario_path=str(scenario_path), base_port=PORT,
                      faults=scenario.faults, timeout=180, options=options,
                      report_builder=report_builder(scenario, cmap, world))
        assert r["outcome"] == "exited"
        assert {p["agent"]: p["exit_code"] for p in r["processes"]} == {1: 0, 2: -signal.SIGKILL, 3: 0}
        got, _, extra = trace_from_metrics(metric_rows_from_run(tmp_path))
        assert extra["incomplete_round"] is None and len(got.records) == len(trace.records) == 40
        for t, (a, b) in enumerate(zip(trace.records, got.records)):
            assert trace.ids[t] == got.ids[t], t
            assert np.max(np.abs(a.psi - b.psi)) <= TOL, t
            assert np.max(np.abs(a.m - b.m)) <= TOL, t
            assert np.max(np.abs(trace.positions[t] - got.positions[t])) <= TOL, t  # the measured p̂
            assert abs(a.cost - b.cost) <= TOL, t
        assert trace.ids[24] == (1, 2, 3) and trace.ids[25] == (1, 3)
        assert np.max(np.abs(np.array(report["positions_xi"]) - np.array(r["positions_xi"]))) <= TOL
        _close(report["bodies"], r["bodies"], "bodies")
        assert r["bodies"]["model"] == "unicycle" and r["bodies"]["max_tracking_error"] > 0.01
        assert [d["kind"] for d in r["bodies"]["disturbances"]] == ["push", "block"]
        # noise keeps max |u| above the threshold: the verdict counts the imbalance alone
        assert run_verdict(r, tmp_path, killed=[2])["ok"]
        assert swarm_processes(swarm) == []


@pytest.fixture(autouse=True)
def _no_leftovers():
    yield
    assert swarm_processes(f"lsb{PORT}") == []
