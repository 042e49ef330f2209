"""The supervisor with real agent processes: start N, fire a kill fault at an iteration, stop
cleanly on request or Ctrl-C, and leave no process behind (a /proc scan and waitpid)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

import pytest

from poricov.runtime.bench.echo_core import TinyCodec
from poricov.runtime.swarm.supervisor import Supervisor
from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit, wait_for

COUNTER = "poricov.runtime.bench.echo_core:counter_machine"


@dataclass(frozen=True)
class Fault:
    at_iteration: int
    kind: str
    agents: tuple[int, ...]


def test_supervisor_kills_at_an_iteration_and_the_rest_finish(tmp_path):
    with time_limit(60):
        sup = Supervisor(swarm="sv1", out=tmp_path, n_agents=4, base_port=17800, machine=COUNTER,
                         options={"rounds": 120, "period_s": 0.02}, faults=[Fault(40, "kill", (3, 4))],
                         codec=TinyCodec)
        with sup:
            assert sup.wait_alive(timeout=30)
            assert sup.wait(timeout=30) == "exited"
        r = sup.report()
        codes = {p["agent"]: p["exit_code"] for p in r["processes"]}
        assert codes == {1: 0, 2: 0, 3: -signal.SIGKILL, 4: -signal.SIGKILL}
        f = r["faults"][0]
        assert f["fired_round"] >= 40
        assert set(f["detected_s"]) == {3, 4} and max(f["detected_s"].values()) < 1.0
        assert r["rounds"][1] == r["rounds"][2] == 119
        assert r["rounds"][3] < 60 and r["rounds"][4] < 60  # killed near round 40
        assert r["messages"] >= 240 and r["bytes"] > 0
        assert swarm_processes("sv1") == []


def test_supervisor_stop_terminates_every_agent_cleanly(tmp_path):
    with time_limit(60):
        sup = Supervisor(swarm="sv2", out=tmp_path, n_agents=3, base_port=17810, machine=COUNTER,
                         options={"rounds": 10**6, "period_s": 0.05}, codec=TinyCodec, stop_timeout=5)
        stale = tmp_path / "agents" / "2" / "rows.msgpack"  # an earlier run's rows in this directory
        stale.parent.mkdir(parents=True)
        stale.write_bytes(b"\x94\x01\x02\x00\x80")
        with sup:
            assert not stale.exists()
            assert sup.wait_alive(timeout=30)
            pids = [p.pid for p in sup.procs.values()]
            sup.signal(2, "pause")  # a SIGSTOPped agent must still be stopped cleanly
            assert sup.wait(timeout=0.3) == "timeout"
        r = sup.report()
        assert [p["exit_code"] for p in r["processes"]] == [0, 0, 0]  # SIGTERM handled, not killed
        assert all(s is not None and s["exit_code"] == 0 for s in r["agents"].values())
        for pid in pids:  # reaped: no zombie, no live process under that pid
            assert not os.path.exists(f"/proc/{pid}")
            with pytest.raises(ChildProcessError):
                os.waitpid(pid, os.WNOHANG)
        assert swarm_processes("sv2") == []


SUPERVISOR_SCRIPT = """
import sys
from poricov.runtime.bench.echo_core import TinyCodec
from poricov.runtime.swarm.supervisor import run_swarm
r = run_swarm(swarm="sv3", out=sys.argv[1], n_agents=3, base_port=17820,
              machine="poricov.runtime.bench.echo_core:counter_machine", options={"rounds": 10**6, "period_s": 0.05},
              codec=TinyCodec, timeout=60)
print(r["outcome"], flush=True)
"""


def test_ctrl_c_of_the_supervisor_process_leaves_no_orphans(tmp_path, procs):
    with time_limit(60):
        p = procs.popen([sys.executable, "-c", SUPERVISOR_SCRIPT, str(tmp_path)], stdout=subprocess.PIPE, text=True)
        wait_for(lambda: (tmp_path / "events.jsonl").exists() and len(swarm_processes("sv3")) == 3, 30,
                 "3 agent processes")
        wait_for(lambda: len([1 for a in (1, 2, 3) if (tmp_path / "agents" / str(a) / "events.jsonl").exists()
                              and '"alive"' in (tmp_path / "agents" / str(a) / "events.jsonl").read_text()]) == 3,
                 30, "3 agents alive")
        t0 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=20)
        assert p.returncode == 0 and out.strip() == "stopped"
        assert time.monotonic() - t0 < 10
        assert swarm_processes("sv3") == []
        report = json.loads((tmp_path / "report.json").read_text())
        assert [q["exit_code"] for q in report["processes"]] == [0, 0, 0]


def test_sigterm_of_a_benchmark_stops_its_swarm(tmp_path, procs):
    """Benchmarks drive a Supervisor themselves (not run_swarm): a SIGTERM to `poricov
    bench-runtime` must still unwind through the supervisor and stop its agent processes."""
    with time_limit(150):
        p = procs.popen([sys.executable, "-m", "poricov.runtime.cli", "bench-runtime", "--agents", "2",
                         "--iterations", "1000000", "--base-port", "16990"], stdout=subprocess.PIPE,
                        stderr=subprocess.STDOUT, text=True)
        swarm = f"benchrt{p.pid}"
        wait_for(lambda: len(swarm_processes(swarm)) == 2, 120, "2 benchmark agent processes")
        time.sleep(1.0)  # let them discover each other and start their rounds
        p.send_signal(signal.SIGTERM)
        p.communicate(timeout=30)
        assert p.returncode != 0  # interrupted, not a finished benchmark
        wait_for(lambda: swarm_processes(swarm) == [], 15, "no agent process left")
