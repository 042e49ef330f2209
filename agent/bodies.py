"""Robot bodies in Ξ — ideal, integrator, unicycle — with measurement noise and scripted
disturbances, and the closed-loop round that plans from where the bodies really are.

Everything is a pure function of (state, command, dt): no clock (dt is an argument), and the
noise of agent i at round t comes from a Generator seeded by (seed, i, t), so a draw never depends
on how many came before it. The simulator and an agent process step the same functions, which is
what keeps `poricov simulate --body M` and `poricov run --body M` equal round for round.

Units are Ξ's: positions in the unit disk, speeds in Ξ units per time unit of dt, a unicycle's
heading an angle in Ξ (τ is conformal, so a heading on S maps to a heading in Ξ, angles kept).
A body never leaves Ξ: a step that would is projected back (BodyState.projections counts them).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Protocol, Sequence

import numpy as np

from poricov.agent.control import feasible_clearance
from poricov.agent.scenario import BodySpec, Disturbance
from poricov.agent.swarm import (
    ControlParams, RoundRecord, SwarmState, agent_motion, partition_update, remove_agents, sector_labels,
)
from poricov.agent.world import World
from poricov.mapper.circles import CircleDomain

# A body whose clearance to a hole or the unit circle falls below CONTAIN_TRIGGER is put back at
# CONTAIN_MARGIN. The trigger is below anything the planner's safe step leaves (so an ideal body is
# never moved), the margin above the sagitta of the mesh's outer polygon (~5e-4 for the default
# surface): a projected body is on S, not only in Ξ.
CONTAIN_TRIGGER = 1e-4
CONTAIN_MARGIN = 2e-3
# The unicycle's tracking controller runs this often (time units): 20 updates per round at dt = 1.
CONTROL_PERIOD = 0.05
# Heading gain of the tracking controller (1 / time unit): ω = clip(k (θ_d − θ), ±ω_max).
HEADING_GAIN = 4.0
# Commands slower than this are "stand still": a converged agent's tiny steps do not spin the robot.
STILL_SPEED = 1e-9
# Agents whose measured positions overlap (closer than 2 r_a, e.g. after a push) step apart to
# 2 r_a (1 + SEPARATION_SLACK) instead of planning: the control law has no gradient there.
SEPARATION_SLACK = 0.05


# --------------------------------------------------------------------------------------------
# States and models


@dataclass(frozen=True)
class BodyState:
    """p (2,) position in Ξ; heading (rad, in Ξ; unicycle); v (2,) current velocity (integrator);
    projections: steps that would have left Ξ and were projected back."""

    p: np.ndarray
    heading: float = 0.0
    v: np.ndarray = field(default_factory=lambda: np.zeros(2))
    projections: int = 0


def body_at(p, heading: float = 0.0) -> BodyState:
    """A body at rest at p (2,) in Ξ."""
    return BodyState(np.asarray(p, dtype=np.float64).reshape(2).copy(), float(heading), np.zeros(2), 0)


def contain(domain: CircleDomain, p: np.ndarray) -> tuple[np.ndarray, bool]:
    """(p', moved): p itself when it is in Ξ with clearance ≥ CONTAIN_TRIGGER, else its radial
    projection to clearance CONTAIN_MARGIN from the unit circle and every hole it entered."""
    x, y = float(p[0]), float(p[1])
    moved = False
    for _ in range(3):  # a hole next to the rim can push a point out again: settle in a few passes
        changed = False
        r = math.hypot(x, y)
        if r > 1.0 - CONTAIN_TRIGGER:
            s = (1.0 - CONTAIN_MARGIN) / r
            x, y, changed = x * s, y * s, True
        for (cx, cy), rad in zip(domain.centers, domain.radii):
            dx, dy = x - cx, y - cy
            d = math.hypot(dx, dy)
            if d < rad + CONTAIN_TRIGGER:
                if d == 0.0:
                    dx, dy, d = 1.0, 0.0, 1.0
                s = (rad + CONTAIN_MARGIN) / d
                x, y, changed = cx + dx * s, cy + dy * s, True
        moved |= changed
        if not changed:
            break
    return (np.array([x, y]) if moved else np.asarray(p, dtype=np.float64)), moved


class BodyModel(Protocol):
    """A robot model: step(state, u, dt, speed=1) integrates the command u (2,) (a velocity in Ξ,
    held for dt) at `speed` × its limits; measured(state, rng) is the position a sensor reports."""

    name: str

    def step(self, state: BodyState, u: np.ndarray, dt: float, speed: float = 1.0) -> BodyState: ...

    def measured(self, state: BodyState, rng: np.random.Generator | None) -> np.ndarray: ...


@dataclass(frozen=True)
class _Model:
    domain: CircleDomain
    noise_sigma: float = 0.0

    def measured(self, state: BodyState, rng: np.random.Generator | None) -> np.ndarray:
        """p + σ n, n ~ N(0, I₂) drawn from rng (no draw when σ = 0 or rng is None)."""
        if self.noise_sigma == 0.0 or rng is None:
            return state.p.copy()
        return state.p + self.noise_sigma * rng.standard_normal(2)

    def _check(self, u, dt: float, speed: float) -> np.ndarray:
        if not dt >= 0:
            raise ValueError(f"a body step needs dt ≥ 0, got {dt}.")
        if not 0.0 <= speed <= 1.0:
            raise ValueError(f"a body step needs 0 ≤ speed ≤ 1, got {speed}.")
        u = np.asarray(u, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(u)):
            raise ValueError(f"a body command must be finite, got {u.tolist()}.")
        return u


@dataclass(frozen=True)
class IdealBody(_Model):
    """p ← p + dt · speed · u: the body is where the plan puts it."""

    name: str = "ideal"

    def step(self, state: BodyState, u, dt: float, speed: float = 1.0) -> BodyState:
        u = self._check(u, dt, speed)
        p, moved = contain(self.domain, state.p + dt * (speed * u if speed != 1.0 else u))
        return replace(state, p=p, projections=state.projections + int(moved))


@dataclass(frozen=True)
class IntegratorBody(_Model):
    """dp/dt = v, τ dv/dt = sat(u) − v with |sat(u)| ≤ v_max (τ = lag; lag 0: v = sat(u)).

    Integrated exactly: v(h) = w + (v₀ − w) e^{−h/τ}, p(h) = p₀ + w h + (v₀ − w) τ (1 − e^{−h/τ}),
    in sub-steps of CONTROL_PERIOD so that a step leaving Ξ is caught where it leaves."""

    v_max: float = 0.2
    lag: float = 0.5
    name: str = "integrator"

    def step(self, state: BodyState, u, dt: float, speed: float = 1.0) -> BodyState:
        u = self._check(u, dt, speed) * speed
        limit = self.v_max * speed
        n_u = float(np.hypot(*u))
        w = u * (limit / n_u) if n_u > limit else u
        p, v, proj = state.p.copy(), state.v.copy(), state.projections
        n = max(1, math.ceil(dt / CONTROL_PERIOD - 1e-9))
        h = dt / n
        a = math.exp(-h / self.lag) if self.lag > 0 else 0.0
        for _ in range(n):
            p = p + w * h + (v - w) * (self.lag * (1.0 - a))
            v = w + (v - w) * a
            p, moved = contain(self.domain, p)
            proj += int(moved)
        return BodyState(p, state.heading, v, proj)


def wrap_angle(a: float) -> float:
    """a wrapped to [−π, π]."""
    return math.remainder(a, 2.0 * math.pi)


def unicycle_command(heading: float, u, v_max: float, omega_max: float,
                     k_heading: float = HEADING_GAIN) -> tuple[float, float]:
    """(v, ω) that track the velocity u (2,) from `heading`: turn towards u's direction, or away
    from it to drive backwards when u points behind (the nearer of the two), and drive at the
    part of |u| along the heading. |v| ≤ v_max, |ω| ≤ omega_max; u ≈ 0 gives (0, 0).

    The same law drives a ROS 2 robot (poricov.runtime.ros2.robot_link): Twist linear.x = v,
    angular.z = ω."""
    ux, uy = float(u[0]), float(u[1])
    s = math.hypot(ux, uy)
    if s <= STILL_SPEED:
        return 0.0, 0.0
    e = wrap_angle(math.atan2(uy, ux) - heading)
    v = max(-v_max, min(v_max, s * math.cos(e)))
    turn = e if abs(e) <= 0.5 * math.pi else wrap_angle(e - math.pi)
    w = max(-omega_max, min(omega_max, k_heading * turn))
    return v, w


def unicycle_motion(x: float, y: float, th: float, v: float, w: float, h: float) -> tuple[float, float, float]:
    """The exact pose after h at constant (v, ω): an arc of radius v/ω (a segment when ω ≈ 0)."""
    if abs(w) < 1e-12:
        return x + v * h * math.cos(th), y + v * h * math.sin(th), th
    th2 = th + w * h
    r = v / w
    return x + r * (math.sin(th2) - math.sin(th)), y - r * (math.cos(th2) - math.cos(th)), wrap_angle(th2)


@dataclass(frozen=True)
class UnicycleBody(_Model):
    """Differential drive in Ξ: ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω, (v, ω) from unicycle_command
    re-evaluated every CONTROL_PERIOD (the robot's own tracking loop)."""

    v_max: float = 0.2
    omega_max: float = 1.0
    name: str = "unicycle"

    def step(self, state: BodyState, u, dt: float, speed: float = 1.0) -> BodyState:
        u = self._check(u, dt, speed) * speed
        x, y, th = float(state.p[0]), float(state.p[1]), float(state.heading)
        proj = state.projections
        n = max(1, math.ceil(dt / CONTROL_PERIOD - 1e-9))
        h = dt / n
        v = w = 0.0
        for _ in range(n):
            v, w = unicycle_command(th, u, self.v_max * speed, self.omega_max * speed)
            if v == 0.0 and w == 0.0:
                break
            x, y, th = unicycle_motion(x, y, th, v, w, h)
            q, moved = contain(self.domain, np.array([x, y]))
            if moved:
                x, y, proj = float(q[0]), float(q[1]), proj + 1
        vel = np.array([v * math.cos(th), v * math.sin(th)])
        return BodyState(np.array([x, y]), th, vel, proj)


def body_model(spec: BodySpec, domain: CircleDomain) -> BodyModel:
    """The model a scenario's [body] section names, on Ξ = domain."""
    if spec.model == "ideal":
        return IdealBody(domain, spec.noise_sigma)
    if spec.model == "integrator":
        return IntegratorBody(domain, spec.noise_sigma, v_max=spec.v_max, lag=spec.lag)
    if spec.model == "unicycle":
        return UnicycleBody(domain, spec.noise_sigma, v_max=spec.v_max, omega_max=spec.omega_max)
    raise ValueError(f"body.model = {spec.model!r}: use one of ideal, integrator, unicycle.")


def is_exact(spec: BodySpec, disturbances: Sequence[Disturbance] = ()) -> bool:
    """True when bodies change nothing: ideal, noiseless, undisturbed (the open-loop swarm)."""
    return spec.model == "ideal" and spec.noise_sigma == 0.0 and not disturbances


def noise_rng(seed: int, agent: int, iteration: int) -> np.random.Generator:
    """The Generator of agent `agent`'s (1-based id) measurement at round `iteration`."""
    return np.random.default_rng([int(seed), int(agent), int(iteration)])


# --------------------------------------------------------------------------------------------
# Disturbances


def disturbance_effect(disturbances: Sequence[Disturbance], agent: int, t: int) -> tuple[np.ndarray | None, float]:
    """(push offset or None, speed) of agent `agent` at round t: speed 0 blocked, `factor` slowed,
    1 otherwise; a push happens at its at_iteration only."""
    push, speed = None, 1.0
    for d in disturbances:
        if d.agent != agent or not d.at_iteration <= t < d.end:
            continue
        if d.kind == "push":
            push = np.asarray(d.offset, dtype=np.float64) + (0.0 if push is None else push)
        elif d.kind == "block":
            speed = 0.0
        elif d.kind == "slow":
            speed = min(speed, float(d.factor))
    return push, speed


# --------------------------------------------------------------------------------------------
# One agent's share of a closed-loop round (what an agent process calls)


def measure_body(model: BodyModel, state: BodyState, agent: int, t: int, disturbances: Sequence[Disturbance],
                 seed: int) -> tuple[BodyState, np.ndarray]:
    """Start of round t for agent `agent`: (body after any push of round t, measured position).

    The measurement is model.measured with noise_rng(seed, agent, t), projected into Ξ if the noise
    put it outside (the planner needs a feasible point): the position the agent plans from and
    publishes to its peers."""
    push, _ = disturbance_effect(disturbances, agent, t)
    if push is not None:
        p, moved = contain(model.domain, state.p + push)
        state = replace(state, p=p, v=np.zeros(2), projections=state.projections + int(moved))
    p = model.measured(state, noise_rng(seed, agent, t))
    return state, contain(model.domain, p)[0]


def command_of(measured: np.ndarray, target: np.ndarray, dt: float) -> np.ndarray:
    """The velocity that takes the body from where it was measured to the planned target in dt."""
    return (np.asarray(target, dtype=np.float64) - measured) / dt


def move_body(model: BodyModel, state: BodyState, agent: int, t: int, disturbances: Sequence[Disturbance],
              u: np.ndarray, dt: float) -> BodyState:
    """End of round t: the body executes u for dt (at the speed a block or slow-down leaves it)."""
    _, speed = disturbance_effect(disturbances, agent, t)
    if speed == 0.0:
        return replace(state, v=np.zeros(2))
    return model.step(state, u, dt, speed)


def separation_step(i: int, p: np.ndarray, r_a: float, domain: CircleDomain) -> np.ndarray | None:
    """Where agent i goes when its measured position overlaps others' (closer than 2 r_a): half
    of each overlap, straight away from that neighbour — both sides do the same, so the pair ends
    2 r_a (1 + SEPARATION_SLACK) apart. None when nothing overlaps."""
    d = p - p[i]
    dist = np.hypot(d[:, 0], d[:, 1])
    dist[i] = np.inf
    near = np.flatnonzero(dist < 2.0 * r_a)
    if near.size == 0:
        return None
    step = np.zeros(2)
    for j in near:
        away = -d[j] / dist[j] if dist[j] > 0 else np.array([math.cos(i), math.sin(i)])
        step += 0.5 * (2.0 * r_a * (1.0 + SEPARATION_SLACK) - dist[j]) * away
    return contain(domain, p[i] + step)[0]


def plan_from_measured(world: World, i: int, p: np.ndarray, labels: np.ndarray,
                       g: ControlParams) -> tuple[np.ndarray, np.ndarray, float, bool]:
    """(target p̂_i^{t+1}, u_i, Ĵ_i, separated): poricov.agent.swarm.agent_motion from the measured
    positions p (N, 2), or separation_step when agent i overlaps a neighbour there."""
    sep = separation_step(i, p, g.r_a, world.domain)
    if sep is not None or feasible_clearance(p[i], world.domain, np.delete(p, i, axis=0), g.r_a) <= 0:
        target = p[i].copy() if sep is None else sep
        return target, np.zeros(2), float(world.cost.agent_cost(p[i], labels == i)), True
    target, u, J_i = agent_motion(world, i, p, labels, g)
    return target, u, J_i, False


def measured_agent_round(world: World, i: int, psi: np.ndarray, p: np.ndarray, g: ControlParams,
                         anchor: int | None = None, psi_prev: np.ndarray | None = None):
    """poricov.agent.swarm.agent_round on measured positions: (m^t, target, u_i, Ĵ_i, ψ^{t+1},
    separated) — ring member i's share of coupled_round, bit for bit."""
    m = world.workload.sector_workloads(psi)
    labels = sector_labels(world, psi)
    target, u, J_i, sep = plan_from_measured(world, i, p, labels, g)
    return m, target, u, J_i, partition_update(world, psi, psi_prev, m, g, anchor), sep


# --------------------------------------------------------------------------------------------
# The whole swarm (the in-process simulator)


@dataclass(frozen=True)
class BodySwarm:
    """The swarm plus its bodies: swarm.p holds the targets planned last round; bodies (ring
    order, as swarm.ids) where the robots really are."""

    swarm: SwarmState
    bodies: tuple[BodyState, ...]

    @property
    def positions(self) -> np.ndarray:
        """(N, 2) true body positions."""
        return np.array([b.p for b in self.bodies]).reshape(-1, 2)


@dataclass(frozen=True)
class BodyRecord:
    """What round t did to the bodies: measured (N,2) positions planned from (and published),
    targets (N,2), actual (N,2) positions after the step, tracking_error (N,) |actual − target|,
    cost J at the actual positions (round t's sectors), separated: ids that stepped apart."""

    measured: np.ndarray
    targets: np.ndarray
    actual: np.ndarray
    tracking_error: np.ndarray
    cost: float
    separated: tuple[int, ...]


def start_bodies(state: SwarmState, headings: Sequence[float] | None = None) -> BodySwarm:
    """Bodies at rest at the swarm's positions (headings 0 unless given)."""
    hs = [0.0] * len(state.ids) if headings is None else list(headings)
    return BodySwarm(state, tuple(body_at(p, h) for p, h in zip(state.p, hs)))


def coupled_round(world: World, bs: BodySwarm, g: ControlParams, model: BodyModel,
                  disturbances: Sequence[Disturbance] = (), seed: int = 0,
                  anchor: int | None = None) -> tuple[BodySwarm, RoundRecord, BodyRecord]:
    """One closed-loop round t: every agent measures its body (measure_body), all plan from the
    measured positions as poricov.agent.swarm.swarm_round does from its model positions, each body
    executes the command towards its target (move_body), ψ moves as swarm_round moves it
    (partition_update: eq. 5 unless g.update says otherwise).

    With an IdealBody, no noise and no disturbances this is swarm_round (to rounding: the body
    lands on p + dt·(target − p)/dt)."""
    s = bs.swarm
    t = s.iteration
    n = len(s.ids)
    bodies, p = [], np.empty((n, 2))
    for k, (aid, b) in enumerate(zip(s.ids, bs.bodies)):
        b, p[k] = measure_body(model, b, aid, t, disturbances, seed)
        bodies.append(b)
    m = world.workload.sector_workloads(s.psi)
    labels = sector_labels(world, s.psi)
    targets = np.empty((n, 2))
    u = np.empty(n)
    J, separated = 0.0, []
    for k in range(n):
        targets[k], uk, J_k, sep = plan_from_measured(world, k, p, labels, g)
        u[k] = float(np.hypot(*uk))
        J += J_k
        if sep:
            separated.append(s.ids[k])
    moved = tuple(move_body(model, b, aid, t, disturbances, command_of(p[k], targets[k], g.dt), g.dt)
                  for k, (aid, b) in enumerate(zip(s.ids, bodies)))
    actual = np.array([b.p for b in moved]).reshape(n, 2)
    psi = partition_update(world, s.psi, s.psi_prev, m, g, anchor)
    rec = RoundRecord(m=m, u=u, psi=s.psi.copy(), cost=J)
    body_rec = BodyRecord(measured=p, targets=targets, actual=actual,
                          tracking_error=np.hypot(*(actual - targets).T),
                          cost=float(world.cost.total_cost(actual, labels)), separated=tuple(separated))
    return BodySwarm(SwarmState(s.ids, psi, targets, t + 1, psi_prev=s.psi), moved), rec, body_rec


def remove_bodies(bs: BodySwarm, failed: tuple[int, ...]) -> BodySwarm:
    """poricov.agent.swarm.remove_agents, with the failed agents' bodies dropped too."""
    keep = tuple(b for aid, b in zip(bs.swarm.ids, bs.bodies) if aid not in failed)
    return BodySwarm(remove_agents(bs.swarm, failed), keep)


def bodies_summary(spec: BodySpec, disturbances: Sequence[Disturbance], records: Sequence[BodyRecord]) -> dict:
    """The report's `bodies` entry of a run: model, the largest tracking error over its rounds,
    the disturbances as the scenario gave them, the rounds with separation steps."""
    return dict(
        model=spec.model, v_max=spec.v_max, omega_max=spec.omega_max, lag=spec.lag, noise_sigma=spec.noise_sigma,
        max_tracking_error=max((float(r.tracking_error.max()) for r in records if len(r.tracking_error)), default=0.0),
        disturbances=[dict(at_iteration=d.at_iteration, agent=d.agent, kind=d.kind, end=d.end,
                           **({"offset": list(d.offset)} if d.offset is not None else {}),
                           **({"factor": d.factor} if d.factor is not None else {})) for d in disturbances],
        separation_rounds=sum(1 for r in records if r.separated),
    )
