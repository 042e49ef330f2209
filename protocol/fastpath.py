"""The per-round message's encode and decode without the generic schema walk: fast accept only.

Every cover round each agent encodes one PartitionState and decodes one from every ring
neighbour, on the round's critical path. poricov.protocol.codec checks a message by walking its schema
(~95 Python calls for an encode, as many for a decode): 13 µs each back to back, and ~60 µs each
in a running agent, where a round's compute has just evicted the interpreter's caches
(bench-runtime's in-agent figures). This module makes the same decisions for this one message
type in straight-line code.

The rule that keeps it safe: it only ever *accepts*. `encode_partition` returns the bytes or
None, `decode_partition` the message or None; None means "not the plain form this path knows",
and poricov.protocol.codec then runs the generic checks, which accept or raise their named errors. So
what is accepted, the bytes sent, the messages decoded and every error are the generic codec's
(tests/protocol/test_fastpath.py checks this against the generic path on hypothesis-generated
messages and payloads).
"""
from __future__ import annotations

import math
import struct

import msgpack
import numpy as np

from poricov.protocol.keys import SWARM_RE as _SWARM_RE  # the codec's envelope swarm pattern
from poricov.protocol.limits import MAX_INT as _MAX_INT, MAX_SENDER as _MAX_SENDER, TWO_PI as _TWO_PI, XI_MAX_NORM as _P_NORM
from poricov.protocol.messages import PROTOCOL_VERSION, WIRE_DTYPES, Envelope, PartitionState

TAG = PartitionState.TYPE
_XY = struct.Struct("<dd")
_F8 = WIRE_DTYPES["<f8"]
_new, _set = object.__new__, object.__setattr__
_good_swarms: set[str] = set()  # swarm ids that matched _SWARM_RE (one or two per process)


def _swarm_ok(s) -> bool:
    if type(s) is not str:
        return False
    if s in _good_swarms:
        return True
    if not _SWARM_RE.match(s):
        return False
    if len(_good_swarms) < 64:
        _good_swarms.add(s)
    return True


def _envelope_ok(swarm, sender, epoch, rnd) -> bool:
    return (type(sender) is int and type(epoch) is int and type(rnd) is int
            and 0 <= sender <= _MAX_SENDER and 0 <= epoch <= _MAX_INT and 0 <= rnd <= _MAX_INT
            and _swarm_ok(swarm))


def _psi_ok(psi) -> bool:
    return type(psi) is float and 0.0 <= psi < _TWO_PI  # (a NaN fails both comparisons)


def _m_ok(m) -> bool:
    return m is None or (type(m) is float and math.isfinite(m) and m >= 0.0)


def _xy_ok(x: float, y: float) -> bool:
    if not (math.isfinite(x) and math.isfinite(y)):
        return False
    acc = 0.0
    acc += x * x
    acc += y * y
    return not math.sqrt(acc) > _P_NORM  # the codec's own sum, in its order


def encode_partition(message) -> bytes | None:
    """PartitionState → the bytes poricov.protocol.codec.encode would produce, or None (let it decide)."""
    if type(message) is not PartitionState:
        return None
    env = message.env
    if type(env) is not Envelope or env.version != PROTOCOL_VERSION:
        return None
    swarm, sender, epoch, rnd = env.swarm, env.sender, env.epoch, env.round
    psi, m, p = message.psi, message.m, message.p_xi
    if not (_envelope_ok(swarm, sender, epoch, rnd) and _psi_ok(psi) and _m_ok(m)):
        return None
    body = {"psi": psi, "m": m}
    if p is not None:
        if type(p) is not np.ndarray or p.dtype != _F8 or p.shape != (2,):
            return None
        raw = p.tobytes()
        if not _xy_ok(*_XY.unpack(raw)):
            return None
        body["p_xi"] = ["<f8", [2], raw]
    return msgpack.packb({"v": PROTOCOL_VERSION, "t": TAG, "e": [swarm, sender, epoch, rnd], "b": body},
                         use_bin_type=True)


def decode_partition(obj) -> PartitionState | None:
    """A msgpack-decoded payload (the generic decoder's `obj`) → the PartitionState the generic
    checks would return, or None (let them decide: accept, or raise their named error)."""
    if type(obj) is not dict or len(obj) != 4 or obj.get("t") != TAG:
        return None
    v, e, b = obj.get("v"), obj.get("e"), obj.get("b")
    if type(v) is not int or v != PROTOCOL_VERSION or type(e) is not list or len(e) != 4 or type(b) is not dict:
        return None
    swarm, sender, epoch, rnd = e
    n = len(b)
    if not (_envelope_ok(swarm, sender, epoch, rnd) and (n == 2 or n == 3) and "psi" in b and "m" in b):
        return None
    psi, m = b["psi"], b["m"]
    if not (_psi_ok(psi) and _m_ok(m)):
        return None
    p = None
    if n == 3:
        w = b.get("p_xi")
        if w is None:
            return None
        if (type(w) is not list or len(w) != 3 or w[0] != "<f8" or type(w[1]) is not list or w[1] != [2]
                or type(w[1][0]) is not int or type(w[2]) is not bytes or len(w[2]) != 16):
            return None
        if not _xy_ok(*_XY.unpack(w[2])):
            return None
        p = np.frombuffer(w[2], dtype=_F8)  # over immutable bytes: read-only, as __post_init__ makes it
    msg = _new(PartitionState)  # every field checked above: no __post_init__ copy of p
    _set(msg, "env", Envelope(PROTOCOL_VERSION, swarm, sender, epoch, rnd))
    _set(msg, "psi", psi)
    _set(msg, "m", m)
    _set(msg, "p_xi", p)
    return msg
