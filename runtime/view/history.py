"""A run directory read back for viewing: the scenario, τ (and the World when it is there), and
every cover round from the agents' own row logs — so a run whose supervisor was killed can still
be replayed; and the run directory of `poricov simulate --out`, written in the same layout.

Layout (poricov run): scenario.json; agents/<id>/rows.msgpack (poricov.runtime.node.telemetry) and
agents/<id>/events.jsonl; events.jsonl (the supervisor's: final states, faults); map.npz and
world.npz (--map-source reference) or world-cache/world-<digest>/ (patches: the directory the
agents' map_ready events name). The rounds are put together by poricov.runtime.swarm.report's
trace_from_metrics, the same reconstruction report.json is made of.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from poricov.agent.scenario import Scenario
from poricov.agent.swarm import SwarmState, sector_labels
from poricov.agent.world import World
from poricov.mapper.reference import ConformalMap, load_map, save_map
from poricov.runtime.node.recorder import Recorder, to_jsonable
from poricov.runtime.node.telemetry import ROWS_FILE, RowLog, agent_rows_in, is_round_row_values
from poricov.runtime.setup.prepare import MAP_FILE, WORLD_FILE, load_world
from poricov.runtime.setup.scenario_file import load_scenario
from poricov.runtime.sim.simulate import Trace
from poricov.runtime.swarm.report import agreed_map, metric_rows_from_run, trace_from_metrics
from poricov.runtime.view.scene import Snapshot

SCENARIO_FILE = "scenario.json"
REPORT_FILE = "report.json"


class NotARunError(ValueError):
    """The directory holds no run that can be viewed (no scenario, no map, or no complete round)."""


@dataclass
class RunHistory:
    """One run, round by round.

    trace      : ids, p̂ (before the round's step), m, |u|, ψ, J of rounds 0 … T−1.
    final      : the state after the last round (None when the agents' final rows are lost).
    agent_cost : (round, id) → Ĵ_i of that agent in that round.
    round_t    : wall clock (time.time()) at which each round completed (its last row).
    world      : None when the World is not in the run directory (no centroids then).
    """

    run_dir: Path | None
    scenario: Scenario
    cmap: ConformalMap
    world: World | None
    trace: Trace
    final: SwarmState | None
    agent_cost: dict[tuple[int, int], float]
    round_t: list[float]

    @property
    def rounds(self) -> int:
        return len(self.trace.records)

    def all_ids(self) -> list[int]:
        return sorted({a for ids in self.trace.ids for a in ids})

    def state(self, t: int) -> tuple[tuple[int, ...], np.ndarray, np.ndarray]:
        """(ids, ψ, p̂) at the start of round t; t = rounds: the final state (or the last round's)."""
        if t < self.rounds:
            return self.trace.ids[t], self.trace.records[t].psi, self.trace.positions[t]
        if self.final is not None:
            return self.final.ids, self.final.psi, self.final.p
        return self.trace.ids[-1], self.trace.records[-1].psi, self.trace.positions[-1]

    def snapshots(self, centroids=None):
        """Snapshot of every round and of the end (rounds + 1 of them); failed agents at their last
        position. centroids(ids, psi, p) → (N, 2), e.g. a CentroidTracker; None: no targets."""
        last: dict[int, np.ndarray] = {}
        for t in range(self.rounds + 1):
            ids, psi, p = self.state(t)
            failed = {a: q for a, q in last.items() if a not in ids}
            c = None if centroids is None else centroids(ids, psi, p)
            yield Snapshot(t, tuple(ids), np.asarray(psi, float), np.asarray(p, float), c, failed)
            last.update({a: np.asarray(p[k], float) for k, a in enumerate(ids)})

    def changes(self) -> list[tuple[int, str, tuple[int, ...]]]:
        """(round, "failed" | "joined", ids): who left or entered the ring at the start of each round."""
        out = []
        for t in range(1, self.rounds):
            before, now = set(self.trace.ids[t - 1]), set(self.trace.ids[t])
            if before - now:
                out.append((t, "failed", tuple(sorted(before - now))))
            if now - before:
                out.append((t, "joined", tuple(sorted(now - before))))
        return out


def agent_ids(run_dir: Path) -> list[int]:
    d = Path(run_dir) / "agents"
    return sorted(int(p.name) for p in d.iterdir() if p.name.isdigit()) if d.is_dir() else []


def find_map(run_dir: str | Path) -> tuple[Path | None, Path | None]:
    """(map.npz, world.npz or None) of a run directory; (None, None) while there is none yet.
    A patches run's world-cache directory is found through the agents' map_ready events, or, when
    the run directory was moved since, by its name under <run_dir>/world-cache."""
    run_dir = Path(run_dir)
    if (run_dir / MAP_FILE).is_file():
        world = run_dir / WORLD_FILE
        return run_dir / MAP_FILE, world if world.is_file() else None
    wdir, _ = agreed_map(run_dir, agent_ids(run_dir))
    if wdir is None:
        return None, None
    wdir = Path(wdir)
    if not (wdir / MAP_FILE).is_file():
        wdir = run_dir / "world-cache" / wdir.name
    if not (wdir / MAP_FILE).is_file():
        return None, None
    return wdir / MAP_FILE, wdir / WORLD_FILE if (wdir / WORLD_FILE).is_file() else None


def load_scenario_of(run_dir: str | Path) -> Scenario:
    path = Path(run_dir) / SCENARIO_FILE
    if not path.is_file():
        raise NotARunError(f"{run_dir} holds no {SCENARIO_FILE}: not a run directory of poricov run or simulate --out.")
    return load_scenario(path)


def load_run_world(scenario: Scenario, cmap: ConformalMap, world_path: Path | None) -> World | None:
    """The run's World (memory-mapped table), or None when it is missing or does not load."""
    if world_path is None:
        return None
    try:
        return load_world(world_path, scenario, cmap, mmap=True)
    except (OSError, ValueError):
        return None


def run_rows(run_dir: Path) -> list[dict]:
    """The run's Metrics rows: the agents' row logs with what the supervisor heard
    (poricov.runtime.swarm.report.metric_rows_from_run); the row logs alone when the supervisor's
    events.jsonl is not there (it ran elsewhere, or its directory was lost)."""
    if (run_dir / "events.jsonl").is_file():
        return metric_rows_from_run(run_dir)
    rows = [dict(agent=r["agent"], round=r["round"], values=r["values"], t=r["t"])
            for per in agent_rows_in(run_dir, agent_ids(run_dir)).values() for r in per]
    return sorted(rows, key=lambda r: r["t"])


def load_history(run_dir: str | Path, with_world: bool = True) -> RunHistory:
    """The run in run_dir (module docstring). Raises NotARunError when it cannot be viewed."""
    run_dir = Path(run_dir)
    scenario = load_scenario_of(run_dir)
    map_path, world_path = find_map(run_dir)
    if map_path is None:
        raise NotARunError(f"{run_dir} holds no map (map.npz, or a world-cache the agents agreed on).")
    cmap = load_map(map_path)
    world = load_run_world(scenario, cmap, world_path) if with_world else None
    rows = run_rows(run_dir)
    trace, final, extra = trace_from_metrics(rows)
    if not trace.records:
        raise NotARunError(f"{run_dir}: no complete cover round in the agents' rows.")
    cost = {(int(r["round"]), int(r["agent"])): float(r["values"]["J"]) for r in rows
            if is_round_row_values(r.get("values")) and "J" in r["values"]}
    return RunHistory(run_dir, scenario, cmap, world, trace, final, cost, list(extra["round_end_t"]))


def save_simulation(out: str | Path, scenario: Scenario, cmap: ConformalMap, world: World, report: dict,
                    trace: Trace, start: float | None = None) -> Path:
    """Write `poricov simulate`'s run as a run directory of `poricov run`'s layout: scenario.json,
    map.npz, report.json, events.jsonl and agents/<id>/rows.msgpack with every round's row as an agent would
    have written it (ψ_i, m_i, |u_i|, Ĵ_i, p̂_i, ring size) and its final state. Ĵ_i is computed
    again here as poricov.agent.swarm.agent_motion does (the trace keeps only J = Σ Ĵ_i); the rows'
    clock is `start` (default now) plus the rounds' compute time."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / SCENARIO_FILE).write_text(json.dumps(scenario.to_dict(), indent=2))
    save_map(out / MAP_FILE, cmap)
    now = [time.time() if start is None else float(start)]
    logs: dict[int, RowLog] = {}

    def log_of(a: int) -> RowLog:
        if a not in logs:
            path = out / "agents" / str(a) / ROWS_FILE
            if path.exists():
                path.unlink()  # a row log is appended to: start this run's empty
            logs[a] = RowLog(path, clock=lambda: now[0])
        return logs[a]

    try:
        for t, (ids, rec, p) in enumerate(zip(trace.ids, trace.records, trace.positions)):
            now[0] += trace.seconds[t] if t < len(trace.seconds) else 0.0
            labels = sector_labels(world, rec.psi)
            ml = rec.m.tolist()
            for i, a in enumerate(ids):
                J_i = world.cost.agent_cost_gradient(p[i], labels == i)[0]
                x, y = p[i].tolist()
                log_of(a).write(a, t, dict(psi=float(rec.psi[i]), m=ml[i], u=float(rec.u[i]), J=float(J_i), x=x, y=y,
                                           agents=len(ids), epoch=0, imbalance=max(ml) / min(ml)))
        T = len(trace.records)
        for a, psi, (x, y) in zip(report["ids"], report["psi"], report["positions_xi"]):
            log_of(int(a)).write(int(a), T, dict(psi_final=float(psi), x_final=float(x), y_final=float(y)))
    finally:
        for log in logs.values():
            log.close()
    events = out / "events.jsonl"
    if events.exists():
        events.unlink()
    with Recorder(out, source="simulate") as rec:
        rec.event("simulated", scenario=scenario.name, rounds=len(trace.records), agents=sorted(logs))
    (out / REPORT_FILE).write_text(json.dumps(to_jsonable(report), indent=2) + "\n")
    return out
