"""A run that went wrong says so: `poricov run` exits 1 with the reason (report["verdict"], one
line on stderr) when an agent dies of anything but the schedule or no phase converged; the
patches report never reads an earlier run's world directory (an agent's log is appended to,
and `poricov run` removes the old cache); two builders of one World both finish."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import numpy as np
import pytest

from poricov.runtime.node.recorder import Recorder
from poricov.runtime.setup import prepare
from poricov.runtime.swarm.report import agreed_map, death_reason, patches_report_builder, run_verdict
from tests.paths import REPO
from tests.runtime.test_zenoh_helpers import swarm_processes

PHASES = [dict(name="nominal", iterations=12), dict(name="post-fault", iterations=None)]


def _proc(agent, code, pid=100):
    return dict(agent=agent, pid=pid + agent, exit_code=code)


def test_a_clean_run_with_a_scheduled_kill_is_ok(tmp_path):
    report = dict(outcome="exited", phases=PHASES,
                  processes=[_proc(1, 0), _proc(2, -signal.SIGKILL), _proc(3, 0)])
    v = run_verdict(report, tmp_path, killed=[2])
    assert v["ok"] and v["deaths"] == [] and v["converged_phases"] == ["nominal"], v


def test_an_unscheduled_death_is_named_with_the_error_its_incarnation_logged(tmp_path):
    log = Recorder(tmp_path / "agents" / "3", source="agent-3")
    log.event("starting", pid=1)  # an earlier incarnation's crash is not this one's
    log.event("crash", error="RuntimeError('an older run')")
    log.event("starting", pid=103)
    log.event("crash", error="RuntimeError('patch map: agent 3 decomposed S differently')")
    log.close()
    report = dict(outcome="exited", phases=PHASES,
                  processes=[_proc(1, 0), _proc(2, -signal.SIGKILL), _proc(3, 1)])
    v = run_verdict(report, tmp_path, killed=[])
    assert not v["ok"]
    assert [(d["agent"], d["exit_code"]) for d in v["deaths"]] == [(2, -signal.SIGKILL), (3, 1)]
    assert v["deaths"][0]["reason"] == "killed by SIGKILL"
    assert "decomposed S differently" in v["deaths"][1]["reason"]
    assert len(v["problems"]) == 2 and "agent 3 died unexpectedly" in v["problems"][1]


def test_no_converged_phase_or_no_report_is_a_failure(tmp_path):
    ok = [_proc(1, 0), _proc(2, 0)]
    v = run_verdict(dict(outcome="exited", phases=[dict(name="nominal", iterations=None)], processes=ok), tmp_path)
    assert not v["ok"] and v["problems"] == ["no phase converged (no phase reached the convergence thresholds)"]
    v = run_verdict(dict(outcome="exited", report_error="no complete cover round", processes=ok), tmp_path)
    assert not v["ok"] and "no complete cover round" in v["problems"][0]
    v = run_verdict(dict(outcome="timeout", phases=PHASES, processes=ok), tmp_path)
    assert not v["ok"] and "outcome timeout" in v["problems"][0]


def test_death_reason_falls_back_to_the_last_stderr_line(tmp_path):
    d = tmp_path / "agents" / "4"
    d.mkdir(parents=True)
    (d / "stderr.log").write_text("Traceback (most recent call last):\n  ...\nFileNotFoundError: no.obj\n\n")
    assert death_reason(tmp_path, 4, 7, 1) == "FileNotFoundError: no.obj"
    assert death_reason(tmp_path, 5, 7, -signal.SIGSEGV) == "killed by SIGSEGV"


def _stale_map_ready(out, ids, t):
    """map_ready events of an earlier run in `out`, naming a world directory that is gone."""
    for i in ids:
        d = out / "agents" / str(i)
        d.mkdir(parents=True, exist_ok=True)
        line = dict(t=t, src=f"agent-{i}", kind="map_ready", digest="d" * 32,
                    world_dir=str(out / "world-cache" / ("world-" + "d" * 32)), world_how="built")
        with open(d / "events.jsonl", "a") as fh:
            fh.write(json.dumps(line) + "\n")


def test_an_earlier_runs_map_ready_is_not_this_runs_map(tmp_path):
    _stale_map_ready(tmp_path, (1, 2), t=1000.0)
    wdir, info = agreed_map(tmp_path, (1, 2))
    assert wdir is not None  # without `since` the stale events look agreed …
    wdir, info = agreed_map(tmp_path, (1, 2), since=2000.0)
    assert wdir is None and info["agents"] == []  # … this run's agents reported nothing

    class Sup:
        t0_wall = 500.0  # (a run that started before the stale events: the directory is still gone)

    from poricov.runtime.setup.scenario_file import load_scenario

    scenario = load_scenario(None, ["agents=2", "iterations=5", "surface.generator.vertices=1000", "faults=[]"])
    report = patches_report_builder(scenario, tmp_path)(Sup(), dict(outcome="exited", processes=[]))
    assert "lacks" in report["report_error"]  # said, not a FileNotFoundError out of the command


def test_a_second_builder_of_the_same_world_drops_its_copy(tmp_path):
    final, tmp = tmp_path / "world-x", tmp_path / "tmp-x-1"
    for d in (final, tmp):
        d.mkdir()
        for f in (prepare.MAP_FILE, prepare.WORLD_FILE):
            (d / f).write_bytes(b"same bits")
    assert prepare._publish_dir(tmp, final) is False
    assert not tmp.exists() and (final / prepare.MAP_FILE).read_bytes() == b"same bits"
    other = tmp_path / "tmp-y"
    other.mkdir()
    assert prepare._publish_dir(other, tmp_path / "world-y") is True
    half, tmp2 = tmp_path / "world-z", tmp_path / "tmp-z"
    half.mkdir()
    (half / prepare.MAP_FILE).write_bytes(b"x")
    (tmp2).mkdir()
    (tmp2 / "a").write_bytes(b"y")
    with pytest.raises(OSError):  # an incomplete world directory is not silently taken for a World
        prepare._publish_dir(tmp2, half)


def _poricov_run(tmp_path, swarm, port, env_extra, overrides, timeout=150):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "poricov.runtime.cli", "run", "--swarm", swarm, "--out", str(out),
           "--timeout", "120", "--base-port", str(port)]
    for o in overrides:
        cmd += ["--set", o]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO), **env_extra}
    p = subprocess.Popen(cmd, cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"poricov run did not finish in {timeout} s")
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
    return p.returncode, stdout.decode(), stderr.decode(), out


def test_poricov_run_whose_agents_all_die_at_start_exits_1_and_says_why(tmp_path):
    """Every agent dies at start (a fault setting it cannot parse in its environment): the run
    exits 1, the report names each death with its error, and an earlier run's map_ready events
    in the same directory are not mistaken for this run's map."""
    _stale_map_ready(tmp_path / "run", (1, 2, 3), t=1.0)
    code, stdout, stderr, out = _poricov_run(
        tmp_path, "verdict1", 19700, {"PORICOV_FAULTS": "not json"},
        ["agents=3", "iterations=20", "surface.generator.vertices=1000", "gains.K_star=2", "gains.T_eps=5", "faults=[]"])
    assert code == 1, (stdout, stderr[-3000:])
    assert "Traceback" not in stderr, stderr[-3000:]
    line = [ln for ln in stderr.splitlines() if ln.startswith("poricov run: FAILED")]
    assert len(line) == 1 and "agent 1 died unexpectedly" in line[0] and "no phase converged" in line[0], stderr
    report = json.loads((out / "report.json").read_text())
    v = report["verdict"]
    assert not v["ok"] and sorted(d["agent"] for d in v["deaths"]) == [1, 2, 3]
    assert all(d["exit_code"] == 1 and "JSONDecodeError" in d["reason"] for d in v["deaths"]), v["deaths"]
    assert "did not report one agreed map" in report["report_error"]
    assert swarm_processes("verdict1") == []


def test_simulate_exits_1_when_no_phase_converged(tmp_path):
    cmd = [sys.executable, "-m", "poricov.runtime.cli", "simulate", "--json"]
    # 3 rounds cannot balance the partition: no phase converges
    for o in ["agents=3", "iterations=3", "surface.generator.vertices=1000", "gains.K_star=2", "gains.T_eps=1",
              "faults=[]"]:
        cmd += ["--set", o]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    r = subprocess.run(cmd, cwd=str(REPO), env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, r.stderr[-2000:]
    report = json.loads(r.stdout)
    assert all(ph["iterations"] is None for ph in report["phases"])
    assert "poricov simulate: FAILED: no phase converged" in r.stderr
    assert np.isfinite(report["phases"][0]["imbalance"])
