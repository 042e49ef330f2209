"""poricov.protocol.fastpath agrees with the generic codec: same bytes, same messages, same errors."""
from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.protocol import codec, fastpath
from poricov.protocol.messages import PROTOCOL_VERSION, Envelope, PartitionState, envelope

ODD = st.one_of(  # values a field may hold on a foreign wire or in a hand-built message
    st.none(), st.booleans(), st.integers(-3, 3), st.integers(-(1 << 64), 1 << 64),
    st.floats(allow_nan=True, allow_infinity=True), st.sampled_from([0.0, -0.0, 2 * math.pi, math.nextafter(2 * math.pi, 0), 1e300]),
    st.text(max_size=70), st.binary(max_size=20), st.lists(st.integers(0, 3), max_size=3),
    st.sampled_from(["<f8", "<i8", "bench", "a" * 64, "a" * 65, "abc\n", ""]),
)
PSI = st.one_of(st.floats(0.0, 2 * math.pi, exclude_max=True), ODD)
M = st.one_of(st.none(), st.floats(0.0, 1e6), ODD)
SWARM = st.one_of(st.sampled_from(["bench", "s-1_x", "a" * 64]), st.text(max_size=66))
INT = st.one_of(st.integers(0, 1 << 31), st.integers(-5, 1 << 63), st.booleans())
XY = st.one_of(st.tuples(st.floats(-1, 1), st.floats(-1, 1)), st.tuples(st.floats(), st.floats()),
               st.sampled_from([(1.0, 0.0), (0.6, 0.8), (1.0 + 1e-9, 0.0), (1.0 + 2e-9, 0.0)]))


def _generic_encode(m):
    try:
        return codec.encode_generic(m)
    except codec.EncodeError as e:
        return type(e)


def _outcome(f, *a):
    try:
        return f(*a)
    except (codec.DecodeError, codec.EncodeError) as e:
        return type(e)


def _same(a, b) -> bool:
    if isinstance(a, type) or isinstance(b, type):
        return a is b
    return a == b and type(a) is type(b)


def test_the_plain_round_message_takes_the_fast_path_both_ways():
    m = PartitionState(envelope("bench", 2, round=17, epoch=1), psi=1.25, m=0.5, p_xi=np.array([0.1, -0.2]))
    data = fastpath.encode_partition(m)
    assert data is not None and data == codec.encode_generic(m) == codec.encode(m)
    obj = msgpack.unpackb(data, raw=False)
    back = fastpath.decode_partition(obj)
    assert back is not None and back == m == codec.decode_generic(obj) == codec.decode(data)
    assert not back.p_xi.flags.writeable
    first = PartitionState(envelope("bench", 2), psi=0.0)  # round 0: no m, no p̂ yet
    assert fastpath.encode_partition(first) == codec.encode_generic(first)
    assert fastpath.decode_partition(msgpack.unpackb(codec.encode(first), raw=False)) == first


@settings(max_examples=400, deadline=None)
@given(swarm=SWARM, sender=INT, epoch=INT, rnd=INT, psi=PSI, m=M, xy=st.one_of(st.none(), XY))
def test_encode_agrees_with_the_generic_codec(swarm, sender, epoch, rnd, psi, m, xy):
    env = Envelope(PROTOCOL_VERSION, swarm, sender, epoch, rnd)
    try:
        msg = PartitionState(env, psi=psi, m=m, p_xi=None if xy is None else np.array(xy))
    except (TypeError, ValueError):
        return  # not even a message (the constructor refuses the array)
    fast = fastpath.encode_partition(msg)
    generic = _generic_encode(msg)
    if fast is not None:
        assert fast == generic  # accepted: the generic codec sends exactly these bytes
    assert _same(_outcome(codec.encode, msg), generic)


def _wire(swarm="bench", sender=2, epoch=0, rnd=5, body=None, **outer):
    obj = {"v": PROTOCOL_VERSION, "t": "partition", "e": [swarm, sender, epoch, rnd],
           "b": body if body is not None else {"psi": 1.0, "m": 0.25, "p_xi": ["<f8", [2], np.array([0.3, 0.4]).tobytes()]}}
    obj.update(outer)
    return obj


@settings(max_examples=500, deadline=None)
@given(swarm=SWARM, sender=INT, epoch=INT, rnd=INT, psi=PSI, m=M, xy=st.one_of(st.none(), XY),
       p_form=st.sampled_from(["plain", "absent", "nil", "odd"]), odd=ODD, extra=st.booleans(),
       outer=st.sampled_from([{}, {"v": 2}, {"v": True}, {"t": "position"}, {"x": 1}]))
def test_decode_agrees_with_the_generic_codec(swarm, sender, epoch, rnd, psi, m, xy, p_form, odd, extra, outer):
    body = {"psi": psi, "m": m}
    if p_form == "plain" and xy is not None:
        body["p_xi"] = ["<f8", [2], np.array(xy, dtype="<f8").tobytes()]
    elif p_form == "nil":
        body["p_xi"] = None
    elif p_form == "odd":
        body["p_xi"] = odd
    if extra:
        body["extra"] = 1
    obj = _wire(swarm, sender, epoch, rnd, body, **outer)
    try:
        data = msgpack.packb(obj, use_bin_type=True)
    except (OverflowError, TypeError, ValueError):
        return  # msgpack cannot even carry it
    obj = msgpack.unpackb(data, raw=False)
    fast = fastpath.decode_partition(obj)
    generic = _outcome(codec.decode_generic, obj)
    if fast is not None:
        assert not isinstance(generic, type) and fast == generic  # accepted: the generic message
    assert _same(_outcome(codec.decode, data), generic)


@pytest.mark.parametrize("body, why", [
    ({"psi": 1, "m": 0.25}, "an integer ψ (valid; the generic path decides)"),
    ({"psi": 1.0, "m": 0}, "an integer m"),
    ({"psi": 1.0, "m": 0.25, "p_xi": ["<f8", [2.0], bytes(16)]}, "a float shape"),
    ({"psi": 1.0, "m": 0.25, "p_xi": ["<f8", [True, ], bytes(16)]}, "a bool shape"),
    ({"psi": 1.0, "m": 0.25, "p_xi": ["<f8", [1, 2], bytes(16)]}, "a (1, 2) array"),
    ({"psi": float("nan"), "m": 0.25}, "a NaN ψ"),
    ({"psi": 2 * math.pi, "m": 0.25}, "ψ = 2π"),
    ({"psi": 1.0, "m": -1e-300}, "a negative m"),
    ({"psi": 1.0, "m": 0.25, "p_xi": ["<f8", [2], np.array([1.0 + 2e-9, 0.0]).tobytes()]}, "|p̂| > 1 + 1e-9"),
])
def test_what_the_fast_path_leaves_to_the_generic_codec(body, why):
    obj = msgpack.unpackb(msgpack.packb(_wire(body=body), use_bin_type=True), raw=False)
    assert fastpath.decode_partition(obj) is None, why
    assert _same(_outcome(codec.decode, msgpack.packb(obj, use_bin_type=True)), _outcome(codec.decode_generic, obj))


def test_other_messages_never_take_it():
    from poricov.protocol.messages import Position
    pos = Position(envelope("bench", 1, round=3), p_xi=np.array([0.1, 0.2]))
    assert fastpath.encode_partition(pos) is None
    assert fastpath.decode_partition(msgpack.unpackb(codec.encode(pos), raw=False)) is None
    assert codec.decode(codec.encode(pos)) == pos
