"""poricov.runtime.bench.interleave: two swarms in alternating blocks (bench-runtime), pure parts on a fake clock."""
from __future__ import annotations

import pytest

from poricov.runtime.bench.interleave import Swarm, alternate, periods_in_windows, rounds_in_windows


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _swarm(name, clock, log, finish_after=None):
    runs = []

    def run_for(s):
        clock.t += s
        runs.append(s)

    return Swarm(name, pause=lambda: log.append(("pause", name, clock.t)),
                 resume=lambda: log.append(("resume", name, clock.t)), run_for=run_for,
                 done=lambda: finish_after is not None and len(runs) >= finish_after)


def test_blocks_alternate_and_the_waiting_swarm_is_always_paused():
    clock, log = FakeClock(), []
    a, b = _swarm("runtime", clock, log), _swarm("baseline", clock, log)
    n = {"blocks": 0}

    def until():
        n["blocks"] += 1
        return n["blocks"] >= 5

    w = alternate(a, b, 0.15, until, clock=clock)
    assert [e[:2] for e in log] == [("resume", "runtime"), ("pause", "runtime"), ("resume", "baseline"),
                                   ("pause", "baseline"), ("resume", "runtime"), ("pause", "runtime"),
                                   ("resume", "baseline"), ("pause", "baseline"), ("resume", "runtime"),
                                   ("pause", "runtime")]
    running = set()
    for kind, name, _ in log:  # never both resumed at once
        (running.add if kind == "resume" else running.discard)(name)
        assert len(running) <= 1
    assert [x for ab in w["runtime"] for x in ab] == pytest.approx([0.0, 0.15, 0.3, 0.45, 0.6, 0.75])
    assert [x for ab in w["baseline"] for x in ab] == pytest.approx([0.15, 0.3, 0.45, 0.6])


def test_alternation_stops_when_either_swarm_is_done():
    clock, log = FakeClock(), []
    a, b = _swarm("runtime", clock, log), _swarm("baseline", clock, log, finish_after=2)
    w = alternate(a, b, 0.1, lambda: False, clock=clock)
    assert len(w["baseline"]) == 2 and len(w["runtime"]) == 2
    assert log[-1][:2] == ("pause", "baseline")  # left paused: the caller resumes


def test_alternate_refuses_a_bad_block_or_two_swarms_of_one_name():
    clock = FakeClock()
    a = _swarm("x", clock, [])
    with pytest.raises(ValueError, match="block_s"):
        alternate(a, _swarm("y", clock, []), 0.0, lambda: True, clock=clock)
    with pytest.raises(ValueError, match="different names"):
        alternate(a, _swarm("x", clock, []), 0.1, lambda: True, clock=clock)


def test_only_periods_inside_one_window_count_and_each_window_drops_its_first():
    # round r starts at r (agent a) and r + 0.1 (agent b): latest start r + 0.1, period 1
    a = {r: float(r) for r in range(20)}
    b = {r: r + 0.1 for r in range(20)}
    b[7] = 7.6  # a slow start: periods 6→7 = 1.5, 7→8 = 0.5
    windows = [(0.0, 5.5), (6.0, 12.0)]
    # window 1: starts 0.1 … 5.1 → periods of rounds 0…4 (5 periods), first 2 dropped → 3
    # window 2: starts 6.1, 7.6, 8.1 … 11.1 → periods of rounds 6…10: 1.5, 0.5, 1, 1, 1; first 2 dropped
    got = periods_in_windows([a, b], windows, skip=2)
    assert got == pytest.approx([1.0, 1.0, 1.0, 1.0, 1.0, 1.0])
    assert periods_in_windows([a, b], windows, skip=0)[5:7] == pytest.approx([1.5, 0.5])
    # a period that straddles the end of a window (5.1 → 6.1) or the gap between two is never kept
    assert all(p < 1.6 for p in periods_in_windows([a, b], [(0.0, 20.0)], skip=0))
    assert periods_in_windows([a, b], [(0.0, 5.5), (5.6, 6.05)], skip=0) == pytest.approx([1.0] * 5)


def test_a_round_not_started_by_every_agent_is_not_timed():
    a = {0: 0.0, 1: 1.0, 2: 2.0, 3: 3.0}
    b = {0: 0.0, 1: 1.0, 3: 3.0}  # b's round 2 is missing: periods 1→2 and 2→3 are unknown
    assert periods_in_windows([a, b], [(0.0, 10.0)], skip=0) == [1.0]
    assert periods_in_windows([], [(0.0, 1.0)], skip=0) == []


def test_rounds_in_windows_lists_each_windows_rounds():
    s = {0: 0.0, 1: 1.0, 2: 2.0, 3: 3.0, 4: 4.0}
    assert rounds_in_windows(s, [(0.5, 2.5), (3.0, 9.0), (9.5, 10.0)]) == [[1, 2], [3, 4], []]
