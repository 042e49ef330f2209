"""`poricov simulate`: the whole swarm in one process (poricov.runtime.sim.simulate), the reference
run; optionally the Euclidean-Voronoi baseline and the paper's figures."""
from __future__ import annotations

import json
import os
import sys
from pathlib import Path

from poricov.runtime.commands.common import add_scenario_arguments, print_phases, scenario_from_args
from poricov.runtime.view.hooks import SimulateWatch, add_view_arguments


def cmd_simulate(args) -> int:
    """The reference run; exit 1 (one line on stderr) when no phase of it converged."""
    from poricov.runtime.setup.prepare import prepare
    from poricov.runtime.sim.simulate import simulate

    scenario = scenario_from_args(args)
    watch = SimulateWatch(args, scenario)  # progress, --view, --out (poricov.runtime.view.hooks)
    show = None if args.json else watch.stage
    # The World's build forks workers (the same World for any count); not while a live view serves.
    workers = 1 if getattr(args, "view", False) else (os.cpu_count() or 1)
    cmap, world = prepare(scenario, progress=show, map_source=getattr(args, "map_source", None) or "reference",
                          workers=workers, lazy=getattr(args, "lazy_world", False))
    watch.started(cmap, scenario, world)
    report, trace = simulate(scenario, cmap, world, progress=show, on_round=watch.on_round)
    if args.baseline == "voronoi":
        from poricov.runtime.sim.baseline import voronoi_report

        report["baseline"] = voronoi_report(scenario, cmap, world, trace)
    if args.plots:
        from poricov.runtime.sim.figures import write_figures

        paths = write_figures(Path(args.plots), scenario, cmap, world, report, trace)
        report["figures"] = [str(p) for p in paths]
    if args.json:
        out = dict(report)
        if "baseline" in out:  # per-face arrays are for the figures, not the printed report
            out["baseline"] = {k: v for k, v in out["baseline"].items() if k not in ("labels", "generators", "centroids")}
        print(json.dumps(out))
    else:
        print_phases(report)
    watch.finish(scenario, cmap, world, report, trace)
    from poricov.runtime.sim.closed_loop import converged_phases

    if not converged_phases(report):
        print("poricov simulate: FAILED: no phase converged (no phase reached the convergence thresholds "
              f"imbalance ≤ {scenario.convergence.imbalance}, |u| ≤ {scenario.convergence.u})", file=sys.stderr)
        return 1
    return 0


def register(sub) -> None:
    sim = sub.add_parser("simulate", help="the whole swarm in one process (the reference run)")
    add_scenario_arguments(sim)
    sim.add_argument("--json", action="store_true", help="print the report as one JSON object")
    sim.add_argument("--plots", metavar="DIR", help="write the paper's figures as PNG files")
    sim.add_argument("--map-source", choices=["reference", "patches"], default="reference",
                     help="τ: the reference map, or the patch pipeline's (what `poricov run` agents compute)")
    sim.add_argument("--baseline", choices=["voronoi"], help="also run the Euclidean-Voronoi Lloyd baseline (Fig. 9)")
    sim.add_argument("--lazy-world", action="store_true",
                     help="compute the distance table's rows when the agents first need them, not all up front "
                          "(less CPU, the same results; t_avg then includes those Dijkstras)")
    add_view_arguments(sim, simulate=True)
    sim.set_defaults(func=cmd_simulate)
