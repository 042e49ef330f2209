"""An agent's external body over ROS 2: what the driver does with DriveBody and where PoseMeasured
comes from (poricov.agent.machine.body_loop), for one robot behind a RobotLink.

The agent core plans in Ξ and reads no clock; this side does. A DriveBody is held for
duration / time_scale seconds — the Twist re-evaluated (Ros2Body: the unicycle law on S) on every
pose that arrives — then the robot is stopped, and a pose taken after the stop (settle_poses poses
later) goes to the core as PoseMeasured(after_round = the command's round). While no command runs,
the latest pose goes to the core every idle_period seconds (the first one at once), so a round
starts from a recent pose. A pose is carried into Ξ by its frame: "xi" (the pose is p̂ itself, as
the stand-in robot's --frame xi publishes it) or "map" (the robot's map frame, registered to the
mesh's by a Registration, then τ of its projection onto S: frames.SurfaceChart). A pose that cannot
be carried (not finite, or before the map is built) is counted and dropped; a robot that sends
nothing holds its agent's round (the core never plans from a stale pose); nothing here raises into
the driver.

time_scale is robot time units per wall second: 1 for a real robot (a Twist is per second and a
round of dt lasts dt seconds); a simulated robot that runs S times faster than the wall clock (the
stand-in's --time-scale S) takes S.
"""
from __future__ import annotations

import json
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from poricov.agent.events import DriveBody, PoseMeasured
from poricov.runtime.ros2.frames import Registration, SurfaceChart
from poricov.runtime.ros2.messages import COMMAND_TYPES, POSE_TYPES, Pose
from poricov.runtime.ros2.node import Profile, session_config
from poricov.runtime.ros2.robot_link import RobotLink, Ros2Body

FRAMES = ("map", "xi")


class MapNotReady(RuntimeError):
    """The map frame needs τ, and the agent has not built its map yet."""


class XiFrame:
    """Poses given in Ξ: (x, y, ·) is p̂, the yaw its heading; a velocity in Ξ is the robot's."""

    name = "xi"

    def to_xi(self, pose: Pose) -> tuple[np.ndarray, float]:
        return np.asarray(pose.position[:2], dtype=float), float(pose.yaw)

    def velocity(self, pose: Pose, u) -> np.ndarray:
        return np.array([float(u[0]), float(u[1]), 0.0])


class MapFrame:
    """Poses in the robot's map frame: registered to the mesh (registration), projected onto S and
    carried to Ξ by τ (the map of `cmap_of()`, a poricov.mapper.reference.ConformalMap, None until
    the agent has built it); a velocity in Ξ is pushed forward onto S by dτ⁻¹."""

    name = "map"

    def __init__(self, registration: Registration, cmap_of: Callable[[], Any]):
        self.registration = registration
        self.cmap_of = cmap_of
        self._chart: SurfaceChart | None = None
        self._inverse = None

    def _charts(self):
        if self._chart is None:
            cmap = self.cmap_of()
            if cmap is None:
                raise MapNotReady("the agent's map is not built yet")
            from poricov.mapper.inverse import InverseMap

            self._chart, self._inverse = SurfaceChart.of_map(cmap), InverseMap(cmap.mesh, cmap.W)
        return self._chart, self._inverse

    def to_xi(self, pose: Pose) -> tuple[np.ndarray, float]:
        chart, _ = self._charts()
        x = self.registration.to_mesh(pose.position)
        forward, _ = pose.axes
        f = chart.tangent_to_xi(x, self.registration.direction_to_mesh(forward))
        return chart.to_xi(x), math.atan2(float(f[1]), float(f[0]))

    def velocity(self, pose: Pose, u) -> np.ndarray:
        _, inverse = self._charts()
        p, _ = self.to_xi(pose)
        return inverse.velocity_to_surface(p[None], np.asarray(u, dtype=float).reshape(1, 2))[0]


@dataclass
class _Command:
    round: int
    u: np.ndarray
    until: float
    stopped_at: float | None = None
    stop_count: int = 0


class Ros2AgentBody:
    """The driver's DriveBody handler (drive) and the thread that posts PoseMeasured (module
    docstring). post: the driver's thread-safe event sink (Driver.post)."""

    COUNTERS = ("posted", "commands", "twists", "stops", "bad_commands", "overlapping_commands", "unmapped_poses",
                "poses_before_map", "errors")

    def __init__(self, link: RobotLink, body: Ros2Body, frame, post: Callable[[Any], None], time_scale: float = 1.0,
                 idle_period: float = 0.5, settle_poses: int = 2, poll_s: float = 0.02, session=None):
        if not time_scale > 0:
            raise ValueError(f"time_scale must be > 0 robot time units per second, got {time_scale!r}")
        self.link, self.body, self.frame, self.post = link, body, frame, post
        self.time_scale, self.idle_period = float(time_scale), float(idle_period)
        self.settle_poses, self.poll_s = int(settle_poses), float(poll_s)
        self.session = session
        self.counters = {k: 0 for k in self.COUNTERS}
        self._lock = threading.RLock()
        self._cmd: _Command | None = None
        self._last_round: int | None = None
        self._tried = 0  # the pose count last offered to the core while idle
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None

    # -- the driver's side -------------------------------------------------------------------
    def drive(self, action: DriveBody) -> None:
        """Start carrying out one round's command (the driver's handler: returns at once)."""
        try:
            u = np.asarray(action.velocity, dtype=float).reshape(2)
            hold = float(action.duration) / self.time_scale
            ok = bool(np.all(np.isfinite(u))) and math.isfinite(hold) and hold >= 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            self._count("bad_commands")
            return
        with self._lock:
            if self._cmd is not None:
                self._count("overlapping_commands")
            self._cmd = _Command(int(action.round), u, time.monotonic() + hold)
            self._count("commands")
            self._steer(u, self.link.pose())

    # -- the pose thread ---------------------------------------------------------------------
    def start(self) -> "Ros2AgentBody":
        self._thread = threading.Thread(target=self._run, name="poricov-ros2-body", daemon=True)
        self._thread.start()
        return self

    def _run(self) -> None:
        seen, last_post = 0, -math.inf
        while not self._stopping.is_set():
            try:
                seen, last_post = self._step(seen, last_post)
            except Exception:  # noqa: BLE001 - a bad pose or a closing session must not end the loop
                self._count("errors")
                self._stopping.wait(self.poll_s)

    def _step(self, seen: int, last_post: float) -> tuple[int, float]:
        with self._lock:
            cmd = self._cmd
        wait = self.poll_s
        if cmd is not None and cmd.stopped_at is None:
            wait = max(0.0, min(wait, cmd.until - time.monotonic()))
        pose, count, arrived = self.link.wait_newer(seen, wait)
        new = count > seen
        now = time.monotonic()
        with self._lock:
            cmd = self._cmd
            if cmd is not None and cmd.stopped_at is None:
                if now >= cmd.until:
                    self.body.stop()
                    self._count("stops")
                    cmd.stopped_at, cmd.stop_count = now, count
                elif new:
                    self._steer(cmd.u, pose)
            if cmd is not None and cmd.stopped_at is not None:
                if count >= cmd.stop_count + self.settle_poses and arrived > cmd.stopped_at:
                    self._cmd, self._last_round = None, cmd.round
                    if self._post(pose, cmd.round):
                        last_post = now
            elif cmd is None and pose is not None and count != self._tried and now - last_post >= self.idle_period:
                self._tried = count  # each pose once: a stale or unmappable one is not offered again
                if self._post(pose, self._last_round):
                    last_post = now
        return count, last_post

    def _steer(self, u: np.ndarray, pose: Pose | None) -> None:
        if pose is None:
            self.body.stop()
            return
        try:
            v = self.frame.velocity(pose, u)
        except MapNotReady:
            self._count("poses_before_map")
            self.body.stop()
            return
        if not np.all(np.isfinite(v)):  # off the mesh image: do not steer blind
            self._count("unmapped_poses")
            self.body.stop()
            return
        self.body.command(v)
        self._count("twists")

    def _post(self, pose: Pose, after: int | None) -> bool:
        """Hand the core this pose in Ξ (False: it could not be carried there, counted)."""
        try:
            p, heading = self.frame.to_xi(pose)
        except MapNotReady:
            self._count("poses_before_map")
            return False
        if not (np.all(np.isfinite(p)) and math.isfinite(heading)):
            self._count("unmapped_poses")
            return False
        self.post(PoseMeasured((float(p[0]), float(p[1])), float(heading), after))
        self._count("posted")
        return True

    def _count(self, what: str) -> None:
        self.counters[what] += 1

    # -- end ---------------------------------------------------------------------------------
    def statistics(self) -> dict:
        with self._lock:
            out = dict(self.counters)
        return dict(out, pose_key=self.link.pose_key, cmd_key=self.link.cmd_key, frame=self.frame.name,
                    time_scale=self.time_scale, last_twist=list(self.body.last_command), link=self.link.statistics())

    def close(self) -> None:
        """Stop the thread, stop the robot (a zero Twist), withdraw the node's tokens, close the session."""
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(2.0)
        try:
            self.body.stop()
        finally:
            self.link.close()
            if self.session is not None:
                self.session.close()


def message_type(name: str, choices) -> str:
    """A ROS message type by its full name or its last part ("Odometry")."""
    full = [c for c in choices if c == name or c.rsplit("/", 1)[-1] == name]
    if not full:
        raise ValueError(f"message type {name!r}: use one of {', '.join(choices)}")
    return full[0]


def registration_of(text: str | None) -> Registration:
    """A Registration from "X,Y,Z,YAW,SCALE" (offset in mesh units, yaw in rad) or a JSON file
    {"offset": [x, y, z], "yaw": …, "scale": …}; the identity for None or ""."""
    if not text:
        return Registration()
    parts = text.split(",")
    if len(parts) == 5:
        try:
            x, y, z, yaw, scale = (float(p) for p in parts)
        except ValueError:
            pass
        else:
            return Registration((x, y, z), yaw, scale)
    path = Path(text)
    if not path.is_file():
        raise ValueError(f"registration {text!r}: give X,Y,Z,YAW,SCALE or a JSON file {{offset, yaw, scale}}")
    d = json.loads(path.read_text())
    return Registration(tuple(float(c) for c in d.get("offset", (0.0, 0.0, 0.0))), float(d.get("yaw", 0.0)),
                        float(d.get("scale", 1.0)))


def _flag(value) -> bool:
    return str(value).lower() in ("1", "true", "yes")


def ros2_body_from_options(options: dict[str, str], post: Callable[[Any], None], cmap_of: Callable[[], Any],
                           body_spec=None) -> Ros2AgentBody:
    """The robot of `poricov agent --ros2 NAMESPACE …` (the options of run_agent: ros2, ros2_domain,
    ros2_distro, ros2_bridge, ros2_pose_topic, ros2_pose_type, ros2_cmd_topic, ros2_cmd_type,
    ros2_mode, ros2_connect (comma-separated), ros2_frame, ros2_registration, ros2_v_max,
    ros2_omega_max (default: the scenario's body limits, body_spec), ros2_time_scale): its Zenoh
    session opened, its link declared."""
    import zenoh

    o = options
    profile = Profile(namespace=o["ros2"], domain=int(o.get("ros2_domain", 0)), distro=o.get("ros2_distro", "jazzy"),
                      bridge=_flag(o.get("ros2_bridge", "0")), pose_topic=o.get("ros2_pose_topic", "pose"),
                      pose_type=message_type(o.get("ros2_pose_type", "PoseStamped"), POSE_TYPES),
                      cmd_topic=o.get("ros2_cmd_topic", "cmd_vel"),
                      cmd_type=message_type(o.get("ros2_cmd_type", "Twist"), COMMAND_TYPES))
    frame_name = o.get("ros2_frame", "map")
    if frame_name not in FRAMES:
        raise ValueError(f"ros2_frame {frame_name!r}: use one of {', '.join(FRAMES)}")
    registration = registration_of(o.get("ros2_registration"))
    frame = XiFrame() if frame_name == "xi" else MapFrame(registration, cmap_of)
    v_max = float(o.get("ros2_v_max", getattr(body_spec, "v_max", 0.2)))
    omega_max = float(o.get("ros2_omega_max", getattr(body_spec, "omega_max", 1.0)))
    connect = [e for e in o.get("ros2_connect", "").split(",") if e]
    session = zenoh.open(session_config(o.get("ros2_mode", "client"), connect))
    try:
        link = RobotLink(session, profile)
        body = Ros2Body(link, registration if frame_name == "map" else Registration(), v_max=v_max,
                        omega_max=omega_max)
        return Ros2AgentBody(link, body, frame, post, time_scale=float(o.get("ros2_time_scale", 1.0)),
                             session=session)
    except BaseException:
        session.close()
        raise
