"""The vocabulary between the runtime and the sans-I/O agent core: events in, actions out.

The classes are poricov.agent.events' (the core's own); the codec is poricov.protocol.codec. The driver
dispatches actions by class name, so a test core may bring records of the same names.
"""
from __future__ import annotations

import importlib
from types import SimpleNamespace
from typing import Any, Protocol

from poricov.agent.events import (  # noqa: F401  (re-exported for the runtime and its test cores)
    CancelTimer,
    CommandReceived,
    Log,
    MessageReceived,
    PeerJoined,
    PeerLeft,
    Publish,
    SetTimer,
    Stop,
    Subscribe,
    Tick,
    TimerFired,
    Unsubscribe,
)


class Machine(Protocol):
    """What the driver needs of an agent core: `handle(event, now) -> list[Action]`."""

    def handle(self, event: Any, now: float) -> list[Any]: ...


class Codec(Protocol):
    """poricov.protocol.codec's shape: encode(message) -> bytes, decode(bytes) -> message, DecodeError."""

    DecodeError: type[Exception]

    def encode(self, message: Any) -> bytes: ...

    def decode(self, data: bytes) -> Any: ...


EVENT_NAMES = ("MessageReceived", "TimerFired", "Tick", "PeerJoined", "PeerLeft", "CommandReceived")
ACTION_NAMES = ("Publish", "Subscribe", "Unsubscribe", "SetTimer", "CancelTimer", "Log", "Stop")


def events() -> SimpleNamespace:
    """The event classes the driver constructs."""
    return SimpleNamespace(**{n: globals()[n] for n in EVENT_NAMES})


def default_codec() -> Codec:
    """poricov.protocol.codec (msgpack, versioned, DecodeError)."""
    return importlib.import_module("poricov.protocol.codec")
