"""The agent's own robot body in the cover rounds: the closed loop of poricov.agent.bodies, one
agent's share of coupled_round.

At the start of cover round t the agent measures its body (measure_body: a push of round t, the
seeded noise of (body.seed, agent, t), projected into Ξ) and that measurement becomes p̂_i^t — the
position it plans from and publishes to its peers. It plans with measured_agent_round on the
measured positions of the whole ring, and its body executes u = (target − measured)/dt for dt
(move_body, at the speed a block or slow-down leaves it). The body state lives here, in the
machine: a pure value stepped by rounds, no clock.

An exact body (ideal, noiseless, undisturbed: poricov.agent.bodies.is_exact) has no loop at all:
the rounds are poricov.agent.swarm.agent_round's, bit for bit.

An external body (config.external_body: a robot the runtime drives, e.g. over ROS 2) is not
simulated here. The runtime delivers the robot's poses as PoseMeasured events, already carried
into Ξ; cover round t starts only with a pose taken after round t−1's command was carried out
(body_ready — the round waits for it, and the pose that comes resumes it), projected into Ξ like a
model body's measurement; that is p̂_i^t. The round plans as measured_agent_round does and emits
DriveBody(u = (target − p̂)/dt for dt); the runtime drives the robot, stops it, and sends the next
pose. The round's Metrics carry tx, ty, sep, proj and ext = 1 — where the robot got to is the next
round's measurement (poricov.runtime.sim.closed_loop). The same applies at round `iterations`: the
final state is measured after the last command.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from poricov.agent.bodies import (
    BodyModel, BodyState, body_at, body_model, command_of, contain, is_exact, measure_body, measured_agent_round,
    move_body,
)
from poricov.agent.events import DriveBody, PoseMeasured
from poricov.agent.scenario import Disturbance


@dataclass
class BodyLoop:
    """model, state (where the body really is), the noise seed and the scenario's disturbances;
    measured_round: the round whose measurement p̂ holds (one measurement per round); row: the
    body's figures of the last computed round for the round's Metrics — bx, by (true position
    after the step), tx, ty (the planned target), sep (1: a separation step), proj (steps
    projected back into Ξ so far)."""

    model: BodyModel
    state: BodyState
    seed: int
    disturbances: Sequence[Disturbance]
    measured_round: int | None = None
    row: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ExternalModel:
    """The model name an external body reports under (AgentMachine.report)."""

    name: str = "external"


@dataclass
class ExternalBody:
    """A robot the runtime drives (module docstring). pose: the latest valid PoseMeasured (None
    before the first); commanded: the round of the last DriveBody emitted (None: none yet);
    measured_round: the round whose p̂ was measured; waiting: a round start waits for a pose taken
    after `commanded`; poses: valid poses received; projections: measurements projected into Ξ;
    row: the last computed round's figures for its Metrics (tx, ty, sep, proj, ext)."""

    model: ExternalModel = field(default_factory=ExternalModel)
    pose: PoseMeasured | None = None
    commanded: int | None = None
    measured_round: int | None = None
    waiting: bool = False
    poses: int = 0
    projections: int = 0
    row: dict = field(default_factory=dict)

    @property
    def state(self) -> BodyState:
        """The last pose as a BodyState (at the origin before the first)."""
        p = (0.0, 0.0) if self.pose is None else self.pose.p_xi
        h = 0.0 if self.pose is None or self.pose.heading is None else self.pose.heading
        return BodyState(np.asarray(p, dtype=np.float64), float(h), np.zeros(2), self.projections)

    def fresh(self) -> bool:
        """The last pose was taken after the last command was carried out (any pose before the first)."""
        if self.pose is None:
            return False
        return self.commanded is None or (self.pose.after_round is not None and self.pose.after_round >= self.commanded)


def body_loop_of(m) -> BodyLoop | ExternalBody | None:
    """m.body_loop: an ExternalBody for config.external_body; else built at the agent's p̂ (at
    rest, heading 0 — where poricov.agent.bodies.start_bodies puts it) the first time a scenario
    with inexact bodies needs it; None for exact bodies."""
    if m.body_loop is None:
        if m.config.external_body:
            m.body_loop = ExternalBody()
            return m.body_loop
        sc = m.scenario
        if is_exact(sc.body, sc.disturbances):
            return None
        m.body_loop = BodyLoop(body_model(sc.body, m.world.domain), body_at(m.p_own), sc.body.seed, sc.disturbances)
    return m.body_loop


def _finite(x) -> bool:
    return isinstance(x, (int, float, np.integer, np.floating)) and not isinstance(x, bool) and math.isfinite(x)


def _round_number(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, bool) and x >= 0


def note_pose(m, event: PoseMeasured) -> bool:
    """Keep a delivered pose (any phase). A pose that is no pose — not two finite coordinates, a
    heading that is not finite, an after_round that is no round or names a command never given —
    or one for an agent without an external body is counted and dropped: False."""
    if not m.config.external_body:
        m.count("pose_without_external_body")
        return False
    loop = body_loop_of(m)
    try:
        p = tuple(event.p_xi)
        ok = len(p) == 2 and all(_finite(c) for c in p)
    except TypeError:
        ok = False
    if not ok or not (event.heading is None or _finite(event.heading)):
        m.count("bad_pose")
        return False
    after = event.after_round
    if after is not None and (not _round_number(after) or loop.commanded is None or after > loop.commanded):
        m.count("pose_after_unknown_command")
        return False
    loop.pose = PoseMeasured((float(p[0]), float(p[1])), None if event.heading is None else float(event.heading),
                             None if after is None else int(after))
    loop.poses += 1
    return True


def body_waiting(m) -> bool:
    """A round start waits for the external body's pose."""
    loop = m.body_loop
    return isinstance(loop, ExternalBody) and loop.waiting


def body_ready(m, t: int) -> bool:
    """Start of round t with an external body: p̂ ← its pose taken after the last command (once per
    round), projected into Ξ; False (the round waits) until such a pose is in. Any other body: True."""
    if not m.config.external_body:
        return True
    loop = body_loop_of(m)
    if loop.measured_round == t:
        return True
    if not loop.fresh():
        loop.waiting = True
        return False
    p, moved = contain(m.world.domain, np.array(loop.pose.p_xi, dtype=np.float64))
    loop.projections += int(moved)
    m.p_own = np.array(p, dtype=np.float64)
    loop.measured_round, loop.waiting = t, False
    return True


def measure(m, t: int) -> None:
    """Start of round t: p̂ ← the body's measured position (once per round; exact bodies: nothing;
    an external body was measured by body_ready)."""
    loop = body_loop_of(m)
    if loop is None or isinstance(loop, ExternalBody) or loop.measured_round == t:
        return
    loop.state, p = measure_body(loop.model, loop.state, m.me, t, loop.disturbances, loop.seed)
    m.p_own = p
    loop.measured_round = t


def plan_and_move(m, loop: BodyLoop, i: int, psi: np.ndarray, p: np.ndarray, t: int, anchor: int | None,
                  psi_prev: np.ndarray | None = None):
    """Round t for ring member i from the measured positions p (N, 2) (and ψ^{t−1}, as
    agent_round takes it): (m^t, target, u_i, Ĵ_i, ψ^{t+1}) as poricov.agent.swarm.agent_round
    returns them, the body moved towards the target."""
    mt, target, u, J_i, new_psi, sep = measured_agent_round(m.world, i, psi, p, m.gains, anchor=anchor,
                                                            psi_prev=psi_prev)
    dt = m.gains.dt
    if isinstance(loop, ExternalBody):
        v = command_of(p[i], target, dt)
        tx, ty = np.asarray(target, dtype=np.float64).tolist()
        m.emit(DriveBody(t, (float(v[0]), float(v[1])), float(dt), (tx, ty)))
        loop.commanded = t
        loop.row = dict(tx=tx, ty=ty, sep=int(sep), proj=loop.projections, ext=1)
        return mt, target, u, J_i, new_psi
    loop.state = move_body(loop.model, loop.state, m.me, t, loop.disturbances, command_of(p[i], target, dt), dt)
    bx, by = loop.state.p.tolist()
    tx, ty = np.asarray(target, dtype=np.float64).tolist()
    loop.row = dict(bx=bx, by=by, tx=tx, ty=ty, sep=int(sep), proj=int(loop.state.projections))
    return mt, target, u, J_i, new_psi
