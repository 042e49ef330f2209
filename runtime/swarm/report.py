"""The report of a `poricov run`: the agents' per-round Metrics turned into poricov.runtime.sim.simulate's JSON.

Every agent publishes, for each cover round t it computes, Metrics(round t) with its own ψ_i^t,
m_i^t, |u_i^t|, Ĵ_i^t, p̂_i^t = (x, y) (before the round's step), its ring size and epoch; and at
the end Metrics with psi_final, x_final, y_final (the state after the last round). The
supervisor collects them (Supervisor.metric_history: the live ones, and every round's rows from
the agents' run directories, poricov.runtime.node.telemetry); trace_from_metrics puts them back together into
a poricov.runtime.sim.simulate.Trace — round t's vectors in ring order (ascending ids, as the ring is built),
J^t = Σ Ĵ_i summed in that order as poricov.agent.swarm.swarm_round does — and poricov.runtime.sim.simulate's own
assemble_report (phase_summary, converged_after, safety, Theorem 3.1 numbers) makes the report.
So a lockstep run's report equals `poricov simulate`'s field for field, except:

- phases "nominal": simulate runs an extra fault-free continuation of the whole run for it; a
  real swarm cannot, so here nominal = the pre-fault rounds of the real run (the same rounds as
  "pre-fault"; with no faults, the whole run);
- t_avg_s: wall seconds per round as the supervisor saw rounds complete (every agent computes
  its own share in parallel, so this is the per-agent time per iteration, messaging and CPU
  contention of N processes on this machine included), not simulate's compute time / N;
- plan.seconds: wall time from the centre being agreed to the first agent covering.

Plus the runtime's fields (processes with pids and memory, messages, bytes, faults, liveliness,
rounds, …) from Supervisor.report(). With inexact bodies (poricov.agent.bodies.is_exact) every
round row also carries the body's figures, and the report the same `bodies` section as
simulate's (poricov.runtime.sim.closed_loop).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from poricov.agent.bodies import is_exact
from poricov.agent.swarm import RoundRecord, SwarmState
from poricov.agent.scenario import Scenario
from poricov.agent.world import World
from poricov.mapper.reference import ConformalMap, load_map
from poricov.runtime.node.recorder import read_events
from poricov.runtime.sim.closed_loop import bodies_section, body_records_from_rows, converged_phases
from poricov.runtime.sim.simulate import Trace, assemble_report
from poricov.runtime.node.telemetry import agent_rows_in, is_round_row_values, with_agent_rows
from poricov.runtime.setup.prepare import MAP_FILE, WORLD_FILE, Resolution, load_world


class IncompleteRunError(ValueError):
    """The Metrics do not hold a complete round sequence (an agent's report was lost, or the run
    was stopped before any round)."""


def metric_rows_from_events(events: Iterable[dict]) -> list[dict]:
    """Supervisor events.jsonl lines (kind "metric", name "agent") → rows for trace_from_metrics."""
    return [dict(agent=e["agent"], round=e["round"], values=e["value"], t=e["t"])
            for e in events if e.get("kind") == "metric" and e.get("name") == "agent"]


def metric_rows_from_run(run_dir) -> list[dict]:
    """A run directory's Metrics rows: the supervisor's events.jsonl (what it heard live) with the
    round rows every agent recorded in agents/<id>/rows.msgpack (poricov.runtime.node.telemetry)."""
    run_dir = Path(run_dir)
    ids = [int(d.name) for d in (run_dir / "agents").iterdir() if d.name.isdigit()] if (run_dir / "agents").is_dir() else []
    return [dict(agent=r["agent"], round=r["round"], values=r["values"], t=r["t"])
            for r in with_agent_rows(metric_rows_from_events(read_events(run_dir / "events.jsonl")), agent_rows_in(run_dir, ids))]


def first_round_after(rows: Iterable[dict], agents, t_wall: float) -> int:
    """First cover round any of `agents` reported at or after wall time t_wall (rows of
    metric_rows_from_run, time.time() stamps); 0 if none."""
    agents = set(agents)
    rounds = [int(r["round"]) for r in rows
              if r["agent"] in agents and is_round_row_values(r.get("values")) and r["t"] >= t_wall]
    return min(rounds, default=0)


def metric_rows_from_history(history: Iterable[dict]) -> list[dict]:
    """Supervisor.history (every decoded round message) → the Metrics rows."""
    return [dict(agent=h["agent"], round=h["round"], values=h["values"], t=h["t"])
            for h in history if h.get("type") == "Metrics" and h.get("values") is not None]


def trace_from_metrics(rows: list[dict]) -> tuple[Trace, SwarmState | None, dict]:
    """(Trace of rounds 0 … T−1, final state or None, extras) from Metrics rows.

    Round t holds the agents that reported cover values (psi) at t with the smallest ring size
    reported for t — an agent that left the ring in round t reports nothing for it (lockstep: it
    parks), or, killed mid-round, a ring that still counts the leavers.
    Rounds must run 0, 1, … without a gap and each must hold as many agents as they say the ring
    has; the first round that does not ends the trace (extras["incomplete_round"] says which).
    extras: plan (k_star, anchor_index, episode costs), round_end_t (when each round completed).
    """
    by_round: dict[int, dict[int, dict]] = {}
    t_of: dict[int, list[float]] = {}
    final: dict[int, dict] = {}
    plan: dict[str, Any] = {}
    t_centre = t_cover = None
    for r in rows:
        v, a = r["values"], int(r["agent"])
        if is_round_row_values(v):
            by_round.setdefault(int(r["round"]), {})[a] = v
            t_of.setdefault(int(r["round"]), []).append(float(r["t"]))
        elif "psi_final" in v:
            final[a] = v
        elif "k_star" in v:
            t_cover = float(r["t"]) if t_cover is None else min(t_cover, float(r["t"]))
            plan.setdefault("k_star", int(v["k_star"]))
            plan.setdefault("anchor_index", int(v["anchor_index"]))
            costs = {int(k.split(".", 1)[1]): c for k, c in v.items() if k.startswith("episode_cost.")}
            plan.setdefault("costs_by_k", {}).update(costs)
        elif "centre_rounds" in v:
            t_centre = float(r["t"]) if t_centre is None else max(t_centre, float(r["t"]))
    trace = Trace()
    ends: list[float] = []
    incomplete = None
    for t in range(0, max(by_round, default=-1) + 1):
        got = by_round.get(t, {})
        if not got:
            incomplete = t
            break
        n = min(int(v["agents"]) for v in got.values())
        ring = sorted(a for a, v in got.items() if int(v["agents"]) == n)
        if len(ring) != n:
            incomplete = t
            break
        vals = [got[a] for a in ring]
        J = 0.0
        for v in vals:  # in ring order, as swarm_round sums Ĵ_i
            J += float(v["J"])
        trace.records.append(RoundRecord(m=np.array([float(v["m"]) for v in vals]),
                                         u=np.array([float(v["u"]) for v in vals]),
                                         psi=np.array([float(v["psi"]) for v in vals]), cost=J))
        trace.positions.append(np.array([[float(v["x"]), float(v["y"])] for v in vals]))
        trace.ids.append(tuple(ring))
        ends.append(max(t_of[t]))
        first = min(t_of[t])
        trace.seconds.append(ends[-1] - (ends[-2] if len(ends) > 1 else first))
    state = None
    if trace.ids:
        ids = trace.ids[-1]
        if all(a in final for a in ids):
            state = SwarmState(ids, np.array([float(final[a]["psi_final"]) for a in ids]),
                               np.array([[float(final[a]["x_final"]), float(final[a]["y_final"])] for a in ids]),
                               len(trace.records))
    if t_centre is not None and t_cover is not None:
        plan["seconds"] = t_cover - t_centre
    return trace, state, dict(plan=plan, incomplete_round=incomplete, round_end_t=ends)


def swarm_report(scenario: Scenario, cmap: ConformalMap, world: World, rows: list[dict],
                 runtime: dict | None = None) -> dict:
    """poricov.runtime.sim.simulate's report from the run's Metrics rows (module docstring), plus `runtime`'s
    fields (Supervisor.report()) merged in. Raises IncompleteRunError when no round is complete."""
    trace, final, extra = trace_from_metrics(rows)
    if not trace.records:
        raise IncompleteRunError("no complete cover round in the agents' Metrics: nothing to report.")
    if final is None:  # stopped early: the last complete round's positions stand for the end state
        final = SwarmState(trace.ids[-1], trace.records[-1].psi.copy(), trace.positions[-1].copy(), len(trace.records))
    p = extra["plan"]
    K = scenario.gains.K_star
    k_star = p.get("k_star")
    plan = dict(k_star=k_star, anchor_phase=None if k_star is None else 2 * np.pi * (k_star - 1) / K,
                costs=[p.get("costs_by_k", {}).get(k) for k in range(1, K + 1)], seconds=p.get("seconds"))
    report = assemble_report(scenario, cmap, world, trace, final, plan, nominal=None, seconds_per_agent=True)
    report["rounds_complete"] = len(trace.records)
    report["rounds_expected"] = scenario.iterations
    report["incomplete_round"] = extra["incomplete_round"]
    report["nominal_phase"] = "the pre-fault rounds of this run (simulate adds a fault-free continuation)"
    report["t_avg_s_meaning"] = "wall seconds per round, agents computing in parallel (simulate: compute per agent)"
    if not is_exact(scenario.body, scenario.disturbances):
        try:
            records, projections = body_records_from_rows(world, trace, rows)
            report["bodies"] = bodies_section(scenario, cmap, trace, records, projections)
        except ValueError as exc:
            report["bodies"] = {"model": scenario.body.model, "error": str(exc)}
    if runtime:
        for k, v in runtime.items():
            report.setdefault(k, v)
    return report


def report_builder(scenario: Scenario, cmap: ConformalMap, world: World) -> Callable[[Any, dict], dict]:
    """For run_swarm(report_builder=…): (Supervisor, runtime report) → the full report. A run
    without a complete round keeps the runtime report and says why in "report_error"."""

    def build(sup, runtime: dict) -> dict:
        rows = metric_rows_from_history(sup.metric_history())
        try:
            return swarm_report(scenario, cmap, world, rows, runtime)
        except IncompleteRunError as exc:
            return {**runtime, "report_error": str(exc)}

    return build


def agreed_map(out: str | Path, ids, since: float | None = None) -> tuple[str | None, dict]:
    """The world-<digest> directory the agents of a run agreed on (from their map_ready events
    in <out>/agents/<id>/events.jsonl) and the map phase's figures: per agent the mapping rounds,
    messages, bytes, map seconds; None if they disagree or none reported.

    since: only events stamped at or after this wall time (time.time()) count — an agent's log is
    appended to, so an earlier run in the same directory left map_ready events naming a world
    directory `poricov run` has removed since (its cache is this run's own)."""
    per = {}
    for i in ids:
        path = Path(out) / "agents" / str(i) / "events.jsonl"
        if not path.exists():
            continue
        for e in read_events(path):
            if e.get("kind") == "map_ready" and (since is None or float(e.get("t", 0.0)) >= since):
                per[i] = e
    paths = {e.get("world_dir") for e in per.values()}
    digests = {e.get("digest") for e in per.values()}
    info = dict(agents=sorted(per), digests=sorted(d for d in digests if d),
                rounds=max((e.get("rounds", 0) for e in per.values()), default=0),
                messages=sum(e.get("messages", 0) for e in per.values()),
                bytes=sum(e.get("bytes", 0) for e in per.values()),
                map_s=max((e.get("map_s", 0.0) for e in per.values()), default=None),
                world_s=max((e.get("world_s", 0.0) for e in per.values()), default=None),
                restarts=max((e.get("restarts", 0) for e in per.values()), default=0),
                world_built_by=sorted(i for i, e in per.items() if e.get("world_how") in ("built", "shared+saved")),
                world_rows={str(i): e.get("world_rows", 0) for i, e in sorted(per.items())})
    if len(paths) != 1 or None in paths or len(digests) != 1:
        return None, info
    return paths.pop(), info


def patches_report_builder(scenario: Scenario, out: str | Path, resolution: Resolution = Resolution()):
    """run_swarm(report_builder=…) for map source "patches": the supervisor never computed τ, so
    the map and World the agents agreed on are loaded from the swarm's world cache after the run
    (report_builder on them); adds report["map"]: map_source, digest, mapping
    rounds, map-phase messages/bytes (summed over agents), map and World seconds."""
    def build(sup, runtime: dict) -> dict:
        wdir, info = agreed_map(out, range(1, scenario.agents + 1), since=getattr(sup, "t0_wall", None))
        info = dict(map_source="patches", **info)
        if wdir is None:
            return {**runtime, "map": info, "report_error": "the agents did not report one agreed map "
                                                            f"(digests {info['digests']})."}
        missing = [f for f in (MAP_FILE, WORLD_FILE) if not (Path(wdir) / f).is_file()]
        if missing:
            return {**runtime, "map": info, "report_error": f"the agreed map's directory {wdir} lacks {missing}."}
        try:
            cmap = load_map(Path(wdir) / MAP_FILE)
            world = load_world(Path(wdir) / WORLD_FILE, scenario, cmap)
        except (OSError, ValueError) as exc:  # a cache changed under us: say so, do not die after the run
            return {**runtime, "map": info, "report_error": f"the agreed map in {wdir} does not load: {exc!r}"}
        report = report_builder(scenario, cmap, world)(sup, runtime)
        report["map"] = info
        return report

    return build


# -- the verdict of a run: did every agent live, did a phase converge ----------------------------
def death_reason(out: str | Path, agent_id: int, pid: int | None, exit_code: int | None) -> str:
    """Why agent `agent_id` (process `pid`) ended with `exit_code`: the error of the "crash" event
    its incarnation logged (<out>/agents/<id>/events.jsonl, after its "starting" event of that
    pid), else the last line of its stderr.log, else the signal or the code itself."""
    import signal as _signal

    path = Path(out) / "agents" / str(agent_id) / "events.jsonl"
    mine = False
    for e in (read_events(path) if path.exists() else []):
        if e.get("kind") == "starting":
            mine = pid is None or e.get("pid") == pid
        elif mine and e.get("kind") == "crash" and e.get("error"):
            return str(e["error"])
    err = Path(out) / "agents" / str(agent_id) / "stderr.log"
    if err.exists():
        lines = [ln.strip() for ln in err.read_text(errors="replace").splitlines() if ln.strip()]
        if lines:
            return lines[-1][:300]
    if exit_code is not None and exit_code < 0:
        try:
            return f"killed by {_signal.Signals(-exit_code).name}"
        except ValueError:
            return f"killed by signal {-exit_code}"
    return f"exit code {exit_code}"


def run_verdict(report: dict, out: str | Path, killed: Iterable[int] = (), timed_out_ok: bool = False) -> dict:
    """Did the run go as scheduled? Every agent process must exit 0, except the victims of the
    scheduled kills (`killed`: a SIGKILL of theirs is the schedule's), and some phase of the
    report must have converged (phases[*].iterations not None, or with noisy bodies the imbalance
    alone: poricov.runtime.sim.closed_loop.converged_phases; a report without phases —
    report_error — converged nothing). Returns {"ok", "deaths": [{agent, pid, exit_code,
    reason}], "converged_phases": [names], "problems": [one sentence each]}."""
    import signal as _signal

    killed = {int(a) for a in killed}
    deaths = []
    for p in report.get("processes", []):
        a, code = int(p["agent"]), p.get("exit_code")
        if code == 0 or (a in killed and code == -_signal.SIGKILL):
            continue
        if code is None:
            reason = "still running when the supervisor stopped"
        else:
            reason = death_reason(out, a, p.get("pid"), code)
        deaths.append(dict(agent=a, pid=p.get("pid"), exit_code=code, reason=reason))
    converged = converged_phases(report)
    problems = [f"agent {d['agent']} died unexpectedly (exit code {d['exit_code']}: {d['reason']})" for d in deaths]
    if not converged:
        why = report.get("report_error") or "no phase reached the convergence thresholds"
        problems.append(f"no phase converged ({why})")
    outcome = report.get("outcome")
    if outcome not in (None, "exited") and not (timed_out_ok and outcome == "timeout"):
        problems.append(f"the swarm did not finish by itself (outcome {outcome})")
    return dict(ok=not problems, deaths=deaths, converged_phases=converged, problems=problems)
