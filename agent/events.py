"""What the runtime feeds the agent core (events) and what the core asks it to do (actions).

Both are small frozen records (h11's _events.py). The core never reads a clock or a socket:
`now` comes with every `AgentMachine.handle` call, timers are `SetTimer` actions the driver arms
and answers with `TimerFired`, messages go out as `Publish` and come in as `MessageReceived`
(already decoded by poricov.protocol.codec — decoding errors are the driver's to count and drop);
a robot the runtime drives for the agent reports its pose as PoseMeasured and takes each round's
command as DriveBody.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


# -- events --------------------------------------------------------------------------------
class Event:
    """Base of every event the core accepts."""


@dataclass(frozen=True)
class MessageReceived(Event):
    """A decoded protocol message arrived on `key` (a concrete key of poricov.protocol.keys)."""

    key: str
    message: Any


@dataclass(frozen=True)
class Tick(Event):
    """A periodic wake-up at time `now` (optional: the core relies on its own timers)."""

    now: float


@dataclass(frozen=True)
class TimerFired(Event):
    """The timer the core armed with SetTimer(name, …) expired."""

    name: str


@dataclass(frozen=True)
class PeerJoined(Event):
    """Agent `agent_id`'s liveliness token appeared (poricov/<swarm>/alive/<id>)."""

    agent_id: int


@dataclass(frozen=True)
class PeerLeft(Event):
    """Agent `agent_id`'s liveliness token disappeared: it failed or stopped."""

    agent_id: int


@dataclass(frozen=True)
class CommandReceived(Event):
    """A supervisor Command (poricov.protocol.messages.Command) for this agent (cmd/<id> or cmd/all)."""

    command: Any


@dataclass(frozen=True)
class PoseMeasured(Event):
    """The robot under this agent reported where it is (an external body: config.external_body).

    p_xi        : its position in Ξ, (x, y) — the runtime carries the robot's pose there (τ of the
                  pose projected onto S); the core projects it into Ξ if it is outside.
    heading     : its heading in Ξ (rad), or None when unknown (informational: the core plans from
                  the position alone).
    after_round : the round of the last DriveBody the robot had finished (and stopped after) when
                  this pose was taken; None before any. A round plans only from a pose taken after
                  the previous round's command — never from a stale one.
    """

    p_xi: tuple[float, float]
    heading: float | None = None
    after_round: int | None = None


EVENT_TYPES: tuple[type[Event], ...] = (MessageReceived, Tick, TimerFired, PeerJoined, PeerLeft, CommandReceived,
                                        PoseMeasured)


# -- actions -------------------------------------------------------------------------------
class Action:
    """Base of every action the core returns."""


@dataclass(frozen=True)
class Publish(Action):
    """Encode `message` (poricov.protocol.codec.encode) and put it on `key`. Metrics are Publish(Metrics)."""

    key: str
    message: Any


@dataclass(frozen=True)
class Subscribe(Action):
    """Start delivering messages whose key matches `key_expr` (Zenoh `*`/`**` wildcards)."""

    key_expr: str


@dataclass(frozen=True)
class Unsubscribe(Action):
    """Stop the subscription declared with exactly this `key_expr`."""

    key_expr: str


@dataclass(frozen=True)
class SetTimer(Action):
    """Arm (or re-arm, replacing any pending one of the same name) timer `name` to fire
    `delay` seconds after the `now` of the handle() call that returned this action."""

    name: str
    delay: float


@dataclass(frozen=True)
class CancelTimer(Action):
    """Disarm timer `name` (no-op if it is not armed)."""

    name: str


@dataclass(frozen=True)
class Log(Action):
    """A log line: level "debug" | "info" | "warning" | "error", text, structured fields."""

    level: str
    text: str
    fields: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Stop(Action):
    """The core is finished (phase converged, or stopped by a Command "stop"): the driver may
    flush its publications, withdraw the liveliness token and exit. `reason` is the phase name.
    Not emitted when parked by a "kill" fault — the supervisor SIGKILLs a parked agent."""

    reason: str


@dataclass(frozen=True)
class DriveBody(Action):
    """Drive the agent's external body for round `round`: hold the velocity (Ξ units per time
    unit, from where it was measured towards `target`) for `duration` time units, stop, and
    deliver PoseMeasured(after_round=round). How a velocity in Ξ becomes the robot's command
    (τ⁻¹'s Jacobian, the robot's frame and limits, a Twist) is the runtime's."""

    round: int
    velocity: tuple[float, float]
    duration: float
    target: tuple[float, float]


@dataclass(frozen=True)
class Crash(Action):
    """A "crash" fault: the runtime must fail the way a bug in the agent would — the
    driver raises (poricov.runtime.node.process maps Crash to an exception: the process dies with a
    traceback and exit code 1); the in-memory bus kills the agent. The core stays in its phase."""

    reason: str


@dataclass(frozen=True)
class Reconnect(Action):
    """Re-dial every link: close the session and open it again (peers see us leave and come
    back, we see them). For a link that did not come back — a peer the others hear and we do
    not — which Zenoh re-dials only when one side's session is new. The in-memory bus restores
    the agent's cut links."""

    reason: str

