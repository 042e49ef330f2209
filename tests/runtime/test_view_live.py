"""`poricov run --view`'s supervisor side (poricov.runtime.view.live_run.LiveRun): the latest row
of each agent handed over every period, never waited for; an agent whose token goes is failed
(grey at its last position) unless it had reported its final state; and the view process
refuses a port that is taken, at once."""
from __future__ import annotations

import socket

import pytest

from poricov.runtime.view.live_run import LiveRun, ViewProcess


class FakeView:
    def __init__(self, room: int = 10):
        self.sent, self.room = [], room

    def send(self, snapshot: dict) -> bool:
        if len(self.sent) >= self.room:
            return False  # a full queue: the snapshot is dropped
        self.sent.append(snapshot)
        return True


class Clock:
    t = 0.0

    def __call__(self) -> float:
        return self.t


def _row(x: float) -> dict:
    return {"psi": 0.5, "m": 1.0, "u": 0.1, "J": 0.2, "x": x, "y": 0.0}


def test_one_snapshot_per_period_with_each_agents_latest_row():
    view, clock = FakeView(), Clock()
    live = LiveRun(view, period=0.2, clock=clock)
    for k in range(10):  # 10 rows each in 0.1 s: one snapshot, then the next period's
        clock.t = 0.01 * k
        for a in (1, 2):
            live("metric", agent=a, round=k, values=_row(0.1 * k))
        live("tick")
    assert len(view.sent) == 1
    clock.t = 0.25
    live("tick")
    assert len(view.sent) == 2 and view.sent[-1]["rows"][2]["round"] == 9 and view.sent[-1]["rows"][2]["x"] == 0.9
    clock.t = 0.5
    live("tick")
    assert len(view.sent) == 2  # nothing new: nothing sent


def test_a_lost_token_is_a_failure_unless_the_agent_had_finished():
    view, clock = FakeView(), Clock()
    live = LiveRun(view, period=0.0, clock=clock)
    for a in (1, 2, 3):
        live("metric", agent=a, round=5, values=_row(float(a)))
    live("peer", agent=1, alive=False)  # exits after its last round; its final row was still queued
    live("metric", agent=1, round=6, values={"psi_final": 0.5, "x_final": 1.0, "y_final": 0.0})
    live("peer", agent=3, alive=False)  # killed
    clock.t = 1.0
    live("tick")
    last = view.sent[-1]
    assert sorted(last["rows"]) == [1, 2] and last["failed"] == {3: (3.0, 0.0)} and last["gone"] == [3]


def test_a_full_queue_drops_the_snapshot_and_keeps_the_state():
    view, clock = FakeView(room=0), Clock()
    live = LiveRun(view, period=0.0, clock=clock)
    live("metric", agent=1, round=0, values=_row(0.0))
    live("peer", agent=1, alive=False)
    live("tick")
    assert view.sent == [] and live.gone == [1]  # told in the next snapshot that goes through
    view.room = 1
    live("tick")
    assert view.sent[0]["gone"] == [1] and live.gone == []


def test_a_taken_port_is_refused_before_anything_starts(tmp_path):
    with socket.create_server(("127.0.0.1", 0)) as s:
        port = s.getsockname()[1]
        with pytest.raises(ValueError, match="cannot serve"):
            ViewProcess(tmp_path, "127.0.0.1", port)
