"""The chaos suite: a matrix of fault scenarios on real agent processes over Zenoh,
one table row each — fault, detection latency, iterations to re-converge, final imbalance and
RMSE, crashes, messages rejected, wall time.

    main(as_json=False)  # `poricov chaos [--json]`

Every row runs the same small scenario (CHAOS_OVERRIDES: 4 agents, a 1000-vertex generated
surface, K*=2, T_ε=5, 120 rounds, COARSE World prepared once and loaded by every agent) on
explicit loopback endpoints (multicast off). Lockstep rows: kill, pause, garbage; async rows:
loss+delay (lockstep waits for every member's round-t values and has no retransmission, so one
lost PartitionState would stall it forever) and partition (5 s of wall time must fall inside the
run: async rounds are paced by round_period, lockstep rounds are not).

Measures (poricov.runtime.chaos.suite.analyse):
  detection_s   wall time from the fault to the first survivor logging "peer left"/"departure
                notice" for a victim (agents' own events.jsonl, time.time() on one host);
  reconverge    rounds from the first round a survivor computes without the victims (kill,
                pause), or the first round after heal / after the fault (others), to the round
                from which the max imbalance reported by every survivor stays ≤ 1.005;
  imbalance, rmse  at the last round every survivor reported (the very last round is skipped:
                peers that finish exit and may be seen leaving before their last values arrive);
  crashes       "crash" events in any agent's log + agents that exited with an unexpected code;
  rejected      drops counted per reason by every agent (transport DecodeError reasons, fault
                control key, the machine's garbage counters) and by the supervisor;
  rings         distinct final ring views of the survivors (1 = one swarm).
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from poricov.runtime.chaos.analysis import (IMBALANCE_TARGET, count_crashes, crash_events, departure_latency, first_shrunk_round,
                                            last_complete_round, metrics_by_round, rounds_to_reconverge)
from poricov.runtime.chaos.faults import ChaosFault, ChaosSupervisor, counted_rejections, expected_by_reason
from poricov.runtime.node.procmem import pid_alive
from poricov.runtime.node.recorder import read_events, to_jsonable
from poricov.runtime.progress import FaultProgress, Progress, Steps
from poricov.runtime.swarm.report import first_round_after, metric_rows_from_run
from poricov.runtime.node.transport import FaultSettings

CHAOS_OVERRIDES = ["agents=4", "iterations=120", "surface.generator.vertices=1000", "gains.K_star=2",
                   "gains.T_eps=5", "faults=[]"]


@dataclass
class ChaosCase:
    name: str
    chaos: Callable[[], list[ChaosFault]] = lambda: []
    lockstep: bool = True
    round_period: float = 0.05
    victims: tuple[int, ...] = ()  # agents expected to be dead at the end (SIGKILL, crash)
    timeout: float = 150.0
    supervisor_kill_at: int | None = None  # supervisor SIGKILLed once this round is seen
    overrides: tuple[str, ...] = ()  # scenario overrides of this case (e.g. a longer run)
    expected_crashes: int = 0  # injected crash faults: counted as crashes, not a failure


GARBAGE_PER_KEY = 10_000
"""Random payloads the matrix's garbage row sends on EVERY key of the swarm: 48 keys for
4 agents, 480,000 payloads, each key cycling through its variants (poricov.runtime.chaos.faults.garbage_corpus),
sent unpaced and lossless (ChaosSupervisor._garbage: BLOCK publishers)."""
GARBAGE_ITERATIONS = 2500
"""Lockstep rounds of the garbage row: the flood (fired at round 5) slows rounds to ~10–20/s while
it lasts and is over by round ~300–1,200 here; it stops at GARBAGE_UNTIL_ROUND whatever is left to
send, so it is over before the run on any machine (the row's `garbage.done_round`), and the 1,300
rounds after it let every agent drain what it received (a loaded machine's agents still had
payloads in hand 300 rounds after the flood stopped: received, not yet counted)."""
GARBAGE_UNTIL_ROUND = 1200


def default_cases() -> list[ChaosCase]:
    lossy = FaultSettings(loss=0.2, delay_s=0.05, jitter_s=0.02, seed=7)
    long = ("iterations=400",)
    return [
        ChaosCase("none (lockstep)"),
        ChaosCase("kill 2 of 4 @30 (SIGKILL)", lambda: [ChaosFault("sigkill", 30, agents=(3, 4))], victims=(3, 4)),
        ChaosCase("kill 3 of 4 @30 (SIGKILL, k = N-1)", lambda: [ChaosFault("sigkill", 30, agents=(2, 3, 4))],
                  victims=(2, 3, 4)),
        ChaosCase("crash 1 of 4 @30 (exception)", lambda: [ChaosFault("crash", 30, agents=(4,))], victims=(4,),
                  expected_crashes=1),
        # lockstep rounds run ~100–120/s here: 3,000 leave the run going well past the resume (5 s);
        # with 600 the three others were done 0.4 s after it
        ChaosCase("pause 1 for 5 s @20", lambda: [ChaosFault("pause", 20, agents=(4,), duration_s=5.0)],
                  overrides=("iterations=3000",), timeout=200),
        ChaosCase(f"garbage {GARBAGE_PER_KEY:,} on every key @5",
                  lambda: [ChaosFault("garbage", 5, count=GARBAGE_PER_KEY, until_round=GARBAGE_UNTIL_ROUND)],
                  overrides=(f"iterations={GARBAGE_ITERATIONS}",),
                  timeout=200),
        # a restarted process needs a few seconds to start: 1500 lockstep rounds outlast it
        ChaosCase("restart 4 (same id) after SIGKILL @20", lambda: [ChaosFault("sigkill", 20, agents=(4,)),
                                                                  ChaosFault("restart", 40, agents=(4,))],
                  overrides=("iterations=1500",), timeout=200),
        ChaosCase("join new agent 5 after SIGKILL of 4 @20",
                  lambda: [ChaosFault("sigkill", 20, agents=(4,)), ChaosFault("join", 40, agents=(5,))],
                  victims=(4,), overrides=("iterations=1500",), timeout=200),
        ChaosCase("none (async)", lockstep=False),
        ChaosCase("loss 20% + 50±20 ms from start (async)", lambda: [ChaosFault("net", from_start=True, settings=lossy)],
                  lockstep=False),
        ChaosCase("partition 2|2 for 5 s @10 (async)",
                  lambda: [ChaosFault("partition", 10, groups=((1, 2), (3, 4)), duration_s=5.0)],
                  lockstep=False, round_period=0.1),
        ChaosCase("restart 4 (same id) after SIGKILL @20 (async)",
                  lambda: [ChaosFault("sigkill", 20, agents=(4,)), ChaosFault("restart", 40, agents=(4,))],
                  lockstep=False, overrides=long),
        ChaosCase("join new agent 5 after SIGKILL of 4 @20 (async)",
                  lambda: [ChaosFault("sigkill", 20, agents=(4,)), ChaosFault("join", 40, agents=(5,))],
                  victims=(4,), lockstep=False, overrides=long),
        ChaosCase("supervisor SIGKILL @20", supervisor_kill_at=20),
    ]


# -- preparation ---------------------------------------------------------------------------------
def prepare_small(out: str | Path, overrides: Sequence[str] = CHAOS_OVERRIDES, progress=None):
    """Scenario + map/World prepared once into `out` (COARSE); returns (scenario, scenario_path, options).
    Call before any Zenoh session is open in this process (the table build forks). progress: the
    (stage, frac) callback of poricov.runtime.setup.prepare.prepare_run."""
    from poricov.agent.world import COARSE
    from poricov.runtime.setup.prepare import prepare_run
    from poricov.runtime.setup.scenario_file import load_scenario

    out = Path(out)
    scenario = load_scenario(None, list(overrides))
    _, _, options = prepare_run(scenario, out / "prepared", resolution=COARSE, workers=2, progress=progress)
    path = out / "scenario.json"
    path.write_text(json.dumps(scenario.to_dict(), indent=2))
    return scenario, str(path), options


# -- running one case ----------------------------------------------------------------------------
def case_watch(steps: Steps, faults: Sequence[ChaosFault], scenario) -> FaultProgress:
    """The running case's step line: its round of T, agents alive, faults fired (and a note for
    each fault and each agent failed, back or joined)."""
    def draw(w: FaultProgress) -> None:
        parts = [f"round {w.round}/{w.T}" if w.round >= 0 else "starting"]
        if w.alive:
            parts.append(f"{len(w.alive)} alive")
        if w.faults:
            parts.append(f"{w.fired}/{len(w.faults)} faults fired")
        steps.update(", ".join(parts), frac=(w.round + 1) / w.T if w.round >= 0 and w.T else None)

    return FaultProgress(steps.p, faults, scenario.agents, scenario.iterations, draw)


def run_case(case: ChaosCase, *, scenario, scenario_path: str, prepared: dict, out: str | Path,
             base_port: int, swarm: str, steps: Steps | None = None) -> dict:
    """One row. steps: the matrix's progress (None: quiet)."""
    out = Path(out)
    options = dict(prepared, lockstep="1" if case.lockstep else "0", round_period=str(case.round_period))
    if case.overrides:  # same surface, density and N: the prepared map and World still fit (world_key)
        from poricov.runtime.setup.scenario_file import load_scenario

        scenario = load_scenario(None, list(CHAOS_OVERRIDES) + list(case.overrides))
        out.mkdir(parents=True, exist_ok=True)
        scenario_path = str(out / "scenario.json")
        Path(scenario_path).write_text(json.dumps(scenario.to_dict(), indent=2))
    if case.supervisor_kill_at is not None:
        return _run_supervisor_kill(case, scenario=scenario, scenario_path=scenario_path, options=options, out=out,
                                    base_port=base_port, swarm=swarm,
                                    watch=None if steps is None else case_watch(steps, [], scenario))
    chaos = case.chaos()
    t0 = time.monotonic()
    sup = ChaosSupervisor(swarm=swarm, out=out, n_agents=scenario.agents, scenario_path=scenario_path,
                          base_port=base_port, options=options, chaos=chaos)
    if steps is not None:
        sup.listeners.append(case_watch(steps, chaos, scenario))
    with sup:
        outcome = sup.wait(case.timeout)
        sup.garbage_done(5.0)
    wall = time.monotonic() - t0
    report = sup.report()
    report["outcome"] = outcome
    row = analyse(case, scenario, report, sup.metric_history(), sup.chaos_report(), out, wall, sup.rejected)
    row["garbage"] = _garbage_accounting(swarm, chaos, report["agents"], scenario.iterations)
    (out / "chaos.json").write_text(json.dumps(to_jsonable(row), indent=2) + "\n")
    return row


def received_by_key(agent_summary: dict | None) -> dict[tuple[str, str], int]:
    """(key, tag) → tagged payloads one agent's link received (agent.json transport.tagged)."""
    tagged = (((agent_summary or {}).get("transport") or {}).get("tagged")) or {}
    return {(k, t): int(n) for k, per in tagged.items() for t, n in per.items()}


def _garbage_accounting(swarm: str, chaos: list[ChaosFault], agents: dict, iterations: int | None = None) -> dict | None:
    """Sent, received and counted, per agent: `sent` the payloads on keys it hears, `received`
    those its link got (the tags, poricov.runtime.node.session.TAG_PREFIX) that it must count
    (expected_by_reason of the received set), `counted` what it counted (counted_rejections);
    `exact` when the counted equal the received reason by reason. The row passes when every
    agent is exact on what it received, received some, and the flood was over before the run
    (done_round < iterations); `complete` says whether every payload of the corpus went out."""
    g = [f for f in chaos if f.kind == "garbage"]
    if not g:
        return None
    sent_by_key = sum((Counter(f.sent_by_key) for f in g), Counter())
    per_key = Counter()
    for (key, _), v in sent_by_key.items():
        per_key[key] += v
    per = {}
    for a, s in agents.items():
        if s is None:
            continue
        sent = expected_by_reason(swarm, int(a), sent_by_key)
        want = expected_by_reason(swarm, int(a), received_by_key(s))
        got = counted_rejections(s)
        diff = {r: got.get(r, 0) - want.get(r, 0) for r in sorted(set(want) | set(got)) if got.get(r, 0) != want.get(r, 0)}
        per[int(a)] = dict(sent=sum(sent.values()), expected=sum(want.values()), counted=sum(got.values()),
                           by_reason=got, expected_by_reason=want, exact=not diff, diff=diff)
    sent_by_counter = dict(sum((Counter(f.sent) for f in g), Counter()))
    done_round = max((f.garbage_done_round or 0) for f in g)
    return dict(sent=sum(sent_by_counter.values()), sent_by_counter=sent_by_counter, keys=len(per_key),
                per_key_min=min(per_key.values(), default=0), per_key_max=max(per_key.values(), default=0),
                send_s=sum(f.garbage_s or 0.0 for f in g), done_round=done_round,
                complete=all(f.garbage_s is not None for f in g) and min(per_key.values(), default=0) >= max(f.count for f in g),
                ended_before_run=all(f.garbage_s is not None for f in g) and (iterations is None or done_round < iterations),
                exact=bool(per) and all(v["exact"] and v["expected"] > 0 for v in per.values()), agents=per)


SUPERVISOR_SCRIPT = """
import json, sys
from poricov.runtime.swarm.supervisor import run_swarm
a = json.loads(sys.argv[1])
r = run_swarm(**a)
print(r["outcome"], flush=True)
"""


def _run_supervisor_kill(case: ChaosCase, *, scenario, scenario_path, options, out: Path, base_port, swarm,
                         watch: FaultProgress | None = None) -> dict:
    """The supervisor runs as its own process; SIGKILL it once round `supervisor_kill_at` is in its
    log; the agents (own sessions) must finish alone and leave agent.json on disk. watch: the
    case's progress (the rounds read from the supervisor's log)."""
    t0 = time.monotonic()
    args = dict(swarm=swarm, out=str(out), n_agents=scenario.agents, scenario_path=scenario_path,
                base_port=base_port, options=options, timeout=case.timeout)
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    out.mkdir(parents=True, exist_ok=True)
    sup = subprocess.Popen([sys.executable, "-c", SUPERVISOR_SCRIPT, json.dumps(args)], env=env,
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                           stderr=open(out / "supervisor.stderr.log", "wb"), start_new_session=True)
    pids: dict[int, int] = {}
    killed_round = None
    kill_wall = None
    try:
        deadline = time.monotonic() + case.timeout
        while time.monotonic() < deadline and killed_round is None:
            time.sleep(0.1)
            ev = read_events(out / "events.jsonl") if (out / "events.jsonl").exists() else []
            rounds = [e["round"] for e in ev if e.get("kind") == "metric" and "psi" in (e.get("value") or {})]
            if rounds and watch is not None:
                watch.seen_round(max(rounds))
            if rounds and max(rounds) >= case.supervisor_kill_at:
                killed_round = max(rounds)
            if sup.poll() is not None:
                break
        pids = _agent_pids(out, scenario.agents)
        kill_wall = time.time()
        if sup.poll() is None:
            os.kill(sup.pid, signal.SIGKILL)
            if watch is not None:
                watch.p.note(f"fault: supervisor SIGKILL at round {killed_round}; the agents go on alone")
        sup.wait(timeout=10)
        while time.monotonic() < deadline and any(pid_alive(p) for p in pids.values()):
            time.sleep(0.1)
    finally:
        if sup.poll() is None:
            os.kill(sup.pid, signal.SIGKILL)
            sup.wait(timeout=10)
        stuck = [a for a, p in pids.items() if pid_alive(p)]
        for a in stuck:
            try:
                os.killpg(pids[a], signal.SIGKILL)
            except ProcessLookupError:
                pass
    wall = time.monotonic() - t0
    summaries = {}
    for a in range(1, scenario.agents + 1):
        p = out / "agents" / str(a) / "agent.json"
        summaries[a] = json.loads(p.read_text()) if p.exists() else None
    crashes = sum(crash_events(out, a) for a in summaries) + sum(
        1 for s in summaries.values() if s is not None and s.get("exit_code") != 0)
    last = [s["core"]["last_round"] for s in summaries.values() if s and s.get("core", {}).get("last_round")]
    m = max((np.array(x["m"]) for x in last), key=len, default=None)
    return dict(fault=case.name, detection_s=None, reconverge=None,
                imbalance=None if m is None else float(m.max() / m.min()),
                rmse=None if m is None else float(np.sqrt(np.mean((m - m.mean()) ** 2))),
                crashes=crashes, rejected=sum(sum(counted_rejections(s).values()) for s in summaries.values() if s),
                wall_s=wall, rings=len({tuple(s["core"]["ring"]) for s in summaries.values() if s}),
                stuck=stuck, supervisor_killed_round=killed_round, supervisor_exit=sup.returncode,
                kill_wall=kill_wall,
                agents_finished={a: (s is not None and s.get("exit_code") == 0 and s["core"]["phase"] == "converged")
                                 for a, s in summaries.items()},
                rounds={a: (s or {}).get("core", {}).get("rounds") for a, s in summaries.items()})


def _agent_pids(out: Path, n: int) -> dict[int, int]:
    pids = {}
    for a in range(1, n + 1):
        p = out / "agents" / str(a) / "events.jsonl"
        for e in (read_events(p) if p.exists() else []):
            if e.get("kind") == "starting":
                pids[a] = int(e["pid"])
    return pids


# -- analysis ------------------------------------------------------------------------------------
def analyse(case: ChaosCase, scenario, report: dict, history: list[dict], chaos: list[dict], out: Path,
            wall: float, supervisor_rejected: dict) -> dict:
    n = scenario.agents
    codes = {p["agent"]: p["exit_code"] for p in report["processes"]}
    survivors = sorted(a for a in codes if a not in case.victims)
    crashes, events = count_crashes(out, codes, killed=case.victims)
    stuck = [a for a, c in codes.items() if c is None or (a not in case.victims and c != 0)]
    by_round = metrics_by_round(history)
    r_final = last_complete_round(by_round, survivors)
    # where re-convergence is counted from
    start = 0
    joined = [int(h["values"]["joined_round"]) for h in history
              if h.get("type") == "Metrics" and "joined_round" in (h.get("values") or {})]
    if joined:  # re-admissions (pause, partition, restart, join): from the last one placed
        start = max(joined)
    elif any(f["kind"] in ("sigkill", "pause", "crash") for f in chaos):
        start = first_shrunk_round(by_round, survivors, n)
    elif any(f["kind"] in ("partition", "net", "garbage") for f in chaos):
        marks = [f.get("undone_wall") or f.get("fired_wall") for f in chaos]
        t_mark = max(m for m in marks if m is not None) if any(m is not None for m in marks) else None
        start = first_round_after(metric_rows_from_run(out), survivors, t_mark) if t_mark is not None else 0
    reconverge = rounds_to_reconverge(by_round, survivors, start, r_final)
    imbalance = rmse = None
    if r_final is not None:
        d = by_round[r_final]
        imbalance = max(float(d[a]["imbalance"]) for a in survivors)
        m = np.array([float(d[a]["m"]) for a in survivors])
        sizes = {int(d[a]["agents"]) for a in survivors}
        if len(sizes) == 1 and sizes == {len(survivors)}:
            rmse = float(np.sqrt(np.mean((m - m.mean()) ** 2)))
    agents = report.get("agents") or {}
    rejected = sum(sum(counted_rejections(s).values()) for s in agents.values() if s)
    rejected += sum(supervisor_rejected.values())
    rings = {tuple(s["core"]["ring"]) for a, s in agents.items() if s and int(a) in survivors}
    dropped = sum(((s or {}).get("transport") or {}).get("dropped_by_faults", 0) for s in agents.values())
    return dict(fault=case.name, mode="lockstep" if case.lockstep else "async",
                detection_s=_detection(out, chaos, survivors), reconverge=reconverge, reconverge_from_round=start,
                imbalance=imbalance, rmse=rmse, crashes=crashes, expected_crashes=case.expected_crashes,
                crash_events=events, readmitted_rounds=joined, rejected=rejected, dropped_by_faults=dropped, wall_s=wall,
                rings=len(rings), ring_views=[list(r) for r in sorted(rings)], stuck=stuck, exit_codes=codes,
                outcome=report.get("outcome"), final_round=r_final,
                supervisor_detected_s=[f["detected_s"] for f in report.get("faults", [])],
                counters={a: (s or {}).get("core", {}).get("counters") for a, s in agents.items()})


def _detection(out: Path, chaos: list[dict], survivors: Sequence[int]) -> float | None:
    """Fault → first survivor log naming a victim as gone (peer left / departure notice); the
    slowest fault's."""
    lat = []
    for f in chaos:
        if f["fired_wall"] is None or f["kind"] not in ("sigkill", "pause", "partition", "crash"):
            continue
        victims = set(f["agents"]) if f["kind"] != "partition" else {a for g in f["groups"] for a in g}
        seen = departure_latency(out, survivors, victims, f["fired_wall"])
        if seen is not None:
            lat.append(seen)
    return max(lat) if lat else None


# -- the matrix ----------------------------------------------------------------------------------
COLUMNS = [("fault", "fault", 50), ("mode", "mode", 9), ("detect s", "detection_s", 9), ("reconv", "reconverge", 7),
           ("imbalance", "imbalance", 10), ("RMSE", "rmse", 9), ("crashes", "crashes", 8), ("rejected", "rejected", 9),
           ("rings", "rings", 6), ("wall s", "wall_s", 7)]


def _fmt(v, key):
    if v is None:
        return "—"
    if key == "detection_s":
        return f"{v:.3f}"
    if key == "imbalance":
        return f"{v:.5f}"
    if key == "rmse":
        return f"{v:.1e}"
    if key == "wall_s":
        return f"{v:.1f}"
    return str(v)


def format_table(rows: list[dict]) -> str:
    head = "".join(f"{h:<{w}}" for h, _, w in COLUMNS)
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append("".join(f"{_fmt(r.get(k), k):<{w}}" for _, k, w in COLUMNS))
    return "\n".join(lines)


def run_matrix(out: str | Path, cases: Sequence[ChaosCase] | None = None, base_port: int | None = None,
               progress: Progress | None = None) -> list[dict]:
    """Every case in turn (one broken row does not stop the others). progress: the preparation's
    phases, then one step per case (round, agents alive, faults as they fire, each row's result)."""
    from poricov.runtime.swarm.supervisor import free_base_port

    out = Path(out)
    cases = list(cases if cases is not None else default_cases())
    if progress is not None:
        progress.update("chaos: preparing the small scenario", "map and World (COARSE)")
    scenario, scenario_path, prepared = prepare_small(out, progress=progress)
    steps = None if progress is None else Steps(progress, "chaos", len(cases))
    rows = []
    for i, case in enumerate(cases):
        port = base_port + 10 * i if base_port is not None else free_base_port(scenario.agents)
        if steps is not None:
            steps.start(case.name, "starting")
        try:
            row = run_case(case, scenario=scenario, scenario_path=scenario_path, prepared=prepared,
                           out=out / f"case-{i}", base_port=port, swarm=f"chaos{os.getpid()}x{i}", steps=steps)
        except Exception as exc:  # noqa: BLE001 — one broken row must not hide the others
            row = dict(fault=case.name, error=repr(exc), crashes=None)
        rows.append(row)
        if steps is not None:
            steps.end(f"passed ({_fmt(row.get('wall_s'), 'wall_s')} s)", failure="; ".join(row_problems(row)) or None)
    if progress is not None:
        progress.done()
    return rows


def case_from_file(path: str | Path, lockstep: bool = True) -> ChaosCase:
    """One row from a chaos TOML (poricov.runtime.chaos.faults.load_chaos) on the matrix's small scenario:
    victims are the SIGKILLed or crashed agents that no restart brings back."""
    from poricov.runtime.chaos.faults import load_chaos

    faults = load_chaos(path)
    back = {a for f in faults if f.kind == "restart" for a in f.agents}
    victims = tuple(sorted({a for f in faults if f.kind in ("sigkill", "crash") for a in f.agents} - back))
    crashes = sum(len(f.agents) for f in faults if f.kind == "crash")
    return ChaosCase(Path(path).stem, lambda: load_chaos(path), lockstep=lockstep, victims=victims,
                     expected_crashes=crashes)


def main(as_json: bool = False, out: str | Path | None = None, base_port: int | None = None,
         faults: str | Path | None = None, lockstep: bool = True, only: str | None = None) -> int:
    """`poricov chaos [--json] [--base-port P] [--faults FILE [--async]] [--only SUBSTRING]`: run
    the matrix (or its rows whose fault name contains SUBSTRING, or the one schedule of a chaos
    TOML), print the table (or JSON rows). Exit 0 when no row crashed beyond its injected
    crashes, none got stuck and every garbage row's accounting is exact; 1 otherwise."""
    import tempfile

    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="poricov-chaos-"))
    progress = None if as_json else Progress()
    cases = default_cases() if faults is None else [case_from_file(faults, lockstep)]
    if only is not None:
        cases = [c for c in cases if only.lower() in c.name.lower()]
        if not cases:
            print(f"poricov chaos: no row's fault name contains {only!r}; rows: "
                  + "; ".join(c.name for c in default_cases()), file=sys.stderr)
            return 2
    rows = run_matrix(out, cases=cases, base_port=base_port, progress=progress)
    (out / "chaos.json").write_text(json.dumps(to_jsonable(rows), indent=2) + "\n")
    if as_json:
        print(json.dumps(to_jsonable(rows)))
    else:
        print(format_table(rows))
        for r in rows:
            g = r.get("garbage")
            if g:
                each = ", ".join(f"{a}: {v['counted']:,}/{v['expected']:,}/{v['sent']:,}"
                                 f"{'' if v['exact'] else ' NOT EXACT ' + str(v['diff'])}"
                                 for a, v in sorted(g["agents"].items()))
                print(f"{r['fault']}: {g['sent']:,} payloads sent on {g['keys']} keys ({g['per_key_min']:,}–"
                      f"{g['per_key_max']:,} per key{'' if g['complete'] else ', cut short at its round'}) in "
                      f"{g['send_s']:.1f} s, flood over at round {g.get('done_round')}; each agent "
                      f"counted/received/sent {each}; per reason {'exact' if g['exact'] else 'NOT exact'}")
                if g["agents"]:
                    first = g["agents"][min(g["agents"])]["by_reason"]
                    print("  agent %d by reason: %s" % (min(g["agents"]), ", ".join(
                        f"{k} {v:,}" for k, v in sorted(first.items()))))
        print(f"wrote {out}/chaos.json")
    bad = {r["fault"]: row_problems(r) for r in rows if row_problems(r)}
    for fault, problems in bad.items():
        print(f"poricov chaos: FAILED {fault}: " + "; ".join(problems), file=sys.stderr)
    return 1 if bad else 0


def row_problems(r: dict) -> list[str]:
    """Why a matrix row failed, one sentence each (none: it passed): an error running it, an
    agent that crashed beyond the injected crashes or died unexpectedly, an agent stuck, a swarm
    that never re-converged, a garbage accounting that is not exact on what each agent received."""
    out = []
    if r.get("error"):
        out.append(f"the row raised {r['error']}")
    if (r.get("crashes") or 0) > (r.get("expected_crashes") or 0):
        out.append(f"{r['crashes']} crashes ({r.get('expected_crashes') or 0} injected): {r.get('crash_events')}")
    if r.get("stuck"):
        out.append(f"agents {r['stuck']} stuck or died unexpectedly (exit codes {r.get('exit_codes')})")
    if not r.get("error") and "supervisor_killed_round" not in r and r.get("reconverge") is None:
        out.append("the survivors never re-converged (imbalance ≤ %s)" % IMBALANCE_TARGET)
    if "supervisor_killed_round" in r and not all((r.get("agents_finished") or {0: False}).values()):
        out.append(f"agents did not finish after the supervisor was killed: {r.get('agents_finished')}")
    g = r.get("garbage")
    if g and not g["exact"]:
        out.append("garbage accounting not exact on what each agent received: " + "; ".join(
            f"agent {a}: {v['diff'] or 'received none'}" for a, v in sorted(g["agents"].items())
            if not v["exact"] or not v["expected"]))
    if g and not g["ended_before_run"]:
        out.append(f"the flood was not over before the run (done at round {g['done_round']})")
    return out


if __name__ == "__main__":
    sys.exit(main("--json" in sys.argv[1:]))
