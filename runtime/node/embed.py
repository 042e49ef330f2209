"""Run one Poricov agent inside another program, driving a user-supplied robot body.

    from poricov.runtime.node.embed import EmbeddedAgent

    class MyRobot:                      # anything with these two methods (body.RobotBody)
        def position(self):             # the robot's position p on S: (3,) in R³, the mesh's frame
            ...
        def command(self, velocity):    # a velocity u ∈ T_pS: (3,) in R³, tangent to S at p
            ...

    agent = EmbeddedAgent(MyRobot(), swarm="lab", agent_id=3, scenario="deploy/scenarios/default.toml",
                          zenoh_config="deploy/zenoh/client.json5", connect=["tcp/router:7447"])
    agent.start()                       # a background thread; or agent.run() to block
    ...                                 # the robot's own loop keeps running
    agent.status()                      # phase, round, target on S, tracking error
    agent.stop(); code = agent.wait()   # 0: clean (converged, stopped or asked to stop)

It is the same path as `poricov agent`: `poricov.runtime.node.process.run_agent` — Zenoh link,
transport (decode, drop counters, fault layer), driver thread, the real agent core
(`core_machine`, options as for `poricov agent --option`) — with one addition: the core is
wrapped in a `BodyCoupledMachine`, and the driver sends it a Tick every `control_period`
seconds. On each Tick the wrapper

  1. reads p = body.position();
  2. takes the agent's current planned position p̂* ∈ Ξ (the core's own position for the round it
     is in — what it publishes to its peers) and maps it onto S: p* = τ⁻¹(p̂*);
  3. commands u = clip(gain · P(p* − p), max_speed), P the orthogonal projection onto the
     tangent plane of S at p* (spanned by the columns of J_τ⁻¹(p̂*)), so u is tangent to S.

Before the map phase has produced τ⁻¹ (discover, map) and after the agent has stopped, the
body is commanded u = 0. The agent still plans with its own model position (as `poricov agent`,
so a swarm with embedded agents computes what `poricov.runtime.sim.simulate` computes); the body tracks that
plan and the tracking error |p* − p| is reported (status(), agent.json "embed"), not fed back
into the plan — closing that loop needs a hook in poricov.agent.machine (a measured position taken at
the start of each round), not made here.

Callbacks to the body happen on the driver thread, one at a time, never concurrently; they
must return quickly (a slow body stalls the agent's rounds). Never create an EmbeddedAgent in a
process that forks afterwards (DESIGN §4: no Zenoh session before fork).
"""
from __future__ import annotations

import itertools
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from poricov.agent.events import Stop, Tick
from poricov.runtime.node.body import RobotBody
from poricov.runtime.node.process import DEFAULT_MACHINE, AgentContext, resolve_factory, run_agent

EMBED_MACHINE = "poricov.runtime.node.embed:embedded_machine"


@dataclass
class _Coupling:
    body: Any
    gain: float
    max_speed: float | None
    inner: str
    stop: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)
    status: dict = field(default_factory=dict)
    inverse: Any = None


_COUPLINGS: dict[str, _Coupling] = {}
_tokens = itertools.count(1)


class BodyCoupledMachine:
    """An agent core plus the body: every event goes to the core unchanged; Ticks (which the core
    accepts and ignores) also run the tracking step of the module docstring."""

    def __init__(self, core, coupling: _Coupling):
        self.core = core
        self.coupling = coupling
        self.ticks = 0
        self.commands = 0
        self.last_error: float | None = None

    def __getattr__(self, name):  # codec, state, … of the core
        return getattr(self.core, name)

    def start(self, now: float):
        start = getattr(self.core, "start", None)
        return start(now) if start is not None else []

    def handle(self, event, now: float):
        actions = list(self.core.handle(event, now) or ())
        if isinstance(event, Tick):
            self._track()
            if self.coupling.stop.is_set():
                self._command(np.zeros(3))
                actions.append(Stop("stopped"))  # EmbeddedAgent.stop()
        return actions

    # -- the tracking step ------------------------------------------------------------------
    def _inverse(self):
        to_surface = getattr(self.core, "to_surface", None)
        return to_surface, getattr(to_surface, "__self__", None)

    def _command(self, u: np.ndarray) -> None:
        self.coupling.body.command(np.asarray(u, dtype=np.float64).reshape(3))
        self.commands += 1

    def _track(self) -> None:
        self.ticks += 1
        core, c = self.core, self.coupling
        phase = getattr(core, "state", None)
        to_surface, inverse = self._inverse()
        p = np.asarray(c.body.position(), dtype=np.float64).reshape(3)
        p_hat = getattr(core, "p_own", None)
        if to_surface is None or p_hat is None or phase in ("stopped",):
            self._command(np.zeros(3))
            self._publish_status(phase, p, None)
            return
        p_hat = np.asarray(p_hat, dtype=np.float64).reshape(1, 2)
        c.inverse = inverse
        target = np.asarray(to_surface(p_hat))[0]
        e = target - p
        if inverse is not None and hasattr(inverse, "jacobian"):
            J = np.asarray(inverse.jacobian(p_hat))[0]  # (3, 2): the tangent plane at p*
            e = J @ np.linalg.lstsq(J, e, rcond=None)[0]
        u = c.gain * e
        speed = float(np.linalg.norm(u))
        if c.max_speed is not None and speed > c.max_speed:
            u *= c.max_speed / speed
        self._command(u)
        err = float(np.linalg.norm(target - p))
        self.last_error = err
        self._publish_status(phase, p, target, p_hat[0])

    def _publish_status(self, phase, p, target, target_xi=None) -> None:
        core = self.core
        with self.coupling.lock:
            self.coupling.status = dict(
                phase=phase, round=getattr(core, "t", None), position=p.tolist(),
                target=None if target is None else target.tolist(),
                target_xi=None if target_xi is None else target_xi.tolist(),
                error=None if target is None else float(np.linalg.norm(target - p)),
                ticks=self.ticks, commands=self.commands)

    def report(self) -> dict:
        report = getattr(self.core, "report", None)
        out = dict(report()) if callable(report) else {}
        out["embed"] = dict(ticks=self.ticks, commands=self.commands, last_error=self.last_error,
                            gain=self.coupling.gain, max_speed=self.coupling.max_speed)
        return out


def embedded_machine(ctx: AgentContext):
    """The machine factory run_agent calls (option embed=<token> names the registered body)."""
    token = ctx.options.get("embed")
    if token not in _COUPLINGS:
        raise ValueError("poricov.runtime.node.embed:embedded_machine is started by poricov.runtime.node.embed.EmbeddedAgent, "
                         "not by hand (no body registered)")
    c = _COUPLINGS[token]
    return BodyCoupledMachine(resolve_factory(c.inner)(ctx), c)


class EmbeddedAgent:
    """One agent of `swarm` with id `agent_id` in this process, commanding `body` (RobotBody).

    scenario, zenoh_config, out, listen, connect, options: as `poricov agent` (--scenario,
    --zenoh-config, --out, --listen, --connect, --option KEY=VALUE; options go to the core,
    e.g. {"resolution": "coarse"} or {"map": ..., "world": ...}). control_period: seconds between
    tracking steps (Ticks). gain (1/s) and max_speed (units of S per s, None: no limit): the
    tracking law. machine: the core factory (default the real core, as `poricov agent`).
    """

    def __init__(self, body: RobotBody, *, swarm: str, agent_id: int, scenario: str | Path | None = None,
                 zenoh_config: str | Path | None = None, out: str | Path | None = None,
                 listen: Sequence[str] | None = None, connect: Sequence[str] | None = None,
                 options: dict[str, str] | None = None, control_period: float = 0.02, gain: float = 2.0,
                 max_speed: float | None = None, machine: str = DEFAULT_MACHINE):
        for name in ("position", "command"):
            if not callable(getattr(body, name, None)):
                raise TypeError(f"body must have a callable {name}() (poricov.runtime.node.body.RobotBody)")
        if control_period <= 0 or gain <= 0 or (max_speed is not None and max_speed <= 0):
            raise ValueError("control_period, gain and max_speed must be > 0")
        self.body = body
        self.swarm, self.agent_id = swarm, int(agent_id)
        self._token = f"{id(self):x}-{next(_tokens)}"
        self._coupling = _Coupling(body, float(gain), None if max_speed is None else float(max_speed), machine)
        self._kwargs = dict(swarm=swarm, agent_id=int(agent_id),
                            scenario_path=None if scenario is None else str(scenario),
                            zenoh_config=None if zenoh_config is None else str(zenoh_config), out=out,
                            listen=listen, connect=connect, machine=EMBED_MACHINE,
                            options={**dict(options or {}), "embed": self._token},
                            tick_interval=float(control_period), install_signals=False)
        self._thread: threading.Thread | None = None
        self.exit_code: int | None = None

    def run(self) -> int:
        """Run on the calling thread until the agent stops (converged and alone, a stop command,
        stop()) or crashes. Returns run_agent's exit code: 0 clean, 1 the core crashed."""
        _COUPLINGS[self._token] = self._coupling
        try:
            self.exit_code = run_agent(**self._kwargs)
        finally:
            _COUPLINGS.pop(self._token, None)
            try:
                self.body.command(np.zeros(3))  # never leave a robot moving
            except Exception:  # noqa: BLE001
                pass
        return self.exit_code

    def start(self) -> "EmbeddedAgent":
        """run() on a daemon thread."""
        if self._thread is not None:
            raise RuntimeError("EmbeddedAgent.start() called twice")
        self._thread = threading.Thread(target=self.run, name=f"poricov-agent-{self.agent_id}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask the agent to stop at its next Tick (token withdrawn, session closed, body at rest)."""
        self._coupling.stop.set()

    def wait(self, timeout: float | None = None) -> int | None:
        """Wait for a started agent; its exit code, or None if still running after timeout."""
        if self._thread is None:
            return self.exit_code
        self._thread.join(timeout)
        return None if self._thread.is_alive() else self.exit_code

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def surface_map(self):
        """The agent's τ⁻¹ (poricov.mapper.inverse.InverseMap: to_surface, jacobian, locate) once its map
        phase is done, else None — for simulated bodies (poricov.runtime.node.body.SimulatedKinematicBody)."""
        return self._coupling.inverse

    def status(self) -> dict:
        """The last tracking step: phase, round, position and target on S (target_xi: in Ξ),
        error |target − position|, ticks, commands; {} before the first step."""
        with self._coupling.lock:
            return dict(self._coupling.status)
