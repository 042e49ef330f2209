"""The robot body: where the agent's velocity command meets the world.

RobotBody is what a real robot implements: position() → p on S, (3,) in R³; command(u) with u a
(3,) tangent vector of S at p. The agent computes in Ξ (p̂, dp̂/dt); its runtime converts with the
map (u = J_τ⁻¹ dp̂/dt) before commanding the body (poricov.runtime.node.embed).
SimulatedKinematicBody is one, for simulations: step(dt) advances it by dt seconds.
"""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class RobotBody(Protocol):
    """What a robot gives the agent (SimulatedKinematicBody is one)."""

    def position(self) -> np.ndarray:
        """The robot's position on S: (3,) in R³, in the frame of the scenario's mesh."""

    def command(self, velocity: np.ndarray) -> None:
        """Move with this velocity (3,) ∈ T_pS until the next command."""


class SimulatedKinematicBody:
    """dp/dt = u on S, integrated on the chart: the body keeps p̂ ∈ Ξ and p = τ⁻¹(p̂).

    inverse: poricov.mapper.inverse.InverseMap of the scenario's map; p_hat: (2,) start point in Ξ.
    A step is split so that no sub-step moves more than `max_substep` in Ξ; each sub-step pulls
    u back through the current face's Jacobian (least squares, exact for tangent u), so the
    body follows S across faces. A sub-step that would leave the mesh image (a hole, the outer
    circle) is refused and counted in `blocked_steps`: a robot stops at the edge of S.
    """

    def __init__(self, inverse, p_hat, max_substep: float = 0.01):
        self.inverse = inverse
        self._p_hat = np.asarray(p_hat, dtype=np.float64).reshape(2).copy()
        if inverse.locate(self._p_hat[None])[0][0] < 0:
            raise ValueError(f"start point {self._p_hat.tolist()} is outside the mapped surface")
        self._u = np.zeros(3)
        self.max_substep = float(max_substep)
        self.blocked_steps = 0

    def position(self) -> np.ndarray:
        return self.inverse.to_surface(self._p_hat[None])[0]

    def position_xi(self) -> np.ndarray:
        """p̂ (simulation only: a real robot knows p and the agent maps it with τ)."""
        return self._p_hat.copy()

    def command(self, velocity) -> None:
        u = np.asarray(velocity, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"velocity command must be finite, got {u.tolist()}")
        self._u = u

    def command_xi(self, velocity_xi) -> None:
        """Command by a velocity in Ξ at p̂: u = J_τ⁻¹(p̂) dp̂/dt."""
        v = np.asarray(velocity_xi, dtype=np.float64).reshape(1, 2)
        self.command(self.inverse.velocity_to_surface(self._p_hat[None], v)[0])

    def _xi_velocity(self, p_hat: np.ndarray) -> np.ndarray:
        J = self.inverse.jacobian(p_hat[None])[0]  # (3, 2)
        return np.linalg.lstsq(J, self._u, rcond=None)[0]

    def step(self, dt: float) -> None:
        if dt <= 0 or not np.any(self._u):
            return
        v = self._xi_velocity(self._p_hat)
        n = max(1, int(np.ceil(np.linalg.norm(v) * dt / self.max_substep)))
        h = dt / n
        for _ in range(n):
            v = self._xi_velocity(self._p_hat)
            nxt = self._p_hat + h * v
            if self.inverse.locate(nxt[None])[0][0] < 0:
                self.blocked_steps += 1
                return
            self._p_hat = nxt
