"""The scenario: what surface, density, swarm, gains, fault schedule and robot bodies a run uses, as frozen
records parsed and validated from a plain dict (the TOML file is read in runtime/setup/scenario_file.py).

Every error names the dotted key, the bad value and what is allowed. Defaults are the paper's
(§5, Table I); deploy/scenarios/README.md is the schema table and deploy/scenarios/default.toml
the defaults written out.
"""
from __future__ import annotations

import copy
import math
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from poricov.agent.density import PAPER_DENSITY, SURFACE_VARIABLES, XI_VARIABLES, DensityError, parse_expression
from poricov.agent.partition_dynamics import PARTITION_UPDATES


class ScenarioError(ValueError):
    """A scenario key is unknown, ill-typed or out of range; the message names the dotted key."""


# --------------------------------------------------------------------------------------------
# The records


@dataclass(frozen=True)
class GeneratorSpec:
    """The built-in test-surface generator: a surface with `holes` holes and about `vertices` vertices."""

    holes: int = 4
    vertices: int = 1850
    seed: int = 0


@dataclass(frozen=True)
class SurfaceSpec:
    """Where S comes from: exactly one of `mesh` (a file path) or `generator` is set.

    mesh       : path of a mesh file; relative paths are resolved against the scenario file's
                 folder by poricov.runtime.setup.scenario_file.load_scenario.
    outer_loop : index of the boundary loop that is the outer boundary ∂S_out, or None to let the
                 mapper choose (it is not an input of the generator).
    """

    mesh: str | None = None
    outer_loop: int | None = None
    generator: GeneratorSpec | None = field(default_factory=GeneratorSpec)


@dataclass(frozen=True)
class DensitySpec:
    """The workload density ρ: on Ξ (expr of r, θ) or on S (expr of x, y, z, or per-vertex file)."""

    on: str = "xi"
    expr: str | None = PAPER_DENSITY
    per_vertex: str | None = None


@dataclass(frozen=True)
class InitialSpec:
    """Initial agent positions in Ξ: `seeded` random draw, or `explicit` points (one per agent)."""

    rule: str = "seeded"
    seed: int = 0
    points: tuple[tuple[float, float], ...] | None = None
    # Initial bars: "balanced" — ψ_1 half a sector behind agent 1, the others at equal nominal
    # workload (every agent can compute it from the shared map); "agents" — each bar half a
    # sector behind its agent. The paper does not say; eq. 5 removes what is left either way.
    phases: str = "balanced"


@dataclass(frozen=True)
class Gains:
    """Table I of the paper."""

    k_psi: float = 0.2  # k_ψ, partition gain, eq. (partitioning dynamic)
    k_p: float = 0.12  # k_p, agent gain, eq. (u)
    beta: float = 0.005  # β, sequence factor: buffer radius r̂_k (1 + iβ)
    K_star: int = 30  # K*, number of anchor phases of Alg. 2
    T_eps: float = 40.0  # T_ε, horizon of each Alg. 2 episode (in time units of dt)


@dataclass(frozen=True)
class MetricSpec:
    """The length metric σ (§4.2). μ and r_a are not given in the paper: ours, documented."""

    mu: float = 30.0  # μ, curvature of the barrier (e^{μ s} − 1)⁻¹, per unit length of Ξ
    r_a: float = 0.02  # r_a, agent radius in Ξ units
    outer_term: bool = True  # add the outer-circle barrier the paper leaves out


@dataclass(frozen=True)
class Convergence:
    """A run counts as converged when max m / min m ≤ imbalance and max |u_i| ≤ u."""

    imbalance: float = 1.005
    u: float = 1e-3


@dataclass(frozen=True)
class PartitionSpec:
    """ψ's update (poricov.agent.partition_dynamics.PARTITION_UPDATES): "momentum" (the default: eq. 5 with momentum, docs/design.md) or "paper" (eq. 5)."""

    update: str = "momentum"


@dataclass(frozen=True)
class Fault:
    """At iteration `at_iteration`, the listed agents (1-based ids, as in the paper) fail."""

    at_iteration: int
    kind: str
    agents: tuple[int, ...]


PAPER_FAULTS = (Fault(at_iteration=200, kind="kill", agents=(4, 5, 6)),)

BODY_MODELS = ("ideal", "integrator", "unicycle")
DISTURBANCE_KINDS = ("push", "block", "slow")


@dataclass(frozen=True)
class BodySpec:
    """The robot model every agent's body follows (poricov.agent.bodies), in Ξ-scale units.

    model       : "ideal" (the body is where the plan puts it), "integrator" (dp/dt = v, v lags the
                  command with time constant `lag`, |v| ≤ v_max) or "unicycle" (differential drive:
                  heading, |v| ≤ v_max, |ω| ≤ omega_max, a tracking controller turns u into (v, ω)).
    v_max       : speed limit (Ξ units per time unit of dt); integrator and unicycle.
    omega_max   : turn-rate limit (rad per time unit); unicycle.
    lag         : first-order lag time constant of the velocity (time units; 0: none); integrator.
    noise_sigma : standard deviation of the position measurement noise per coordinate (Ξ units).
    seed        : seed of the noise stream (default: the scenario's seed).
    """

    model: str = "ideal"
    v_max: float = 0.2
    omega_max: float = 1.0
    lag: float = 0.5
    noise_sigma: float = 0.0
    seed: int = 0


@dataclass(frozen=True)
class Disturbance:
    """At the start of round `at_iteration`, something happens to agent `agent`'s body (1-based id).

    kind     : "push" (displaced by `offset` (dx, dy) in Ξ, once), "block" (cannot move for
               `duration` rounds) or "slow" (moves at `factor` of its speed for `duration` rounds).
    offset   : push only. duration: block and slow. factor: slow only, 0 < factor < 1.
    """

    at_iteration: int
    agent: int
    kind: str
    offset: tuple[float, float] | None = None
    duration: int | None = None
    factor: float | None = None

    @property
    def end(self) -> int:
        """First round no longer affected (at_iteration + 1 for a push)."""
        return self.at_iteration + (1 if self.duration is None else self.duration)


@dataclass(frozen=True)
class Scenario:
    """One run. Build it with `scenario_from_dict`, never by hand: only that validates."""

    name: str = "default"
    seed: int = 0
    agents: int = 6  # N
    iterations: int = 400  # total run length, in steps of dt
    dt: float = 1.0  # Δt: one paper iteration
    surface: SurfaceSpec = field(default_factory=SurfaceSpec)
    density: DensitySpec = field(default_factory=DensitySpec)
    initial: InitialSpec = field(default_factory=InitialSpec)
    gains: Gains = field(default_factory=Gains)
    metric: MetricSpec = field(default_factory=MetricSpec)
    convergence: Convergence = field(default_factory=Convergence)
    partition: PartitionSpec = field(default_factory=PartitionSpec)
    faults: tuple[Fault, ...] = PAPER_FAULTS
    body: BodySpec = field(default_factory=BodySpec)
    disturbances: tuple[Disturbance, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """The scenario as a plain dict (TOML/JSON-ready, no None): scenario_from_dict inverts it."""
        return _drop_none(
            {
                "name": self.name,
                "seed": self.seed,
                "agents": self.agents,
                "iterations": self.iterations,
                "dt": self.dt,
                "surface": {
                    "mesh": self.surface.mesh,
                    "outer_loop": self.surface.outer_loop,
                    "generator": None
                    if self.surface.generator is None
                    else {
                        "holes": self.surface.generator.holes,
                        "vertices": self.surface.generator.vertices,
                        "seed": self.surface.generator.seed,
                    },
                },
                "density": {"on": self.density.on, "expr": self.density.expr, "per_vertex": self.density.per_vertex},
                "initial": {
                    "rule": self.initial.rule,
                    "seed": self.initial.seed,
                    "points": None if self.initial.points is None else [list(p) for p in self.initial.points],
                    "phases": self.initial.phases,
                },
                "gains": {
                    "k_psi": self.gains.k_psi,
                    "k_p": self.gains.k_p,
                    "beta": self.gains.beta,
                    "K_star": self.gains.K_star,
                    "T_eps": self.gains.T_eps,
                },
                "metric": {"mu": self.metric.mu, "r_a": self.metric.r_a, "outer_term": self.metric.outer_term},
                "convergence": {"imbalance": self.convergence.imbalance, "u": self.convergence.u},
                "partition": {"update": self.partition.update},
                "faults": [
                    {"at_iteration": f.at_iteration, "kind": f.kind, "agents": list(f.agents)} for f in self.faults
                ],
                "body": {
                    "model": self.body.model,
                    "v_max": self.body.v_max,
                    "omega_max": self.body.omega_max,
                    "lag": self.body.lag,
                    "noise_sigma": self.body.noise_sigma,
                    "seed": self.body.seed,
                },
                "disturbances": [
                    _drop_none({"at_iteration": d.at_iteration, "agent": d.agent, "kind": d.kind,
                                "offset": None if d.offset is None else list(d.offset), "duration": d.duration,
                                "factor": d.factor})
                    for d in self.disturbances
                ],
            }
        )

    def alive_after(self, iteration: int) -> tuple[int, ...]:
        """1-based ids of the agents still alive once every fault with at_iteration ≤ iteration fired."""
        dead = {a for f in self.faults if f.at_iteration <= iteration for a in f.agents}
        return tuple(i for i in range(1, self.agents + 1) if i not in dead)


def _drop_none(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _drop_none(v) for k, v in d.items() if v is not None}
    return d


# --------------------------------------------------------------------------------------------
# Validation helpers

_KEYS: dict[str, tuple[str, ...]] = {
    "": ("name", "seed", "agents", "iterations", "dt", "surface", "density", "initial", "gains", "metric",
         "convergence", "partition", "faults", "body", "disturbances"),
    "surface": ("mesh", "outer_loop", "generator"),
    "surface.generator": ("holes", "vertices", "seed"),
    "density": ("on", "expr", "per_vertex"),
    "initial": ("rule", "seed", "points", "phases"),
    "gains": ("k_psi", "k_p", "beta", "K_star", "T_eps"),
    "metric": ("mu", "r_a", "outer_term"),
    "convergence": ("imbalance", "u"),
    "partition": ("update",),
    "faults[]": ("at_iteration", "kind", "agents"),
    "body": ("model", "v_max", "omega_max", "lag", "noise_sigma", "seed"),
    "disturbances[]": ("at_iteration", "agent", "kind", "offset", "duration", "factor"),
}


def _fmt(value: Any) -> str:
    """A value as the user would write it in TOML."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{k} = {_fmt(v)}" for k, v in value.items()) + "}"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_fmt(v) for v in value) + "]"
    return repr(value)


def _dotted(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _table(value: Any, path: str, schema: str | None = None) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ScenarioError(f"{path or 'scenario'} = {_fmt(value)} has the wrong type: must be a table.")
    allowed = _KEYS[path if schema is None else schema]
    for k in value:
        if k not in allowed:
            where = f"[{path}]" if path else "the top level"
            raise ScenarioError(
                f"unknown key {_dotted(path, str(k))!r}: allowed keys in {where} are {', '.join(allowed)}."
            )
    return value


def _range_text(gt: float | None, ge: float | None, lt: float | None, le: float | None) -> str:
    lo = f"> {gt:g}" if gt is not None else (f">= {ge:g}" if ge is not None else None)
    hi = f"< {lt:g}" if lt is not None else (f"<= {le:g}" if le is not None else None)
    return " and ".join(p for p in (lo, hi) if p)


def _number(tbl: Mapping[str, Any], path: str, key: str, default: Any, *, integer: bool = False,
            gt: float | None = None, ge: float | None = None, lt: float | None = None,
            le: float | None = None) -> Any:
    if key not in tbl:
        return default
    v, full = tbl[key], _dotted(path, key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or (integer and not isinstance(v, int)):
        kind = "an integer" if integer else "a number"
        raise ScenarioError(f"{full} = {_fmt(v)} has the wrong type: must be {kind}.")
    if not integer and not math.isfinite(v):
        raise ScenarioError(f"{full} = {_fmt(v)} is out of range: must be finite.")
    ok = ((gt is None or v > gt) and (ge is None or v >= ge) and (lt is None or v < lt) and (le is None or v <= le))
    if not ok:
        raise ScenarioError(f"{full} = {_fmt(v)} is out of range: must be {_range_text(gt, ge, lt, le)}.")
    return int(v) if integer else float(v)


def _string(tbl: Mapping[str, Any], path: str, key: str, default: Any, choices: Sequence[str] | None = None) -> Any:
    if key not in tbl:
        return default
    v, full = tbl[key], _dotted(path, key)
    if not isinstance(v, str):
        raise ScenarioError(f"{full} = {_fmt(v)} has the wrong type: must be a string.")
    if choices is not None and v not in choices:
        raise ScenarioError(f"{full} = {_fmt(v)} is not allowed: must be one of {', '.join(_fmt(c) for c in choices)}.")
    if choices is None and not v.strip():
        raise ScenarioError(f"{full} = {_fmt(v)} is not allowed: must be a non-empty string.")
    return v


def _boolean(tbl: Mapping[str, Any], path: str, key: str, default: bool) -> bool:
    if key not in tbl:
        return default
    v = tbl[key]
    if not isinstance(v, bool):
        raise ScenarioError(f"{_dotted(path, key)} = {_fmt(v)} has the wrong type: must be true or false.")
    return v


def _subtable(tbl: Mapping[str, Any], path: str, key: str) -> Mapping[str, Any]:
    full = _dotted(path, key)
    return _table(tbl.get(key, {}), full)


# --------------------------------------------------------------------------------------------
# Sections


def _surface(tbl: Mapping[str, Any]) -> SurfaceSpec:
    p = "surface"
    if "mesh" in tbl and "generator" in tbl:
        raise ScenarioError(
            f"surface.mesh = {_fmt(tbl['mesh'])} and surface.generator are both given: set exactly one of them."
        )
    if "mesh" in tbl:
        mesh = _string(tbl, p, "mesh", None)
        outer = _number(tbl, p, "outer_loop", None, integer=True, ge=0)
        return SurfaceSpec(mesh=mesh, outer_loop=outer, generator=None)
    if "outer_loop" in tbl:
        raise ScenarioError(
            f"surface.outer_loop = {_fmt(tbl['outer_loop'])} is only allowed with surface.mesh "
            "(the generator knows its outer loop)."
        )
    g = _subtable(tbl, p, "generator")
    gp, d = "surface.generator", GeneratorSpec()
    return SurfaceSpec(
        generator=GeneratorSpec(
            holes=_number(g, gp, "holes", d.holes, integer=True, ge=1, le=64),
            vertices=_number(g, gp, "vertices", d.vertices, integer=True, ge=100, le=5_000_000),
            seed=_number(g, gp, "seed", d.seed, integer=True, ge=0),
        )
    )


def _density(tbl: Mapping[str, Any]) -> DensitySpec:
    p = "density"
    on = _string(tbl, p, "on", "xi", ("xi", "s"))
    if "expr" in tbl and "per_vertex" in tbl:
        raise ScenarioError(
            f"density.expr = {_fmt(tbl['expr'])} and density.per_vertex = {_fmt(tbl['per_vertex'])} are both "
            "given: set exactly one of them."
        )
    if "per_vertex" in tbl:
        path = _string(tbl, p, "per_vertex", None)
        if on != "s":
            raise ScenarioError(
                f"density.per_vertex = {_fmt(path)} needs density.on = \"s\" (per-vertex values live on S), "
                f"got density.on = {_fmt(on)}."
            )
        return DensitySpec(on=on, expr=None, per_vertex=path)
    if "expr" not in tbl and on == "s":
        raise ScenarioError(
            'density.on = "s" needs density.expr (of x, y, z) or density.per_vertex (a .npy file); '
            "the default expression is of r, theta on Ξ."
        )
    expr = _string(tbl, p, "expr", PAPER_DENSITY)
    variables = XI_VARIABLES if on == "xi" else SURFACE_VARIABLES
    try:
        parse_expression(expr, variables)
    except DensityError as err:
        raise ScenarioError(f"density.expr = {_fmt(expr)} is invalid on {on}: {err}") from None
    return DensitySpec(on=on, expr=expr, per_vertex=None)


def _initial(tbl: Mapping[str, Any], seed: int, agents: int) -> InitialSpec:
    p = "initial"
    rule = _string(tbl, p, "rule", "seeded", ("seeded", "explicit"))
    iseed = _number(tbl, p, "seed", seed, integer=True, ge=0)
    phases = _string(tbl, p, "phases", "balanced", ("balanced", "agents"))
    if rule == "seeded":
        if "points" in tbl:
            raise ScenarioError(
                f"initial.points = {_fmt(tbl['points'])} is only allowed with initial.rule = \"explicit\"."
            )
        return InitialSpec(rule=rule, seed=iseed, points=None, phases=phases)
    if "points" not in tbl:
        raise ScenarioError(f'initial.rule = "explicit" needs initial.points: a list of {agents} [x, y] points in Ξ.')
    pts = tbl["points"]
    if not isinstance(pts, (list, tuple)) or len(pts) != agents:
        n = len(pts) if isinstance(pts, (list, tuple)) else "not a list"
        raise ScenarioError(
            f"initial.points = {_fmt(pts)} is not allowed: must be a list of agents = {agents} [x, y] points (got {n})."
        )
    out = []
    for i, q in enumerate(pts):
        key = f"initial.points[{i}]"
        if (not isinstance(q, (list, tuple)) or len(q) != 2
                or any(isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) for c in q)):
            raise ScenarioError(f"{key} = {_fmt(q)} has the wrong type: must be [x, y], two finite numbers.")
        x, y = float(q[0]), float(q[1])
        if x * x + y * y > 1.0:
            raise ScenarioError(f"{key} = {_fmt(q)} is out of range: must lie in the unit disk (x² + y² <= 1).")
        out.append((x, y))
    return InitialSpec(rule=rule, seed=iseed, points=tuple(out), phases=phases)


def _gains(tbl: Mapping[str, Any]) -> Gains:
    p, d = "gains", Gains()
    return Gains(
        k_psi=_number(tbl, p, "k_psi", d.k_psi, gt=0),
        k_p=_number(tbl, p, "k_p", d.k_p, gt=0),
        beta=_number(tbl, p, "beta", d.beta, gt=0, lt=1),
        K_star=_number(tbl, p, "K_star", d.K_star, integer=True, ge=1),
        T_eps=_number(tbl, p, "T_eps", d.T_eps, gt=0),
    )


def _metric(tbl: Mapping[str, Any]) -> MetricSpec:
    p, d = "metric", MetricSpec()
    return MetricSpec(
        mu=_number(tbl, p, "mu", d.mu, gt=0),
        r_a=_number(tbl, p, "r_a", d.r_a, ge=0, lt=0.5),
        outer_term=_boolean(tbl, p, "outer_term", d.outer_term),
    )


def _convergence(tbl: Mapping[str, Any]) -> Convergence:
    p, d = "convergence", Convergence()
    return Convergence(
        imbalance=_number(tbl, p, "imbalance", d.imbalance, ge=1),
        u=_number(tbl, p, "u", d.u, gt=0),
    )


_NO_FAULTS_HINT = "(the default schedule is the paper's; set faults = [] to run without faults)"


def _faults(value: Any, agents: int, iterations: int) -> tuple[Fault, ...]:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(f"faults = {_fmt(value)} has the wrong type: must be a list of tables (TOML [[faults]]).")
    out: list[Fault] = []
    killed: dict[int, int] = {}
    for i, raw in enumerate(value):
        p = f"faults[{i}]"
        tbl = _table(raw, p, schema="faults[]")
        for req in ("at_iteration", "agents"):
            if req not in tbl:
                raise ScenarioError(f"{p}.{req} is missing: each fault needs at_iteration and agents.")
        at = _number(tbl, p, "at_iteration", None, integer=True, ge=0)
        if at >= iterations:
            raise ScenarioError(
                f"{p}.at_iteration = {at} is out of range: must be < iterations = {iterations} {_NO_FAULTS_HINT}."
            )
        kind = _string(tbl, p, "kind", "kill", ("kill",))
        ids = tbl["agents"]
        if not isinstance(ids, (list, tuple)) or not ids:
            raise ScenarioError(f"{p}.agents = {_fmt(ids)} has the wrong type: must be a non-empty list of agent ids.")
        for a in ids:
            if isinstance(a, bool) or not isinstance(a, int):
                raise ScenarioError(f"{p}.agents = {_fmt(ids)} has the wrong type: agent ids are integers.")
            if not 1 <= a <= agents:
                raise ScenarioError(
                    f"{p}.agents = {_fmt(ids)} is out of range: agent {a} is not in 1..agents = 1..{agents} "
                    f"{_NO_FAULTS_HINT}."
                )
            if a in killed:
                again = "twice in the same fault" if killed[a] == i else f"already killed by faults[{killed[a]}]"
                raise ScenarioError(f"{p}.agents = {_fmt(ids)} is not allowed: agent {a} is {again}.")
            killed[a] = i
        out.append(Fault(at_iteration=at, kind=kind, agents=tuple(int(a) for a in ids)))
    if len(killed) >= agents:
        raise ScenarioError(
            f"faults = {_fmt(value)} is not allowed: it kills all {agents} agents; at least one must survive."
        )
    return tuple(sorted(out, key=lambda f: f.at_iteration))


def _body(tbl: Mapping[str, Any], seed: int) -> BodySpec:
    p, d = "body", BodySpec()
    return BodySpec(
        model=_string(tbl, p, "model", d.model, BODY_MODELS),
        v_max=_number(tbl, p, "v_max", d.v_max, gt=0),
        omega_max=_number(tbl, p, "omega_max", d.omega_max, gt=0),
        lag=_number(tbl, p, "lag", d.lag, ge=0),
        noise_sigma=_number(tbl, p, "noise_sigma", d.noise_sigma, ge=0, lt=0.1),
        seed=_number(tbl, p, "seed", seed, integer=True, ge=0),
    )


# What each disturbance kind needs (required) and allows (besides at_iteration, agent, kind).
_DISTURBANCE_KEYS = {"push": ("offset",), "block": ("duration",), "slow": ("duration", "factor")}


def _disturbances(value: Any, agents: int, iterations: int) -> tuple[Disturbance, ...]:
    if not isinstance(value, (list, tuple)):
        raise ScenarioError(
            f"disturbances = {_fmt(value)} has the wrong type: must be a list of tables (TOML [[disturbances]])."
        )
    out: list[Disturbance] = []
    for i, raw in enumerate(value):
        p = f"disturbances[{i}]"
        tbl = _table(raw, p, schema="disturbances[]")
        for req in ("at_iteration", "agent", "kind"):
            if req not in tbl:
                raise ScenarioError(f"{p}.{req} is missing: each disturbance needs at_iteration, agent and kind.")
        at = _number(tbl, p, "at_iteration", None, integer=True, ge=0)
        if at >= iterations:
            raise ScenarioError(f"{p}.at_iteration = {at} is out of range: must be < iterations = {iterations}.")
        agent = _number(tbl, p, "agent", None, integer=True, ge=1)
        if agent > agents:
            raise ScenarioError(f"{p}.agent = {agent} is out of range: must be in 1..agents = 1..{agents}.")
        kind = _string(tbl, p, "kind", None, DISTURBANCE_KINDS)
        needs = _DISTURBANCE_KEYS[kind]
        for k in ("offset", "duration", "factor"):
            if k in needs and k not in tbl:
                raise ScenarioError(f"{p}.{k} is missing: a {_fmt(kind)} disturbance needs {' and '.join(needs)}.")
            if k not in needs and k in tbl:
                raise ScenarioError(
                    f"{p}.{k} = {_fmt(tbl[k])} is not allowed with kind = {_fmt(kind)} (it takes {' and '.join(needs)})."
                )
        offset = None
        if kind == "push":
            q = tbl["offset"]
            if (not isinstance(q, (list, tuple)) or len(q) != 2
                    or any(isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) for c in q)):
                raise ScenarioError(f"{p}.offset = {_fmt(q)} has the wrong type: must be [dx, dy], two finite numbers.")
            if math.hypot(q[0], q[1]) > 2.0:
                raise ScenarioError(f"{p}.offset = {_fmt(q)} is out of range: must have length <= 2 (the diameter of Ξ).")
            offset = (float(q[0]), float(q[1]))
        duration = _number(tbl, p, "duration", None, integer=True, ge=1) if "duration" in needs else None
        factor = _number(tbl, p, "factor", None, gt=0, lt=1) if "factor" in needs else None
        d = Disturbance(at_iteration=at, agent=agent, kind=kind, offset=offset, duration=duration, factor=factor)
        for j, other in enumerate(out):
            if (other.agent == agent and kind != "push" and other.kind != "push"
                    and other.at_iteration < d.end and d.at_iteration < other.end):
                raise ScenarioError(
                    f"{p} is not allowed: it overlaps disturbances[{j}] on agent {agent} (rounds "
                    f"{other.at_iteration}..{other.end - 1}); one block or slow at a time per agent."
                )
        out.append(d)
    return tuple(sorted(out, key=lambda d: (d.at_iteration, d.agent)))


# --------------------------------------------------------------------------------------------
# Public API


def scenario_from_dict(d: Mapping[str, Any]) -> Scenario:
    """Validate a plain dict (as read from TOML) and build the Scenario; missing keys take defaults.

    Raises ScenarioError naming the dotted key, the bad value and the allowed range or keys.
    """
    top = _table(d, "")
    name = _string(top, "", "name", "default")
    seed = _number(top, "", "seed", 0, integer=True, ge=0)
    agents = _number(top, "", "agents", 6, integer=True, ge=1, le=10_000)
    iterations = _number(top, "", "iterations", 400, integer=True, ge=1)
    dt = _number(top, "", "dt", 1.0, gt=0)
    return Scenario(
        name=name,
        seed=seed,
        agents=agents,
        iterations=iterations,
        dt=dt,
        surface=_surface(_subtable(top, "", "surface")),
        density=_density(_subtable(top, "", "density")),
        initial=_initial(_subtable(top, "", "initial"), seed, agents),
        gains=_gains(_subtable(top, "", "gains")),
        metric=_metric(_subtable(top, "", "metric")),
        convergence=_convergence(_subtable(top, "", "convergence")),
        partition=PartitionSpec(_string(_subtable(top, "", "partition"), "partition", "update", "momentum", PARTITION_UPDATES)),
        faults=_faults(top.get("faults", [{"at_iteration": 200, "kind": "kill", "agents": [4, 5, 6]}]), agents, iterations),
        body=_body(_subtable(top, "", "body"), seed),
        disturbances=_disturbances(top.get("disturbances", []), agents, iterations),
    )


DEFAULT_SCENARIO: Scenario = scenario_from_dict({})


def default_scenario() -> Scenario:
    """The paper's nominal-plus-fault scenario (§5): N = 6, Table I gains, agents 4–6 fail at 200."""
    return DEFAULT_SCENARIO


# Setting one of two alternatives through --set drops the other, so "--set surface.mesh=x.ply"
# works on a file that uses the generator (and vice versa).
_ALTERNATIVES = {
    "surface.mesh": ("surface.generator",),
    "surface.outer_loop": ("surface.generator",),
    "surface.generator": ("surface.mesh", "surface.outer_loop"),
    "density.expr": ("density.per_vertex",),
    "density.per_vertex": ("density.expr",),
}


def _parse_literal(text: str) -> Any:
    """A TOML literal (number, bool, string, array, inline table); anything else is a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def apply_overrides(scenario_dict: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """Apply `--set KEY=VALUE` overrides to a scenario dict and validate the result.

    KEY is dotted ("gains.k_p", "faults.0.at_iteration"; an integer part indexes a list); VALUE
    is a TOML literal ("0.2", "true", "[1, 2]", '"s"') or else taken as a bare string ("s",
    "exp(-r)"). Returns the new dict (the input is not modified); raises ScenarioError for a
    malformed override or anything scenario_from_dict rejects.
    """
    out: dict[str, Any] = copy.deepcopy(dict(scenario_dict))
    for item in overrides:
        if not isinstance(item, str) or "=" not in item:
            raise ScenarioError(f"override {item!r} is malformed: write KEY=VALUE, e.g. gains.k_p=0.2.")
        key, text = item.split("=", 1)
        key = key.strip()
        parts = key.split(".")
        if not key or any(not s.strip() for s in parts):
            raise ScenarioError(f"override {item!r} is malformed: KEY must be a dotted name like gains.k_p.")
        parts = [s.strip() for s in parts]
        value = _parse_literal(text)
        node: Any = out
        for depth, part in enumerate(parts[:-1]):
            prefix = ".".join(parts[: depth + 1])
            if isinstance(node, list):
                node = node[_list_index(node, part, prefix, item)]
            elif isinstance(node, dict):
                if part not in node:
                    node[part] = {}
                elif not isinstance(node[part], (dict, list)):
                    raise ScenarioError(f"override {item!r}: {prefix} = {_fmt(node[part])} is not a table.")
                node = node[part]
            else:  # pragma: no cover - guarded above
                raise ScenarioError(f"override {item!r}: {prefix} is not a table.")
        last = parts[-1]
        if isinstance(node, list):
            node[_list_index(node, last, key, item)] = value
        else:
            node[last] = value
            for alt in _ALTERNATIVES.get(".".join(parts[:2]), ()):
                section, alt_key = alt.split(".")
                if len(parts) >= 2 and parts[0] == section and isinstance(out.get(section), dict):
                    out[section].pop(alt_key, None)
    scenario_from_dict(out)
    return out


def _list_index(node: list, part: str, prefix: str, item: str) -> int:
    try:
        idx = int(part)
    except ValueError:
        raise ScenarioError(f"override {item!r}: {prefix} indexes a list: use an integer, not {part!r}.") from None
    if not 0 <= idx < len(node):
        raise ScenarioError(f"override {item!r}: {prefix} is out of range: the list has {len(node)} entries.")
    return idx
