"""The driver side of an external body over ROS 2 (poricov.runtime.ros2.agent_body), no network:
a fake link hands it poses, a fake body takes its Twists. A DriveBody is held, then the robot is
stopped and a pose taken after the stop goes to the core as PoseMeasured(after_round); before any
command the latest pose goes idle; poses that cannot be carried into Ξ are counted, never posted;
the map frame carries a registered pose on S to its point of Ξ and a Ξ velocity onto S."""
from __future__ import annotations

import math
import threading

import numpy as np
import pytest

from poricov.agent.events import DriveBody, PoseMeasured
from poricov.runtime.ros2.agent_body import MapFrame, Ros2AgentBody, XiFrame, message_type, registration_of
from poricov.runtime.ros2.frames import Registration
from poricov.runtime.ros2.messages import POSE_TYPES, Pose, quaternion_of_axes, quaternion_of_yaw
from tests.runtime.test_zenoh_helpers import time_limit, wait_for


class FakeLink:
    pose_key, cmd_key = "0/r/pose/T/H", "0/r/cmd_vel/T/H"

    def __init__(self):
        self._cond = threading.Condition()
        self._pose, self._n, self._at = None, 0, -math.inf

    def give(self, x, y, yaw=0.0):
        import time

        with self._cond:
            self._pose = Pose(np.array([x, y, 0.0]), quaternion_of_yaw(yaw), 0, "xi")
            self._n += 1
            self._at = time.monotonic()
            self._cond.notify_all()

    def pose(self):
        with self._cond:
            return self._pose

    def wait_newer(self, after, timeout):
        with self._cond:
            if self._n <= after:
                self._cond.wait(timeout)
            return self._pose, self._n, self._at

    def statistics(self):
        return {"poses": self._n}

    def close(self):
        pass


class FakeBody:
    def __init__(self):
        self.commands, self.stops = [], 0
        self.last_command = (0.0, 0.0)

    def command(self, v):
        self.commands.append(np.asarray(v, dtype=float))

    def stop(self):
        self.stops += 1


@pytest.fixture
def rig():
    link, body, posted = FakeLink(), FakeBody(), []
    agent_body = Ros2AgentBody(link, body, XiFrame(), posted.append, time_scale=1e6, idle_period=3600.0,
                               poll_s=0.005).start()
    yield link, body, posted, agent_body
    agent_body.close()


def test_a_command_is_held_then_the_robot_stops_and_a_later_pose_is_posted(rig):
    link, body, posted, ab = rig
    with time_limit(30):
        assert posted == []  # no pose, nothing to tell
        link.give(0.1, 0.2)
        wait_for(lambda: posted, 5, "the first pose, idle")
        assert posted == [PoseMeasured((0.1, 0.2), 0.0, None)]
        ab.drive(DriveBody(0, (0.05, 0.0), 1.0, (0.15, 0.2)))
        assert np.allclose(body.commands[0], [0.05, 0.0, 0.0])  # steered at once from the latest pose
        wait_for(lambda: body.stops == 1, 5, "the stop after the hold")
        link.give(0.12, 0.2)
        assert len(posted) == 1  # one pose after the stop is not enough (it may predate it)
        link.give(0.13, 0.2)
        wait_for(lambda: len(posted) == 2, 5, "the pose after the stop")
        assert posted[1] == PoseMeasured((0.13, 0.2), 0.0, 0)
        s = ab.statistics()
        assert s["commands"] == 1 and s["stops"] == 1 and s["posted"] == 2 and s["errors"] == 0


def test_commands_and_poses_that_are_no_such_thing_are_counted(rig):
    link, body, posted, ab = rig
    with time_limit(30):
        ab.drive(DriveBody(0, (math.nan, 0.0), 1.0, (0.0, 0.0)))
        ab.drive(DriveBody(0, ("a", 0.0), 1.0, (0.0, 0.0)))
        ab.drive(DriveBody(0, (0.1, 0.0), -1.0, (0.0, 0.0)))
        assert ab.statistics()["bad_commands"] == 3 and body.commands == []
        link.give(math.inf, 0.2)  # a link passes only finite poses; the frame is checked again anyway
        wait_for(lambda: ab.statistics()["unmapped_poses"] >= 1, 5, "the unmappable pose counted")
        assert posted == []
        link.give(0.3, 0.1)
        wait_for(lambda: posted, 5, "a good pose")
        assert posted == [PoseMeasured((0.3, 0.1), 0.0, None)]


def test_map_frame_carries_a_registered_pose_to_xi_and_a_velocity_onto_s():
    from poricov.agent.scenario import scenario_from_dict
    from poricov.agent.world import COARSE
    from poricov.mapper.inverse import InverseMap
    from poricov.runtime.setup.prepare import prepare

    sc = scenario_from_dict(dict(agents=3, surface=dict(generator=dict(holes=2, vertices=1000, seed=0)), faults=[]))
    cmap, _ = prepare(sc, resolution=COARSE)
    inv = InverseMap(cmap.mesh, cmap.W)
    reg = Registration((0.5, -1.0, 0.2), 0.7, 2.0)
    frame = MapFrame(reg, lambda: cmap)
    p = np.array([0.31, -0.22])
    x = inv.to_surface(p[None])[0]
    J = inv.jacobian(p[None])[0]
    fwd_mesh = J @ np.array([math.cos(0.4), math.sin(0.4)])
    up_mesh = np.cross(J[:, 0], J[:, 1])
    # the robot's map-frame pose of that point of S, heading 0.4 in Ξ
    R = reg.rotation
    pos_map = R.T @ (x - np.asarray(reg.offset)) / reg.scale
    q = quaternion_of_axes(R.T @ fwd_mesh, R.T @ up_mesh)
    pose = Pose(pos_map, q, 0, "map")
    xi, heading = frame.to_xi(pose)
    assert np.allclose(xi, p, atol=1e-9) and abs(heading - 0.4) < 1e-6
    u = np.array([0.02, -0.01])
    assert np.allclose(frame.velocity(pose, u), J @ u, atol=1e-12)
    with pytest.raises(Exception, match="not built"):
        MapFrame(reg, lambda: None).to_xi(pose)


def test_option_parsing():
    assert message_type("Odometry", POSE_TYPES) == "nav_msgs/msg/Odometry"
    with pytest.raises(ValueError, match="message type"):
        message_type("Pose", POSE_TYPES)
    assert registration_of(None) == Registration()
    assert registration_of("1,2,3,0.5,2") == Registration((1.0, 2.0, 3.0), 0.5, 2.0)
    with pytest.raises(ValueError, match="X,Y,Z,YAW,SCALE"):
        registration_of("1,2")


def test_poricov_agent_ros2_arguments_become_the_agents_options():
    from poricov.runtime.cli import build_parser
    from poricov.runtime.commands.ros2 import agent_ros2_options

    args = build_parser().parse_args(
        ["agent", "--scenario", "lab.toml", "--swarm", "lab", "--id", "2", "--ros2", "robot2",
         "--ros2-connect", "tcp/10.0.0.2:7447", "--ros2-connect", "tcp/10.0.0.3:7447", "--ros2-pose-topic", "odom",
         "--ros2-pose-type", "Odometry", "--ros2-distro", "humble", "--ros2-registration", "1,0,0,0.5,1",
         "--ros2-v-max", "0.22"])
    o = agent_ros2_options(args)
    assert o["ros2"] == "robot2" and o["ros2_connect"] == "tcp/10.0.0.2:7447,tcp/10.0.0.3:7447"
    assert (o["ros2_pose_topic"], o["ros2_pose_type"], o["ros2_distro"]) == ("odom", "Odometry", "humble")
    assert o["ros2_registration"] == "1,0,0,0.5,1" and float(o["ros2_v_max"]) == 0.22
    assert "ros2_omega_max" not in o and o["ros2_frame"] == "map" and o["ros2_bridge"] == "0"
    plain = build_parser().parse_args(["agent", "--scenario", "lab.toml", "--swarm", "lab", "--id", "2"])
    assert agent_ros2_options(plain) == {}
