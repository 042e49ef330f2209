"""Tiny agent cores for testing and measuring the runtime without the real agent.

A one-type msgpack codec (Ping) and machines with the core's shape — handle(event, now) →
actions, plus start(now) → actions, in the events and actions of poricov.agent.events —
EchoMachine answers pings, PingMachine measures round trips, CounterMachine stands in for an
agent's Metrics. Used by tests/runtime and poricov.runtime.bench.zenoh; `poricov run/agent` use
the real core.
"""
from __future__ import annotations

from dataclasses import dataclass

import msgpack

from poricov.agent.events import (CancelTimer, CommandReceived, Log, MessageReceived, PeerJoined, PeerLeft, Publish,
                                  SetTimer, Stop, Subscribe, TimerFired)


class DecodeError(ValueError):
    """Bytes that are not a Ping; `reason` names why (counted by the transport)."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason


@dataclass(frozen=True)
class Ping:
    sender: int  # agent id of the publisher
    seq: int  # round-trip number
    pad: bytes = b""  # filler to a realistic message size


class TinyCodec:
    """Codec for Ping only: msgpack [1, sender, seq, pad]."""

    DecodeError = DecodeError

    @staticmethod
    def encode(message: Ping) -> bytes:
        return msgpack.packb([1, message.sender, message.seq, message.pad], use_bin_type=True)

    @staticmethod
    def decode(data: bytes) -> Ping:
        try:
            obj = msgpack.unpackb(data, raw=False)
        except Exception as exc:  # msgpack raises several types on garbage
            raise DecodeError("malformed", type(exc).__name__) from None
        if not isinstance(obj, list) or len(obj) != 4:
            raise DecodeError("shape")
        if obj[0] != 1:
            raise DecodeError("version", repr(obj[0]))
        if not (isinstance(obj[1], int) and isinstance(obj[2], int) and isinstance(obj[3], bytes)):
            raise DecodeError("types")
        return Ping(obj[1], obj[2], obj[3])


def ping_key(swarm: str, sender: int) -> str:
    return f"poricov/{swarm}/ping/{sender}"


def pong_key(swarm: str, sender: int) -> str:
    return f"poricov/{swarm}/pong/{sender}"


class EchoMachine:
    """Answers every Ping on poricov/<swarm>/ping/* with the same seq on pong/<id>; logs peers."""

    codec = TinyCodec

    def __init__(self, swarm: str, agent_id: int, pad: int = 180):
        self.swarm, self.id, self.pad = swarm, agent_id, bytes(pad)

    def start(self, now: float) -> list:
        return [Subscribe(f"poricov/{self.swarm}/ping/*")]

    def handle(self, event, now: float) -> list:
        match event:
            case MessageReceived(message=m):
                return [Publish(pong_key(self.swarm, self.id), Ping(self.id, m.seq, self.pad))]
            case PeerJoined() | PeerLeft():
                return [_peer_log(event)]
        return []


def _peer_log(event: PeerJoined | PeerLeft) -> Log:
    return Log("info", type(event).__name__, {"peer": event.agent_id})


class PingMachine:
    """Sends Ping seq 0, 1, … one at a time to `target`; records each round trip.

    auto: the first PeerJoined(target) starts warmup + rounds pings, then the machine logs the
    figures and emits Stop. Otherwise each CommandReceived(("run", n)) runs n more round trips
    and emits BlockDone (interleaved benchmarks). The round trip is measured on the driver's
    clock: from the handle() that published ping k to the handle() that received pong k — so it
    includes both ends' callback, queue, core and codec.
    """

    codec = TinyCodec

    def __init__(self, swarm: str, agent_id: int, target: int, rounds: int = 200, pad: int = 180,
                 warmup: int = 20, retry_s: float = 0.2, auto: bool = True):
        self.swarm, self.id, self.target = swarm, agent_id, target
        self.rounds, self.warmup, self.retry_s, self.pad, self.auto = rounds, warmup, retry_s, bytes(pad), auto
        self.seq = -1
        self.stop_at = 0
        self.sent_at = 0.0
        self.rtts: list[float] = []

    def start(self, now: float) -> list:
        return [Subscribe(pong_key(self.swarm, self.target))]

    def _send(self, now: float) -> list:
        self.sent_at = now
        return [Publish(ping_key(self.swarm, self.id), Ping(self.id, self.seq, self.pad)),
                SetTimer("retry", self.retry_s)]

    def handle(self, event, now: float) -> list:
        match event:
            case PeerJoined(agent_id=peer) if self.auto and peer == self.target and self.seq < 0:
                self.seq, self.stop_at = 0, self.warmup + self.rounds
                return [_peer_log(event)] + self._send(now)
            case CommandReceived(command=("run", n)):
                self.seq = max(self.seq, 0)
                self.stop_at = self.seq + int(n)
                return self._send(now)
            case TimerFired(name="retry") if 0 <= self.seq < self.stop_at:
                return self._send(now)  # first pings may beat the peer's subscription
            case MessageReceived(message=m) if m.seq == self.seq and self.seq < self.stop_at:
                return self._pong(now)
            case PeerJoined() | PeerLeft():
                return [_peer_log(event)]
        return []

    def _pong(self, now: float) -> list:
        if self.seq >= self.warmup or not self.auto:
            self.rtts.append(now - self.sent_at)
        self.seq += 1
        if self.seq < self.stop_at:
            return self._send(now)
        if not self.auto:
            return [CancelTimer("retry"), BlockDone()]
        s = sorted(self.rtts)
        return [CancelTimer("retry"),
                Log("info", "rtt", {"n": len(s), "median_s": s[len(s) // 2], "p90_s": s[int(0.9 * len(s))],
                                    "min_s": s[0]}),
                Stop("converged")]


@dataclass(frozen=True)
class BlockDone:
    """Fixture action: a commanded block of round trips is complete."""


def echo_machine(ctx) -> EchoMachine:
    """Factory for `python -m poricov.runtime.node.process --machine poricov.runtime.bench.echo_core:echo_machine`."""
    return EchoMachine(ctx.swarm, ctx.agent_id)


def ping_machine(ctx) -> PingMachine:
    """Factory: pings agent `ctx.options['target']` (default 1) `rounds` times, then stops."""
    o = ctx.options
    return PingMachine(ctx.swarm, ctx.agent_id, int(o.get("target", 1)), rounds=int(o.get("rounds", 200)))


class CounterMachine:
    """Publishes Ping(id, round) on poricov/<swarm>/metrics/<id> every `period_s`, `rounds`
    times, then stops: a stand-in for an agent's round-by-round Metrics (supervisor tests)."""

    codec = TinyCodec

    def __init__(self, swarm: str, agent_id: int, rounds: int = 100, period_s: float = 0.02):
        self.swarm, self.id, self.rounds, self.period_s = swarm, agent_id, rounds, period_s
        self.round = 0

    def start(self, now: float) -> list:
        return [SetTimer("round", self.period_s)]

    def handle(self, event, now: float) -> list:
        match event:
            case TimerFired(name="round"):
                out = [Publish(f"poricov/{self.swarm}/metrics/{self.id}", Ping(self.id, self.round))]
                self.round += 1
                return out + ([Stop("converged")] if self.round >= self.rounds else [SetTimer("round", self.period_s)])
            case PeerJoined() | PeerLeft():
                return [_peer_log(event)]
        return []

    def report(self) -> dict:
        return {"rounds": self.round}


def counter_machine(ctx) -> CounterMachine:
    o = ctx.options
    return CounterMachine(ctx.swarm, ctx.agent_id, rounds=int(o.get("rounds", 100)),
                          period_s=float(o.get("period_s", 0.02)))
