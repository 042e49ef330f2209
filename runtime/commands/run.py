"""`poricov run` (the main job: the supervisor and N agent processes over Zenoh on this machine)
and `poricov agent` (one agent process, started by the supervisor, by hand or on another host)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from poricov.runtime.commands.common import add_scenario_arguments, print_phases, scenario_from_args
from poricov.runtime.commands.ros2 import add_agent_ros2_arguments, add_run_ros2_arguments
from poricov.runtime.view.hooks import RunWatch, add_view_arguments


def default_map_source(scenario, ros2: bool = False) -> str:
    """The agents' map phase when --map-source is not given: the patch pipeline between them,
    except with --ros2-robots (the robots need τ before the swarm starts) and on a surface
    without holes (Algorithm 3 decomposes S around its holes; a disk is one reference map)."""
    if ros2:
        return "reference"
    if scenario.surface.mesh is None:
        holes = scenario.surface.generator.holes
    else:
        from poricov.runtime.setup.prepare import scenario_mesh

        holes = scenario_mesh(scenario).n_holes
    return "patches" if holes > 0 else "reference"


def cmd_run(args) -> int:
    """The supervisor and N agent processes over Zenoh on this machine.

    --map-source patches (default): the agents compute τ between them by the patch pipeline
    (poricov.agent.patch_map_phase) and build the World of the agreed τ once per swarm (a cache in the
    run directory, poricov.runtime.setup.prepare.world_cache); nothing is prepared here. --map-source
    reference: the reference map and the World are prepared once, here, into the run directory
    (map.npz, world.npz + world.table.npy; poricov.runtime.setup.prepare.prepare_run) and every agent loads them.
    The report is poricov.runtime.sim.simulate's JSON rebuilt from the agents' Metrics (poricov.runtime.swarm.report)
    plus processes, messages, bytes. args.resolution (default|coarse; the default is the accurate
    one) and args.base_port (loopback ports; None: the first free block from 20000).

    Exit 1 (the reasons in report["verdict"] and one line on stderr) when an agent process died
    of anything but a scheduled kill, no phase converged, or the swarm did not finish by itself
    (poricov.runtime.swarm.report.run_verdict).

    --ros2-robots: one stand-in ROS 2 robot per agent (poricov.runtime.swarm.robots), each agent
    driving its own over rmw_zenoh as its body (body.model unicycle, the reference map); the report
    gets a ros2_robots section.
    """
    import time

    from poricov.runtime.node.recorder import to_jsonable
    from poricov.runtime.setup.prepare import prepare_run, resolution_from_option
    from poricov.runtime.swarm.report import report_builder, run_verdict
    from poricov.runtime.swarm.supervisor import run_swarm

    t0 = time.monotonic()
    ros2 = getattr(args, "ros2_robots", False)
    if ros2 and args.body is None:
        args.body = "unicycle"  # the stand-in robots are unicycles
    scenario = scenario_from_args(args)
    if ros2:
        from poricov.runtime.commands.ros2 import check_ros2_robots

        check_ros2_robots(args, scenario)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    # Agents re-read the scenario themselves: hand them the effective one (overrides applied).
    scenario_path = out / "scenario.json"
    scenario_path.write_text(json.dumps(scenario.to_dict(), indent=2))
    resolution = resolution_from_option(args.resolution)
    watch = RunWatch(args, out, scenario)  # progress, --view, run.mcap (poricov.runtime.view.hooks)
    show = watch.progress
    source = args.map_source or default_map_source(scenario, ros2)
    if source == "reference" and args.map_source is None and not ros2:
        print("note: the surface has no hole, so the agents map it with the reference mapper (the patch "
              "pipeline decomposes S around its holes)", file=sys.stderr)
    if source == "reference":
        cmap, world, prepared = prepare_run(scenario, out, resolution=resolution, progress=show)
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
    robots, base_port = None, args.base_port
    if ros2:
        from poricov.runtime.commands.ros2 import standin_robots
        from poricov.runtime.swarm.supervisor import free_base_port

        base_port = base_port if base_port is not None else free_base_port(scenario.agents)
        robots = standin_robots(args, scenario, world, out, base_port)
    try:
        if robots is not None:
            robots.start()
        report = run_swarm(swarm=args.swarm, out=out, n_agents=scenario.agents, scenario_path=str(scenario_path),
                           zenoh_config=args.zenoh_config, faults=scenario.faults, timeout=args.timeout,
                           options=options, base_port=base_port, report_builder=builder, listeners=watch.listeners,
                           agent_options=None if robots is None else robots.agent_options)
    finally:
        if robots is not None:
            robots.stop()
    if robots is not None:
        from poricov.runtime.commands.ros2 import robots_true_cost

        report["ros2_robots"] = robots.report()
        report["ros2_robots"]["J_true_final"] = robots_true_cost(report, world)
    watch.swarm_done()
    report.setdefault("map", {"map_source": source})
    report["prepare_s"] = t_prepared - t0
    report["total_wall_s"] = time.monotonic() - t0
    killed = [a for f in scenario.faults if f.kind == "kill" for a in f.agents]
    report["verdict"] = verdict = run_verdict(report, out, killed=killed)
    (out / "report.json").write_text(json.dumps(to_jsonable(report), indent=2) + "\n")
    if args.json:
        print(json.dumps(to_jsonable(report)))
    else:
        if "phases" in report:
            print_phases(report)
        elif "report_error" in report:
            print(f"no coverage report: {report['report_error']}")
        if "ros2_robots" in report:
            from poricov.runtime.commands.ros2 import robots_line

            print(robots_line(report["ros2_robots"]))
        print(f"outcome: {report.get('outcome')}; processes: {len(report.get('processes', []))}; "
              f"messages: {report.get('messages')}; bytes: {report.get('bytes')}; "
              f"wall {report['total_wall_s']:.1f} s (prepare {report['prepare_s']:.1f} s)")
        mp = report.get("map", {})
        if mp.get("map_source") == "patches" and mp.get("rounds"):
            print(f"map (patches, between the agents): {mp['rounds']} rounds, {mp['messages']} messages, "
                  f"{mp['bytes'] / 1e6:.1f} MB, τ in {mp['map_s']:.1f} s, World in {mp['world_s']:.1f} s "
                  f"(built by agent {mp['world_built_by']})")
        print(f"wrote {out}/report.json, {out}/events.jsonl")
    watch.finish()
    if not verdict["ok"]:
        print("poricov run: FAILED: " + "; ".join(verdict["problems"]), file=sys.stderr)
    return 0 if verdict["ok"] else 1


def cmd_agent(args) -> int:
    from poricov.runtime.node.process import run_agent

    # By hand, without a run directory's map.npz/world.npz, the agent maps and builds the World
    # itself; --map / --world / --resolution / --map-source go to it as options.
    from poricov.runtime.commands.ros2 import agent_ros2_options

    options = {k: str(getattr(args, k)) for k in ("map", "world", "resolution", "map_source") if getattr(args, k, None)}
    options.update(agent_ros2_options(args))  # --ros2 NAMESPACE: the agent drives that robot
    return run_agent(swarm=args.swarm, agent_id=args.id, scenario_path=args.scenario, zenoh_config=args.zenoh_config,
                     out=args.out, options=options)


def register(sub) -> None:
    r = sub.add_parser("run", help="the main job: supervisor + N agent processes over Zenoh")
    add_scenario_arguments(r)
    r.add_argument("--swarm", default="default", help="swarm id: namespaces every key (poricov/<swarm>/…)")
    r.add_argument("--zenoh-config", help="Zenoh JSON5 config for every agent (default: loopback endpoints)")
    r.add_argument("--lockstep", action=argparse.BooleanOptionalAction, default=True, help="round-synchronous execution (default on)")
    r.add_argument("--timeout", type=float, default=None, help="stop the swarm after this many seconds")
    r.add_argument("--resolution", choices=["default", "coarse"], default=None, help="cost-table resolution (default: the accurate one)")
    r.add_argument("--map-source", choices=["patches", "reference"], default=None,
                   help="patches: the agents compute τ between them (default); reference: prepared once here "
                        "(the default with --ros2-robots)")
    r.add_argument("--base-port", type=int, default=None, help="first loopback port (default: the first free block from 20000)")
    add_run_ros2_arguments(r)
    r.add_argument("--json", action="store_true")
    add_view_arguments(r)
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
    add_agent_ros2_arguments(ag)
    ag.set_defaults(func=cmd_agent)
