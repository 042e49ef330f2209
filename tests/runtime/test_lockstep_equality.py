"""Real agent processes over Zenoh (loopback, fixed ports, multicast off) in lockstep equal
poricov.runtime.sim.simulate on the same scenario — ψ, positions and workloads to 1e-9 at every round,
mapping included (both sides hold the same reference map; or the agents compute τ between them
by the patch pipeline and simulate uses run_pipeline's, bit-identical), a real SIGKILL of an agent at round
40 — and `poricov run` itself exits 0 with report.json and no process left behind.

The scenario is small and the World COARSE (poricov.runtime.setup.prepare.resolution_from_option, the agents'
`resolution` option) so the whole file runs in about a minute on two loaded cores.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from poricov.agent.world import COARSE
from poricov.mapper.reference import load_map
from poricov.runtime.setup.prepare import load_prepared, prepare, prepare_run
from poricov.runtime.swarm.report import patches_report_builder
from poricov.runtime.node.recorder import read_events
from poricov.runtime.swarm.report import metric_rows_from_run, report_builder, trace_from_metrics
from poricov.runtime.setup.scenario_file import load_scenario
from poricov.runtime.sim.simulate import simulate
from poricov.runtime.swarm.supervisor import run_swarm
from tests.paths import REPO
from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit

OVERRIDES = ["agents=4", "iterations=60", "surface.generator.vertices=1000", "gains.K_star=2", "gains.T_eps=5",
             'faults=[{at_iteration=40, kind="kill", agents=[2]}]']
TOL = 1e-9


@pytest.fixture(scope="module")
def small():
    scenario = load_scenario(None, OVERRIDES)
    cmap, world = prepare(scenario, resolution=COARSE)
    report, trace = simulate(scenario, cmap, world)
    return scenario, cmap, world, report, trace


def test_prepared_files_give_the_built_world_bit_for_bit(tmp_path, small):
    scenario, cmap, world, _, _ = small
    _, _, options = prepare_run(scenario, tmp_path, resolution=COARSE, workers=2)  # forked table workers
    assert options["resolution"] == "coarse"
    cmap2, world2 = load_prepared(scenario, options["map"], options["world"])
    assert np.array_equal(cmap2.W, cmap.W)
    t = world2.cost.table.table  # shared by every agent through the page cache: still the mapping,
    assert type(t) is np.ndarray and isinstance(t.base, np.memmap)  # seen as a plain ndarray (no memmap overhead)
    assert np.array_equal(np.asarray(world2.cost.table.table), world.cost.table.table)
    psi = np.array([0.3, 1.9, 3.4, 5.0])
    assert np.array_equal(world2.workload.sector_workloads(psi), world.workload.sector_workloads(psi))
    member = np.ones(len(world.quad_points), dtype=bool)
    for p in ([0.2, 0.1], [-0.4, 0.35]):
        a, b = world.cost.agent_cost_gradient(np.array(p), member), world2.cost.agent_cost_gradient(np.array(p), member)
        assert a[0] == b[0] and np.array_equal(a[1], b[1])
    other = load_scenario(None, OVERRIDES[:-1] + ["agents=5", "faults=[]"])
    with pytest.raises(ValueError, match="another scenario"):
        load_prepared(other, options["map"], options["world"])


def _assert_equal_to_simulate(report, trace, run_report, rows):
    got, final, extra = trace_from_metrics(rows)
    assert extra["incomplete_round"] is None
    assert len(got.records) == len(trace.records) == 60
    for t, (a, b) in enumerate(zip(trace.records, got.records)):
        assert trace.ids[t] == got.ids[t], t
        assert np.max(np.abs(a.psi - b.psi)) <= TOL, t
        assert np.max(np.abs(a.m - b.m)) <= TOL, t
        assert np.max(np.abs(trace.positions[t] - got.positions[t])) <= TOL, t
        assert abs(a.cost - b.cost) <= TOL, t
    assert trace.ids[39] == (1, 2, 3, 4) and trace.ids[40] == (1, 3, 4)
    assert np.max(np.abs(np.array(report["psi"]) - np.array(run_report["psi"]))) <= TOL
    assert np.max(np.abs(np.array(report["positions_xi"]) - np.array(run_report["positions_xi"]))) <= TOL
    assert np.max(np.abs(np.array(report["positions_s"]) - np.array(run_report["positions_s"]))) <= TOL
    assert run_report["ids"] == report["ids"] == [1, 3, 4]
    assert [p["name"] for p in run_report["phases"]] == ["nominal", "pre-fault", "post-fault"]
    for a, b in zip(report["phases"][1:], run_report["phases"][1:]):  # nominal: see poricov.runtime.swarm.report
        for k in ("agents", "iterations"):
            assert a[k] == b[k], (a["name"], k)
        for k in ("m_bar", "imbalance", "rmse", "cost"):
            assert abs(a[k] - b[k]) <= TOL, (a["name"], k)
    assert run_report["safety"] == pytest.approx(report["safety"], abs=TOL)
    assert run_report["plan"]["k_star"] == report["plan"]["k_star"]
    for k in ("m", "psi", "u", "J"):
        for x, y in zip(report["history"][k], run_report["history"][k]):
            assert np.max(np.abs(np.array(x) - np.array(y))) <= TOL, k


@pytest.fixture(scope="module")
def small_patches():
    """The same scenario on the patch pipeline's τ (the agents' script played by this process, = run_pipeline's)."""
    scenario = load_scenario(None, OVERRIDES)
    cmap, world = prepare(scenario, resolution=COARSE, map_source="patches")
    report, trace = simulate(scenario, cmap, world)
    return scenario, cmap, world, report, trace


@pytest.mark.parametrize("mode, port", [("prepared", 18100), ("self-built", 18110), ("patches", 19600)])
def test_lockstep_swarm_equals_simulate(tmp_path, small, small_patches, mode, port):
    """prepared: the agents load the run directory's map.npz/world.npz; self-built: each agent
    maps the surface (reference map) and builds the COARSE World itself (an agent started by
    hand); patches: the agents compute τ between them (poricov.agent.patch_map_phase) and build the
    World of the agreed τ together — equal to `poricov simulate --map-source patches`."""
    scenario, cmap, world, report, trace = small_patches if mode == "patches" else small
    swarm = f"lse{port}"
    with time_limit(240):
        scenario_path = tmp_path / "scenario.json"
        scenario_path.write_text(json.dumps(scenario.to_dict()))
        options = {"lockstep": "1", "resolution": "coarse"}
        builder = report_builder(scenario, cmap, world)
        if mode == "prepared":
            options.update(prepare_run(scenario, tmp_path, resolution=COARSE, workers=2)[2])
        elif mode == "self-built":
            options["map_source"] = "reference"
        else:
            options.update(map_source="patches", cache=str(tmp_path / "world-cache"))
            builder = patches_report_builder(scenario, tmp_path, COARSE)
        r = run_swarm(swarm=swarm, out=tmp_path, n_agents=4, scenario_path=str(scenario_path), base_port=port,
                      faults=scenario.faults, timeout=180, options=options, report_builder=builder)
        assert r["outcome"] == "exited"
        codes = {p["agent"]: p["exit_code"] for p in r["processes"]}
        assert codes == {1: 0, 2: -signal.SIGKILL, 3: 0, 4: 0}
        assert all(p["pid"] > 0 and p["memory"].get("hwm_kb", 0) > 0 for p in r["processes"])
        assert r["messages"] > 0 and r["bytes"] > 0
        rows = metric_rows_from_run(tmp_path)  # the run directory alone: killed agent 2's rows included
        _assert_equal_to_simulate(report, trace, r, rows)
        ready = {i: next(e for e in read_events(tmp_path / "agents" / str(i) / "events.jsonl")
                         if e["kind"] == "map_ready") for i in (1, 2, 3, 4)}
        how = {e["how"] for e in ready.values()}
        assert how == {dict(prepared="loaded", patches="patches").get(mode, "built")}
        if mode == "patches":
            # one τ agreed by all four processes, the in-process one (= run_pipeline's) to the last bit
            assert len({e["digest"] for e in ready.values()}) == 1
            agreed = load_map(Path(ready[1]["world_dir"]) / "map.npz")
            assert np.array_equal(agreed.W, cmap.W)
            assert np.array_equal(agreed.domain.centers, cmap.domain.centers)
            assert r["map"]["map_source"] == "patches" and r["map"]["rounds"] > 100
            assert r["map"]["messages"] > 0 and r["map"]["bytes"] > 0 and r["map"]["map_s"] > 0
            assert sum(r["map"]["world_rows"].values()) > 0 and len(r["map"]["world_built_by"]) == 1
        assert json.loads((tmp_path / "report.json").read_text())["phases"] == r["phases"]
        assert swarm_processes(swarm) == []


def test_lockstep_swarm_equals_simulate_with_the_momentum_update(tmp_path):
    """partition.update = "momentum": each agent carries its ring's ψ^{t−1}, m^{t−1} from its own
    last round (none after planning and after the kill's re-link), as SwarmState does."""
    scenario = load_scenario(None, OVERRIDES + ['partition.update="momentum"'])
    cmap, world = prepare(scenario, resolution=COARSE)
    report, trace = simulate(scenario, cmap, world)
    paper = simulate(load_scenario(None, OVERRIDES + ['partition.update="paper"']), cmap, world)[1]
    assert not np.allclose(trace.records[5].psi, paper.records[5].psi)  # the momentum update ran
    swarm, port = "lsem18130", 18130
    with time_limit(240):
        scenario_path = tmp_path / "scenario.json"
        scenario_path.write_text(json.dumps(scenario.to_dict()))
        options = {"lockstep": "1", "resolution": "coarse"}
        options.update(prepare_run(scenario, tmp_path, resolution=COARSE, workers=2)[2])
        r = run_swarm(swarm=swarm, out=tmp_path, n_agents=4, scenario_path=str(scenario_path), base_port=port,
                      faults=scenario.faults, timeout=180, options=options,
                      report_builder=report_builder(scenario, cmap, world))
        assert r["outcome"] == "exited"
        _assert_equal_to_simulate(report, trace, r, metric_rows_from_run(tmp_path))
        assert swarm_processes(swarm) == []


def test_poricov_run_exits_0_writes_the_report_and_leaves_no_process(tmp_path):
    swarm = "lsecli"
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "poricov.runtime.cli", "run", "--swarm", swarm, "--out", str(out), "--timeout", "200",
           "--base-port", "19650"]
    for o in OVERRIDES:
        cmd += ["--set", o]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    p = subprocess.Popen(cmd, cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=280)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail("poricov run did not finish in 280 s")
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 0, stderr.decode()[-2000:]
    report = json.loads((out / "report.json").read_text())
    assert [ph["name"] for ph in report["phases"]] == ["nominal", "pre-fault", "post-fault"]
    assert report["phases"][2]["agents"] == 3 and report["rounds_complete"] == 60
    assert {k for k in ("psi", "positions_xi", "positions_s", "safety", "history", "processes", "messages", "bytes")} <= set(report)
    assert len(report["processes"]) == 4 and report["messages"] > 0
    # the default map source: the agents computed τ between them; the World of it in the cache
    assert report["map"]["map_source"] == "patches" and report["map"]["rounds"] > 100
    assert len(report["map"]["digests"]) == 1
    assert list((out / "world-cache").glob("world-*/map.npz")) and list((out / "world-cache").glob("world-*/world.npz"))
    assert b"outcome: exited" in stdout
    assert swarm_processes(swarm) == []
    for proc in report["processes"]:
        assert not os.path.exists(f"/proc/{proc['pid']}")
