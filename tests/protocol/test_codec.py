"""Codec: every message round-trips bit-exactly; anything else raises a DecodeError with a reason."""
from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.protocol import codec
from poricov.protocol.codec import (
    DecodeError, EncodeError, MalformedError, NonFiniteError, OversizeError, RangeError, SchemaError,
    ShapeError, UnknownTypeError, UnknownVersionError, decode, encode,
)
from poricov.protocol.messages import (
    MESSAGE_TYPES, CentreConsensus, Command, EpisodeChoice, EpisodeCost, Envelope, Hello, MapData, Metrics,
    PartitionState, PatchAssignment, Position, RingMembership, envelope,
)

ENV = envelope("swarm-1", 3, round=17, epoch=2)


def examples():
    """One (or two) instances of every message type, with awkward values (ψ just under 2π, -0.0, …)."""
    return [
        Hello(ENV, role="agent", capabilities=("lockstep", "map.reference")),
        Hello(envelope("s", 0), role="supervisor"),
        PatchAssignment(ENV, patch=0, owner=3, vertices=np.arange(5), neighbours=(1, 4)),
        PatchAssignment(ENV, patch=2, owner=5, vertices=np.zeros(0, int)),
        MapData(ENV, attempt=0, seq=17, stage="laplacian: Schur complements", slot=3, reply=False, part=0, parts=2,
                header=np.array([4, -1, 1 << 40]), data=np.array([0.1, -0.0, 1e-300])),
        MapData(ENV, attempt=2, seq=0, stage="x", slot=-1, reply=True, part=0, parts=1,
                header=np.zeros(0, int), data=np.zeros(0)),
        CentreConsensus(ENV, value=np.array([0.1, -0.2]), residual=1e-12, leader=False, done=True),
        RingMembership(ENV, ids=(1, 2, 3, 5, 6), removed=(4,)),
        PartitionState(ENV, psi=math.nextafter(2 * math.pi, 0), m=1.0477),
        PartitionState(envelope("s", 1), psi=0.0, m=None),
        PartitionState(ENV, psi=1.5, m=0.25, p_xi=np.array([0.3, -0.5])),
        Position(ENV, p_xi=np.array([0.3, -0.5]), p_s=np.array([1.0, 2.0, 3.0])),
        Position(ENV, p_xi=np.array([0.0, 1.0]), p_s=None),
        EpisodeCost(ENV, k=3, K=30, cost=0.9307357948547086),
        EpisodeChoice(ENV, k_star=1, K=3, cost=0.93),
        Command(envelope("s", 0), action="fault", kind="kill", params={"at_round": 40, "note": "x", "p": 0.5, "on": True}),
        Command(envelope("s", 0), action="stop"),
        Metrics(ENV, values={"m": 1.5, "u": 0.0, "agents": 4, "centre.residual": 1e-12}),
    ]


def test_every_message_type_has_an_example():
    assert {type(m).TYPE for m in examples()} == set(MESSAGE_TYPES)


@pytest.mark.parametrize("msg", examples(), ids=lambda m: type(m).__name__)
def test_round_trip_is_exact(msg):
    back = decode(encode(msg))
    assert type(back) is type(msg)
    assert back == msg
    assert back.env == msg.env
    for name, arr in type(msg).ARRAYS.items():
        a, b = getattr(msg, name), getattr(back, name)
        if a is not None:
            assert a.tobytes() == b.tobytes()  # bit-identical (−0.0, denormals)
            assert not b.flags.writeable


def test_floats_arrive_bit_identical():
    x = 0.1 + 0.2
    back = decode(encode(PartitionState(ENV, psi=x, m=math.pi / 3)))
    assert back.psi.hex() == x.hex() and back.m.hex() == (math.pi / 3).hex()


def _raw(msg) -> dict:
    return msgpack.unpackb(encode(msg), raw=False)


def _pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def test_unknown_version_rejected():
    obj = _raw(examples()[0])
    for v in (0, 2, 99, "1", True, None):
        obj["v"] = v
        with pytest.raises(UnknownVersionError) as err:
            decode(_pack(obj))
        assert err.value.reason == "version"


def test_encode_refuses_other_versions():
    msg = Hello(Envelope(2, "s", 1, 0, 0))
    with pytest.raises(EncodeError, match="version"):
        encode(msg)


def test_oversize_rejected_before_parsing():
    with pytest.raises(OversizeError) as err:
        decode(b"\x00" * (codec.MAX_MESSAGE_BYTES + 1))
    assert err.value.reason == "oversize"


def test_encode_refuses_oversize():
    msg = MapData(ENV, attempt=0, seq=0, stage="x", slot=0, reply=False, part=0, parts=1, header=np.zeros(0, int),
                  data=np.zeros(codec.MAX_MESSAGE_BYTES // 8))  # 1 MiB of floats, plus the rest
    with pytest.raises(EncodeError, match="MAX_MESSAGE_BYTES"):
        encode(msg)


def test_unknown_type_and_schema_errors():
    obj = _raw(examples()[0])
    obj["t"] = "pickle"
    with pytest.raises(UnknownTypeError):
        decode(_pack(obj))
    obj = _raw(PartitionState(ENV, psi=1.0))
    obj["b"]["extra"] = 1
    with pytest.raises(SchemaError, match="unknown fields"):
        decode(_pack(obj))
    obj = _raw(PartitionState(ENV, psi=1.0))
    del obj["b"]["psi"]
    with pytest.raises(SchemaError, match="missing"):
        decode(_pack(obj))
    obj = _raw(PartitionState(ENV, psi=1.0))
    obj["b"]["psi"] = "1.0"
    with pytest.raises(SchemaError):
        decode(_pack(obj))


@pytest.mark.parametrize("field,value,error", [
    ("psi", 2 * math.pi, RangeError), ("psi", -1e-300, RangeError), ("psi", float("nan"), NonFiniteError),
    ("psi", float("inf"), NonFiniteError), ("m", -1.0, RangeError), ("psi", True, SchemaError),
])
def test_partition_ranges(field, value, error):
    obj = _raw(PartitionState(ENV, psi=1.0, m=1.0))
    obj["b"][field] = value
    with pytest.raises(error) as err:
        decode(_pack(obj))
    assert isinstance(err.value, DecodeError) and isinstance(err.value, ValueError)


@pytest.mark.parametrize("env,error", [
    (["s", -1, 0, 0], RangeError), (["s", 1, -1, 0], RangeError), (["s", 1, 0, -5], RangeError),
    (["bad/swarm", 1, 0, 0], RangeError), (["", 1, 0, 0], RangeError), (["s", 1.0, 0, 0], SchemaError),
    (["s", 1, 0], SchemaError),
])
def test_envelope_ranges(env, error):
    obj = _raw(PartitionState(ENV, psi=1.0))
    obj["e"] = env
    with pytest.raises(error):
        decode(_pack(obj))


def test_array_shape_dtype_and_finiteness():
    good = _raw(Position(ENV, p_xi=np.array([0.1, 0.2])))
    bad_shape = dict(good, b=dict(good["b"], p_xi=["<f8", [3], np.zeros(3).tobytes()]))
    with pytest.raises(ShapeError):
        decode(_pack(bad_shape))
    short = dict(good, b=dict(good["b"], p_xi=["<f8", [2], b"\x00" * 15]))
    with pytest.raises(ShapeError, match="bytes"):
        decode(_pack(short))
    wrong_dtype = dict(good, b=dict(good["b"], p_xi=["<f4", [2], np.zeros(2, "<f4").tobytes()]))
    with pytest.raises(SchemaError, match="dtype"):
        decode(_pack(wrong_dtype))
    nan = dict(good, b=dict(good["b"], p_xi=["<f8", [2], np.array([np.nan, 0.0]).tobytes()]))
    with pytest.raises(NonFiniteError):
        decode(_pack(nan))
    outside = dict(good, b=dict(good["b"], p_xi=["<f8", [2], np.array([0.9, 0.9]).tobytes()]))
    with pytest.raises(RangeError, match="norm"):
        decode(_pack(outside))


def test_shared_dimensions_must_agree():
    """A dimension named in two fields' shapes (the schemas' _array(dtype, ("k", 2))) has one length."""
    dims: dict = {}
    codec._array("<i8", ("k",))(["<i8", [3], np.arange(3).tobytes()], "b.vertices", dims)
    with pytest.raises(ShapeError, match="k = 3"):
        codec._array("<f8", ("k", 2))(["<f8", [2, 2], np.zeros(4).tobytes()], "b.coords", dims)


def test_cross_field_ranges():
    with pytest.raises(EncodeError, match="exceeds K"):
        encode(EpisodeCost(ENV, k=4, K=3, cost=1.0))
    with pytest.raises(EncodeError, match="repeated"):
        encode(RingMembership(ENV, ids=(1, 2, 2)))
    with pytest.raises(EncodeError, match="range"):
        encode(RingMembership(ENV, ids=(0, 1)))
    with pytest.raises(EncodeError):
        encode(RingMembership(ENV, ids=()))
    with pytest.raises(EncodeError, match="not finite"):
        encode(Metrics(ENV, values={"x": float("nan")}))
    with pytest.raises(EncodeError):
        encode(Command(ENV, action="explode"))


def test_non_messages_refused():
    with pytest.raises(EncodeError):
        encode({"v": 1})
    with pytest.raises(MalformedError):
        decode("not bytes")  # type: ignore[arg-type]


def test_ext_types_and_pickle_never_decoded():
    import pickle

    with pytest.raises(DecodeError):
        decode(pickle.dumps(examples()[0]))
    with pytest.raises(MalformedError):
        decode(msgpack.packb(msgpack.ExtType(1, b"abc")))


@settings(max_examples=600, deadline=None)
@given(st.binary(max_size=512))
def test_random_bytes_only_raise_decode_error(data):
    try:
        decode(data)
    except DecodeError as err:
        assert err.reason in {"oversize", "malformed", "version", "type", "schema", "shape", "nonfinite", "range"}


_leaf = st.one_of(st.none(), st.booleans(), st.integers(-2**70, 2**70), st.floats(allow_nan=True),
                  st.text(max_size=8), st.binary(max_size=40))
_tree = st.recursive(_leaf, lambda c: st.one_of(st.lists(c, max_size=4),
                                                st.dictionaries(st.text(max_size=6), c, max_size=4)), max_leaves=12)


@settings(max_examples=600, deadline=None)
@given(st.sampled_from(examples()), st.data())
def test_mutated_messages_only_raise_decode_error(msg, data):
    """Structurally valid msgpack with one part of a real message replaced by junk."""
    obj = _raw(msg)
    where = data.draw(st.sampled_from(["v", "t", "e", "b", "field", "envfield"]))
    junk = data.draw(_tree)
    if where == "field" and obj["b"]:
        obj["b"][data.draw(st.sampled_from(sorted(obj["b"])))] = junk
    elif where == "envfield":
        obj["e"][data.draw(st.integers(0, 3))] = junk
    elif where in ("v", "t", "e", "b"):
        obj[where] = junk
    try:
        payload = _pack(obj)
    except (OverflowError, ValueError, TypeError):
        return  # msgpack cannot even write it
    try:
        out = decode(payload)
    except DecodeError:
        return
    assert encode(out)  # whatever decodes is itself a valid, sendable message


@settings(max_examples=300, deadline=None)
@given(st.floats(0, 2 * math.pi, exclude_max=True), st.one_of(st.none(), st.floats(0, 1e6)),
       st.integers(0, 2**40), st.integers(0, 2**20), st.integers(1, 2**31))
def test_partition_round_trip_property(psi, m, rnd, epoch, sender):
    msg = PartitionState(envelope("p", sender, rnd, epoch), psi=psi, m=m)
    assert decode(encode(msg)) == msg


def test_map_data_ranges():
    ok = MapData(ENV, attempt=0, seq=1, stage="s", slot=0, reply=False, part=0, parts=1,
                 header=np.zeros(2, int), data=np.ones(3))
    assert decode(encode(ok)) == ok
    import dataclasses

    for change, error in [(dict(part=1), RangeError), (dict(parts=0), RangeError), (dict(slot=-2), RangeError),
                          (dict(stage=""), RangeError), (dict(seq=-1), RangeError),
                          (dict(data=np.array([np.nan])), NonFiniteError)]:
        with pytest.raises(EncodeError):
            encode(dataclasses.replace(ok, **change))
        raw = msgpack.unpackb(encode(ok), raw=False)
        for k, v in change.items():
            raw["b"][k] = codec._wire(np.asarray(v, dtype=float)) if k == "data" else v
        with pytest.raises(error):
            decode(msgpack.packb(raw, use_bin_type=True))


def test_partition_position_field_is_optional_on_the_wire_and_validated():
    """PartitionState.p_xi (ψ and p̂ in one message): left out of the body when None, a body
    without it decodes (p_xi None); when present it is checked like Position.p_xi."""
    plain = _raw(PartitionState(ENV, psi=1.0, m=0.5))
    assert set(plain["b"]) == {"psi", "m"}
    assert decode(_pack(plain)).p_xi is None
    both = PartitionState(ENV, psi=1.0, m=0.5, p_xi=np.array([0.1, -0.2]))
    raw = _raw(both)
    assert set(raw["b"]) == {"psi", "m", "p_xi"}
    got = decode(encode(both))
    assert got == both and got.p_xi.tobytes() == np.array([0.1, -0.2]).tobytes()
    for bad, error in ((["<f8", [2], np.array([0.9, 0.9]).tobytes()], RangeError),
                       (["<f8", [2], np.array([np.inf, 0.0]).tobytes()], NonFiniteError),
                       (["<f8", [3], np.zeros(3).tobytes()], ShapeError), ("x", SchemaError)):
        with pytest.raises(error):
            decode(_pack(dict(raw, b=dict(raw["b"], p_xi=bad))))
    with pytest.raises(EncodeError):
        encode(PartitionState(ENV, psi=1.0, p_xi=np.array([2.0, 0.0])))
    with pytest.raises(SchemaError, match="missing"):  # only OMITTABLE fields may be absent
        decode(_pack(dict(plain, b={"psi": 1.0})))
