"""The progress line (poricov.runtime.progress): in place on a terminal, one line per phase
elsewhere, an ETA from the fraction done, failures on lines of their own; `poricov run`'s
phases as the supervisor and the agents' event logs tell them; a job of k of n steps with the
whole job's ETA; a swarm under a chaos schedule. A fake clock: no waiting. The long commands
(`poricov chaos`, a benchmark) run on tiny settings: their progress on a stderr that is not a
terminal, none with --json."""
from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from poricov.runtime.progress import FaultProgress, Progress, RoundWatch, Steps, SwarmProgress

REPO = Path(__file__).resolve().parents[2]


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def test_off_a_terminal_one_line_per_phase_and_one_per_failure():
    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=False, clock=clock, heartbeat=None)
    for r in range(50):
        clock.t = r * 0.1
        p.update("cover", f"round {r}/50", frac=r / 50)
    p.note("agent 4 failed at round 20")
    p.update("recording run.mcap", frac=0.5)
    p.done()
    lines = out.getvalue().splitlines()
    assert len(lines) == 3
    assert "cover: round 0/50" in lines[0] and "agent 4 failed" in lines[1] and "recording run.mcap" in lines[2]
    assert "\r" not in out.getvalue()


def test_on_a_terminal_the_line_is_rewritten_at_most_every_interval_with_an_eta():
    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=True, min_interval=0.1, clock=clock, heartbeat=None)
    p.update("cover", "round 0", frac=0.0)
    for k in range(1, 101):  # 100 updates in 1 s: ~10 drawn
        clock.t = 0.01 * k
        p.update("cover", f"round {k}", frac=k / 400)
    drawn = out.getvalue().count("\r")
    assert 8 <= drawn <= 12
    clock.t = 10.0
    p.update("cover", "round 100", frac=0.25)  # 10 s for a quarter: 30 s to go
    assert out.getvalue().rsplit("\r", 1)[1].rstrip().endswith("25.0 %, ETA 30 s")
    p.note("agent 2 failed")
    assert out.getvalue().endswith("agent 2 failed\n")  # the phase line was ended first
    p.update("cover", "round 101", frac=0.2525)  # and comes back at once
    assert out.getvalue().rsplit("\n", 1)[1].startswith("\r")
    p.done()
    assert out.getvalue().endswith("\n")


def test_a_closed_stream_does_not_stop_the_job():
    out = io.StringIO()
    out.close()
    p = Progress(out, live=True, heartbeat=None)
    p.update("cover", "round 1", frac=0.1)
    p.note("still fine")
    p.done()


def test_swarm_progress_follows_the_phases_of_a_run(tmp_path):
    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=False, clock=clock, heartbeat=None)
    sp = SwarmProgress(p, tmp_path, n_agents=2, iterations=100, episodes=30, follow_every=0.0, clock=clock)
    log = tmp_path / "agents" / "1" / "events.jsonl"
    log.parent.mkdir(parents=True)

    def agent_logs(*lines):
        with open(log, "a") as fh:
            for e in lines:
                fh.write(json.dumps(e) + "\n")

    sp("peer", agent=1, alive=True)
    sp("peer", agent=2, alive=True)
    agent_logs({"kind": "log", "text": "swarm assembled; mapping"})
    sp("tick")
    agent_logs({"kind": "log", "text": "patch map: τ computed", "rounds": 324})
    sp("tick")
    with open(log, "a") as fh:
        fh.write('{"kind": "map_rea')  # torn: read again once complete
    sp("tick")
    with open(log, "a") as fh:
        fh.write('dy"}\n')
    sp("tick")
    sp("metric", agent=1, round=0, values={"centre_rounds": 0})
    for r in range(41):
        for a in (1, 2):
            sp("metric", agent=a, round=r, values={"psi": 0.1, "x": 0.0, "y": 0.0, "u": 0.01 * a, "imbalance": 1.02})
    sp("fault", fault="kill", agents=(2,), at_iteration=40, round=40)
    sp("peer", agent=2, alive=False)
    sp("tick")
    sp("metric", agent=1, round=41, values={"psi": 0.1, "x": 0.0, "y": 0.0, "u": 0.001, "imbalance": 1.0})
    p.done()
    text = out.getvalue()
    phases = [line.split("] ", 1)[1].split(":")[0] for line in text.splitlines()]
    assert phases == ["starting", "mapping τ", "World", "centre", "plan", "cover", "fault", "agent 2 failed at round 40"]
    assert "World: τ in 324 mapping rounds" in text
    assert "cover: round 0/100, imbalance 1.0200, max |u| 1.0e-02, 2 alive" in text  # agent 1's row came first
    assert "(1 alive)" in text


def test_agents_that_finish_are_not_reported_as_failed(tmp_path):
    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=False, clock=clock, heartbeat=None)
    sp = SwarmProgress(p, tmp_path, n_agents=2, iterations=10, episodes=2, follow_every=0.0, clock=clock)
    for a in (1, 2):
        sp("peer", agent=a, alive=True)
    for a in (1, 2):
        sp("metric", agent=a, round=9, values={"psi": 0.1, "x": 0.0, "y": 0.0, "u": 0.0, "imbalance": 1.0})
    sp("peer", agent=1, alive=False)  # its token went before its last Metrics were drained
    sp("metric", agent=1, round=10, values={"converged": 1, "psi_final": 0.1, "x_final": 0.0, "y_final": 0.0})
    sp("peer", agent=2, alive=False)  # never reported its end: a failure
    sp("tick")
    text = out.getvalue()
    assert "agent 1 failed" not in text and "agent 2 failed at round 9" in text


def test_steps_off_a_terminal_one_line_per_step_with_the_whole_jobs_eta():
    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=False, clock=clock, heartbeat=None)
    p.update("chaos: preparing the small scenario")
    clock.t = 5.0
    steps = Steps(p, "chaos", 4)
    steps.start("none", "starting")
    for r in range(10):
        clock.t = 5.0 + r
        steps.update(f"round {r}/10", frac=r / 10)
    clock.t = 15.0
    steps.end("passed (10.0 s)")
    steps.start("kill 2 of 4")  # a quarter in 10 s: 30 s to go
    clock.t = 20.0
    steps.end(failure="agents [3] stuck")
    steps.start("pause")  # half in 15 s
    p.done()
    assert out.getvalue().splitlines() == [
        "  [    0 s] chaos: preparing the small scenario",
        "  [    5 s] chaos 1/4, none: starting —   0.0 %",
        "  [   15 s] chaos 1/4, none: passed (10.0 s)",
        "  [   15 s] chaos 2/4, kill 2 of 4 —  25.0 %, ETA 30 s",
        "  [   20 s] FAILED chaos 2/4, kill 2 of 4: agents [3] stuck",
        "  [   20 s] chaos 3/4, pause —  50.0 %, ETA 15 s",
    ]
    assert steps.failures == 1 and steps.k == 2


def test_on_a_terminal_a_steps_share_counts_in_the_jobs_eta_and_echo_keeps_the_line():
    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=True, min_interval=0.1, clock=clock, heartbeat=None)
    steps = Steps(p, "bench-view", 4)
    steps.start("none")
    clock.t = 10.0
    steps.end()
    steps.start("--view")
    clock.t = 15.0
    steps.update("half", frac=0.5)  # 1.5 of 4 steps in 15 s: 25 s to go
    assert out.getvalue().rsplit("\r", 1)[1].rstrip().endswith("bench-view 2/4, --view: half —  37.5 %, ETA 25 s")
    p.echo("   3      —    1.00000", file=out)  # a table row: the progress line is ended first
    assert out.getvalue().endswith("ETA 25 s\n   3      —    1.00000\n")
    clock.t = 15.01
    steps.update("again", frac=0.6)  # drawn at once, on a line of its own
    assert out.getvalue().rsplit("\n", 1)[1].startswith("\r") and "again" in out.getvalue().rsplit("\n", 1)[1]
    p.done()


def test_fault_progress_notes_each_fault_and_each_failure_as_they_happen():
    from poricov.runtime.chaos.faults import ChaosFault

    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=False, clock=clock, heartbeat=None)
    faults = [ChaosFault("partition", 10, groups=((1, 2), (3, 4)), duration_s=5.0),
              ChaosFault("sigkill", 30, agents=(3, 4))]
    drawn = []
    w = FaultProgress(p, faults, 4, 120, draw=lambda w: drawn.append((w.round, len(w.alive), w.fired)))
    for a in (1, 2, 3, 4):
        w("peer", agent=a, alive=True)

    def rounds(rs, agents):
        for r in rs:
            for a in agents:
                w("metric", agent=a, round=r, values={"psi": 0.1, "x": 0.0, "y": 0.0, "u": 0.0, "imbalance": 1.0})

    rounds(range(11), (1, 2, 3, 4))
    faults[0].fired_round, faults[0].fired_wall = 10, 1.0  # as ChaosSupervisor fires it
    w("tick")
    rounds(range(11, 20), (1, 2, 3, 4))
    faults[0].undone_wall = 2.0
    w("tick")
    rounds(range(20, 31), (1, 2, 3, 4))
    faults[1].fired_round, faults[1].fired_wall = 30, 3.0
    w("tick")
    w("peer", agent=3, alive=False)
    w("peer", agent=4, alive=False)
    w("tick")
    rounds(range(31, 33), (1, 2))
    text = out.getvalue()
    notes = [line.split("] ", 1)[1] for line in text.splitlines()]
    assert notes == ["fault: partition into 1,2 | 3,4 for 5 s at round 10",
                     "fault over: partition into 1,2 | 3,4 for 5 s, at round 19",
                     "fault: sigkill of agent(s) 3, 4 at round 30",
                     "agent 3 failed at round 30: its liveliness token is gone (3 alive)",
                     "agent 4 failed at round 30: its liveliness token is gone (2 alive)"]
    assert drawn[-1] == (32, 2, 2)


def test_round_watch_draws_on_ticks_only():
    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=True, min_interval=0.0, clock=clock, heartbeat=None)
    steps = Steps(p, "bench-secure", 2)
    steps.start("plain (run 1/1)")
    w = RoundWatch(steps, 100, "in turns")
    w("peer", agent=1, alive=True)
    drawn = out.getvalue().count("\r")
    for r in range(50):
        w("metric", agent=1, round=r, values={"psi": 0.1})
    assert out.getvalue().count("\r") == drawn  # the rounds' messages draw nothing
    w("tick")
    assert out.getvalue().rsplit("\r", 1)[1].rstrip().endswith("in turns: round 49/100, 1 alive —  25.0 %")
    p.done()


# -- the long commands, on tiny settings ---------------------------------------------------------
def _poricov(args: list[str], timeout: float) -> tuple[int, str, str]:
    """`poricov ARGS` with stdout and stderr pipes (not terminals); its process group is ended
    (SIGTERM, then SIGKILL) if it outlives `timeout`."""
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.Popen([sys.executable, "-m", "poricov.runtime.cli", *args], cwd=str(REPO), env=env, text=True,
                         stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.communicate(timeout=15)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.communicate()
        raise
    return p.returncode, out, err


def test_chaos_shows_its_case_faults_and_failures_off_a_terminal_and_nothing_with_json(tmp_path):
    code, out, err = _poricov(["chaos", "--only", "kill 2 of 4", "--out", str(tmp_path / "shown")], timeout=240)
    lines = err.splitlines()
    assert "\r" not in err
    assert lines[0].endswith("chaos: preparing the small scenario: map and World (COARSE)")
    case = "chaos 1/1, kill 2 of 4 @30 (SIGKILL)"
    assert sum(line.split("] ", 1)[1].startswith(case + ": starting") for line in lines) == 1
    assert any("fault: sigkill of agent(s) 3, 4 at round" in line for line in lines)
    assert any("agent 3 failed at round" in line for line in lines)
    assert any((f"] {case}: passed" if code == 0 else f"] FAILED {case}") in line for line in lines)
    assert "kill 2 of 4 @30 (SIGKILL)" in out  # the table, on stdout

    code, out, err = _poricov(["chaos", "--only", "none (lockstep)", "--json", "--out", str(tmp_path / "quiet")],
                              timeout=240)
    assert json.loads(out.strip().splitlines()[-1])[0]["fault"] == "none (lockstep)"
    assert "chaos 1/1" not in err and "preparing" not in err and "distance table" not in err


def test_bench_map_shows_each_mesh_off_a_terminal_and_nothing_with_json(tmp_path):
    args = ["bench-map", "--sizes", "2000", "--meshes", str(tmp_path / "no-meshes")]
    code, out, err = _poricov(args, timeout=180)
    assert code == 0 and "\r" not in err
    phases = [line.split("] ", 1)[1] for line in err.splitlines()]
    assert phases[0] == "bench-map: generating the surfaces: 2,000 vertices"
    assert phases[1].startswith("bench-map 1/1, generated 2k (5 holes): poricov map --pipeline reference")
    assert phases[2].startswith("bench-map 1/1, generated 2k (5 holes): ") and phases[2].endswith(", ok")
    assert "generated 2k (5 holes)" in out  # the table, on stdout

    code, out, err = _poricov(args + ["--json"], timeout=180)
    assert code == 0 and json.loads(out)[0]["mesh"] == "generated 2k (5 holes)"
    assert "bench-map" not in err and "[" not in err


def test_bench_rebalance_shows_each_run_off_a_terminal_and_nothing_with_json():
    args = ["bench-rebalance", "--agents", "8", "--holes", "3", "--vertices", "800", "--max-after", "3",
            "--nominal-agents", "0"]
    code, out, err = _poricov(args, timeout=240)
    assert code == 0 and "\r" not in err
    phases = [line.split("] ", 1)[1] for line in err.splitlines()]
    assert phases[0].startswith("bench-rebalance: the map and the World")
    assert any(p.startswith("bench-rebalance 1/2, N = 8, paper: kill at round 200") for p in phases)
    assert any(p.startswith("bench-rebalance 2/2, N = 8, momentum: ") and p.endswith("rounds to balance") for p in phases)
    assert "momentum" in out and "paper" in out  # the table, on stdout

    code, out, err = _poricov(args + ["--json"], timeout=240)
    assert code == 0 and {json.loads(line)["update"] for line in out.splitlines()} == {"paper", "momentum"}
    assert "bench-rebalance" not in err and "[" not in err


def test_on_a_terminal_a_finished_line_is_drawn_at_once_but_not_again_and_again():
    out, clock = io.StringIO(), Clock()
    p = Progress(out, live=True, min_interval=0.1, clock=clock, heartbeat=None)
    p.update("cover", "round 99/100", frac=0.99)
    p.update("cover", "round 100/100", frac=1.0)  # within the interval, drawn: the end shows
    drawn = out.getvalue().count("\r")
    for _ in range(50):  # the same finished line, told again within the interval: not drawn
        p.update("cover", "round 100/100", frac=1.0)
    assert drawn == 2 and out.getvalue().count("\r") == drawn
    p.done()
