"""`poricov bench-hosts`: the same scenario on one host (loopback) and across namespace hosts,
side by side — wall time of each, the extra wall time and ratio over one host, iterations and
imbalance of every phase (issue 7: "its extra wall time over one host is printed by a benchmark").

    main(scenario_path=None, overrides=(), hosts=3, cut=True, as_json=False, out=None)

Rows (every one lockstep, the map and World prepared once and loaded by every agent):
  one host      `poricov run`'s path: supervisor + N agents as loopback peers (ports from 16500);
  K hosts       runtime.multihost: K namespaces, a router per host, agents spread in blocks, each a
                client of its host's router; the scenario's faults fired as on one host (SIGKILL
                at the iteration), so the run must reproduce the one-host phases exactly;
  K hosts, cut  (with --cut and a kill fault in the scenario) the killed agents all on the last
                host, and instead of SIGKILL that host's link is set down at the fault's iteration:
                the others must detect it and re-balance (post-fault imbalance ≤ 1.005).
wall s = the supervisor's wall time from launching the agents to the last one exiting (namespace
and router set-up is shown apart as setup s); extra = K hosts − one host.
"""
from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Sequence

from runtime.recorder import to_jsonable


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
              progress=None) -> dict:
    from runtime.multihost import HostFault, run_hosts, spread
    from runtime.netns import skip_reason
    from runtime.prepare import prepare_run, resolution_from_option
    from runtime.run_report import report_builder
    from runtime.scenario_file import load_scenario
    from runtime.supervisor import free_base_port, run_swarm

    say = progress or (lambda s: None)
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="poricov-bench-hosts-"))
    out.mkdir(parents=True, exist_ok=True)
    scenario = load_scenario(scenario_path, list(overrides))
    path = out / "scenario.json"
    path.write_text(json.dumps(scenario.to_dict(), indent=2))
    say("preparing the map and World once")
    t0 = time.monotonic()
    cmap, world, prepared = prepare_run(scenario, out / "prepared", resolution=resolution_from_option(resolution))
    prepare_s = time.monotonic() - t0
    options = dict(prepared, lockstep="1")
    tag = f"bh{os.getpid()}"
    rows = []

    say("one host (loopback)")
    port = free_base_port(scenario.agents, start=16500, stop=17000)
    rep = run_swarm(swarm=f"{tag}one", out=out / "one-host", n_agents=scenario.agents, scenario_path=str(path),
                    base_port=port, faults=scenario.faults, options=options, timeout=timeout,
                    report_builder=report_builder(scenario, cmap, world))
    rows.append(_row("one host", rep["wall_s"], None, rep.get("phases"), rep.get("messages"), rep.get("outcome"),
                     report_error=rep.get("report_error")))

    reason = skip_reason()
    if reason is not None:
        return dict(scenario=scenario.name, agents=scenario.agents, prepare_s=prepare_s, rows=rows, out=str(out),
                    hosts_skipped=reason)

    say(f"{hosts} namespace hosts")
    placement = spread(range(1, scenario.agents + 1), hosts)
    r = run_hosts(scenario=scenario, scenario_path=str(path), options=options, out=out / f"{hosts}-hosts",
                  swarm=f"{tag}hosts", hosts=hosts, placement=placement, faults=scenario.faults, timeout=timeout,
                  cmap=cmap, world=world)
    hrep = r.get("report") or {}
    rows.append(_row(f"{hosts} hosts", r["sup_wall_s"], r["network_setup_s"],
                     hrep.get("phases"), r.get("messages"), r.get("outcome"), placement=placement,
                     report_error=r.get("report_error")))

    kills = [f for f in scenario.faults if f.kind == "kill"]
    if cut and kills:
        f = kills[0]
        victims = sorted(f.agents)
        rest = [a for a in range(1, scenario.agents + 1) if a not in victims]
        if hosts >= 2 and len(rest) >= hosts - 1:
            say(f"{hosts} namespace hosts, host {hosts} cut at iteration {f.at_iteration}")
            place = {**spread(rest, hosts - 1), **{a: hosts for a in victims}}
            later = [g for g in scenario.faults if g is not f]
            c = run_hosts(scenario=scenario, scenario_path=str(path), options=options, out=out / f"{hosts}-hosts-cut",
                          swarm=f"{tag}cut", hosts=hosts, placement=place, faults=later, timeout=timeout,
                          host_faults=[HostFault("cut", f.at_iteration, hosts=(hosts,))])
            rows.append(_row(f"{hosts} hosts, host {hosts} cut @{f.at_iteration}", c["sup_wall_s"],
                             c["network_setup_s"], c.get("phases"), c.get("messages"),
                             c.get("outcome"), placement=place, detection_s=c.get("detection_s"),
                             reconverge=c.get("reconverge"), isolated_rings=sorted({tuple(v["ring"] or ()) for v in c["isolated_agents"].values()}),
                             transition_rounds=_phase(c.get("phases"), "post-fault").get("transition_rounds")))
    one = rows[0]["wall_s"]
    for row in rows[1:]:
        row["extra_wall_s"] = row["wall_s"] - one
        row["ratio"] = row["wall_s"] / one if one else None
    return dict(scenario=scenario.name, agents=scenario.agents, iterations=scenario.iterations, prepare_s=prepare_s,
                rows=rows, out=str(out))


def _f(v, fmt):
    return "—" if v is None else format(v, fmt)


def format_table(result: dict) -> str:
    head = (f"{'run':<30}{'wall s':>8}{'setup s':>9}{'extra s':>9}{'ratio':>7}{'nom it':>8}{'nom imb':>10}"
            f"{'post N':>7}{'post it':>8}{'post imb':>10}{'msgs':>7}")
    lines = [f"scenario {result['scenario']}: {result['agents']} agents, {result.get('iterations')} iterations, "
             f"lockstep; prepared once in {result['prepare_s']:.1f} s", head, "-" * len(head)]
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
    if result.get("hosts_skipped"):
        lines.append(f"namespace hosts skipped: {result['hosts_skipped']}")
    for r in result["rows"][1:]:
        lines.append(f"extra wall time over one host, {r['run']}: {r['extra_wall_s']:+.1f} s ({r['ratio']:.2f}×)")
    return "\n".join(lines)


def main(scenario_path: str | None = None, overrides: Sequence[str] = (), hosts: int = 3, cut: bool = True,
         as_json: bool = False, out: str | None = None, resolution: str | None = None) -> int:
    progress = None if as_json else (lambda s: print(f"  {s} …", file=sys.stderr, flush=True))
    result = run_bench(scenario_path, overrides, hosts=hosts, cut=cut, out=out, resolution=resolution,
                       progress=progress)
    Path(result["out"], "bench-hosts.json").write_text(json.dumps(to_jsonable(result), indent=2) + "\n")
    if as_json:
        print(json.dumps(to_jsonable(result)))
    else:
        print(format_table(result))
        print(f"wrote {result['out']}/bench-hosts.json")
    bad = [r for r in result["rows"] if r.get("outcome") != "exited"]
    return 1 if bad else 0
