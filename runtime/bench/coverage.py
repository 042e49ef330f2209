"""`poricov bench-coverage`: t_avg and iterations for N agents on the default surface, with the
Euclidean-Voronoi Lloyd baseline (Fig. 9) run side by side on the same start, and the paper's
Table II figures (19.6 ms per agent per iteration, 134 iterations; not re-run) for scale. The
table goes to stdout; on stderr the preparation's phases, then one step per N (its rounds, the
Lloyd baseline) with the ETA (poricov.runtime.progress).

The map and the distance table are built once; each N gets its own workload field (its tables
hold buffer ranks 1…N) and a fault-free run. The numerics are imported when it runs: the
`poricov` command line imports this module to register the command.
"""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

PAPER_T_AVG_S, PAPER_ITERATIONS = 0.0196, 134


def main(agents: list[int], iterations: int = 300) -> int:
    from poricov.agent.scenario import default_scenario, scenario_from_dict
    from poricov.agent.workload import WorkloadField
    from poricov.runtime.progress import Progress, Steps
    from poricov.runtime.setup.prepare import prepare
    from poricov.runtime.sim.baseline import voronoi_report
    from poricov.runtime.sim.simulate import simulate

    base = default_scenario().to_dict()
    base.update(faults=[], iterations=iterations, agents=max(agents))
    scenario = scenario_from_dict(base)
    progress = Progress()
    progress.update("bench-coverage: building the map and the distance table once")
    cmap, world = prepare(scenario, progress=progress)
    steps = Steps(progress, "bench-coverage", len(agents))
    progress.echo(f"{'N':>4}{'iters':>7}{'imbalance':>11}{'t_avg ms':>10}{'vs paper':>10}{'J':>9}"
                  f"{'Lloyd iters':>13}{'Lloyd ms/agent/it':>19}{'Lloyd J':>9}{'Lloyd bad cells':>16}")
    for n in agents:
        steps.start(f"N = {n}", "workload field")
        d = dict(base, agents=n)
        sc = scenario_from_dict(d)
        wl = WorkloadField(world.domain, world.rho_hat, n, sc.gains.beta)
        w = replace(world, workload=wl)
        report, trace = simulate(sc, cmap, w, progress=lambda stage, frac: steps.update(
            f"simulate: {stage}", 0.5 * frac if stage == "rounds" else None))
        p = report["phases"][0]
        steps.update("the Lloyd baseline", 0.5)
        t0 = time.perf_counter()
        b = voronoi_report(sc, cmap, w, trace)
        lloyd_ms = 1e3 * (time.perf_counter() - t0) / max(b["iterations"], 1) / n
        bad = b["disconnected_cells"] + b["cells_with_hole"] + b["centroids_in_hole"] + b["centroids_off_surface"]
        it = "—" if p["iterations"] is None else p["iterations"]
        progress.echo(f"{n:>4}{it:>7}{p['imbalance']:>11.5f}{1e3 * p['t_avg_s']:>10.3f}"
                      f"{p['t_avg_s'] / PAPER_T_AVG_S:>10.3f}{p['cost']:>9.4f}"
                      f"{b['iterations']:>13}{lloyd_ms:>19.3f}{b['cost_main_metric']:>9.4f}{bad:>16}")
        steps.end()
    progress.done()
    print(f"vs paper = our t_avg / the paper's {1e3 * PAPER_T_AVG_S} ms (paper: {PAPER_ITERATIONS} iterations at N = 6); "
          "J = eq. cost at the end; Lloyd J scored with the same cost; bad cells = disconnected + holding a hole + "
          "centroid in a hole + centroid off S")
    return 0


def _command(args: argparse.Namespace) -> int:
    return main([int(x) for x in args.agents.split(",") if x], args.iterations)


def register(sub) -> None:
    """`poricov bench-coverage`."""
    bc = sub.add_parser("bench-coverage", help="t_avg and iterations for N agents, Voronoi baseline side by side")
    bc.add_argument("--agents", default="6,12,24,48")
    bc.add_argument("--iterations", type=int, default=300)
    bc.set_defaults(func=_command)
