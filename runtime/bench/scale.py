"""`poricov bench-scale`: what one agent costs as the swarm grows — N real agent processes over
Zenoh, end to end, for each N and each partition update (eq. 5 "paper", and "momentum").

Each (N, update) is one `poricov run` process (a fresh supervisor and N agents, --no-mcap) on the
scenario with overrides: agents = N, partition.update, the surface (a generated one with --holes
holes by default, or --mesh), r_a = min(0.02, 0.1/√N) (so that N agents can be seeded apart, as
bench-rebalance), and unless --no-kill one fault: the last quarter of the ring (ids N − ⌊N/4⌋ + 1 … N,
at least one) killed at --kill-at. Every figure is measured, none estimated:

- wall_s: the `poricov run` process, launch to exit (map phase, World, plan, cover, report);
- round_s, msgs_per_agent_round, bytes_per_agent_round, cpu_per_agent_round_s: each agent's
  cover window (agent.json "cover", poricov.runtime.node.telemetry.CoverWindow): from its first
  round row to its last, the wall time, its process's user + sys CPU (every thread)
  and the samples and payload bytes its Zenoh link delivered to it; pooled over the agents that
  exited cleanly (a SIGKILLed agent writes no agent.json): Σ figure / Σ rounds;
- rss_mb, pss_mb: the mean over the agents of each one's peak RSS (VmHWM) and peak PSS
  (/proc/<pid>/smaps_rollup), sampled by the supervisor and taken by the agent at exit
  (report.json "memory");
- iterations_nominal, iterations_after_kill: the report's pre-fault and post-fault phases
  (rounds until imbalance and |u| stay under the scenario's thresholds; None: not reached).

A run that fails — an agent died unexpectedly, a phase did not converge, over --max-seconds —
is a row with converged false and its reasons on stderr; the command exits 1 if any row did not
converge. Progress on stderr (poricov.runtime.progress: one step per run, its round read from
the supervisor's events.jsonl); --json prints one JSON object per row (ROW_KEYS) instead of the
table.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

UPDATES = ("paper", "momentum")
ROW_KEYS = ("agents", "update", "wall_s", "round_s", "msgs_per_agent_round", "bytes_per_agent_round",
            "cpu_per_agent_round_s", "rss_mb", "pss_mb", "iterations_nominal", "iterations_after_kill", "converged")
GRACE_S = 120.0
"""Seconds a run process gets past --max-seconds (its swarm stops at --max-seconds; the report,
which loads the agreed World, still has to be written) before it is terminated."""


def kill_quarter(n: int) -> list[int]:
    """The ids of the last quarter of an N-agent ring (one block; at least one agent, one survivor)."""
    if n < 2:
        raise ValueError(f"--agents: N = {n} leaves no survivor of a kill; use N ≥ 2 or --no-kill.")
    return list(range(n - max(1, n // 4) + 1, n + 1))


def scenario_overrides(n: int, update: str, surface: dict, kill_at: int | None,
                       iterations: int | None = None) -> list[str]:
    """The `poricov run --set` overrides of one run. surface: {"mesh": path} or {"holes",
    "vertices", "seed"} of the generator; kill_at None: no fault."""
    sets = [f"agents={n}", f"partition.update={json.dumps(update)}", f"metric.r_a={min(0.02, 0.1 / math.sqrt(n))!r}"]
    if "mesh" in surface:
        sets.append(f"surface.mesh={json.dumps(str(Path(surface['mesh']).resolve()))}")
    else:
        sets += [f"surface.generator.holes={int(surface['holes'])}", f"surface.generator.vertices={int(surface['vertices'])}",
                 f"surface.generator.seed={int(surface['seed'])}"]
    if iterations is not None:
        sets.append(f"iterations={int(iterations)}")
    if kill_at is None:
        sets.append("faults=[]")
    else:
        sets.append(f"faults=[{{at_iteration = {int(kill_at)}, kind = \"kill\", agents = {kill_quarter(n)}}}]")
    return sets


def run_command(out: Path, swarm: str, sets: list[str], max_seconds: float, map_source: str | None = None) -> list[str]:
    """The argv of one `poricov run` (the swarm stops after max_seconds; map_source None: the run's default)."""
    cmd = [sys.executable, "-m", "poricov.runtime.cli", "run", "--out", str(out), "--swarm", swarm, "--no-mcap",
           "--timeout", repr(float(max_seconds))]
    if map_source is not None:
        cmd += ["--map-source", map_source]
    for s in sets:
        cmd += ["--set", s]
    return cmd


class EventTail:
    """New complete lines of a growing events.jsonl, read from where the last call stopped: the
    supervisor's round as its run goes (the progress line), without re-reading the file."""

    def __init__(self, path: Path):
        self.path, self.offset, self.round, self.faults = Path(path), 0, -1, 0

    def poll(self) -> int:
        """Read what was appended; returns the highest round heard so far (−1: none)."""
        try:
            with open(self.path, "rb") as fh:
                fh.seek(self.offset)
                data = fh.read()
        except FileNotFoundError:
            return self.round
        end = data.rfind(b"\n") + 1  # a torn last line is read on the next poll
        self.offset += end
        for line in data[:end].splitlines():
            self.feed(line)
        return self.round

    def feed(self, line: bytes) -> None:
        """One events.jsonl line: a metric moves the round, a fault is counted."""
        try:
            e = json.loads(line)
        except ValueError:
            return
        if e.get("kind") == "metric" and isinstance(e.get("round"), int):
            self.round = max(self.round, e["round"])
        elif e.get("kind") == "fault":
            self.faults += 1


def spawned_pids(events_path: Path) -> list[int]:
    """The agent pids a supervisor launched (its "spawned" events)."""
    from poricov.runtime.node.recorder import read_events

    if not Path(events_path).exists():
        return []
    return [int(e["pid"]) for e in read_events(events_path) if e.get("kind") == "spawned" and "pid" in e]


def stop_leftover_agents(out: Path) -> list[int]:
    """SIGKILL the process group of every agent of this run still alive (a run process that was
    terminated past its grace may leave its agents, which run in their own sessions). Only pids
    whose command line is a Poricov agent's are touched. Returns the pids killed."""
    from poricov.runtime.node.procmem import pid_alive

    killed = []
    for pid in spawned_pids(out / "events.jsonl"):
        try:
            cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
        except OSError:
            continue
        if b"poricov.runtime.node.process" in cmdline and pid_alive(pid):
            try:
                os.killpg(pid, signal.SIGKILL)
                killed.append(pid)
            except (ProcessLookupError, PermissionError):
                pass
    return killed


def launch(cmd: list[str], out: Path, deadline_s: float, tick: Callable[[int], None] | None = None) -> tuple[int | None, float]:
    """Run one `poricov run` to its end, or SIGTERM it past deadline_s (SIGKILL 20 s later);
    its stdout and stderr go to <out>.stdout/.stderr. tick(round) about once a second. Returns
    (exit code, None if it had to be killed; wall seconds). No agent of it survives this call."""
    out.parent.mkdir(parents=True, exist_ok=True)
    tail = EventTail(out / "events.jsonl")
    t0 = time.monotonic()
    with open(f"{out}.stdout", "wb") as so, open(f"{out}.stderr", "wb") as se:
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=so, stderr=se)
        try:
            while p.poll() is None and time.monotonic() - t0 < deadline_s:
                try:
                    p.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    pass
                if tick is not None:
                    tick(tail.poll())
            code = p.returncode  # None: past the deadline
        finally:
            _end(p)  # past the deadline, or this command interrupted
            stop_leftover_agents(out)
    return code, time.monotonic() - t0


def _end(p: subprocess.Popen, grace_s: float = 20.0) -> None:
    """Stop a run process that is still running: SIGTERM (it stops its agents:
    poricov.runtime.commands.common.dispatch), SIGKILL after grace_s; reaped either way."""
    if p.poll() is not None:
        return
    p.terminate()
    try:
        p.wait(timeout=grace_s)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


def pool_cover(covers: list[dict | None]) -> dict:
    """The agents' cover windows (agent.json "cover"; None: none) pooled: Σ over agents ÷ Σ of their
    rounds — per agent per round. {"agents" (windows counted), "rounds", "round_s",
    "msgs_per_agent_round", "bytes_per_agent_round", "cpu_per_agent_round_s", "by_kind" (class →
    messages per agent per round)}; the figures None when no window has a round."""
    ws = [c for c in covers if c and c.get("rounds", 0) > 0]
    rounds = sum(c["rounds"] for c in ws)

    def per_round(total: float) -> float | None:
        return None if rounds == 0 else total / rounds

    kinds: dict[str, int] = {}
    for c in ws:
        for k, v in (c.get("received_by_kind") or {}).items():
            kinds[k] = kinds.get(k, 0) + int(v["messages"])
    return dict(agents=len(ws), rounds=rounds,
                round_s=per_round(sum(c["wall_s"] for c in ws)),
                msgs_per_agent_round=per_round(sum(c["received"]["messages"] for c in ws)),
                bytes_per_agent_round=per_round(sum(c["received"]["bytes"] for c in ws)),
                cpu_per_agent_round_s=per_round(sum(c["cpu_s"] for c in ws)),
                by_kind={k: per_round(v) for k, v in sorted(kinds.items())})


def phase_iterations(report: dict, name: str) -> int | None:
    """phases[name].iterations of a run report (None: no such phase, or not converged)."""
    for p in report.get("phases") or []:
        if p.get("name") == name:
            return p.get("iterations")
    return None


def run_problems(report: dict | None, code: int | None, kill: bool, max_seconds: float,
                 last_words: str = "") -> list[str]:
    """Why a run's row is not converged (empty: it is): the run process's fate (last_words: the
    last line of its stderr), its verdict, and both phases — before the kill and after it — converged."""
    if report is None:
        return [f"no report.json (the run process {'was killed' if code is None else f'exited {code}'}"
                + (f": {last_words}" if last_words else "") + ")"]
    problems = list((report.get("verdict") or {}).get("problems") or [])
    if code is None:
        problems.append(f"over --max-seconds {max_seconds:g}: the run process was terminated")
    if report.get("outcome") == "timeout":
        problems.append(f"the swarm ran past --max-seconds {max_seconds:g}")
    before = "pre-fault" if kill else "nominal"
    if phase_iterations(report, before) is None:
        problems.append(f"did not converge before the kill ({before})" if kill else "did not converge")
    if kill and phase_iterations(report, "post-fault") is None:
        problems.append("did not converge again after the kill (post-fault)")
    if code not in (None, 0) and not problems:
        problems.append(f"poricov run exited {code}")
    return collapse_deaths(list(dict.fromkeys(problems)))


def collapse_deaths(problems: list[str], keep: int = 2) -> list[str]:
    """The verdict's one sentence per dead agent, shortened to the first `keep` of them and a
    count when there are more (a stopped 48-agent swarm would otherwise fill the screen)."""
    deaths = [p for p in problems if " died unexpectedly " in p]
    if len(deaths) <= keep + 1:
        return problems
    rest = [p for p in problems if p not in deaths]
    return [*deaths[:keep], f"… {len(deaths) - keep} more agents died unexpectedly", *rest]


def last_line(path: Path) -> str:
    """The last non-empty line of a text file ("" if none), e.g. a run's `error: …`."""
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1][-300:] if lines else ""


def read_run(out: Path) -> tuple[dict | None, list[dict | None]]:
    """(report.json or None, every agent's agent.json "cover" window) of one run directory."""
    path = out / "report.json"
    try:
        report = json.loads(path.read_text())
    except (OSError, ValueError):
        return None, []
    covers = []
    for a in sorted((out / "agents").glob("*/agent.json")):
        try:
            covers.append(json.loads(a.read_text()).get("cover"))
        except (OSError, ValueError):
            covers.append(None)
    return report, covers


def make_row(n: int, update: str, wall_s: float, report: dict | None, covers: list[dict | None],
             problems: list[str], kill: bool) -> tuple[dict, dict]:
    """One output row (ROW_KEYS, then the extras: the pooled window's agents and rounds, the
    traffic per message kind, and the problems)."""
    pool = pool_cover(covers)
    mem = (report or {}).get("memory") or {}
    row = dict(agents=n, update=update, wall_s=wall_s, round_s=pool["round_s"],
               msgs_per_agent_round=pool["msgs_per_agent_round"], bytes_per_agent_round=pool["bytes_per_agent_round"],
               cpu_per_agent_round_s=pool["cpu_per_agent_round_s"], rss_mb=mem.get("peak_rss_mb_mean"),
               pss_mb=mem.get("peak_pss_mb_mean"),
               iterations_nominal=phase_iterations(report or {}, "pre-fault" if kill else "nominal"),
               iterations_after_kill=phase_iterations(report or {}, "post-fault") if kill else None,
               converged=not problems)
    extras = dict(measured_agents=pool["agents"], measured_rounds=pool["rounds"], msgs_by_kind=pool["by_kind"],
                  problems=problems)
    return row, extras


def _fmt(v, spec: str) -> str:
    return "—" if v is None else format(v, spec)


TABLE_HEAD = (f"{'N':>4}  {'update':<9}{'wall s':>8}{'round ms':>10}{'msgs/ag/rd':>12}{'bytes/ag/rd':>13}"
              f"{'CPU ms/ag/rd':>14}{'RSS MB':>8}{'PSS MB':>8}{'it nominal':>12}{'it after kill':>15}{'converged':>11}")


def table_line(r: dict) -> str:
    """One row of the readable table."""
    ms = lambda v: None if v is None else 1e3 * v  # noqa: E731
    return (f"{r['agents']:>4}  {r['update']:<9}{_fmt(r['wall_s'], '.1f'):>8}{_fmt(ms(r['round_s']), '.2f'):>10}"
            f"{_fmt(r['msgs_per_agent_round'], '.2f'):>12}{_fmt(r['bytes_per_agent_round'], ',.0f'):>13}"
            f"{_fmt(ms(r['cpu_per_agent_round_s']), '.2f'):>14}{_fmt(r['rss_mb'], '.0f'):>8}{_fmt(r['pss_mb'], '.0f'):>8}"
            f"{_fmt(r['iterations_nominal'], 'd'):>12}{_fmt(r['iterations_after_kill'], 'd'):>15}"
            f"{'yes' if r['converged'] else 'NO':>11}")


def one_run(n: int, update: str, surface: dict, kill_at: int | None, iterations: int | None, max_seconds: float,
            out: Path, tick: Callable[[int], None] | None = None, map_source: str | None = None) -> tuple[dict, dict]:
    """Launch, measure and read back one (N, update) run: (row, extras)."""
    swarm = f"scale{os.getpid()}-{n}-{update}"
    cmd = run_command(out, swarm, scenario_overrides(n, update, surface, kill_at, iterations), max_seconds, map_source)
    code, wall = launch(cmd, out, max_seconds + GRACE_S, tick)
    report, covers = read_run(out)
    problems = run_problems(report, code, kill_at is not None, max_seconds, last_line(Path(f"{out}.stderr")))
    return make_row(n, update, wall, report, covers, problems, kill_at is not None)


def main(agents: list[int], updates: list[str], surface: dict, kill_at: int | None, iterations: int | None,
         max_seconds: float, out: Path, as_json: bool, map_source: str | None = None) -> int:
    from poricov.agent.scenario import DEFAULT_SCENARIO
    from poricov.runtime.progress import Progress, Steps

    progress = None if as_json else Progress()
    steps = None if progress is None else Steps(progress, "bench-scale", len(agents) * len(updates))
    total = iterations or DEFAULT_SCENARIO.iterations
    if progress is not None:
        where = f"mesh {surface['mesh']}" if "mesh" in surface else \
            f"generated surface: {surface['holes']} holes, {surface['vertices']} vertices, seed {surface['seed']}"
        fault = "no fault" if kill_at is None else f"the last quarter of the ring killed at round {kill_at}"
        mapping = "map source " + (map_source or "poricov run's default")
        progress.note(f"bench-scale: {where}; {fault}; {mapping}; runs in {out}")

    def tick(r: int) -> None:
        if steps is not None:
            steps.update("map phase, World, plan" if r < 0 else f"round {r}/{total}",
                         None if r < 0 else 0.1 + 0.9 * min(r / total, 1.0))

    rows = []
    for n in agents:
        for update in updates:
            run_dir = out / f"n{n}-{update}"
            if steps is not None:
                steps.start(f"N = {n}, {update}", "starting")
            row, extras = one_run(n, update, surface, kill_at, iterations, max_seconds, run_dir, tick, map_source)
            rows.append(row)
            failure = None if row["converged"] else "; ".join(extras["problems"]) + f" (run directory {run_dir})"
            if steps is not None:
                steps.end(f"{row['wall_s']:.0f} s, {_fmt(row['msgs_per_agent_round'], '.1f')} msgs/agent/round",
                          failure=failure)
                kinds = ", ".join(f"{k} {v:.2f}" for k, v in extras["msgs_by_kind"].items() if v is not None)
                progress.note(f"N = {n}, {update}: {extras['measured_rounds']} rounds of "
                              f"{extras['measured_agents']} agents measured; received per agent per round: {kinds or '—'}")
            elif failure:
                print(f"bench-scale: N = {n}, {update}: not converged: {failure}", file=sys.stderr)
    if progress is not None:
        progress.done()
    if as_json:
        for r in rows:
            print(json.dumps({k: r[k] for k in ROW_KEYS}), flush=True)
    else:
        print(TABLE_HEAD)
        for r in rows:
            print(table_line(r))
        print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())} (1, 5, 15 min, at the end); runs in {out}")
    return 0 if all(r["converged"] for r in rows) else 1


def parse_agents(text: str) -> list[int]:
    """--agents "6,12,24" → [6, 12, 24] (each ≥ 2)."""
    try:
        ns = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ValueError(f"--agents {text!r}: want comma-separated integers, e.g. 6,12,24.") from None
    if not ns or any(n < 2 for n in ns):
        raise ValueError(f"--agents {text!r}: each N must be ≥ 2.")
    return ns


def parse_updates(text: str) -> list[str]:
    """--updates "paper,momentum" → ["paper", "momentum"] (each one of UPDATES)."""
    us = [u.strip() for u in text.split(",") if u.strip()]
    bad = [u for u in us if u not in UPDATES]
    if not us or bad:
        raise ValueError(f"--updates {text!r}: each must be one of {', '.join(UPDATES)}.")
    return us


def _command(args: argparse.Namespace) -> int:
    surface = {"mesh": args.mesh} if args.mesh else {"holes": args.holes, "vertices": args.vertices, "seed": args.seed}
    if args.mesh and not Path(args.mesh).is_file():
        raise ValueError(f"--mesh {args.mesh!r} does not exist.")
    out = Path(args.out) if args.out else Path(os.environ.get("TMPDIR", "/tmp")) / f"poricov-bench-scale-{os.getpid()}"
    agents = parse_agents(args.agents)
    if args.kill:
        for n in agents:
            kill_quarter(n)
    return main(agents, parse_updates(args.updates), surface, args.kill_at if args.kill else None, args.iterations,
                args.max_seconds, out, args.json, args.map_source)


def register(sub) -> None:
    """`poricov bench-scale`."""
    b = sub.add_parser("bench-scale", help="per-agent cost as N grows: N real agent processes over Zenoh, end to end")
    b.add_argument("--agents", default="6,12,24,48,96", help="N of the runs, comma-separated")
    b.add_argument("--updates", default="paper,momentum", help="partition.update of the runs: paper, momentum or both")
    b.add_argument("--mesh", help="this mesh instead of the generated surface")
    b.add_argument("--holes", type=int, default=8, help="holes of the generated surface")
    b.add_argument("--vertices", type=int, default=1500, help="vertices of the generated surface")
    b.add_argument("--seed", type=int, default=0, help="seed of the generated surface")
    b.add_argument("--kill-quarter", dest="kill", action=argparse.BooleanOptionalAction, default=True,
                   help="kill the last quarter of the ring at --kill-at (default on; --no-kill or --no-kill-quarter: no fault)")
    b.add_argument("--no-kill", dest="kill", action="store_false", help=argparse.SUPPRESS)
    b.add_argument("--kill-at", type=int, default=200, help="round of the kill")
    b.add_argument("--iterations", type=int, default=None, help="rounds of each run (default: the scenario's, 400)")
    b.add_argument("--max-seconds", type=float, default=1800.0, help="a run's swarm is stopped after this many seconds")
    b.add_argument("--map-source", choices=["patches", "reference"], default=None,
                   help="poricov run --map-source (default: the run's own, the patch pipeline between the agents)")
    b.add_argument("--out", help="folder of the runs (default: a new one under $TMPDIR)")
    b.add_argument("--json", action="store_true", help="one JSON object per row")
    b.set_defaults(func=_command)
