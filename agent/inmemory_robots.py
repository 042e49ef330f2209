"""The in-memory swarm with robots under the agents (external bodies: config.external_body): a
robot executes each DriveBody on the fake clock and reports its pose back as PoseMeasured, the
way the runtime's robot link does over ROS 2 (poricov.runtime.ros2.agent_body) — for tests.

Each robot is a poricov.agent.bodies model stepped by the commanded velocity for the command's
duration; its pose is delivered `time_per_unit` × duration later (plus a latency), measured as
poricov.agent.bodies.measure_body measures (noise from (seed, agent, round)), so a swarm of
external bodies equals `poricov simulate --body MODEL` round for round.
"""
from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from poricov.agent.bodies import BodyModel, BodyState, noise_rng
from poricov.agent.events import DriveBody, PoseMeasured
from poricov.agent.inmemory import InMemorySwarm
from poricov.agent.machine import AgentMachine


@dataclass
class SimulatedRobot:
    """model, state (where the robot really is), noise seed; commands: the DriveBody actions it
    carried out; poses: the PoseMeasured it delivered, in order."""

    model: BodyModel
    state: BodyState
    seed: int = 0
    commands: list[DriveBody] = field(default_factory=list)
    poses: list[PoseMeasured] = field(default_factory=list)

    def pose(self, agent: int, after_round: int | None) -> PoseMeasured:
        t = 0 if after_round is None else after_round + 1
        p = self.model.measured(self.state, noise_rng(self.seed, agent, t))
        ev = PoseMeasured((float(p[0]), float(p[1])), float(self.state.heading), after_round)
        self.poses.append(ev)
        return ev


class RobotSwarm(InMemorySwarm):
    """InMemorySwarm whose machines drive SimulatedRobots (robots by agent id)."""

    def __init__(self, machines: dict[int, AgentMachine], robots: dict[int, SimulatedRobot], seed: int = 0,
                 latency: Callable[[random.Random], float] | None = None, time_per_unit: float = 0.01, **kw):
        super().__init__(machines, seed=seed, latency=latency, **kw)
        self.robots = dict(robots)
        self.time_per_unit = float(time_per_unit)

    def start(self):
        super().start()
        for i, robot in self.robots.items():
            self.deliver_pose(i, robot.pose(i, None))

    def deliver_pose(self, agent: int, event, delay: float = 0.0):
        """Hand agent `agent` a pose event (any object: the tests' hostile ones too)."""
        self._push(self.now + delay + self.latency(self.rng), agent, event)

    def _execute(self, src: int, actions):
        rest = []
        for a in actions:
            if isinstance(a, DriveBody):
                super()._execute(src, rest)
                rest = []
                if src not in self.crashed:
                    self._drive(src, a)
            else:
                rest.append(a)
        super()._execute(src, rest)

    def _drive(self, agent: int, a: DriveBody):
        robot = self.robots[agent]
        robot.commands.append(a)
        robot.state = robot.model.step(robot.state, np.asarray(a.velocity, dtype=np.float64), a.duration)
        self.deliver_pose(agent, robot.pose(agent, a.round), delay=a.duration * self.time_per_unit)
