"""`poricov run --ros2-robots` with real processes over real Zenoh: 3 agent processes, each the
brain of a stand-in ROS 2 robot process (robot<i>, rmw_zenoh, Jazzy). A plain Zenoh peer in the test
that dials the swarm's loopback ports sees every command and pose as rmw_zenoh puts them — the keys
written out by hand from rmw_zenoh's design.md, the 33-byte attachment, CDR — and the agents'
nodes in the ROS graph; every round's p̂ an agent planned from is a pose its robot published; the
swarm converges; garbage on a pose key is counted and dropped; no process outlives the run."""
from __future__ import annotations

import json
import math
import os
import signal
import socket
import struct
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from poricov.runtime.ros2.messages import decode_pose, decode_twist, encode_pose, quaternion_of_yaw
from poricov.runtime.swarm.report import metric_rows_from_run, trace_from_metrics
from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit, wait_for

TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
POSE_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
N, ROUNDS = 3, 40
SWARM = "ros2agents"
SETS = [f"agents={N}", f"iterations={ROUNDS}", "surface.generator.vertices=1000", "surface.generator.holes=2",
        "gains.K_star=2", "gains.T_eps=5", "faults=[]", "body.noise_sigma=0.002"]
FORGED_GID = b"\x07" * 16


def _free_block(n: int) -> int:
    for base in range(23000, 60000, 50):
        socks = []
        try:
            for p in range(base, base + n + 1):
                s = socket.socket()
                s.bind(("127.0.0.1", p))
                socks.append(s)
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError("no free port block")


def robot_processes(base: int) -> list[int]:
    """Pids of live stand-in robots dialling this swarm's ports (a /proc scan)."""
    ends = {f"tcp/127.0.0.1:{base + i}".encode() for i in range(1, N + 1)}
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        if state != "Z" and b"poricov.runtime.ros2.standin_robot" in argv and ends & set(argv):
            pids.append(int(d.name))
    return pids


class Sniffer:
    """A plain Zenoh peer on the swarm's ports: every sample of ROS domain 0 (key, payload,
    attachment), and the ROS graph's liveliness tokens when asked."""

    def __init__(self, base: int):
        import zenoh

        from poricov.runtime.node.session import LOOPBACK_CONFIG, load_config

        conf = load_config(LOOPBACK_CONFIG, mode="peer", listen=[],
                           connect=[f"tcp/127.0.0.1:{base + i}" for i in range(1, N + 1)], multicast=False)
        self.session = zenoh.open(conf)
        self.samples: list[tuple[str, bytes, bytes | None]] = []
        self.lock = threading.Lock()
        self.sub = self.session.declare_subscriber("0/**", self._keep)

    def _keep(self, sample):
        with self.lock:
            self.samples.append((str(sample.key_expr), sample.payload.to_bytes(),
                                 None if sample.attachment is None else sample.attachment.to_bytes()))

    def keys(self) -> set[str]:
        with self.lock:
            return {k for k, _, _ in self.samples}

    def tokens(self) -> list[str]:
        return [str(r.ok.key_expr) for r in self.session.liveliness().get("@ros2_lv/0/**", timeout=3) if r.ok]

    def close(self):
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def base():
    b = _free_block(N)
    yield b
    left = swarm_processes(SWARM) + robot_processes(b)
    for pid in left:  # a failed run must not leave its children behind
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    assert left == []


def test_agents_drive_standin_ros2_robots_over_rmw_zenoh(tmp_path, base, procs):
    args = [sys.executable, "-c", "import sys; from poricov.runtime.cli import main; sys.exit(main(sys.argv[1:]))",
            "run", "--ros2-robots", "--swarm", SWARM, "--base-port", str(base), "--resolution", "coarse",
            "--out", str(tmp_path), "--timeout", "240", "--json"]
    for s in SETS:
        args += ["--set", s]
    pose = {i: f"0/robot{i}/pose/geometry_msgs::msg::dds_::PoseStamped_/{POSE_HASH}" for i in range(1, N + 1)}
    cmd = {i: f"0/robot{i}/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}" for i in range(1, N + 1)}
    sniffer = Sniffer(base)
    run = procs.popen(args, stdout=subprocess.DEVNULL, stderr=open(tmp_path.parent / "run-stderr.log", "wb"))
    try:
        with time_limit(420):
            wait_for(lambda: set(cmd.values()) <= sniffer.keys() or run.poll() is not None, 300,
                     "every agent's first Twist on the wire")
            assert run.poll() is None, "poricov run ended before every agent commanded its robot"
            tokens = sniffer.tokens()  # while the swarm runs: every agent's node and both topics in the graph
            for i in range(1, N + 1):
                assert any(k.endswith(f"/NN/%/%robot{i}/poricov_agent") for k in tokens), (i, tokens)
                assert any(f"/MP/%/%robot{i}/poricov_agent/%robot{i}%cmd_vel/geometry_msgs::msg::dds_::Twist_/"
                           f"{TWIST_HASH}/" in k for k in tokens), i
                assert any(f"/MS/%/%robot{i}/poricov_agent/%robot{i}%pose/geometry_msgs::msg::dds_::PoseStamped_/"
                           f"{POSE_HASH}/" in k for k in tokens), i
            # hostile samples on robot 1's pose key: not CDR, a NaN pose, and one without the attachment
            att = struct.pack("<qqB16s", 1, 1, 16, FORGED_GID)
            nan_pose = encode_pose((math.nan, 0.0, 0.0), quaternion_of_yaw(0.0), 0, "xi")
            sniffer.session.put(pose[1], b"\x00\x01\x00\x00garbage", attachment=att)
            sniffer.session.put(pose[1], nan_pose, attachment=att)
            sniffer.session.put(pose[1], nan_pose)
            assert run.wait(360) == 0
    finally:
        if run.poll() is None:  # SIGTERM: the run stops its agents and robots itself
            run.terminate()
            run.wait(60)
        sniffer.close()
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["verdict"]["ok"], report["verdict"]
    assert report["phases"][0]["imbalance"] <= 1.005 and report["rounds_complete"] == ROUNDS
    b = report["bodies"]
    assert b["model"] == "unicycle" and b["steps_off_S"] == 0 and b["min_agent_distance"] >= b["two_r_a"]

    # the wire: rmw_zenoh keys, the 33-byte attachment (sequence numbers rising per publisher), CDR
    with sniffer.lock:
        samples = list(sniffer.samples)
    by_key: dict[str, list] = {}
    bare = []
    for key, payload, a in samples:  # the test's own hostile samples (it hears itself) aside
        if a is None:
            bare.append(key)
        elif a[17:] != FORGED_GID:
            by_key.setdefault(key, []).append((payload, a))
    assert bare == [pose[1]]  # every robot's and agent's sample carried the attachment
    for i in range(1, N + 1):
        twists, poses = by_key[cmd[i]], by_key[pose[i]]
        assert len(twists) >= ROUNDS and len(poses) > ROUNDS
        for payload, a in twists + poses:
            assert payload[:4] == b"\x00\x01\x00\x00" and a is not None and len(a) == 33 and a[16] == 16
        seqs = [struct.unpack_from("<q", a)[0] for _, a in twists]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        lin, ang = zip(*(decode_twist(p) for p, _ in twists))
        assert max(abs(v[0]) for v in lin) <= 0.2 + 1e-12 and max(abs(w[2]) for w in ang) <= 1.0 + 1e-12
        assert any(v[0] != 0 for v in lin) and all(v[1] == v[2] == 0 for v in lin)

    # every round's p̂ was a pose the robot published, taken after the previous round's command
    rows = metric_rows_from_run(tmp_path)
    trace, _, _ = trace_from_metrics(rows)
    published = {i: {tuple(decode_pose(p).position[:2].tolist()) for p, _ in by_key[pose[i]]} for i in range(1, N + 1)}
    ext = {(r["agent"], r["round"]): r["values"] for r in rows if "ext" in r["values"]}
    lag = []
    for t, ids in enumerate(trace.ids):
        for k, a in enumerate(ids):
            p = tuple(float(c) for c in trace.positions[t][k])
            if t == 0 and p not in published[a]:
                # round 0 may use a pose of the still robot from before the sniffer's link to it
                # was up (on a loaded host the link can come up rounds later): it is then one
                # motion step (v ≤ 0.2) and the noise (σ = 0.002) from round 1's pose, which the
                # sniffer heard — agents stand ≥ 0.2 apart
                p1 = tuple(float(c) for c in trace.positions[1][list(trace.ids[1]).index(a)])
                assert p1 in published[a] and math.dist(p, p1) <= 0.2 + 0.01, (t, a)
                continue
            assert p in published[a], (t, a)
            if t > 0:
                lag.append(math.dist(p, (ext[(a, t - 1)]["tx"], ext[(a, t - 1)]["ty"])))
    # a unicycle does not land on its target (by more than the noise, σ = 0.002): the agents planned
    # from where their robots got to, not from where they meant them to be
    assert max(lag) > 0.01

    agents = {i: json.loads((tmp_path / "agents" / str(i) / "agent.json").read_text()) for i in range(1, N + 1)}
    for i, s in agents.items():
        robot = s["robot"]
        assert robot["cmd_key"] == cmd[i] and robot["pose_key"] == pose[i] and robot["frame"] == "xi"
        assert robot["posted"] >= ROUNDS + 1 and robot["stops"] == ROUNDS and robot["errors"] == 0
        assert s["core"]["body"]["model"] == "external" and s["exit_code"] == 0
    link1 = agents[1]["robot"]["link"]
    assert link1["bad_poses"] == 2 and link1["no_attachment"] == 1  # counted and dropped, never raised
    per = report["ros2_robots"]["per_robot"]
    assert set(per) == {str(i) for i in range(1, N + 1)}
    for i, r in per.items():
        assert r["exit_code"] == 0 and r["commands"] >= ROUNDS and r["link_no_attachment"] == 0
        assert np.allclose(r["start_xi"], trace.positions[0][trace.ids[0].index(int(i))], atol=0.05)


def test_sigterm_stops_the_swarm_and_its_robots(tmp_path, base, procs):
    args = [sys.executable, "-c", "import sys; from poricov.runtime.cli import main; sys.exit(main(sys.argv[1:]))",
            "run", "--ros2-robots", "--swarm", SWARM, "--base-port", str(base), "--resolution", "coarse",
            "--out", str(tmp_path), "--timeout", "240"]
    for s in SETS:
        args += ["--set", s]
    args += ["--set", "iterations=2000"]  # still covering when the signal comes
    cmd1 = f"0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}"
    sniffer = Sniffer(base)
    run = procs.popen(args, stdout=subprocess.DEVNULL, stderr=open(tmp_path.parent / "run-stderr.log", "wb"))
    try:
        with time_limit(300):
            wait_for(lambda: cmd1 in sniffer.keys() or run.poll() is not None, 240, "robot 1 driven")
            assert run.poll() is None
            assert len(robot_processes(base)) == N and len(swarm_processes(SWARM)) >= N
            run.send_signal(signal.SIGTERM)
            run.wait(90)
    finally:
        if run.poll() is None:
            run.kill()
        sniffer.close()
    # every robot was stopped by the run itself (its counters printed), none outlives it (fixture)
    report = json.loads((tmp_path / "report.json").read_text())
    per = report["ros2_robots"]["per_robot"]
    assert {i: r["exit_code"] for i, r in per.items()} == {str(i): 0 for i in range(1, N + 1)}
    assert per["1"]["commands"] >= 1
