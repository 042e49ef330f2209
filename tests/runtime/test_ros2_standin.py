"""A stand-in ROS 2 robot process and a Zenoh session in the test, over loopback: the test's
RobotLink (a client, as an agent is of a robot's rmw_zenohd) gets the robot's pose and drives it
with Twists; the raw samples carry rmw_zenoh's key, attachment and CDR; the liveliness tokens
make both nodes' topics visible; a Twist without the attachment is dropped, as rmw_zenoh does."""
from __future__ import annotations

import json
import math
import socket
import struct
import subprocess
import sys
import threading

import numpy as np
import pytest

from poricov.runtime.ros2.node import Profile, session_config
from poricov.runtime.ros2.robot_link import RobotLink, Ros2Body
from tests.runtime.test_zenoh_helpers import time_limit, wait_for

TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
POSE_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _standin(procs, port: int, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "poricov.runtime.ros2.standin_robot", "--namespace", "robot1",
           "--listen", f"tcp/127.0.0.1:{port}", "--start", "0.1", "-0.2", "--heading", "0",
           "--rate", "50", "--time-scale", "1", "--cmd-timeout", "0.3", *extra]
    return procs.popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def _stop(p: subprocess.Popen) -> dict:
    p.terminate()
    out, _ = p.communicate(timeout=10)
    return json.loads(out.decode().strip().splitlines()[-1])


@pytest.mark.parametrize("pose_type", ["PoseStamped", "Odometry"])
def test_a_standin_robot_is_driven_over_rmw_zenoh(procs, pose_type):
    import zenoh

    port = _free_port()
    robot = _standin(procs, port, "--pose-type", pose_type)
    msgtype = "geometry_msgs/msg/PoseStamped" if pose_type == "PoseStamped" else "nav_msgs/msg/Odometry"
    with time_limit(60), zenoh.open(session_config("client", connect=[f"tcp/127.0.0.1:{port}"])) as session:
        raw = []
        lock = threading.Lock()

        def keep(sample):
            with lock:
                raw.append((str(sample.key_expr), sample.payload.to_bytes(),
                            None if sample.attachment is None else sample.attachment.to_bytes()))

        # the key written out by hand, as rmw_zenoh's design.md gives it
        pose_key = ("0/robot1/pose/geometry_msgs::msg::dds_::PoseStamped_/" + POSE_HASH if pose_type == "PoseStamped"
                    else "0/robot1/pose/nav_msgs::msg::dds_::Odometry_/RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0")
        sniffer = session.declare_subscriber(pose_key, keep)
        link = RobotLink(session, Profile("robot1", pose_type=msgtype))
        assert link.pose_key == pose_key
        assert link.cmd_key == "0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/" + TWIST_HASH
        first = link.wait_pose(20)
        assert first is not None and first.frame_id == "xi"
        assert first.position.tolist() == [0.1, -0.2, 0.0] and first.yaw == 0.0   # at rest where it started

        # the samples on the wire: rmw_zenoh attachment (33 bytes, increasing sequence), CDR payload
        wait_for(lambda: len(raw) >= 3, 10, "three raw pose samples")
        with lock:
            samples = list(raw)
        seqs = []
        for key, payload, att in samples[:3]:
            assert key == pose_key and payload[:4] == b"\x00\x01\x00\x00"
            assert att is not None and len(att) == 33 and att[16] == 16
            seq, ts = struct.unpack_from("<qq", att)
            seqs.append(seq)
            assert ts > 1_600_000_000 * 10**9                                       # ns since the epoch
        assert seqs == sorted(seqs) and len(set(seqs)) == 3

        # the graph: both nodes and their topics are announced with rmw_zenoh's tokens
        tokens = [str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=5) if r.ok]
        assert any(t.endswith("/NN/%/%robot1/standin_robot") for t in tokens), tokens
        assert any("/MP/%/%robot1/standin_robot/%robot1%pose/" in t for t in tokens), tokens
        assert any("/MS/%/%robot1/standin_robot/%robot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/" + TWIST_HASH in t
                   for t in tokens), tokens
        assert any(t.endswith("/NN/%/%robot1/poricov_agent") for t in tokens), tokens

        # a Twist without the attachment is dropped, like rmw_zenoh's subscriber does
        bare = struct.pack("<6d", 0.2, 0, 0, 0, 0, 0)
        for _ in range(20):
            session.put(link.cmd_key, b"\x00\x01\x00\x00" + bare)
        n = link.statistics()["poses"]
        assert np.allclose(link.wait_pose(5, after=n + 10).position, [0.1, -0.2, 0.0])

        # drive forward along the heading (+x in Ξ), then turn left
        body = Ros2Body(link, v_max=0.2, omega_max=1.0)
        moved = _drive(link, body, np.array([0.1, 0.0, 0.0]), lambda p: p.position[0] > 0.13)
        assert abs(moved.position[1] + 0.2) < 1e-9 and abs(moved.yaw) < 1e-9      # straight: y and yaw kept
        turned = _drive(link, body, np.array([0.0, 0.1, 0.0]), lambda p: p.yaw > 0.2)
        assert 0.2 < turned.yaw < math.pi / 2 + 1e-6
        body.stop()
        link.close()
        sniffer.undeclare()
    stats = _stop(robot)
    assert stats["commands"] >= 2 and stats["link_no_attachment"] == 20 and stats["link_received"] == stats["commands"]


def _drive(link, body, u, done, limit: int = 400):
    """Command u every pose until done(pose) (at most `limit` poses)."""
    for _ in range(limit):
        body.command(u)
        pose = link.wait_pose(5, after=link.statistics()["poses"])
        assert pose is not None
        if done(pose):
            return pose
    pytest.fail(f"the robot never reached the condition under command {u.tolist()}")


def test_bridge_profile_has_plain_keys_and_no_attachment(procs):
    import zenoh

    port = _free_port()
    robot = _standin(procs, port, "--bridge")
    with time_limit(60), zenoh.open(session_config("client", connect=[f"tcp/127.0.0.1:{port}"])) as session:
        got = []
        sub = session.declare_subscriber("robot1/pose", lambda s: got.append(s.attachment))
        link = RobotLink(session, Profile("robot1", bridge=True))
        assert (link.pose_key, link.cmd_key) == ("robot1/pose", "robot1/cmd_vel")
        assert link.wait_pose(20) is not None
        wait_for(lambda: len(got) >= 2, 10, "raw bridge samples")
        assert all(a is None for a in got[:2])
        body = Ros2Body(link)
        _drive(link, body, np.array([0.1, 0.0, 0.0]), lambda p: p.position[0] > 0.12)
        body.stop()
        sub.undeclare()
        link.close()
    stats = _stop(robot)
    assert stats["commands"] >= 1 and stats["link_no_attachment"] == 0
