"""An agent's per-round Metrics rows: every row into its own run directory, a sample of them live.

AgentMachine emits one cover Metrics per round (ψ_i, m_i, |u_i|, Ĵ_i, p̂_i, ring size,
imbalance): the rows runtime.run_report turns back into the run's trace. Sent over Zenoh, N
agents' rows woke the supervisor N times a round; on 2 cores that cost a 2-agent lockstep round
~0.4 ms, more than the rest of the runtime (bench-runtime). So the agent process writes every row
to its events.jsonl as a "row" event (flushed per line: a SIGKILLed agent's rows survive it) and
publishes a row live at most every `live_period` seconds — what the supervisor needs for progress
and fault timing. Every other Metrics (centre, plan, joined, parked, converged) and every other
publication goes out as before. The supervisor reads the rows back from the run directories of
the agents it launched (Supervisor.metric_history).

live_period 0 publishes every row live: for agents whose run directory the supervisor cannot
read (started by hand on another host: `poricov agent --option metrics_live=0`).
"""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Callable

ROW_EVENT = "row"
LIVE_PERIOD_DEFAULT = 0.02


def is_round_row_values(values) -> bool:
    """Metrics values of a cover round (the trace's rows carry ψ and the position)."""
    return isinstance(values, dict) and "psi" in values and "x" in values


def is_round_row(message) -> bool:
    """A cover round's Metrics."""
    return type(message).__name__ == "Metrics" and is_round_row_values(getattr(message, "values", None))


class RowPublisher:
    """The driver's Publish handler: round rows → recorder (+ a live one per live_period), the
    rest → transport.publish."""

    def __init__(self, publish: Callable[[str, object], None], recorder, agent_id: int,
                 live_period: float = LIVE_PERIOD_DEFAULT, clock: Callable[[], float] = time.monotonic):
        if not live_period >= 0:
            raise ValueError(f"metrics_live must be ≥ 0 seconds, got {live_period!r}")
        self.publish, self.recorder, self.agent_id = publish, recorder, int(agent_id)
        self.live_period, self.clock = float(live_period), clock
        self._last_live: float | None = None
        self.rows = self.live_rows = 0

    def __call__(self, action) -> None:
        m = action.message
        if self.recorder is not None and is_round_row(m):
            self.rows += 1
            self.recorder.event_plain(ROW_EVENT, agent=self.agent_id, round=m.env.round, values=m.values)
            now = self.clock()
            if self._last_live is not None and now - self._last_live < self.live_period:
                return
            self._last_live = now
            self.live_rows += 1
        self.publish(action.key, m)


def read_rows(events_path: str | Path, t0: float = 0.0) -> list[dict]:
    """The "row" events of an events.jsonl as Metrics rows: [{t (wall clock − t0), agent, round,
    values, type "Metrics", key "row"}]. A line cut short by a kill (the last one) is skipped; a
    missing file has no rows."""
    rows = []
    try:
        fh = open(events_path, encoding="utf-8")
    except FileNotFoundError:
        return rows
    with fh:
        for line in fh:
            if f'"kind": "{ROW_EVENT}"' not in line:
                continue
            try:
                e = json.loads(line)
            except json.JSONDecodeError:
                continue
            if e.get("kind") == ROW_EVENT and isinstance(e.get("values"), dict):
                rows.append(dict(t=float(e["t"]) - t0, agent=int(e["agent"]), round=int(e["round"]),
                                 values=e["values"], type="Metrics", key="row"))
    return rows


def with_agent_rows(live: list[dict], agent_rows: dict[int, list[dict]]) -> list[dict]:
    """The live Metrics (dicts with agent, values, t) with each agent's round rows replaced by
    the ones it recorded, when it recorded any (the live ones are a sample); sorted by t."""
    recorded = {a for a, rows in agent_rows.items() if rows}
    out = [r for rows in agent_rows.values() for r in rows]
    out += [h for h in live if not (h["agent"] in recorded and is_round_row_values(h.get("values")))]
    return sorted(out, key=lambda h: h["t"])


def agent_rows_in(run_dir: str | Path, agent_ids, t0: float = 0.0) -> dict[int, list[dict]]:
    """read_rows of <run_dir>/agents/<id>/events.jsonl for each id (a run directory's layout)."""
    return {int(i): read_rows(Path(run_dir) / "agents" / str(i) / "events.jsonl", t0) for i in agent_ids}
