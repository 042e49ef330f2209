"""The ROS 2 arguments of `poricov agent` (--ros2 NAMESPACE …: the agent drives that robot,
poricov.runtime.ros2.agent_body) and of `poricov run` (--ros2-robots: one stand-in robot per
agent, poricov.runtime.swarm.robots). docs/robots.md."""
from __future__ import annotations

import argparse

from poricov.runtime.ros2.messages import COMMAND_TYPES, POSE_TYPES

_SHORT = lambda types: [t.rsplit("/", 1)[-1] for t in types]  # noqa: E731


def add_agent_ros2_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("ROS 2 robot (rmw_zenoh; docs/robots.md)")
    g.add_argument("--ros2", metavar="NAMESPACE", help="drive the ROS 2 robot in this namespace as the agent's body")
    g.add_argument("--ros2-connect", action="append", metavar="ENDPOINT",
                   help="the robot's Zenoh router, rmw_zenohd (default tcp/127.0.0.1:7447: on the robot itself)")
    g.add_argument("--ros2-mode", choices=["client", "peer"], default="client",
                   help="Zenoh mode towards the robot (client of its rmw_zenohd: the default)")
    g.add_argument("--ros2-domain", type=int, default=0, help="ROS_DOMAIN_ID")
    g.add_argument("--ros2-distro", choices=["jazzy", "humble"], default="jazzy",
                   help="type hashes in the keys: jazzy RIHS01, humble TypeHashNotSupported")
    g.add_argument("--ros2-bridge", action="store_true",
                   help="the robot is behind zenoh-bridge-ros2dds: plain <namespace>/<topic> keys, no attachment")
    g.add_argument("--ros2-pose-topic", default="pose", help="the robot's pose topic (default pose; e.g. amcl_pose, odom)")
    g.add_argument("--ros2-pose-type", choices=_SHORT(POSE_TYPES), default="PoseStamped")
    g.add_argument("--ros2-cmd-topic", default="cmd_vel", help="the robot's velocity command topic")
    g.add_argument("--ros2-cmd-type", choices=_SHORT(COMMAND_TYPES), default="Twist")
    g.add_argument("--ros2-frame", choices=["map", "xi"], default="map",
                   help="map: poses in the robot's map frame, registered to the mesh (default); xi: poses in Ξ")
    g.add_argument("--ros2-registration", metavar="X,Y,Z,YAW,SCALE|FILE",
                   help="mesh = SCALE·R(YAW)·map + (X,Y,Z), or a JSON file {offset, yaw, scale} (default: identity)")
    g.add_argument("--ros2-v-max", type=float, help="the robot's speed limit, its units (default: the scenario's body.v_max)")
    g.add_argument("--ros2-omega-max", type=float, help="its turn-rate limit, rad per time unit (default: body.omega_max)")
    g.add_argument("--ros2-time-scale", type=float, default=1.0,
                   help="robot time units per wall second: 1 for a real robot; a simulated one running faster takes more")


def agent_ros2_options(args) -> dict[str, str]:
    """The run_agent options of add_agent_ros2_arguments' arguments ({} without --ros2)."""
    if not getattr(args, "ros2", None):
        return {}
    o = {"ros2": args.ros2, "ros2_mode": args.ros2_mode, "ros2_domain": str(args.ros2_domain),
         "ros2_distro": args.ros2_distro, "ros2_bridge": "1" if args.ros2_bridge else "0",
         "ros2_pose_topic": args.ros2_pose_topic, "ros2_pose_type": args.ros2_pose_type,
         "ros2_cmd_topic": args.ros2_cmd_topic, "ros2_cmd_type": args.ros2_cmd_type, "ros2_frame": args.ros2_frame,
         "ros2_time_scale": repr(args.ros2_time_scale)}
    if args.ros2_connect:
        o["ros2_connect"] = ",".join(args.ros2_connect)
    if args.ros2_registration:
        o["ros2_registration"] = args.ros2_registration
    for k in ("ros2_v_max", "ros2_omega_max"):
        if getattr(args, k) is not None:
            o[k] = repr(getattr(args, k))
    return o


def add_run_ros2_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--ros2-robots", action="store_true",
                   help="one stand-in ROS 2 robot per agent (robot<i>, rmw_zenoh, Jazzy), each agent driving its own")
    p.add_argument("--ros2-time-scale", type=float, default=10.0,
                   help="--ros2-robots: the robots' model time units per wall second (a round of dt = 1 lasts 1/S s)")
    p.add_argument("--ros2-rate", type=float, default=100.0, help="--ros2-robots: poses per second of each robot")


def check_ros2_robots(args, scenario) -> None:
    """Refuse what --ros2-robots cannot run, with what to do instead."""
    if args.zenoh_config:
        raise ValueError("--ros2-robots runs on the loopback endpoints: drop --zenoh-config.")
    if args.map_source == "patches":
        raise ValueError("--ros2-robots needs --map-source reference: a robot is placed where its agent starts in Ξ, "
                         "known once the map is prepared.")
    if scenario.body.model != "unicycle":
        raise ValueError(f"--ros2-robots: the stand-in robots are unicycles, but body.model = {scenario.body.model!r}.")
    if scenario.disturbances:
        raise ValueError("--ros2-robots: disturbances are scripted on simulated bodies; a ROS 2 robot has none "
                         "(set disturbances=[]).")
    if not args.ros2_time_scale > 0 or not args.ros2_rate > 0:
        raise ValueError("--ros2-time-scale and --ros2-rate must be > 0.")


def standin_robots(args, scenario, world, out, base_port: int):
    """The stand-in robots of `poricov run --ros2-robots` (not started): robot i at agent i's start
    (poricov.agent.swarm.initial_state, as the agents compute it), the scenario's body limits and
    noise."""
    import numpy as np

    from poricov.agent.swarm import initial_state
    from poricov.runtime.setup.prepare import MAP_FILE
    from poricov.runtime.swarm.robots import StandinRobots

    sc = scenario
    points = np.array(sc.initial.points) if sc.initial.rule == "explicit" else None
    s0 = initial_state(world, sc.agents, sc.initial.seed, sc.metric.r_a, points, sc.initial.phases)
    starts = {int(a): (float(p[0]), float(p[1])) for a, p in zip(s0.ids, s0.p)}
    return StandinRobots(out, base_port, starts, v_max=sc.body.v_max, omega_max=sc.body.omega_max,
                         noise=sc.body.noise_sigma, seed=sc.body.seed, time_scale=args.ros2_time_scale,
                         rate=args.ros2_rate, map_path=str(out / MAP_FILE))


def robots_true_cost(report: dict, world) -> float | None:
    """J at the stand-in robots' true final positions — their own state, not what the agents
    measured — with the last round's sectors (None without a complete record)."""
    import numpy as np

    from poricov.agent.swarm import sector_labels

    h = report.get("history") or {}
    per = (report.get("ros2_robots") or {}).get("per_robot") or {}
    ids = (h.get("ids") or [None])[-1]
    if not ids or not h.get("psi") or any(not (per.get(str(a)) or {}).get("pose") for a in ids):
        return None
    p = np.array([per[str(a)]["pose"][:2] for a in ids], dtype=float)
    return float(world.cost.total_cost(p, sector_labels(world, np.asarray(h["psi"][-1], dtype=float))))


def robots_line(r: dict) -> str:
    """One line of the report's ros2_robots section."""
    per = list(r["per_robot"].values())
    total = lambda k: sum(int(p.get(k) or 0) for p in per)  # noqa: E731
    return (f"ros2 robots: {r['robots']} (rmw_zenoh, {r['distro']}, time scale {r['time_scale']:g}, "
            f"{r['rate']:g} poses/s): commands received {total('commands')} (clipped {total('clipped')}), "
            f"poses published {total('poses')}, Twists without attachment dropped {total('link_no_attachment')}, "
            f"projections {total('projections')}"
            + ("" if r.get("J_true_final") is None else f"; J at their true final positions {r['J_true_final']:.4f}"))
