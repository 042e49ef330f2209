"""The agent's side of one ROS 2 robot over Zenoh: its pose in, Twist out — and Ros2Body, the
RobotBody (poricov.runtime.node.body) that puts that robot under an agent.

    from poricov.runtime.ros2.node import Profile, session_config
    from poricov.runtime.ros2.robot_link import RobotLink, Ros2Body

    session = zenoh.open(session_config("client", connect=["tcp/turtlebot.local:7447"]))
    link = RobotLink(session, Profile(namespace="robot1", pose_topic="odom", pose_type=ODOMETRY))
    body = Ros2Body(link, v_max=0.2, omega_max=1.0)     # the robot's own limits, m/s and rad/s
    body.position()          # latest pose on S, mesh frame (Registration applied)
    body.command(u)          # u ∈ T_pS (3,) → (v, ω) → geometry_msgs/msg/Twist on cmd_vel

The link is a node "poricov_agent" in the robot's namespace: `ros2 node list` shows it, `ros2
topic list` its pose subscription and cmd_vel publisher (rmw_zenoh profile). Poses arrive on
Zenoh threads and are only decoded and stored; commands are published on the caller's thread.
"""
from __future__ import annotations

import math
import threading
import time

import numpy as np

from poricov.agent.bodies import HEADING_GAIN, STILL_SPEED
from poricov.runtime.ros2.frames import Registration
from poricov.runtime.ros2.messages import Pose, decode_pose, encode_twist
from poricov.runtime.ros2.node import Profile, Ros2Node

NODE_NAME = "poricov_agent"


class RobotLink:
    """Subscribes profile.pose_topic, publishes profile.cmd_topic, on an open Zenoh session."""

    def __init__(self, session, profile: Profile, node_name: str = NODE_NAME):
        self.profile = profile
        self.node = Ros2Node(session, profile, node_name)
        self._pose: Pose | None = None
        self._pose_at = -math.inf
        self._poses = 0
        self._bad = 0
        self._cond = threading.Condition()
        self.pose_key = self.node.subscribe(profile.pose_topic, profile.pose_type, self._on_pose)
        self._cmd = self.node.publisher(profile.cmd_topic, profile.cmd_type)
        self.cmd_key = self._cmd.key

    def _on_pose(self, payload: bytes) -> None:
        try:
            pose = decode_pose(payload, self.profile.pose_type, self.profile.distro)
            ok = bool(np.all(np.isfinite(pose.position)) and np.all(np.isfinite(pose.orientation)))
        except Exception:  # noqa: BLE001 - a malformed CDR payload is counted, never raised on a Zenoh thread
            ok = False
        if not ok:  # undecodable, or a pose that is not finite
            with self._cond:
                self._bad += 1
            return
        with self._cond:
            self._pose = pose
            self._pose_at = time.monotonic()
            self._poses += 1
            self._cond.notify_all()

    def pose(self) -> Pose | None:
        """The latest pose received (None before the first)."""
        with self._cond:
            return self._pose

    def pose_age(self) -> float:
        """Seconds since the latest pose arrived (inf before the first)."""
        with self._cond:
            return time.monotonic() - self._pose_at

    def wait_pose(self, timeout: float, after: int = 0) -> Pose | None:
        """The latest pose once more than `after` poses have arrived, or None after timeout s."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._poses <= after:
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._pose

    def wait_newer(self, after: int, timeout: float) -> tuple[Pose | None, int, float]:
        """(latest pose, poses received so far, its arrival time on time.monotonic) once more than
        `after` poses have arrived, or as they stand after timeout s."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._poses <= after:
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self._cond.wait(left)
            return self._pose, self._poses, self._pose_at

    def send_twist(self, v: float, omega: float) -> None:
        """Publish linear.x = v, angular.z = ω on the command topic."""
        stamp = time.time_ns()
        self._cmd.put(encode_twist(v, omega, self.profile.cmd_type, self.profile.distro, stamp))

    def statistics(self) -> dict:
        with self._cond:
            poses, bad = self._poses, self._bad
        return dict(poses=poses, bad_poses=bad, commands=self._cmd.sequence, **self.node.statistics())

    def close(self) -> None:
        self.node.close()


def surface_unicycle_command(forward, up, u, v_max: float, omega_max: float,
                             k_heading: float = HEADING_GAIN) -> tuple[float, float]:
    """poricov.agent.bodies.unicycle_command on S: the heading error is the angle from the
    robot's forward axis to u in the tangent plane (normal `up`), signed about `up`."""
    u = np.asarray(u, dtype=float)
    n = np.asarray(up, dtype=float)
    n = n / (np.linalg.norm(n) or 1.0)
    u_t = u - (u @ n) * n
    s = float(np.linalg.norm(u_t))
    if s <= STILL_SPEED:
        return 0.0, 0.0
    f = np.asarray(forward, dtype=float)
    e = math.atan2(float(np.cross(f, u_t) @ n), float(f @ u_t))
    v = max(-v_max, min(v_max, s * math.cos(e)))
    turn = e if abs(e) <= 0.5 * math.pi else math.remainder(e - math.pi, 2 * math.pi)
    return v, max(-omega_max, min(omega_max, k_heading * turn))


class Ros2Body:
    """A RobotBody (position on S, command a tangent velocity) backed by a RobotLink.

    registration : the robot's map frame in the mesh's frame (frames.Registration; identity by
                   default). v_max, omega_max: the robot's limits in its own units (m/s, rad/s),
                   applied before a Twist is sent. stale_s: a command is refused (zero Twist sent)
                   when the latest pose is older than this (s, by its arrival) — never steer blind.
    """

    def __init__(self, link: RobotLink, registration: Registration = Registration(), v_max: float = 0.2,
                 omega_max: float = 1.0, k_heading: float = HEADING_GAIN, stale_s: float = 1.0):
        self.link = link
        self.registration = registration
        self.v_max, self.omega_max, self.k_heading = float(v_max), float(omega_max), float(k_heading)
        self.stale_s = float(stale_s)
        self.last_command: tuple[float, float] = (0.0, 0.0)

    def _pose(self) -> Pose:
        pose = self.link.pose()
        if pose is None:
            raise RuntimeError(f"no pose received yet on {self.link.pose_key}")
        return pose

    def position(self) -> np.ndarray:
        """The robot's position on S, (3,) in the mesh's frame."""
        return self.registration.to_mesh(self._pose().position)

    def heading(self) -> tuple[np.ndarray, np.ndarray]:
        """(forward, up) of the robot in the mesh's frame."""
        f, n = self._pose().axes
        return self.registration.direction_to_mesh(f), self.registration.direction_to_mesh(n)

    def command(self, velocity) -> None:
        """Drive with this tangent velocity (3,) (mesh frame, S units per s) until the next command."""
        u = np.asarray(velocity, dtype=float).reshape(3)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"velocity command must be finite, got {u.tolist()}")
        pose = self.link.pose()
        if pose is None or not np.any(u) or self.link.pose_age() > self.stale_s:
            v = w = 0.0
        else:
            f, n = self.heading()
            v, w = surface_unicycle_command(f, n, u / self.registration.scale, self.v_max, self.omega_max,
                                            self.k_heading)
        self.last_command = (v, w)
        self.link.send_twist(v, w)

    def stop(self) -> None:
        self.last_command = (0.0, 0.0)
        self.link.send_twist(0.0, 0.0)
