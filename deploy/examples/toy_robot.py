"""A toy robot hosting a Poricov agent through poricov.runtime.node.embed — the shape of a real robot program.

    .venv/bin/python deploy/examples/toy_robot.py [--swarm toy] [--id 1] [--scenario FILE]
                     [--zenoh-config FILE] [--connect EP]... [--out DIR] [--seconds S]

With no arguments: a one-agent swarm "toy" (a 1-agent, 40-iteration scenario written next to
the run directory), loopback Zenoh, the coarse World — about 15 s. The robot moves on S
(poricov.runtime.node.body.SimulatedKinematicBody) with actuator lag (its velocity follows the command with
time constant `lag`), integrated by its own 100 Hz loop on the main thread, as a robot's control loop would be; the
agent runs on a background thread and commands it through RobotBody.command. Once the agent has
its map, the robot is placed on S at the agent's start point (an operator putting it down).
Prints the tracking error once a second and the agent's exit code at the end.
For a real swarm start one such program per robot with the same --scenario and --swarm and a
client config pointing at the host's router (deploy/README.md).
"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))  # run from a checkout

from poricov.runtime.node.embed import EmbeddedAgent  # noqa: E402

TOY_SCENARIO = "agents = 1\niterations = 40\nfaults = []\n"


class ToyRobot:
    """RobotBody: position() → p (3,), command(u) with u (3,) tangent to S. Thread-safe: the
    agent's driver thread commands, the robot's own loop integrates. The motion on S is
    poricov.runtime.node.body.SimulatedKinematicBody (it stays on S and stops at holes); on top of it the
    toy has actuator lag (velocity follows the command with time constant `lag`)."""

    def __init__(self, lag: float = 0.1):
        self.lag = float(lag)
        self._body = None  # not on the surface yet
        self._v = np.zeros(3)
        self._u = np.zeros(3)
        self._lock = threading.Lock()
        self.commands = 0

    # -- RobotBody -------------------------------------------------------------------------
    def position(self) -> np.ndarray:
        with self._lock:
            return np.zeros(3) if self._body is None else self._body.position()

    def command(self, velocity) -> None:
        u = np.asarray(velocity, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(u)):
            raise ValueError("velocity must be finite")
        with self._lock:
            self._u = u
            self.commands += 1

    # -- the robot's own side --------------------------------------------------------------
    @property
    def placed(self) -> bool:
        return self._body is not None

    def place(self, surface_map, p_xi) -> None:
        """Put the robot down on S at τ⁻¹(p_xi)."""
        from poricov.runtime.node.body import SimulatedKinematicBody

        with self._lock:
            self._body = SimulatedKinematicBody(surface_map, p_xi)
            self._v[:] = 0

    def step(self, dt: float) -> None:
        with self._lock:
            if self._body is None:
                return
            self._v += (self._u - self._v) * min(1.0, dt / self.lag)  # first-order actuator
            self._body.command(self._v)
            self._body.step(dt)


def drive(agent: EmbeddedAgent, robot: ToyRobot, seconds: float, rate: float = 100.0, quiet: bool = False) -> int:
    """The robot's control loop: integrate, place on S when the agent has a target, report."""
    agent.start()
    dt, t0, last_print = 1.0 / rate, time.monotonic(), 0.0
    while agent.running:
        now = time.monotonic() - t0
        if now > seconds:
            agent.stop()
            break
        st = agent.status()
        if not robot.placed and st.get("target_xi") is not None and agent.surface_map is not None:
            robot.place(agent.surface_map, st["target_xi"])
        robot.step(dt)
        if not quiet and now - last_print >= 1.0 and st:
            last_print = now
            err = st.get("error")
            print(f"t={now:5.1f}s phase={st.get('phase')} round={st.get('round')} "
                  f"error={'-' if err is None else f'{err:.4f}'}", flush=True)
        time.sleep(dt)
    code = agent.wait(30)
    return 1 if code is None else code


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--swarm", default="toy")
    p.add_argument("--id", type=int, default=1, dest="agent_id")
    p.add_argument("--scenario", help="scenario TOML (default: a 1-agent toy scenario)")
    p.add_argument("--zenoh-config", default=str(Path(__file__).resolve().parents[1] / "zenoh" / "loopback.json5"))
    p.add_argument("--listen", action="append")
    p.add_argument("--connect", action="append")
    p.add_argument("--out", default="runs/toy-robot")
    p.add_argument("--option", action="append", default=["resolution=coarse", "lockstep=0", "round_period=0.1"],
                   metavar="KEY=VALUE", help="core options (default: coarse World, async rounds every 0.1 s)")
    p.add_argument("--seconds", type=float, default=120.0, help="stop the agent after this long")
    p.add_argument("--lag", type=float, default=0.1, help="actuator time constant, s")
    a = p.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    scenario = a.scenario
    if scenario is None:
        scenario = out / "toy-scenario.toml"
        scenario.write_text(TOY_SCENARIO)
    listen = a.listen
    if listen is None and a.connect is None and a.zenoh_config.endswith("loopback.json5"):
        listen = ["tcp/127.0.0.1:18990"]  # alone on loopback: listen, dial nobody
        a.connect = []
    robot = ToyRobot(lag=a.lag)
    agent = EmbeddedAgent(robot, swarm=a.swarm, agent_id=a.agent_id, scenario=scenario, zenoh_config=a.zenoh_config,
                          out=out / f"agent-{a.agent_id}", listen=listen, connect=a.connect,
                          options=dict(o.split("=", 1) for o in a.option))
    code = drive(agent, robot, a.seconds)
    st = agent.status()
    print(f"agent exit code {code}; final phase {st.get('phase')}, round {st.get('round')}, "
          f"tracking error {st.get('error')}, commands {robot.commands}")
    return code


if __name__ == "__main__":
    sys.exit(main())
