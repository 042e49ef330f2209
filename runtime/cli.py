"""The `poricov` command line: one subcommand per job, thin wrappers over the packages.

Bad input (a malformed mesh, a broken scenario) prints one `error: …` line and exits 2.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

EXIT_BAD_INPUT = 2


def _progress(stage: str, frac: float) -> None:
    print(f"\r  {stage:<24s} {100 * frac:5.1f}%", end="" if frac < 1 else "\n", file=sys.stderr, flush=True)


def cmd_surface(args) -> int:
    from poricov.mapper.surface import write_surface

    path = write_surface(args.out, holes=args.holes, vertices=args.vertices, seed=args.seed)
    print(f"wrote {path}")
    return 0


def cmd_map(args) -> int:
    from poricov.mapper.reference import reference_map, save_map
    from poricov.mapper.validate import load_mesh

    mesh = load_mesh(args.mesh, outer_loop=args.outer_loop)
    extra = {}
    if args.pipeline == "patches":
        from poricov.mapper.patches import run_pipeline

        cmap, extra = run_pipeline(mesh, args.patches, progress=None if args.json else _progress)
    else:
        cmap = reference_map(
            mesh, refine_iterations=args.refine, balance_area=args.balance_area, progress=None if args.json else _progress
        )
    if args.out:
        save_map(args.out, cmap)
    if args.plot:
        from poricov.mapper.plot import plot_map

        plot_map(mesh, cmap.W, cmap.domain.centers, cmap.domain.radii, args.plot, title=Path(args.mesh).name)
    q = cmap.quality()
    q.update(extra)
    if args.json:
        print(json.dumps(q, default=float))
    else:
        print(
            f"{Path(args.mesh).name}: {q['vertices']} vertices, {q['holes']} holes, {q['seconds']:.2f} s; "
            f"angle distortion mean {q['angle_distortion_mean_deg']:.3f}° std {q['angle_distortion_std_deg']:.3f}° "
            f"max {q['angle_distortion_max_deg']:.2f}°; |μ| mean {q['mu_mean']:.4f} max {q['mu_max']:.4f}; "
            f"flipped {q['flipped_faces']}; circle errors outer {q['outer_circle_error']:.1e} holes {q['hole_circle_error_max']:.1e}"
        )
    return 0


def cmd_run(args) -> int:
    """Main job: the supervisor and N agent processes over Zenoh on this machine.

    --map-source patches (default): the agents compute τ between them by the patch pipeline
    (poricov.agent.patch_map_phase) and build the World of the agreed τ once per swarm (a cache in the
    run directory, poricov.runtime.setup.prepare.world_cache); nothing is prepared here. --map-source
    reference: the reference map and the World are prepared once, here, into the run directory
    (map.npz, world.npz + world.table.npy; poricov.runtime.setup.prepare.prepare_run) and every agent loads them.
    The report is poricov.runtime.sim.simulate's JSON rebuilt from the agents' Metrics (poricov.runtime.swarm.report)
    plus processes, messages, bytes. If the parser provides them: args.resolution (default|coarse;
    the default is the accurate one) and args.base_port (loopback ports; else the first free
    block from 20000).
    """
    import time

    from poricov.runtime.setup.prepare import prepare_run, resolution_from_option
    from poricov.runtime.swarm.report import report_builder
    from poricov.runtime.swarm.supervisor import run_swarm

    t0 = time.monotonic()
    scenario = _scenario_from_args(args)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # Agents re-read the scenario themselves: hand them the effective one (overrides applied).
    scenario_path = out / "scenario.json"
    scenario_path.write_text(json.dumps(scenario.to_dict(), indent=2))
    resolution = resolution_from_option(getattr(args, "resolution", None))
    progress = None if args.json else _progress
    source = getattr(args, "map_source", None) or "patches"
    if source == "reference":
        cmap, world, prepared = prepare_run(scenario, out, resolution=resolution, progress=progress)
        builder = report_builder(scenario, cmap, world)
    else:
        from poricov.runtime.setup.prepare import resolution_name
        from poricov.runtime.swarm.report import patches_report_builder

        cache = out / "world-cache"
        if cache.exists():  # a World of an earlier run here is not this run's to reuse
            import shutil

            shutil.rmtree(cache)
        prepared = {"map_source": "patches", "cache": str(cache), "resolution": resolution_name(resolution)}
        builder = patches_report_builder(scenario, out, resolution)
    t_prepared = time.monotonic()
    options = {"lockstep": "1" if args.lockstep else "0", **prepared}
    report = run_swarm(swarm=args.swarm, out=out, n_agents=scenario.agents, scenario_path=str(scenario_path),
                       zenoh_config=args.zenoh_config, faults=scenario.faults, timeout=args.timeout, options=options,
                       base_port=getattr(args, "base_port", None), report_builder=builder)
    report.setdefault("map", {"map_source": source})
    report["prepare_s"] = t_prepared - t0
    report["total_wall_s"] = time.monotonic() - t0
    (out / "report.json").write_text(json.dumps(_jsonable(report), indent=2) + "\n")
    if args.json:
        print(json.dumps(_jsonable(report)))
    else:
        if "phases" in report:
            _print_phases(report)
        elif "report_error" in report:
            print(f"no coverage report: {report['report_error']}")
        print(f"outcome: {report.get('outcome')}; processes: {len(report.get('processes', []))}; "
              f"messages: {report.get('messages')}; bytes: {report.get('bytes')}; "
              f"wall {report['total_wall_s']:.1f} s (prepare {report['prepare_s']:.1f} s)")
        mp = report.get("map", {})
        if mp.get("map_source") == "patches" and mp.get("rounds"):
            print(f"map (patches, between the agents): {mp['rounds']} rounds, {mp['messages']} messages, "
                  f"{mp['bytes'] / 1e6:.1f} MB, τ in {mp['map_s']:.1f} s, World in {mp['world_s']:.1f} s "
                  f"(built by agent {mp['world_built_by']})")
        print(f"wrote {out}/report.json, {out}/events.jsonl")
    return 0 if report.get("outcome") == "exited" else 1


def _jsonable(x):
    from poricov.runtime.node.recorder import to_jsonable

    return to_jsonable(x)


def cmd_agent(args) -> int:
    from poricov.runtime.node.process import run_agent

    # By hand, without a run directory's map.npz/world.npz, the agent maps and builds the World
    # itself; args.map / args.world / args.resolution are honoured if the parser provides them.
    options = {k: str(getattr(args, k)) for k in ("map", "world", "resolution", "map_source") if getattr(args, k, None)}
    return run_agent(swarm=args.swarm, agent_id=args.id, scenario_path=args.scenario, zenoh_config=args.zenoh_config,
                     out=args.out, options=options)


def cmd_bench_map(args) -> int:
    from poricov.runtime.bench.map import main as bench

    sizes = [int(x) for x in args.sizes.split(",") if x]
    return bench(sizes, Path(args.meshes) if args.meshes else None, args.json)


def _scenario_from_args(args):
    from poricov.runtime.setup.scenario_file import load_scenario

    overrides = list(args.set or [])
    if args.mesh:
        overrides.append(f"surface.mesh={json.dumps(str(Path(args.mesh).resolve()))}")
    if args.agents is not None:
        overrides.append(f"agents={args.agents}")
    return load_scenario(args.scenario, overrides)


def cmd_simulate(args) -> int:
    from poricov.runtime.setup.prepare import prepare
    from poricov.runtime.sim.simulate import simulate

    scenario = _scenario_from_args(args)
    progress = None if args.json else _progress
    cmap, world = prepare(scenario, progress=progress, map_source=getattr(args, "map_source", None) or "reference")
    report, trace = simulate(scenario, cmap, world, progress=progress)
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
        _print_phases(report)
    return 0


def _print_phases(report: dict) -> None:
    print(f"{'phase':<11}{'N':>3}{'m̄':>9}{'imbalance':>11}{'RMSE':>10}{'iters':>7}{'t_avg ms':>10}{'J':>9}")
    for p in report["phases"]:
        it = "—" if p["iterations"] is None else p["iterations"]
        print(f"{p['name']:<11}{p['agents']:>3}{p['m_bar']:>9.4f}{p['imbalance']:>11.5f}{p['rmse']:>10.2e}{it:>7}{1e3 * p['t_avg_s']:>10.3f}{p['cost']:>9.4f}")
    s = report["safety"]
    print(f"safety: min hole clearance {s['min_hole_clearance']}, min agent distance {s['min_agent_distance']:.4f}, outside steps {s['outside_steps']}")
    if "baseline" in report:
        b = report["baseline"]
        print(f"voronoi baseline: J {b['cost_main_metric']:.4f} (ours {report['phases'][0]['cost']:.4f}), disconnected cells {b['disconnected_cells']}, "
              f"cells with a hole {b['cells_with_hole']}, centroids in a hole {b['centroids_in_hole']}, off S {b['centroids_off_surface']}")
    for f in report.get("figures", []):
        print(f"wrote {f}")


def cmd_bench_coverage(args) -> int:
    from poricov.runtime.bench.coverage import main as bench

    return bench([int(x) for x in args.agents.split(",") if x], args.iterations)


def cmd_bench_patches(args) -> int:
    from poricov.mapper.patches.benchmark import benchmark

    benchmark(vertices=args.vertices, holes=5, patch_counts=tuple(int(x) for x in args.patches.split(",")), compare=True,
              meshes=tuple(args.meshes))
    return 0


def cmd_chaos(args) -> int:
    from poricov.runtime.chaos.suite import main as chaos

    return chaos(args.json, out=args.out, base_port=args.base_port, faults=args.faults, lockstep=not args.async_,
                 only=args.only)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="poricov", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("surface", help="write the built-in poriferous surface")
    s.add_argument("--holes", type=int, default=4)
    s.add_argument("--vertices", type=int, default=1850)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_surface)

    m = sub.add_parser("map", help="conformal map τ: S → Ξ of a mesh")
    m.add_argument("mesh")
    m.add_argument("--out", help="write the map as .npz")
    m.add_argument("--plot", help="write S and Ξ side by side as PNG")
    m.add_argument("--json", action="store_true", help="print the quality report as one JSON object")
    m.add_argument("--outer-loop", type=int, default=None, help="index of the outer loop (by decreasing length)")
    m.add_argument("--pipeline", choices=["reference", "patches"], default="reference",
                   help="reference: one global solve; patches: Algorithm 3 patch by patch (mapper/patches)")
    m.add_argument("--patches", type=int, default=None, help="number of patches M (default: the fewest admissible)")
    m.add_argument("--refine", type=int, default=0, help="distortion-refinement iterations (0 = off)")
    m.add_argument("--no-balance-area", dest="balance_area", action="store_false", help="skip the area-balancing Möbius normalisation (eq. tfm)")
    m.set_defaults(func=cmd_map)

    b = sub.add_parser("bench-map", help="time, peak memory and quality of the mapper (2k/20k/200k + shared meshes)")
    b.add_argument("--sizes", default="2000,20000,200000", help="generated surface sizes, comma separated")
    b.add_argument("--meshes", default=str(Path(__file__).resolve().parents[1].parent / "shared" / "meshes"))
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench_map)

    bp = sub.add_parser("bench-patches", help="per-patch solve time, rounds and interface bytes of the patch pipeline")
    bp.add_argument("--vertices", type=int, default=200000)
    bp.add_argument("--patches", default="3,6,12")
    bp.add_argument("--meshes", nargs="*", default=[], help="also these mesh files (--vertices 0: only them)")
    bp.set_defaults(func=cmd_bench_patches)

    ch = sub.add_parser("chaos", help="fault-injection matrix: one table row per fault (kill, crash, pause, garbage, "
                                      "loss, partition, restart, join, supervisor killed)")
    ch.add_argument("--json", action="store_true")
    ch.add_argument("--out", help="run directory (default: a new temporary one)")
    ch.add_argument("--base-port", type=int, default=None, help="Zenoh ports from here, 10 per row (default: free ones)")
    ch.add_argument("--faults", help="chaos TOML ([[fault]] tables, poricov.runtime.chaos.faults.load_chaos): run this one schedule")
    ch.add_argument("--async", dest="async_", action="store_true", help="with --faults: async rounds (default lockstep)")
    ch.add_argument("--only", metavar="SUBSTRING", help="run only the matrix rows whose fault name contains SUBSTRING")
    ch.set_defaults(func=cmd_chaos)

    sim = sub.add_parser("simulate", help="the whole swarm in one process (the reference run)")
    sim.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the paper's)")
    sim.add_argument("--mesh", help="use this mesh instead of the scenario's surface")
    sim.add_argument("--agents", type=int, help="number of agents N")
    sim.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    sim.add_argument("--json", action="store_true", help="print the report as one JSON object")
    sim.add_argument("--plots", metavar="DIR", help="write the paper's figures as PNG files")
    sim.add_argument("--map-source", choices=["reference", "patches"], default="reference",
                     help="τ: the reference map, or the patch pipeline's (what `poricov run` agents compute)")
    sim.add_argument("--baseline", choices=["voronoi"], help="also run the Euclidean-Voronoi Lloyd baseline (Fig. 9)")
    sim.set_defaults(func=cmd_simulate)

    bc = sub.add_parser("bench-coverage", help="t_avg and iterations for N agents, Voronoi baseline side by side")
    bc.add_argument("--agents", default="6,12,24,48")
    bc.add_argument("--iterations", type=int, default=300)
    bc.set_defaults(func=cmd_bench_coverage)

    r = sub.add_parser("run", help="the main job: supervisor + N agent processes over Zenoh")
    r.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the paper's)")
    r.add_argument("--mesh", help="use this mesh instead of the scenario's surface")
    r.add_argument("--agents", type=int, help="number of agents N")
    r.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    r.add_argument("--swarm", default="default", help="swarm id: namespaces every key (poricov/<swarm>/…)")
    r.add_argument("--zenoh-config", help="Zenoh JSON5 config for every agent (default: loopback endpoints)")
    r.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=True, help="round-synchronous execution (default on)")
    r.add_argument("--timeout", type=float, default=None, help="stop the swarm after this many seconds")
    r.add_argument("--resolution", choices=["default", "coarse"], default=None, help="cost-table resolution (default: the accurate one)")
    r.add_argument("--map-source", choices=["patches", "reference"], default="patches",
                   help="patches: the agents compute τ between them (default); reference: prepared once here")
    r.add_argument("--base-port", type=int, default=None, help="first loopback port (default: the first free block from 20000)")
    r.add_argument("--json", action="store_true")
    r.add_argument("--out", default="runs/default")
    r.set_defaults(func=cmd_run)

    ag = sub.add_parser("agent", help="one agent process (started by the supervisor, by hand, or on another host)")
    ag.add_argument("--scenario", required=True)
    ag.add_argument("--swarm", required=True)
    ag.add_argument("--id", type=int, required=True)
    ag.add_argument("--zenoh-config")
    ag.add_argument("--out")
    ag.add_argument("--map", help="a prepared map.npz (else the agent maps the surface itself)")
    ag.add_argument("--world", help="a prepared world.npz (else the agent builds the World itself)")
    ag.add_argument("--resolution", choices=["default", "coarse"])
    ag.add_argument("--map-source", choices=["patches", "reference"], default=None,
                    help="patches (default without --map): map with the swarm; reference: the reference map")
    ag.set_defaults(func=cmd_agent)

    ro = sub.add_parser("router", help="a Zenoh router from zenoh-python (several hosts, secure mode: deploy/README.md)")
    ro.add_argument("--config", default=None, help="router JSON5 config (default deploy/zenoh/router.json5)")
    ro.add_argument("--listen", action="append", default=None, metavar="ENDPOINT")
    ro.add_argument("--connect", action="append", default=None, metavar="ENDPOINT")
    ro.add_argument("--ready-file", default=None, help="write the listening endpoints here as JSON once up")
    ro.set_defaults(func=lambda a: __import__("poricov.runtime.swarm.router", fromlist=["main"]).main(
        a.config, listen=a.listen, connect=a.connect, ready_file=a.ready_file))

    br = sub.add_parser("bench-runtime", help="per-round runtime overhead vs the raw Zenoh round trip, same run")
    br.add_argument("--agents", type=int, default=2)
    br.add_argument("--iterations", type=int, default=150)
    br.add_argument("--raw-rounds", type=int, default=1000)
    br.add_argument("--json", action="store_true")
    br.add_argument("--base-port", type=int, default=None, help="Zenoh ports base … base+2·agents+5 (default: free ones)")
    br.add_argument("--plot", default=None, metavar="PNG", help="also write the round periods' CDF to this PNG")
    br.add_argument("--repeat", type=int, default=1, metavar="K",
                    help="K measurements (the two swarms alternating in blocks); the figure is their median")
    br.add_argument("--block-ms", type=float, default=150.0, metavar="MS",
                    help="each swarm runs MS milliseconds, then the other (the one waiting is frozen)")
    br.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="an option of the real agents (poricov agent --option), e.g. inline_dispatch=0")
    br.set_defaults(func=lambda a: __import__("poricov.runtime.bench.runtime", fromlist=["main"]).main(
        a.agents, a.iterations, a.raw_rounds, a.json, a.base_port, a.plot, a.repeat, a.block_ms,
        __import__("poricov.runtime.bench.runtime", fromlist=["parse_options"]).parse_options(a.option)))

    bs = sub.add_parser("bench-secure", help="per-round time plain vs secure mode (mTLS + ACL), same scenario, side by side")
    bs.add_argument("--scenario", default=None, help="scenario TOML (default deploy/scenarios/default.toml)")
    bs.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    bs.add_argument("--repeats", type=int, default=2, help="interleaved runs per deployment")
    bs.add_argument("--resolution", default=None, help="World resolution: default | coarse")
    bs.add_argument("--base-port", type=int, default=19100)
    bs.add_argument("--json", action="store_true")
    bs.add_argument("--out", default=None, help="keep the run directories here (default: a temporary one)")
    bs.set_defaults(func=lambda a: __import__("poricov.runtime.bench.secure", fromlist=["main"]).main(
        a.scenario, a.overrides, a.repeats, a.resolution, a.base_port, a.json, a.out))

    bh = sub.add_parser("bench-hosts", help="the same scenario on one host and across network-namespace hosts: wall time, extra, ratio, iterations, imbalance")
    bh.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the paper's)")
    bh.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    bh.add_argument("--hosts", type=int, default=3)
    bh.add_argument("--no-cut", dest="cut", action="store_false", help="skip the row where the victims' host is cut instead of killed")
    bh.add_argument("--resolution", choices=["default", "coarse"], default=None)
    bh.add_argument("--out", default=None)
    bh.add_argument("--repeat", type=int, default=1, help="runs per row, interleaved; the median wall is shown")
    bh.add_argument("--json", action="store_true")
    bh.set_defaults(func=lambda a: __import__("poricov.runtime.bench.hosts", fromlist=["main"]).main(
        a.scenario, a.set or (), hosts=a.hosts, cut=a.cut, as_json=a.json, out=a.out, resolution=a.resolution,
        repeat=a.repeat))
    return p


def _stop_on_sigterm(signum, frame) -> None:
    # SIGTERM unwinds like Ctrl-C, so every `with Supervisor(...)` stops its agents on the way out
    # (poricov run installs its own handler for the run; benchmarks and chaos rely on this one).
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _stop_on_sigterm)
    try:
        return args.func(args)
    except ValueError as exc:  # MeshError, ScenarioError, DensityError … all say what to do
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
