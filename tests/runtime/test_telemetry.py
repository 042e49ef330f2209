"""poricov.runtime.node.telemetry: every round row to the agent's run directory, a live sample over Zenoh."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.events import Publish
from poricov.protocol.messages import Metrics, PartitionState, envelope
from poricov.runtime.node.telemetry import RowLog, RowPublisher, agent_rows_in, clear_rows, read_rows, with_agent_rows


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def _row(r: int) -> Publish:
    return Publish("poricov/s/metrics/3", Metrics(envelope("s", 3, r), values=dict(psi=0.5 + r, x=0.1, y=0.2, m=1.0)))


def test_every_row_is_recorded_and_one_per_live_period_is_published(tmp_path):
    sent, clock = [], Clock()
    log = RowLog(tmp_path / "rows.msgpack")
    pub = RowPublisher(lambda k, m: sent.append((k, m)), log, 3, live_period=0.02, clock=clock)
    for r in range(10):  # 10 rounds 5 ms apart: live at 0, 20, 40 ms
        clock.t = r / 200
        pub(_row(r))
    other = Publish("poricov/s/metrics/3", Metrics(envelope("s", 3, 10), values=dict(converged=1)))
    state = Publish("poricov/s/agent/3/partition", PartitionState(envelope("s", 3, 10), psi=1.0, m=None,
                                                                  p_xi=np.array([0.1, 0.2])))
    pub(other)
    pub(state)
    log.close()
    assert [m.env.round for _, m in sent[:-2]] == [0, 4, 8]
    assert sent[-2][1] is other.message and sent[-1][1] is state.message  # never held back
    rows = read_rows(tmp_path / "rows.msgpack")
    assert [(r["agent"], r["round"]) for r in rows] == [(3, r) for r in range(10)]
    assert rows[7]["values"] == dict(psi=7.5, x=0.1, y=0.2, m=1.0) and rows[7]["type"] == "Metrics"
    assert (pub.rows, pub.live_rows) == (10, 3)


def test_live_period_zero_publishes_every_row(tmp_path):
    sent = []
    pub = RowPublisher(lambda k, m: sent.append(m), RowLog(tmp_path / "rows.msgpack"), 3, live_period=0.0, clock=Clock())
    for r in range(4):
        pub(_row(r))
    assert [m.env.round for m in sent] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match="metrics_live"):
        RowPublisher(lambda k, m: None, None, 3, live_period=-1.0)


def test_a_row_cut_short_by_a_kill_is_skipped(tmp_path):
    log = RowLog(tmp_path / "rows.msgpack")
    pub = RowPublisher(lambda k, m: None, log, 3, clock=Clock())
    pub(_row(0))
    pub(_row(1))
    log.close()
    data = (tmp_path / "rows.msgpack").read_bytes()
    (tmp_path / "rows.msgpack").write_bytes(data[:-7])  # SIGKILL in the middle of the last record
    assert [r["round"] for r in read_rows(tmp_path / "rows.msgpack")] == [0]
    (tmp_path / "rows.msgpack").write_bytes(data + b"\xc1garbage")  # never written by RowLog: ignored from there
    assert [r["round"] for r in read_rows(tmp_path / "rows.msgpack")] == [0, 1]
    assert read_rows(tmp_path / "missing.msgpack") == []


def test_recorded_rows_replace_the_live_sample_of_their_agent_only():
    live = [dict(t=1.0, agent=1, round=0, values=dict(psi=0.1, x=0.0)),
            dict(t=1.5, agent=1, round=5, values=dict(joined_round=5)),
            dict(t=2.0, agent=2, round=0, values=dict(psi=0.2, x=0.0))]
    files = {1: [dict(t=0.9, agent=1, round=r, values=dict(psi=0.1 * r, x=0.0)) for r in range(3)], 2: []}
    merged = with_agent_rows(live, files)
    assert [(h["agent"], h["round"]) for h in merged] == [(1, 0), (1, 1), (1, 2), (1, 5), (2, 0)]
    assert merged[3]["values"] == dict(joined_round=5)  # not a round row: kept from the live ones


def test_rows_keep_their_values_bit_for_bit(tmp_path):
    log = RowLog(tmp_path / "rows.msgpack", clock=lambda: 5.0)
    vals = dict(psi=0.1 + 0.2, m=2, imbalance=1.0000000000000002)
    log.write(3, 7, vals)
    log.write(3, 8, dict(psi=np.float64(0.5), agents=np.int64(2)))  # numpy scalars: as floats
    log.close()
    a, b = read_rows(tmp_path / "rows.msgpack", t0=1.0)
    assert a == dict(t=4.0, agent=3, round=7, values=vals, type="Metrics", key="row")
    assert type(a["values"]["m"]) is int and a["values"]["psi"] == 0.1 + 0.2
    assert b["values"] == dict(psi=0.5, agents=2.0)


def test_a_new_run_clears_the_row_logs_of_an_earlier_one(tmp_path):
    for i in (1, 2):
        log = RowLog(tmp_path / "agents" / str(i) / "rows.msgpack")
        log.write(i, 0, dict(psi=0.1, x=0.0))
        log.close()
    assert clear_rows(tmp_path, [1, 2, 3]) == [tmp_path / "agents" / "1" / "rows.msgpack",
                                                tmp_path / "agents" / "2" / "rows.msgpack"]
    assert agent_rows_in(tmp_path, [1, 2]) == {1: [], 2: []}
    assert clear_rows(tmp_path, [1]) == []
