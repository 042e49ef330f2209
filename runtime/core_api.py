"""The vocabulary between the runtime and the sans-I/O agent core: events in, actions out.

The real classes live in agent/ and protocol/ (another engineer's side); this module finds them
and, until they land, supplies stand-ins with the same names and fields so the runtime and its
tests run. The driver dispatches actions by class *name*, so either set works unchanged.
"""
from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Protocol


class Machine(Protocol):
    """What the driver needs of an agent core: `handle(event, now) -> list[Action]`."""

    def handle(self, event: Any, now: float) -> list[Any]: ...


class Codec(Protocol):
    """protocol.codec's shape: encode(message) -> bytes, decode(bytes) -> message, DecodeError."""

    DecodeError: type[Exception]

    def encode(self, message: Any) -> bytes: ...

    def decode(self, data: bytes) -> Any: ...


# --- stand-ins (frozen records, one docstring per field group) -------------------------------

@dataclass(frozen=True)
class MessageReceived:
    """A decoded message on `key` (the sample's key expression)."""

    key: str
    message: Any


@dataclass(frozen=True)
class TimerFired:
    """The timer `name` armed by SetTimer expired."""

    name: str


@dataclass(frozen=True)
class Tick:
    """A periodic wake-up at monotonic time `now`."""

    now: float


@dataclass(frozen=True)
class PeerJoined:
    """Agent `agent_id`'s liveliness token appeared (or was there when we subscribed)."""

    agent_id: int


@dataclass(frozen=True)
class PeerLeft:
    """Agent `agent_id`'s liveliness token disappeared (process gone or lease expired)."""

    agent_id: int


@dataclass(frozen=True)
class CommandReceived:
    """A supervisor command (start, stop, fault settings)."""

    command: Any


@dataclass(frozen=True)
class Publish:
    """Put `message` (encoded by the codec) on `key`."""

    key: str
    message: Any


@dataclass(frozen=True)
class Subscribe:
    key_expr: str


@dataclass(frozen=True)
class Unsubscribe:
    key_expr: str


@dataclass(frozen=True)
class SetTimer:
    """Arm (or re-arm) timer `name` to fire `delay` seconds from now."""

    name: str
    delay: float


@dataclass(frozen=True)
class CancelTimer:
    name: str


@dataclass(frozen=True)
class Log:
    level: str
    text: str
    fields: dict = field(default_factory=dict)


EVENT_NAMES = ("MessageReceived", "TimerFired", "Tick", "PeerJoined", "PeerLeft", "CommandReceived")
ACTION_NAMES = ("Publish", "Subscribe", "Unsubscribe", "SetTimer", "CancelTimer", "Log")
# Where the core may define them; first module that has a name wins.
_CORE_MODULES = ("agent.events", "agent.actions", "agent.machine", "agent.core", "protocol.events")


def events() -> SimpleNamespace:
    """The event classes the driver constructs: the core's own where they exist, else ours."""
    ns = {n: globals()[n] for n in EVENT_NAMES}
    for modname in _CORE_MODULES:
        try:
            mod = importlib.import_module(modname)
        except ImportError:
            continue
        for n in EVENT_NAMES:
            if ns[n] is globals()[n] and hasattr(mod, n):
                ns[n] = getattr(mod, n)
    return SimpleNamespace(**ns)


def default_codec() -> Codec:
    """protocol.codec (msgpack, versioned, DecodeError); ImportError until it lands."""
    return importlib.import_module("protocol.codec")
