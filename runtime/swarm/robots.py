"""Stand-in ROS 2 robots under a loopback swarm (`poricov run --ros2-robots`): robot i is
`python -m poricov.runtime.ros2.standin_robot --namespace robot<i>` — a unicycle in Ξ at agent i's
start position, domain 0, Jazzy type hashes — a Zenoh client of agent i's own loopback endpoint,
so a plain Zenoh peer that connects to the swarm's ports sees every pose and command; agent i
drives it as its body (`--ros2 robot<i>`, poricov.runtime.ros2.agent_body). Each robot runs in its
own process group and is stopped (SIGTERM, then SIGKILL) and reaped by stop(), whatever ended the
run; its counters (the JSON line it prints when stopped) go into the run's report.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

from poricov.runtime.node.session import loopback_endpoint

ROBOT_CONNECT = dict(timeout_ms=-1, exit_on_failure=False,
                     retry=dict(period_init_ms=50, period_max_ms=1000, period_increase_factor=2))
"""A robot starts with its agent: it dials the agent's endpoint until the agent listens."""


@dataclass
class RobotProcess:
    agent_id: int
    popen: subprocess.Popen
    out: Path
    stats: dict | None = None
    exit_code: int | None = None


@dataclass
class StandinRobots:
    """One stand-in robot per agent of a loopback swarm on base_port (agent i on base_port + i).

    starts: agent id → (x, y) start in Ξ; v_max, omega_max: the unicycle's limits (Ξ units, rad per
    time unit); noise: σ of the published position, seed: its seed (robot i: seed · 1000 + i);
    time_scale: model time units per wall second; rate: poses per second; map_path: the run's
    map.npz (the robots stay inside Ξ)."""

    out: Path
    base_port: int
    starts: dict[int, tuple[float, float]]
    v_max: float = 0.2
    omega_max: float = 1.0
    noise: float = 0.0
    seed: int = 0
    time_scale: float = 10.0
    rate: float = 100.0
    map_path: str | None = None
    cmd_timeout: float = 0.5
    python: str = sys.executable
    stop_timeout: float = 5.0
    procs: dict[int, RobotProcess] = field(default_factory=dict)

    def namespace(self, agent_id: int) -> str:
        return f"robot{int(agent_id)}"

    def endpoint(self, agent_id: int) -> str:
        return loopback_endpoint(self.base_port + int(agent_id))

    def agent_options(self, agent_id: int) -> dict[str, str]:
        """What agent `agent_id` is started with to drive its robot."""
        return {"ros2": self.namespace(agent_id), "ros2_connect": self.endpoint(agent_id), "ros2_mode": "client",
                "ros2_frame": "xi", "ros2_time_scale": repr(self.time_scale), "ros2_v_max": repr(self.v_max),
                "ros2_omega_max": repr(self.omega_max)}

    def _config(self, agent_id: int) -> Path:
        path = Path(self.out) / "zenoh" / f"robot-{agent_id}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        doc = {"mode": "client", "connect": dict(ROBOT_CONNECT, endpoints=[self.endpoint(agent_id)]),
               "scouting": {"multicast": {"enabled": False}},
               "transport": {"link": {"tx": {"lease": 3000, "keep_alive": 4}}}}
        path.write_text(json.dumps(doc, indent=2) + "\n")
        return path

    def command(self, agent_id: int) -> list[str]:
        x, y = self.starts[agent_id]
        cmd = [self.python, "-m", "poricov.runtime.ros2.standin_robot", "--namespace", self.namespace(agent_id),
               "--mode", "client", "--connect", self.endpoint(agent_id), "--zenoh-config", str(self._config(agent_id)),
               "--start", repr(float(x)), repr(float(y)), "--heading", "0", "--v-max", repr(self.v_max),
               "--omega-max", repr(self.omega_max), "--rate", repr(self.rate), "--time-scale", repr(self.time_scale),
               "--cmd-timeout", repr(self.cmd_timeout), "--noise", repr(self.noise),
               "--seed", str(int(self.seed) * 1000 + int(agent_id))]
        if self.map_path:
            cmd += ["--map", str(self.map_path)]
        return cmd

    def start(self, ids: Sequence[int] | None = None) -> "StandinRobots":
        for i in (sorted(self.starts) if ids is None else ids):
            out = Path(self.out) / "robots" / str(i)
            out.mkdir(parents=True, exist_ok=True)
            env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
            with open(out / "stdout.log", "wb") as so, open(out / "stderr.log", "ab") as se:
                popen = subprocess.Popen(self.command(i), stdin=subprocess.DEVNULL, stdout=so, stderr=se, env=env,
                                         start_new_session=True)
            self.procs[i] = RobotProcess(i, popen, out)
        return self

    def stop(self) -> dict[int, dict]:
        """SIGTERM every robot's group, SIGKILL what is left after stop_timeout, reap all; their
        counters (None for one that printed none)."""
        live = [p for p in self.procs.values() if p.popen.poll() is None]
        for p in live:
            try:
                os.killpg(p.popen.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in self.procs.values():
            try:
                p.popen.wait(timeout=self.stop_timeout)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.popen.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.popen.wait()
            p.exit_code = p.popen.returncode
            try:
                os.killpg(p.popen.pid, signal.SIGKILL)  # a group may outlive its leader
            except (ProcessLookupError, PermissionError):
                pass
            p.stats = _last_json(p.out / "stdout.log")
        return {i: p.stats for i, p in sorted(self.procs.items())}

    def report(self) -> dict:
        """The report's `ros2_robots` section."""
        return dict(
            robots=len(self.procs), distro="jazzy", domain=0, time_scale=self.time_scale, rate=self.rate,
            v_max=self.v_max, omega_max=self.omega_max, noise=self.noise,
            per_robot={str(i): dict(namespace=self.namespace(i), start_xi=list(self.starts[i]), exit_code=p.exit_code,
                                    **(p.stats or {}))
                       for i, p in sorted(self.procs.items())})

    def __enter__(self) -> "StandinRobots":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def _last_json(path: Path) -> dict | None:
    try:
        lines = path.read_text().strip().splitlines()
        return json.loads(lines[-1]) if lines else None
    except (OSError, ValueError):
        return None
