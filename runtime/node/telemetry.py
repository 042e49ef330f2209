"""An agent's per-round Metrics rows: every row into its own run directory, a sample of them live.

AgentMachine emits one cover Metrics per round (ψ_i, m_i, |u_i|, Ĵ_i, p̂_i, ring size,
imbalance): the rows poricov.runtime.swarm.report turns back into the run's trace. Sent over Zenoh, N
agents' rows woke the supervisor N times a round; on 2 cores that cost a 2-agent lockstep round
~0.4 ms, more than the rest of the runtime (bench-runtime). So the agent process appends every
row to <out>/rows.msgpack (RowLog: one msgpack record per row, one write(2) each, so a SIGKILLed
agent's rows survive it; binary floats, where a JSON line's float formatting cost ~80 µs of the
round in a running agent) and publishes a row live at most every `live_period` seconds — what
the supervisor needs for progress and fault timing. Every other Metrics (centre, plan, joined,
parked, converged) and every other publication goes out as before. The supervisor reads the rows
back from the run directories of the agents it launched (Supervisor.metric_history).

live_period 0 publishes every row live: for agents whose run directory the supervisor cannot
read (started by hand on another host: `poricov agent --option metrics_live=0`).
"""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

import msgpack

from poricov.protocol.messages import Metrics

ROWS_FILE = "rows.msgpack"
LIVE_PERIOD_DEFAULT = 0.02


def is_round_row_values(values) -> bool:
    """Metrics values of a cover round (the trace's rows carry ψ and the position)."""
    return isinstance(values, dict) and "psi" in values and "x" in values


def is_round_row(message) -> bool:
    """A cover round's Metrics."""
    return isinstance(message, Metrics) and is_round_row_values(message.values)


class RowLog:
    """Append-only file of [t (wall clock), agent, round, values] msgpack records, one write(2)
    per record (no user-space buffer to lose)."""

    def __init__(self, path: str | Path, clock: Callable[[], float] = time.time):
        self.path, self.clock = Path(path), clock
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)

    def write(self, agent: int, round: int, values: dict) -> None:
        if self._fd is None:
            return
        record = [self.clock(), agent, round, values]
        try:
            data = msgpack.packb(record)
        except TypeError:  # a numpy scalar among the values
            data = msgpack.packb([record[0], agent, round, {k: float(v) for k, v in values.items()}])
        os.write(self._fd, data)

    def close(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


class CoverWindow:
    """What an agent's cover phase cost it, measured between its first and its latest round row:
    wall seconds, process CPU seconds, and what it received — counters() → cumulative (samples,
    payload bytes, {message class: (messages, bytes)}), e.g. Transport.received_counters. One
    snapshot per row; summary() gives the differences over the `rounds` row intervals between the
    first and the latest, so every figure divides by rounds that were measured."""

    def __init__(self, counters: Callable[[], tuple], clock: Callable[[], float] = time.monotonic,
                 cpu: Callable[[], float] = time.process_time):
        self.counters, self.clock, self.cpu = counters, clock, cpu
        self.first: tuple | None = None
        self.last: tuple | None = None
        self.rows = 0

    def row(self) -> None:
        """A round row was recorded: snapshot (wall, CPU, counters)."""
        snap = (self.clock(), self.cpu(), self.counters())
        if self.first is None:
            self.first = snap
        self.last = snap
        self.rows += 1

    def summary(self) -> dict | None:
        """{"rounds", "wall_s", "cpu_s", "received": {"messages", "bytes"}, "received_by_kind":
        {class: {"messages", "bytes"}}} over the row intervals after the first row (None before
        a second row)."""
        if self.first is None or self.rows < 2:
            return None
        (t0, c0, (n0, b0, k0)), (t1, c1, (n1, b1, k1)) = self.first, self.last
        kinds = {}
        for k, (m, b) in sorted(k1.items()):
            m0, bb0 = k0.get(k, (0, 0))
            if m > m0:
                kinds[k] = dict(messages=m - m0, bytes=b - bb0)
        return dict(rounds=self.rows - 1, wall_s=t1 - t0, cpu_s=c1 - c0,
                    received=dict(messages=n1 - n0, bytes=b1 - b0), received_by_kind=kinds)


class RowPublisher:
    """The driver's Publish handler: round rows → the row log (+ a live one per live_period),
    the rest → transport.publish. window: a CoverWindow told of every round row, or None."""

    def __init__(self, publish: Callable[[str, object], None], log: RowLog | None, agent_id: int,
                 live_period: float = LIVE_PERIOD_DEFAULT, clock: Callable[[], float] = time.monotonic,
                 window: CoverWindow | None = None):
        if not live_period >= 0:
            raise ValueError(f"metrics_live must be ≥ 0 seconds, got {live_period!r}")
        self.publish, self.log, self.agent_id = publish, log, int(agent_id)
        self.live_period, self.clock = float(live_period), clock
        self.window = window
        self._last_live: float | None = None
        self.rows = self.live_rows = 0

    def __call__(self, action) -> None:
        m = action.message
        if self.log is not None and is_round_row(m):
            self.rows += 1
            if self.window is not None:
                self.window.row()
            self.log.write(self.agent_id, m.env.round, m.values)
            now = self.clock()
            if self._last_live is not None and now - self._last_live < self.live_period:
                return
            self._last_live = now
            self.live_rows += 1
        self.publish(action.key, m)


def read_rows(path: str | Path, t0: float = 0.0) -> list[dict]:
    """A row log's records as Metrics rows: [{t (wall clock − t0), agent, round, values, type
    "Metrics", key "row"}]. A record cut short by a kill (the last one) is dropped; a missing
    file has no rows."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return []
    rows = []
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=True)
    unpacker.feed(data)
    try:
        for rec in unpacker:
            if isinstance(rec, list) and len(rec) == 4 and isinstance(rec[3], dict):
                t, agent, rnd, values = rec
                rows.append(dict(t=float(t) - t0, agent=int(agent), round=int(rnd), values=values,
                                 type="Metrics", key="row"))
    except (ValueError, TypeError, msgpack.UnpackException):
        pass  # garbage after a cut: what came before stands
    return rows


def with_agent_rows(live: list[dict], agent_rows: dict[int, list[dict]]) -> list[dict]:
    """The live Metrics (dicts with agent, values, t) with each agent's round rows replaced by
    the ones it recorded, when it recorded any (the live ones are a sample); sorted by t."""
    recorded = {a for a, rows in agent_rows.items() if rows}
    out = [r for rows in agent_rows.values() for r in rows]
    out += [h for h in live if not (h["agent"] in recorded and is_round_row_values(h.get("values")))]
    return sorted(out, key=lambda h: h["t"])


def clear_rows(run_dir: str | Path, agent_ids) -> list[Path]:
    """Remove agents/<id>/rows.msgpack of earlier runs in this run directory (a row log is
    appended to — a restarted agent keeps its first incarnation's rows — so a new run must start
    it empty, or its trace would mix two runs' rounds). Returns the files removed."""
    gone = []
    for i in agent_ids:
        path = Path(run_dir) / "agents" / str(int(i)) / ROWS_FILE
        if path.exists():
            path.unlink()
            gone.append(path)
    return gone


def agent_rows_in(run_dir: str | Path, agent_ids, t0: float = 0.0) -> dict[int, list[dict]]:
    """read_rows of <run_dir>/agents/<id>/rows.msgpack for each id (a run directory's layout)."""
    return {int(i): read_rows(Path(run_dir) / "agents" / str(i) / ROWS_FILE, t0) for i in agent_ids}
