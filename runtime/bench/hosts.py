"""`poricov bench-hosts`: the same scenario on one host (loopback) and across namespace hosts,
side by side — wall time of each, the extra wall time and ratio over one host, iterations and
imbalance of every phase.

    main(scenario_path=None, overrides=(), hosts=3, cut=True, as_json=False, out=None, repeat=1)

Rows (every one lockstep, the map and World prepared once and loaded by every agent):
  one host      `poricov run`'s path: supervisor + N agents as loopback peers (ports from 16500);
  K hosts       poricov.runtime.chaos.multihost: K namespaces, a router per host, agents spread in blocks, each a
                client of its host's router; the scenario's faults fired as on one host (SIGKILL
                at the iteration), so the run must reproduce the one-host phases exactly;
  K hosts, cut  (with --cut and a kill fault in the scenario) the killed agents all on the last
                host, and instead of SIGKILL that host's link is set down at the fault's iteration:
                the others must detect it and re-balance (post-fault imbalance ≤ 1.005).
wall s = the supervisor's wall time from launching the agents to the last one exiting (namespace
and router set-up is shown apart as setup s); extra = K hosts − one host.
Progress on stderr (poricov.runtime.progress; none with --json): the preparation, then one step
per run (the one-host rows' round of T), the ETA, each run's wall time as it ends.
"""
from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Sequence

from poricov.runtime.node.recorder import to_jsonable


def _phase(phases: list[dict] | None, name: str) -> dict:
    return next((p for p in phases or [] if p["name"] == name), {})


def _row(name: str, wall: float, setup: float | None, phases: list[dict] | None, messages, outcome, **extra) -> dict:
    nom, post = _phase(phases, "nominal"), _phase(phases, "post-fault")
    return dict(run=name, wall_s=wall, setup_s=setup, outcome=outcome, messages=messages,
                nominal_iterations=nom.get("iterations"), nominal_imbalance=nom.get("imbalance"),
                post_agents=post.get("agents"), post_iterations=post.get("iterations"),
                post_imbalance=post.get("imbalance"), **extra)


def run_bench(scenario_path: str | None = None, overrides: Sequence[str] = (), hosts: int = 3, cut: bool = True,
              out: str | Path | None = None, resolution: str | None = None, timeout: float = 600.0,
              repeat: int = 1, progress=None) -> dict:
    """Prepare once, then run the rows `repeat` times interleaved (one host, K hosts, K hosts cut,
    one host, …) so load from other work falls on every row alike; each row printed is the run
    with the median wall time, with every run's wall time in "walls". progress: a
    poricov.runtime.progress.Progress (None: quiet)."""
    from poricov.runtime.chaos.multihost import HostFault, phases_from_events, run_hosts, spread
    from poricov.runtime.chaos.netns import skip_reason
    from poricov.runtime.progress import RoundWatch, Steps
    from poricov.runtime.setup.prepare import prepare_run, resolution_from_option
    from poricov.runtime.setup.scenario_file import load_scenario
    from poricov.runtime.swarm.supervisor import free_base_port, run_swarm

    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="poricov-bench-hosts-"))
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(scenario_path, list(overrides))
    path = out / "scenario.json"
    path.write_text(json.dumps(scenario.to_dict(), indent=2))
    if progress is not None:
        progress.update("bench-hosts: preparing the map and World once", f"{scenario.agents} agents")
    t0 = time.monotonic()
    _, _, prepared = prepare_run(scenario, out / "prepared", resolution=resolution_from_option(resolution),
                                 progress=progress)
    prepare_s = time.monotonic() - t0
    options = dict(prepared, lockstep="1")
    tag = f"bh{os.getpid()}"
    reason = skip_reason()
    kills = [f for f in scenario.faults if f.kind == "kill"]

    def one_host(i):
        port = free_base_port(scenario.agents, start=16500, stop=17000)
        run_dir = out / f"one-host-{i}"
        rep = run_swarm(swarm=f"{tag}one{i}", out=run_dir, n_agents=scenario.agents, scenario_path=str(path),
                        base_port=port, faults=scenario.faults, options=options, timeout=timeout,
                        listeners=[] if steps is None else [RoundWatch(steps, scenario.iterations)])
        killed = [a for f in rep.get("faults") or [] if f["kind"] == "kill" and f["fired_round"] is not None
                  for a in f["agents"]]
        phases = phases_from_events(scenario, run_dir / "events.jsonl", range(1, scenario.agents + 1), killed)
        return _row("one host", rep["wall_s"], None, phases, rep.get("messages"), rep.get("outcome"))

    def on_hosts(i):
        placement = spread(range(1, scenario.agents + 1), hosts)
        r = run_hosts(scenario=scenario, scenario_path=str(path), options=options, out=out / f"{hosts}-hosts-{i}",
                      swarm=f"{tag}hosts{i}", hosts=hosts, placement=placement, faults=scenario.faults,
                      timeout=timeout)
        return _row(f"{hosts} hosts", r["sup_wall_s"], r["network_setup_s"], r.get("phases"), r.get("messages"),
                    r.get("outcome"), placement=placement)

    def cut_host(i):
        f = kills[0]
        victims = sorted(f.agents)
        rest = [a for a in range(1, scenario.agents + 1) if a not in victims]
        place = {**spread(rest, hosts - 1), **{a: hosts for a in victims}}
        later = [g for g in scenario.faults if g is not f]
        c = run_hosts(scenario=scenario, scenario_path=str(path), options=options, out=out / f"{hosts}-hosts-cut-{i}",
                      swarm=f"{tag}cut{i}", hosts=hosts, placement=place, faults=later, timeout=timeout,
                      host_faults=[HostFault("cut", f.at_iteration, hosts=(hosts,))])
        return _row(f"{hosts} hosts, host {hosts} cut @{f.at_iteration}", c["sup_wall_s"], c["network_setup_s"],
                    c.get("phases"), c.get("messages"), c.get("outcome"), placement=place,
                    detection_s=c.get("detection_s"), reconverge=c.get("reconverge"),
                    isolated_rings=sorted({tuple(v["ring"] or ()) for v in c["isolated_agents"].values()}),
                    transition_rounds=_phase(c.get("phases"), "post-fault").get("transition_rounds"))

    kinds = [(one_host, "one host (loopback)")]
    if reason is None:
        kinds.append((on_hosts, f"{hosts} namespace hosts"))
        if cut and kills and hosts >= 2 and scenario.agents - len(kills[0].agents) >= hosts - 1:
            kinds.append((cut_host, f"{hosts} namespace hosts, host {hosts} cut at iteration {kills[0].at_iteration}"))
    repeat = max(1, int(repeat))
    steps = None if progress is None else Steps(progress, "bench-hosts", repeat * len(kinds))
    runs: list[list[dict]] = [[] for _ in kinds]
    for i in range(repeat):
        for k, (kind, name) in enumerate(kinds):
            if steps is not None:
                steps.start(f"{name}, run {i + 1}/{repeat}", "starting")
            try:
                runs[k].append(kind(i))
            except Exception as exc:
                if steps is not None:
                    steps.end(failure=str(exc))
                raise
            if steps is not None:
                r = runs[k][-1]
                steps.end(f"wall {r['wall_s']:.1f} s", failure=None if r.get("outcome") == "exited"
                          else f"outcome {r.get('outcome')} (wall {r['wall_s']:.1f} s)")
    if progress is not None:
        progress.done()
    rows = []
    for rs in runs:
        ordered = sorted(rs, key=lambda r: r["wall_s"])
        row = dict(ordered[(len(ordered) - 1) // 2])
        row["walls"] = [r["wall_s"] for r in rs]
        row["all_same"] = len({(r["nominal_iterations"], r["post_iterations"]) for r in rs}) == 1
        rows.append(row)
    one = rows[0]["wall_s"]
    for row in rows[1:]:
        row["extra_wall_s"] = row["wall_s"] - one
        row["ratio"] = row["wall_s"] / one if one else None
    return dict(scenario=scenario.name, agents=scenario.agents, iterations=scenario.iterations, prepare_s=prepare_s,
                repeat=repeat, load_average=os.getloadavg(), rows=rows, out=str(out),
                hosts_skipped=reason)


def _f(v, fmt):
    return "—" if v is None else format(v, fmt)


def format_table(result: dict) -> str:
    head = (f"{'run':<30}{'wall s':>8}{'setup s':>9}{'extra s':>9}{'ratio':>7}{'nom it':>8}{'nom imb':>10}"
            f"{'post N':>7}{'post it':>8}{'post imb':>10}{'msgs':>7}")
    la = result.get("load_average") or (float("nan"),) * 3
    lines = [f"scenario {result['scenario']}: {result['agents']} agents, {result.get('iterations')} iterations, "
             f"lockstep; prepared once in {result['prepare_s']:.1f} s; {result.get('repeat', 1)} run(s) per row "
             f"interleaved, median wall shown; load average at the end {la[0]:.1f} {la[1]:.1f} {la[2]:.1f}",
             head, "-" * len(head)]
    for r in result["rows"]:
        lines.append(f"{r['run']:<30}{_f(r['wall_s'], '.1f'):>8}{_f(r.get('setup_s'), '.1f'):>9}"
                     f"{_f(r.get('extra_wall_s'), '+.1f'):>9}{_f(r.get('ratio'), '.2f'):>7}"
                     f"{_f(r['nominal_iterations'], 'd'):>8}{_f(r['nominal_imbalance'], '.5f'):>10}"
                     f"{_f(r['post_agents'], 'd'):>7}{_f(r['post_iterations'], 'd'):>8}{_f(r['post_imbalance'], '.5f'):>10}"
                     f"{_f(r.get('messages'), 'd'):>7}")
    for r in result["rows"]:
        if r.get("detection_s") is not None:
            lines.append(f"{r['run']}: cut detected after {r['detection_s']:.2f} s (link lease), imbalance ≤ 1.005 "
                         f"again {r.get('reconverge')} rounds after the first round without the cut-off agents "
                         f"({r.get('transition_rounds')} round(s) cut through, in no phase); the cut-off host ran on as "
                         f"ring(s) {[list(x) for x in r.get('isolated_rings') or []]}")
        if r.get("outcome") not in ("exited", None):
            lines.append(f"{r['run']}: outcome {r['outcome']}")
        if r.get("report_error"):
            lines.append(f"{r['run']}: {r['report_error']}")
        if len(r.get("walls") or []) > 1:
            lines.append(f"{r['run']}: wall s of every run {', '.join(f'{w:.1f}' for w in r['walls'])}"
                         + ("" if r.get("all_same") else " (iterations differed between runs)"))
    if result.get("hosts_skipped"):
        lines.append(f"namespace hosts skipped: {result['hosts_skipped']}")
    for r in result["rows"][1:]:
        lines.append(f"extra wall time over one host, {r['run']}: {r['extra_wall_s']:+.1f} s ({r['ratio']:.2f}×)")
    return "\n".join(lines)


def main(scenario_path: str | None = None, overrides: Sequence[str] = (), hosts: int = 3, cut: bool = True,
         as_json: bool = False, out: str | None = None, resolution: str | None = None, repeat: int = 1) -> int:
    from poricov.runtime.progress import Progress

    progress = None if as_json else Progress()
    result = run_bench(scenario_path, overrides, hosts=hosts, cut=cut, out=out, resolution=resolution,
                       repeat=repeat, progress=progress)
    Path(result["out"], "bench-hosts.json").write_text(json.dumps(to_jsonable(result), indent=2) + "\n")
    if as_json:
        print(json.dumps(to_jsonable(result)))
    else:
        print(format_table(result))
        print(f"wrote {result['out']}/bench-hosts.json")
    bad = [r for r in result["rows"] if r.get("outcome") != "exited"]
    return 1 if bad else 0


def register(sub) -> None:
    """`poricov bench-hosts`."""
    bh = sub.add_parser("bench-hosts", help="the same scenario on one host and across network-namespace hosts: wall time, extra, ratio, iterations, imbalance")
    bh.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the paper's)")
    bh.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    bh.add_argument("--hosts", type=int, default=3)
    bh.add_argument("--no-cut", dest="cut", action="store_false", help="skip the row where the victims' host is cut instead of killed")
    bh.add_argument("--resolution", choices=["default", "coarse"], default=None)
    bh.add_argument("--out", default=None)
    bh.add_argument("--repeat", type=int, default=1, help="runs per row, interleaved; the median wall is shown")
    bh.add_argument("--json", action="store_true")
    bh.set_defaults(func=_command)


def _command(a: argparse.Namespace) -> int:
    return main(a.scenario, a.set or (), hosts=a.hosts, cut=a.cut, as_json=a.json, out=a.out, resolution=a.resolution,
                repeat=a.repeat)
