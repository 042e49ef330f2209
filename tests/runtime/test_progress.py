"""The progress line (poricov.runtime.progress): in place on a terminal, one line per phase
elsewhere, an ETA from the fraction done, failures on lines of their own; and `poricov run`'s
phases as the supervisor and the agents' event logs tell them. A fake clock: no waiting."""
from __future__ import annotations

import io
import json

from poricov.runtime.progress import Progress, SwarmProgress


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
