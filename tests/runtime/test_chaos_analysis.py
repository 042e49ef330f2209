"""poricov.runtime.chaos.analysis on a run written by hand: rounds by Metrics, where re-convergence
is counted from and how long it takes, crashes, and how soon the survivors saw a victim go."""
from __future__ import annotations

import json
import signal

import pytest

from poricov.runtime.chaos.analysis import (count_crashes, departure_latency, first_shrunk_round, last_complete_round,
                                            metrics_by_round, rounds_to_reconverge)


def _row(rnd, agent, imbalance, agents=3):
    return dict(type="Metrics", round=rnd, agent=agent, values=dict(imbalance=imbalance, agents=agents, m=1.0))


# agents 1, 2 survive; 3 is killed after round 2: the survivors' ring shrinks at round 3, their
# imbalance jumps, then settles from round 6 on (round 7 has a relapse that round 8 ends)
HISTORY = ([_row(r, a, 1.001) for r in range(3) for a in (1, 2, 3)]
           + [_row(r, a, imb, agents=2) for r, imb in [(3, 1.4), (4, 1.1), (5, 1.004), (6, 1.2), (7, 1.003),
                                                     (8, 1.001), (9, 1.0)] for a in (1, 2)]
           + [dict(type="Metrics", round=4, agent=1, values=dict(converged=1)),  # not a cover round
              dict(type="PartitionState", round=5, agent=2, values=None)])


def test_cover_metrics_by_round_and_the_last_complete_round():
    by_round = metrics_by_round(HISTORY)
    assert sorted(by_round) == list(range(10))
    assert sorted(by_round[2]) == [1, 2, 3] and sorted(by_round[3]) == [1, 2]
    assert last_complete_round(by_round, [1, 2]) == 8  # the very last one (9) is skipped
    assert last_complete_round(by_round, [1, 2, 3]) == 1
    assert last_complete_round({0: {1: {}}}, [1]) == 0 and last_complete_round({}, [1]) is None


def test_reconvergence_counts_from_the_first_shrunk_round_to_the_last_settling():
    by_round = metrics_by_round(HISTORY)
    start = first_shrunk_round(by_round, [1, 2], 3)
    assert start == 3
    assert rounds_to_reconverge(by_round, [1, 2], start, 8) == 7 - 3  # settled from round 7, not 5
    assert rounds_to_reconverge(by_round, [1, 2], start, 6) is None  # still off at round 6
    assert rounds_to_reconverge(by_round, [1, 2], None, 8) is None
    assert first_shrunk_round(metrics_by_round(HISTORY[:9]), [1, 2], 3) is None


def _log(tmp_path, agent, *events):
    d = tmp_path / "agents" / str(agent)
    d.mkdir(parents=True, exist_ok=True)
    (d / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))


def test_crashes_are_tracebacks_or_unexplained_exit_codes(tmp_path):
    _log(tmp_path, 1, dict(kind="crash", t=1.0), dict(kind="stopped", t=2.0))
    _log(tmp_path, 2)
    codes = {1: 1, 2: 0, 3: -signal.SIGKILL, 4: 3, 5: None}
    crashes, events = count_crashes(tmp_path, codes, killed=[3])
    assert events == {1: 1, 2: 0, 3: 0, 4: 0, 5: 0}
    assert crashes == 2  # agent 1's traceback (its exit code 1 is not counted again) and agent 4's exit 3
    assert count_crashes(tmp_path, codes, killed=[])[0] == 3  # a SIGKILL nobody asked for


def test_departure_latency_is_the_first_survivor_log_naming_a_victim(tmp_path):
    _log(tmp_path, 1, dict(kind="log", text="peer left", peer=3, t=99.0),  # before the fault: not this one
         dict(kind="log", text="peer left", peer=3, t=101.5))
    _log(tmp_path, 2, dict(kind="log", text="peer left", peer=4, t=100.2),
         dict(kind="log", text="departure notice", peer=3, t=100.8))
    assert departure_latency(tmp_path, [1, 2], {3}, 100.0) == pytest.approx(0.8)
    assert departure_latency(tmp_path, [1], {4}, 100.0) is None
