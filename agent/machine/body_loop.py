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
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from poricov.agent.bodies import (
    BodyModel, BodyState, body_at, body_model, command_of, is_exact, measure_body, measured_agent_round, move_body,
)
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


def body_loop_of(m) -> BodyLoop | None:
    """m.body_loop, built at the agent's p̂ (at rest, heading 0 — where
    poricov.agent.bodies.start_bodies puts it) the first time a scenario with inexact bodies
    needs it; None for exact bodies."""
    if m.body_loop is None:
        sc = m.scenario
        if is_exact(sc.body, sc.disturbances):
            return None
        m.body_loop = BodyLoop(body_model(sc.body, m.world.domain), body_at(m.p_own), sc.body.seed, sc.disturbances)
    return m.body_loop


def measure(m, t: int) -> None:
    """Start of round t: p̂ ← the body's measured position (once per round; exact bodies: nothing)."""
    loop = body_loop_of(m)
    if loop is None or loop.measured_round == t:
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
    loop.state = move_body(loop.model, loop.state, m.me, t, loop.disturbances, command_of(p[i], target, dt), dt)
    bx, by = loop.state.p.tolist()
    tx, ty = np.asarray(target, dtype=np.float64).tolist()
    loop.row = dict(bx=bx, by=by, tx=tx, ty=ty, sep=int(sep), proj=int(loop.state.projections))
    return mt, target, u, J_i, new_psi
