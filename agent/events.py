"""What the runtime feeds the agent core (events) and what the core asks it to do (actions).

Both are small frozen records (h11's _events.py). The core never reads a clock or a socket:
`now` comes with every `AgentMachine.handle` call, timers are `SetTimer` actions the driver arms
and answers with `TimerFired`, messages go out as `Publish` and come in as `MessageReceived`
(already decoded by poricov.protocol.codec — decoding errors are the driver's to count and drop).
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


EVENT_TYPES: tuple[type[Event], ...] = (MessageReceived, Tick, TimerFired, PeerJoined, PeerLeft, CommandReceived)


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
class Crash(Action):
    """A "crash" fault: the runtime must fail the way a bug in the agent would — the
    driver raises (poricov.runtime.node.process maps Crash to an exception: the process dies with a
    traceback and exit code 1); the in-memory bus kills the agent. The core stays in its phase."""

    reason: str
