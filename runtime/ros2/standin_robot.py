"""A stand-in ROS 2 robot: a unicycle that speaks rmw_zenoh's keys, CDR payloads and attachments
exactly as a Jazzy (or Humble) robot does — for tests and demos without ROS installed.

    python -m poricov.runtime.ros2.standin_robot --namespace robot1 --listen tcp/127.0.0.1:7447 \\
        --start 0.3 -0.2 --heading 0 [--map run/map.npz --frame surface]

It is node "standin_robot" in the namespace: it subscribes geometry_msgs/msg/Twist on cmd_vel
(dropping samples without the rmw_zenoh attachment, as rmw_zenoh does), drives (v, ω) clipped to
--v-max/--omega-max, stops when no command came for --cmd-timeout s, and publishes
geometry_msgs/msg/PoseStamped (or nav_msgs/msg/Odometry) on pose --rate times a second.

Its state is a unicycle in Ξ (poricov.agent.bodies.unicycle_motion), time scaled by --time-scale
(model time units per wall second). --frame xi publishes (x, y, 0) in Ξ with the heading as yaw
and takes v in Ξ units; --frame surface (needs --map) publishes τ⁻¹ of it on S, the heading pushed
forward by dτ⁻¹, and takes v in S units. With --map the robot stays inside Ξ (projected back).
On SIGTERM or SIGINT (or after --duration s) it withdraws its tokens and prints one JSON line of
counters.
"""
from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time

import numpy as np

from poricov.agent.bodies import CONTROL_PERIOD, contain, unicycle_motion
from poricov.runtime.ros2.messages import (COMMAND_TYPES, POSE_TYPES, decode_twist, encode_pose, quaternion_of_axes,
                                           quaternion_of_yaw)
from poricov.runtime.ros2.node import Profile, Ros2Node, session_config

NODE_NAME = "standin_robot"


class StandinRobot:
    """The robot's state and its two topics; step(elapsed) integrates and publishes one pose."""

    def __init__(self, session, profile: Profile, start, heading: float, v_max: float, omega_max: float,
                 cmd_timeout: float, frame: str = "xi", cmap=None, frame_id: str | None = None,
                 noise: float = 0.0, seed: int = 0):
        if frame not in ("xi", "surface"):
            raise ValueError(f"--frame {frame!r}: use xi or surface")
        if frame == "surface" and cmap is None:
            raise ValueError("--frame surface needs --map (the mesh and τ to put the robot on S)")
        self.profile = profile
        self.x, self.y, self.th = float(start[0]), float(start[1]), float(heading)
        self.v_max, self.omega_max, self.cmd_timeout = float(v_max), float(omega_max), float(cmd_timeout)
        self.frame, self.frame_id = frame, frame_id or ("xi" if frame == "xi" else "map")
        self.domain = None if cmap is None else cmap.domain
        self.inverse = None
        if cmap is not None:
            from poricov.mapper.inverse import InverseMap

            self.inverse = InverseMap(cmap.mesh, cmap.W)
        self.rng = np.random.default_rng(seed)
        self.noise = float(noise)
        self._cmd = (0.0, 0.0, -math.inf)
        self._lock = threading.Lock()
        self.commands = self.clipped = self.projections = 0
        self.node = Ros2Node(session, profile, NODE_NAME)
        self.node.subscribe(profile.cmd_topic, profile.cmd_type, self._on_twist)
        self._pose = self.node.publisher(profile.pose_topic, profile.pose_type)

    def _on_twist(self, payload: bytes) -> None:
        lin, ang = decode_twist(payload, self.profile.cmd_type, self.profile.distro)
        v = max(-self.v_max, min(self.v_max, float(lin[0])))
        w = max(-self.omega_max, min(self.omega_max, float(ang[2])))
        with self._lock:
            self.commands += 1
            self.clipped += int(v != lin[0] or w != ang[2])
            self._cmd = (v, w, time.monotonic())

    def _xi_scale(self) -> float:
        """Ξ length per S length along the heading (surface frame), 1 in the xi frame."""
        if self.frame == "xi":
            return 1.0
        J = self.inverse.jacobian(np.array([[self.x, self.y]]))[0]
        n = float(np.linalg.norm(J @ [math.cos(self.th), math.sin(self.th)]))
        return 1.0 / n if n > 0 else 0.0

    def step(self, elapsed: float) -> None:
        """Drive for `elapsed` model time units with the current command, then publish the pose."""
        with self._lock:
            v, w, at = self._cmd
        if time.monotonic() - at > self.cmd_timeout:
            v = w = 0.0
        v *= self._xi_scale()
        n = max(1, math.ceil(elapsed / CONTROL_PERIOD))
        for _ in range(n if (v or w) else 0):
            self.x, self.y, self.th = unicycle_motion(self.x, self.y, self.th, v, w, elapsed / n)
            if self.domain is not None:
                q, moved = contain(self.domain, np.array([self.x, self.y]))
                if moved:
                    self.x, self.y = float(q[0]), float(q[1])
                    self.projections += 1
        self.publish()

    def publish(self) -> None:
        x, y = self.x, self.y
        if self.noise:
            x, y = (np.array([x, y]) + self.noise * self.rng.standard_normal(2)).tolist()
        if self.frame == "xi":
            position, q = (x, y, 0.0), quaternion_of_yaw(self.th)
        else:
            p = np.array([[x, y]])
            position = self.inverse.to_surface(p)[0]
            J = self.inverse.jacobian(p)[0]
            forward = J @ [math.cos(self.th), math.sin(self.th)]
            q = quaternion_of_axes(forward, np.cross(J[:, 0], J[:, 1]))
        self._pose.put(encode_pose(position, q, time.time_ns(), self.frame_id, self.profile.pose_type,
                                   self.profile.distro))

    def statistics(self) -> dict:
        with self._lock:
            out = dict(commands=self.commands, clipped=self.clipped)
        return dict(out, poses=self._pose.sequence, projections=self.projections, pose=[self.x, self.y, self.th],
                    **{f"link_{k}": v for k, v in self.node.statistics().items()})


def _type(name: str, choices) -> str:
    full = [c for c in choices if c == name or c.rsplit("/", 1)[-1] == name]
    if not full:
        raise argparse.ArgumentTypeError(f"{name!r}: use one of {', '.join(choices)}")
    return full[0]


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m poricov.runtime.ros2.standin_robot", description=__doc__.splitlines()[0])
    p.add_argument("--namespace", required=True)
    p.add_argument("--domain", type=int, default=0)
    p.add_argument("--distro", choices=["jazzy", "humble"], default="jazzy")
    p.add_argument("--bridge", action="store_true", help="zenoh-bridge-ros2dds keys: <namespace>/<topic>, no attachment")
    p.add_argument("--pose-topic", default="pose")
    p.add_argument("--pose-type", default="PoseStamped", type=lambda s: _type(s, POSE_TYPES))
    p.add_argument("--cmd-topic", default="cmd_vel")
    p.add_argument("--cmd-type", default="Twist", type=lambda s: _type(s, COMMAND_TYPES))
    p.add_argument("--mode", choices=["peer", "router", "client"], default="peer")
    p.add_argument("--listen", action="append", default=[])
    p.add_argument("--connect", action="append", default=[])
    p.add_argument("--zenoh-config", default=None)
    p.add_argument("--start", type=float, nargs=2, default=[0.0, 0.0], metavar=("X", "Y"), help="start in Ξ")
    p.add_argument("--heading", type=float, default=0.0, help="start heading in Ξ (rad)")
    p.add_argument("--v-max", type=float, default=0.2)
    p.add_argument("--omega-max", type=float, default=1.0)
    p.add_argument("--rate", type=float, default=50.0, help="poses per second (and integration steps)")
    p.add_argument("--time-scale", type=float, default=1.0, help="model time units per wall second")
    p.add_argument("--cmd-timeout", type=float, default=0.5, help="stop after this many s without a command")
    p.add_argument("--map", default=None, help="map.npz (poricov.mapper.reference.save_map): keep inside Ξ, enables --frame surface")
    p.add_argument("--frame", choices=["xi", "surface"], default="xi")
    p.add_argument("--frame-id", default=None, help="header.frame_id (default: xi, or map with --frame surface)")
    p.add_argument("--noise", type=float, default=0.0, help="σ of the published position (Ξ units)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=None, help="exit after this many s")
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    import zenoh

    cmap = None
    if args.map:
        from poricov.mapper.reference import load_map

        cmap = load_map(args.map)
    profile = Profile(namespace=args.namespace, domain=args.domain, distro=args.distro, bridge=args.bridge,
                      pose_topic=args.pose_topic, pose_type=args.pose_type, cmd_topic=args.cmd_topic,
                      cmd_type=args.cmd_type)
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    conf = session_config(args.mode, args.connect, args.listen, args.zenoh_config)
    with zenoh.open(conf) as session:
        robot = StandinRobot(session, profile, args.start, args.heading, args.v_max, args.omega_max,
                             args.cmd_timeout, args.frame, cmap, args.frame_id, args.noise, args.seed)
        period = 1.0 / args.rate
        t0 = last = time.monotonic()
        robot.publish()
        while not stop.wait(max(0.0, last + period - time.monotonic())):
            now = time.monotonic()
            robot.step((now - last) * args.time_scale)
            last = now
            if args.duration is not None and now - t0 >= args.duration:
                break
        robot.node.close()
        print(json.dumps(robot.statistics()), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
