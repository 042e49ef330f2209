"""run.mcap of a real `poricov run --view` (lockstep agent processes over Zenoh, a viewer
connected to the live view): the swarm computes what the in-process simulator does to 1e-9; the
recording opens with the mcap reader and holds, for every cover round, one scene update per frame with one entity per live
agent and the bars, whose positions are the run's own to 1e-9 (report.json for the end, the
agents' rows for every round); and a run directory without the supervisor's files (killed)
still replays from the agents' row logs.

The scenario is the small one of test_lockstep_equality on a COARSE World and the reference map
prepared once (map.npz, world.npz in the run directory), so the targets are drawn too.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys

import numpy as np
import pytest
from mcap.reader import make_reader

from poricov.agent.world import COARSE
from poricov.mapper.inverse import InverseMap
from poricov.mapper.reference import load_map
from poricov.runtime.bench.view import Viewer
from poricov.runtime.cli import main as cli
from poricov.runtime.setup.prepare import prepare
from poricov.runtime.setup.scenario_file import load_scenario
from poricov.runtime.sim.simulate import simulate
from poricov.runtime.swarm.report import metric_rows_from_run, trace_from_metrics
from poricov.runtime.view.history import load_history
from poricov.runtime.view.mcap_read import read_messages
from tests.paths import REPO
from tests.runtime.test_lockstep_equality import OVERRIDES, _assert_equal_to_simulate
from tests.runtime.test_zenoh_helpers import swarm_processes

TOL = 1e-9


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    """`poricov run --view` of the small scenario with a viewer subscribed to every channel:
    (run directory, the viewer)."""
    out = tmp_path_factory.mktemp("view") / "run"
    swarm = "viewrec"
    port = _free_port()
    cmd = [sys.executable, "-m", "poricov.runtime.cli", "run", "--swarm", swarm, "--out", str(out), "--timeout", "200",
           "--base-port", "19720", "--map-source", "reference", "--resolution", "coarse",
           "--view", "--view-at", f"127.0.0.1:{port}"]
    for o in OVERRIDES:
        cmd += ["--set", o]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    viewer = Viewer("127.0.0.1", port, connect_timeout=120.0)
    viewer.start()
    p = subprocess.Popen(cmd, cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=280)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail("poricov run did not finish in 280 s")
    finally:
        viewer.stop()
        viewer.join(5.0)
    assert p.returncode == 0, stderr.decode()[-2000:]
    assert b"run.mcap" in stdout
    assert swarm_processes(swarm) == []
    return out, viewer


@pytest.fixture(scope="module")
def run_dir(live_run):
    return live_run[0]


def test_the_live_view_served_the_run_and_changed_nothing_it_computed(live_run):
    """The swarm watched live equals the in-process simulator to 1e-9 at every round."""
    out, viewer = live_run
    assert viewer.connected.is_set()
    assert viewer.messages.get("/S/surface", 0) >= 1 and viewer.messages.get("/Xi/swarm", 0) >= 1
    scenario = load_scenario(None, OVERRIDES)
    report, trace = simulate(scenario, *prepare(scenario, resolution=COARSE))
    _assert_equal_to_simulate(report, trace, json.loads((out / "report.json").read_text()), metric_rows_from_run(out))


def _scenes(path, topic):
    return [(t, m) for _, t, m in read_messages(path, topics=[topic])]


def _agents(update):
    return {int(e["id"].split("-")[1]): e for e in update["entities"] if e["id"].startswith("agent-")}


def test_run_mcap_holds_one_scene_per_cover_round_at_the_runs_positions(run_dir):
    path = run_dir / "run.mcap"
    with open(path, "rb") as f:  # a well-formed MCAP: header, summary, foxglove schemas
        reader = make_reader(f)
        assert reader.get_header().profile == "poricov"
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        assert {"foxglove.SceneUpdate", "foxglove.FrameTransforms"} <= schemas
    report = json.loads((run_dir / "report.json").read_text())
    trace, final, _ = trace_from_metrics(metric_rows_from_run(run_dir))
    T = len(trace.records)
    assert T == report["rounds_complete"] == 60
    inv = InverseMap(load_map(run_dir / "map.npz").mesh, load_map(run_dir / "map.npz").W)
    s_scenes, xi_scenes = _scenes(path, "/S/swarm"), _scenes(path, "/Xi/swarm")
    assert len(s_scenes) == len(xi_scenes) == T + 1  # every round and the end
    assert [t for t, _ in s_scenes] == sorted(t for t, _ in s_scenes)
    history_ids = report["history"]["ids"]
    targets = 0
    for t in range(T):
        (_, s), (_, xi) = s_scenes[t], xi_scenes[t]
        ids = tuple(history_ids[t])
        assert ids == trace.ids[t]
        for frame in (s, xi):
            assert tuple(sorted(_agents(frame))) == ids, t  # N entities, N = live agents
            bars = [e for e in frame["entities"] if e["id"] == "bars"]
            assert len(bars) == 1 and len(bars[0]["lines"]) >= len(ids)
        assert len([e for e in xi["entities"] if e["id"] == "bars"][0]["lines"]) == len(ids)
        got_xi = np.array([[_agents(xi)[a]["spheres"][0]["pose"]["position"][k] for k in "xy"] for a in ids])
        assert np.max(np.abs(got_xi - trace.positions[t])) <= TOL, t
        got_s = np.array([[_agents(s)[a]["spheres"][0]["pose"]["position"][k] for k in "xyz"] for a in ids])
        assert np.max(np.abs(got_s - inv.to_surface(trace.positions[t]))) <= TOL, t
        failed = sorted(int(e["id"].split("-")[1]) for e in s["entities"] if e["id"].startswith("failed-"))
        assert failed == ([2] if t >= 40 else []), t  # the killed agent: grey from its round on
        targets += all(len(e["cubes"]) == 1 for e in _agents(xi).values())
    assert targets == T  # the World is in the run directory: every agent's centroid is drawn
    end_s, end_xi = _agents(s_scenes[T][1]), _agents(xi_scenes[T][1])
    assert sorted(end_s) == report["ids"] == [1, 3, 4]
    for a, ps, px in zip(report["ids"], report["positions_s"], report["positions_xi"]):
        pos = end_s[a]["spheres"][0]["pose"]["position"]
        assert max(abs(pos[k] - v) for k, v in zip("xyz", ps)) <= TOL
        pos = end_xi[a]["spheres"][0]["pose"]["position"]
        assert max(abs(pos[k] - v) for k, v in zip("xy", px)) <= TOL
    series = [m for _, m in _scenes(path, "/swarm")]
    assert [m["round"] for m in series] == list(range(T))
    assert max(abs(m["J"] - J) for m, J in zip(series, report["history"]["J"])) <= TOL
    assert [m["alive"] for m in series] == history_ids
    workload = [m["workload"] for _, m in _scenes(path, "/agent/3")]
    assert max(abs(w - m[history_ids[t].index(3)]) for t, (w, m) in enumerate(zip(workload, report["history"]["m"]))) <= TOL
    assert [m["alive"] for _, m in _scenes(path, "/agent/2")][-1] is False


def test_a_run_whose_supervisor_was_killed_replays_from_the_agents_rows(run_dir, tmp_path):
    copy = tmp_path / "killed"
    shutil.copytree(run_dir, copy)
    for name in ("report.json", "events.jsonl", "run.mcap"):  # what the supervisor writes
        (copy / name).unlink()
    h = load_history(copy)
    assert h.rounds == 60 and h.final is None  # the end state went with the supervisor's log
    assert cli(["replay", str(copy), "--json"]) == 0
    scenes = _scenes(copy / "run.mcap", "/Xi/swarm")
    assert len(scenes) == 61
    assert sorted(_agents(scenes[-1][1])) == [1, 3, 4]
