"""What the `poricov` commands share: the scenario arguments, the progress line, the phase table,
and how a command is run (SIGTERM unwinds like Ctrl-C; bad input is one `error: …` line, exit 2)."""
from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

EXIT_BAD_INPUT = 2


def progress(stage: str, frac: float) -> None:
    """A progress callback: one line on stderr, rewritten in place, ended at 100 %."""
    print(f"\r  {stage:<24s} {100 * frac:5.1f}%", end="" if frac < 1 else "\n", file=sys.stderr, flush=True)


def add_scenario_arguments(p: argparse.ArgumentParser) -> None:
    """The scenario TOML and its overrides (`simulate`, `run`): read back by scenario_from_args."""
    p.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the paper's)")
    p.add_argument("--mesh", help="use this mesh instead of the scenario's surface")
    p.add_argument("--agents", type=int, help="number of agents N")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    p.add_argument("--body", choices=("ideal", "integrator", "unicycle"),
                   help="robot model of every agent's body: --set body.model=MODEL (docs/robots.md)")


def scenario_from_args(args):
    """The Scenario of add_scenario_arguments' arguments: the file, then --body, --set, --mesh, --agents."""
    from poricov.runtime.setup.scenario_file import load_scenario

    overrides = [] if getattr(args, "body", None) is None else [f"body.model={json.dumps(args.body)}"]
    overrides += list(args.set or [])
    if args.mesh:
        overrides.append(f"surface.mesh={json.dumps(str(Path(args.mesh).resolve()))}")
    if args.agents is not None:
        overrides.append(f"agents={args.agents}")
    return load_scenario(args.scenario, overrides)


def print_phases(report: dict) -> None:
    """The phase table of a simulate report (and of `poricov run`'s, rebuilt from the agents' Metrics)."""
    print(f"{'phase':<11}{'N':>3}{'m̄':>9}{'imbalance':>11}{'RMSE':>10}{'iters':>7}{'t_avg ms':>10}{'J':>9}")
    for p in report["phases"]:
        it = "—" if p["iterations"] is None else p["iterations"]
        print(f"{p['name']:<11}{p['agents']:>3}{p['m_bar']:>9.4f}{p['imbalance']:>11.5f}{p['rmse']:>10.2e}{it:>7}{1e3 * p['t_avg_s']:>10.3f}{p['cost']:>9.4f}")
    s = report["safety"]
    print(f"safety: min hole clearance {s['min_hole_clearance']}, min agent distance {s['min_agent_distance']:.4f}, outside steps {s['outside_steps']}")
    if "bodies" in report:
        from poricov.runtime.sim.closed_loop import bodies_line

        b = report["bodies"]
        print(bodies_line(b) if "error" not in b else f"bodies: {b['model']}: {b['error']}")
    if "baseline" in report:
        b = report["baseline"]
        print(f"voronoi baseline: J {b['cost_main_metric']:.4f} (ours {report['phases'][0]['cost']:.4f}), disconnected cells {b['disconnected_cells']}, "
              f"cells with a hole {b['cells_with_hole']}, centroids in a hole {b['centroids_in_hole']}, off S {b['centroids_off_surface']}")
    for f in report.get("figures", []):
        print(f"wrote {f}")


def _stop_on_sigterm(signum, frame) -> None:
    # SIGTERM unwinds like Ctrl-C, so every `with Supervisor(...)` stops its agents on the way out
    # (poricov run installs its own handler for the run; benchmarks and chaos rely on this one).
    raise KeyboardInterrupt


def dispatch(args: argparse.Namespace) -> int:
    """Run the parsed command (`args.func(args)`) and turn its end into an exit code."""
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _stop_on_sigterm)
    try:
        return args.func(args)
    except ValueError as exc:  # MeshError, ScenarioError, DensityError … all say what to do
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
