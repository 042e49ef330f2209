"""msgpack codec of poricov.protocol.messages: encode(message) -> bytes, decode(bytes) -> message.

Wire form (one msgpack map, never pickle):
    {"v": PROTOCOL_VERSION, "t": TYPE tag, "e": [swarm, sender, epoch, round], "b": {field: value}}
numpy arrays travel as [dtype, shape, raw bytes] with dtype '<f8' or '<i8'
(little-endian, C order), so floats arrive bit-identical — lockstep equality depends on it.

Decoding checks, in order: size (≤ MAX_MESSAGE_BYTES, and msgpack container limits), msgpack
well-formedness, version, type tag, the exact field set (OMITTABLE fields may be absent: None),
then every field's type, array
dtype/shape (shared dimensions agree), finiteness and range. Every failure raises a subclass of
DecodeError(ValueError) whose `reason` is a short machine-readable tag, for per-reason drop
counters:
    oversize  malformed  version  type  schema  shape  nonfinite  range
`encode` runs the same field checks and raises EncodeError, so nothing undecodable is sent.
The per-round PartitionState goes through poricov.protocol.fastpath first: the same decisions in
straight-line code, accept-only (anything it does not accept is decided here).
"""
from __future__ import annotations

import math
import re
from dataclasses import fields
from typing import Any

import msgpack
import numpy as np

from poricov.protocol import fastpath
from poricov.protocol.keys import SWARM_RE as _SWARM_RE
from poricov.protocol.limits import MAX_INT, MAX_MESSAGE_BYTES, MAX_SENDER, TWO_PI, XI_MAX_NORM
from poricov.protocol.messages import (
    COMMAND_ACTIONS, MESSAGE_TYPES, PROTOCOL_VERSION, ROLES, WIRE_DTYPES as _DTYPES, Envelope, PartitionState,
)

_NAME_RE = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


class DecodeError(ValueError):
    """A payload that is not a valid message; `reason` is the counter tag."""

    reason = "malformed"

    def __init__(self, text: str):
        super().__init__(text)


class OversizeError(DecodeError):
    reason = "oversize"


class MalformedError(DecodeError):
    reason = "malformed"


class UnknownVersionError(DecodeError):
    reason = "version"


class UnknownTypeError(DecodeError):
    reason = "type"


class SchemaError(DecodeError):
    """Missing, extra or ill-typed field."""

    reason = "schema"


class ShapeError(DecodeError):
    reason = "shape"


class NonFiniteError(DecodeError):
    reason = "nonfinite"


class RangeError(DecodeError):
    reason = "range"


class EncodeError(ValueError):
    """The message cannot be sent: a field fails the same check decode applies."""


# -- field specs ---------------------------------------------------------------------------
# Each spec is a function (value, where, dims) -> python value, raising DecodeError subclasses.
def _int(lo: int = 0, hi: int = MAX_INT):
    def check(v, where, dims):
        if isinstance(v, bool) or not isinstance(v, int):
            raise SchemaError(f"{where} must be an integer, got {type(v).__name__}.")
        if not lo <= v <= hi:
            raise RangeError(f"{where} = {v} is out of range [{lo}, {hi}].")
        return int(v)
    return check


def _float(lo: float = -math.inf, hi: float = math.inf, hi_open: bool = False):
    def check(v, where, dims):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SchemaError(f"{where} must be a number, got {type(v).__name__}.")
        v = float(v)
        if not math.isfinite(v):
            raise NonFiniteError(f"{where} = {v} is not finite.")
        if v < lo or (v >= hi if hi_open else v > hi):
            raise RangeError(f"{where} = {v!r} is out of range [{lo}, {hi}{')' if hi_open else ']'}.")
        return v
    return check


def _bool(v, where, dims):
    if not isinstance(v, bool):
        raise SchemaError(f"{where} must be true or false, got {type(v).__name__}.")
    return v


def _str(maxlen: int = 64, choices: tuple[str, ...] | None = None, pattern: re.Pattern | None = None,
         allow_empty: bool = True):
    def check(v, where, dims):
        if not isinstance(v, str):
            raise SchemaError(f"{where} must be a string, got {type(v).__name__}.")
        if len(v) > maxlen or (not allow_empty and not v):
            raise RangeError(f"{where} must have 1..{maxlen} characters, got {len(v)}.")
        if choices is not None and v not in choices:
            raise RangeError(f"{where} = {v!r} is not one of {', '.join(choices)}.")
        if pattern is not None and not pattern.match(v):
            raise RangeError(f"{where} = {v!r} does not match {pattern.pattern}.")
        return v
    return check


def _optional(spec):
    def check(v, where, dims):
        return None if v is None else spec(v, where, dims)
    return check


def _ints(lo: int = 0, max_count: int = 10_000, distinct: bool = False, nonempty: bool = False):
    item = _int(lo, MAX_INT)

    def check(v, where, dims):
        if not isinstance(v, (list, tuple)):
            raise SchemaError(f"{where} must be a list of integers, got {type(v).__name__}.")
        if len(v) > max_count or (nonempty and not v):
            raise RangeError(f"{where} must have {1 if nonempty else 0}..{max_count} entries, got {len(v)}.")
        out = tuple(item(x, f"{where}[{i}]", dims) for i, x in enumerate(v))
        if distinct and len(set(out)) != len(out):
            raise RangeError(f"{where} = {list(out)} has repeated entries.")
        return out
    return check


def _strs(max_count: int = 32, maxlen: int = 64):
    item = _str(maxlen, allow_empty=False)

    def check(v, where, dims):
        if not isinstance(v, (list, tuple)):
            raise SchemaError(f"{where} must be a list of strings, got {type(v).__name__}.")
        if len(v) > max_count:
            raise RangeError(f"{where} must have ≤ {max_count} entries, got {len(v)}.")
        return tuple(item(x, f"{where}[{i}]", dims) for i, x in enumerate(v))
    return check


_GOOD_NAMES: set[str] = set()  # map keys that passed _NAME_RE (exact str objects only: see below)


def _mapping(values: tuple[type, ...], max_count: int):
    def check(v, where, dims):
        if not isinstance(v, dict):
            raise SchemaError(f"{where} must be a map, got {type(v).__name__}.")
        if len(v) > max_count:
            raise RangeError(f"{where} must have ≤ {max_count} entries, got {len(v)}.")
        out = {}
        for k, x in v.items():
            if k not in _GOOD_NAMES:
                if not isinstance(k, str) or not _NAME_RE.match(k):
                    raise SchemaError(f"{where} key {k!r} must be 1–64 characters of [A-Za-z0-9_.-].")
                if len(_GOOD_NAMES) < 4096:
                    _GOOD_NAMES.add(k)  # Metrics repeat the same few names every round
            w = f"{where}[{k!r}]"
            if isinstance(x, bool):
                if bool not in values:
                    raise SchemaError(f"{w} must be a number, got bool.")
                out[k] = x
            elif isinstance(x, (int, float)):
                if isinstance(x, float) and not math.isfinite(x):
                    raise NonFiniteError(f"{w} = {x} is not finite.")
                if isinstance(x, int) and not -MAX_INT <= x <= MAX_INT:
                    raise RangeError(f"{w} = {x} is out of range.")
                out[k] = x
            elif isinstance(x, str) and str in values:
                if len(x) > 256:
                    raise RangeError(f"{w} must have ≤ 256 characters.")
                out[k] = x
            else:
                raise SchemaError(f"{w} has type {type(x).__name__}; allowed: numbers{', bools, strings' if str in values else ''}.")
        return out
    return check


_SMALL = 16  # arrays up to this many entries are checked in plain Python (numpy's per-call cost dominates)
_ENCODING = "\0encode"  # dims key set by encode: the checked value is discarded, so no defensive copy


def _array(dtype: str, shape: tuple[int | str, ...], lo: float | None = None, hi: float | None = None,
           hi_open: bool = False, max_norm: float | None = None):
    """An array of wire dtype and shape; str entries of `shape` are dimensions shared by name."""
    want_dt = _DTYPES[dtype]

    def check(v, where, dims):
        if isinstance(v, np.ndarray):  # encode side
            a = v
            if a.dtype != want_dt:
                raise SchemaError(f"{where} must have dtype {dtype}, got {a.dtype.str}.")
        else:
            if not (isinstance(v, (list, tuple)) and len(v) == 3):
                raise SchemaError(f"{where} must be [dtype, shape, bytes].")
            dt, shp, raw = v
            if dt != dtype:
                raise SchemaError(f"{where} must have dtype {dtype}, got {dt!r}.")
            if (not isinstance(shp, (list, tuple)) or len(shp) != len(shape)
                    or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in shp)):
                raise ShapeError(f"{where} shape {shp!r} must be {len(shape)} non-negative integers.")
            if not isinstance(raw, bytes):
                raise SchemaError(f"{where} data must be bytes.")
            size = math.prod(shp) * want_dt.itemsize
            if size != len(raw):
                raise ShapeError(f"{where}: shape {list(shp)} needs {size} bytes, got {len(raw)}.")
            a = np.frombuffer(raw, dtype=want_dt).reshape(tuple(shp))
        if a.ndim != len(shape):
            raise ShapeError(f"{where} must have {len(shape)} dimensions, got shape {a.shape}.")
        for d, (want, got) in enumerate(zip(shape, a.shape)):
            if isinstance(want, str):
                if dims.setdefault(want, got) != got:
                    raise ShapeError(f"{where} axis {d} has length {got}, but {want} = {dims[want]} elsewhere.")
            elif want != got:
                raise ShapeError(f"{where} must have shape {shape}, got {a.shape}.")
        if a.size <= _SMALL:
            _check_small(a, where, lo, hi, hi_open, max_norm)
        else:
            if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
                raise NonFiniteError(f"{where} has non-finite entries.")
            if lo is not None and a.size and a.min() < lo:
                raise RangeError(f"{where} has entries < {lo}.")
            if hi is not None and a.size and (a.max() >= hi if hi_open else a.max() > hi):
                raise RangeError(f"{where} has entries {'≥' if hi_open else '>'} {hi}.")
            if max_norm is not None and a.size and np.max(np.linalg.norm(a.reshape(-1, a.shape[-1]), axis=1)) > max_norm:
                raise RangeError(f"{where} has a point of norm > {max_norm}.")
        if not a.flags.writeable or _ENCODING in dims:
            return a
        a = a.copy()
        a.setflags(write=False)
        return a
    return check


def _check_small(a: np.ndarray, where: str, lo, hi, hi_open: bool, max_norm) -> None:
    """The large-array checks of _array on Python numbers: same decisions (the norm is summed in
    numpy's order for rows this short), a tenth of the time for a 2- or 3-vector."""
    vals = a.ravel().tolist()
    if a.dtype.kind == "f" and not all(map(math.isfinite, vals)):
        raise NonFiniteError(f"{where} has non-finite entries.")
    if not vals:
        return
    if lo is not None and min(vals) < lo:
        raise RangeError(f"{where} has entries < {lo}.")
    if hi is not None and (max(vals) >= hi if hi_open else max(vals) > hi):
        raise RangeError(f"{where} has entries {'≥' if hi_open else '>'} {hi}.")
    if max_norm is not None:
        w = a.shape[-1] if a.ndim else 1
        for r in range(0, len(vals), w):
            acc = 0.0
            for x in vals[r:r + w]:
                acc += x * x
            if math.sqrt(acc) > max_norm:
                raise RangeError(f"{where} has a point of norm > {max_norm}.")


_id = _int(1, 1 << 31)
_patch = _int(0, 1 << 31)
_cost = _float(0.0)

SCHEMAS: dict[str, dict[str, Any]] = {
    "hello": {"role": _str(16, ROLES), "capabilities": _strs()},
    "patch_assignment": {"patch": _patch, "owner": _id, "vertices": _array("<i8", ("k",), lo=0),
                         "neighbours": _ints(0, 4096, distinct=True)},
    "map_data": {"attempt": _int(0), "seq": _int(0), "stage": _str(128, allow_empty=False), "slot": _int(-1, 1 << 31),
                 "reply": _bool, "part": _int(0, 1 << 20), "parts": _int(1, 1 << 20),
                 "header": _array("<i8", ("h",)), "data": _array("<f8", ("d",)),
                 "excluded": _ints(1, 100_000, distinct=True)},
    "centre": {"value": _array("<f8", (2,)), "residual": _float(0.0), "leader": _bool, "done": _bool},
    "ring": {"ids": _ints(1, 100_000, distinct=True, nonempty=True), "removed": _ints(1, 100_000, distinct=True)},
    "partition": {"psi": _float(0.0, TWO_PI, hi_open=True), "m": _optional(_float(0.0)),
                  "p_xi": _optional(_array("<f8", (2,), max_norm=XI_MAX_NORM))},
    "position": {"p_xi": _array("<f8", (2,), max_norm=XI_MAX_NORM), "p_s": _optional(_array("<f8", (3,)))},
    "episode_cost": {"k": _id, "K": _id, "cost": _cost},
    "episode_choice": {"k_star": _id, "K": _id, "cost": _cost},
    "command": {"action": _str(16, COMMAND_ACTIONS), "kind": _str(64),
                "params": _mapping((int, float, bool, str), 64)},
    "metrics": {"values": _mapping((int, float), 256)},
}


def _cross_checks(tag: str, body: dict[str, Any]):
    if tag == "episode_cost" and body["k"] > body["K"]:
        raise RangeError(f"episode k = {body['k']} exceeds K = {body['K']}.")
    if tag == "episode_choice" and body["k_star"] > body["K"]:
        raise RangeError(f"k_star = {body['k_star']} exceeds K = {body['K']}.")
    if tag == "map_data" and body["part"] >= body["parts"]:
        raise RangeError(f"map_data part = {body['part']} must be < parts = {body['parts']}.")


_ENVELOPE = (("swarm", _str(64, pattern=_SWARM_RE, allow_empty=False)), ("sender", _int(0, MAX_SENDER)),
             ("epoch", _int(0)), ("round", _int(0)))


OMITTABLE: dict[str, frozenset[str]] = {"partition": frozenset({"p_xi"})}
"""Optional fields that may be absent from the wire body: decoded as None, and left out by encode
when None (PartitionState.p_xi joined the message later; a body without it is still exact)."""


def _check_body(tag: str, raw: dict[str, Any], where: str, encoding: bool = False) -> dict[str, Any]:
    schema = SCHEMAS[tag]
    if raw.keys() != schema.keys():
        omit = OMITTABLE.get(tag, ())
        missing = [k for k in schema if k not in raw and k not in omit]
        extra = [k for k in raw if k not in schema]
        if missing or extra:
            raise SchemaError(f"{where}: missing fields {missing}, unknown fields {extra}.")
    dims: dict[str, int] = {_ENCODING: 0} if encoding else {}
    body = {k: spec(raw.get(k), f"{where}.{k}", dims) for k, spec in schema.items()}
    _cross_checks(tag, body)
    return body


# -- encode --------------------------------------------------------------------------------
def _wire(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        a = np.ascontiguousarray(v)
        return [a.dtype.str, list(a.shape), a.tobytes()]
    if isinstance(v, tuple):
        return [_wire(x) for x in v]
    if isinstance(v, dict):
        return {k: _wire(x) for k, x in v.items()}
    if isinstance(v, (bool, str)) or v is None:
        return v
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v


def encode(message) -> bytes:
    """The message as msgpack bytes; EncodeError if a field would not decode."""
    if type(message) is PartitionState:  # the per-round message: straight-line checks first
        data = fastpath.encode_partition(message)
        if data is not None:
            return data
    return encode_generic(message)


def encode_generic(message) -> bytes:
    """encode without poricov.protocol.fastpath (what the fast path must agree with)."""
    tag = getattr(type(message), "TYPE", None)
    if tag not in MESSAGE_TYPES or MESSAGE_TYPES[tag] is not type(message):
        raise EncodeError(f"{type(message).__name__} is not a protocol message.")
    env = message.env
    if not isinstance(env, Envelope):
        raise EncodeError(f"{tag}.env must be an Envelope, got {type(env).__name__}.")
    if env.version != PROTOCOL_VERSION:
        raise EncodeError(f"{tag}.env.version = {env.version!r}; this codec speaks version {PROTOCOL_VERSION}.")
    omit = OMITTABLE.get(tag, ())
    body = {f.name: _wire(getattr(message, f.name)) for f in fields(message)
            if f.name != "env" and not (f.name in omit and getattr(message, f.name) is None)}
    e = [_wire(getattr(env, name)) for name, _ in _ENVELOPE]
    try:
        for (name, spec), v in zip(_ENVELOPE, e):
            spec(v, f"{tag}.env.{name}", {})
        _check_body(tag, {k: (getattr(message, k) if isinstance(getattr(message, k), np.ndarray) else v)
                          for k, v in body.items()}, tag, encoding=True)
    except DecodeError as err:
        raise EncodeError(str(err)) from None
    data = msgpack.packb({"v": PROTOCOL_VERSION, "t": tag, "e": e, "b": body}, use_bin_type=True)
    if len(data) > MAX_MESSAGE_BYTES:
        raise EncodeError(f"{tag} encodes to {len(data)} bytes > MAX_MESSAGE_BYTES = {MAX_MESSAGE_BYTES}.")
    return data


# -- decode --------------------------------------------------------------------------------
def decode(data: bytes):
    """The message in `data`; raises a DecodeError subclass (module docstring) on any defect."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MalformedError(f"payload must be bytes, got {type(data).__name__}.")
    if len(data) > MAX_MESSAGE_BYTES:
        raise OversizeError(f"payload of {len(data)} bytes exceeds MAX_MESSAGE_BYTES = {MAX_MESSAGE_BYTES}.")
    try:
        obj = msgpack.unpackb(
            bytes(data), raw=False, strict_map_key=True, use_list=True,
            max_bin_len=MAX_MESSAGE_BYTES, max_str_len=1 << 16, max_array_len=1 << 17,
            max_map_len=1 << 12, max_ext_len=0,
        )
    except Exception as err:  # msgpack raises ValueError, TypeError, ExtraData, StackError, ...
        raise MalformedError(f"not a msgpack document: {type(err).__name__}: {err}") from None
    fast = fastpath.decode_partition(obj)  # the per-round message's plain form; None: not decided
    if fast is not None:
        return fast
    return decode_generic(obj)


def decode_generic(obj):
    """The message of a msgpack-decoded payload by the schema walk alone (decode's checks after
    msgpack, without poricov.protocol.fastpath; what the fast path must agree with)."""
    if not isinstance(obj, dict):
        raise MalformedError(f"payload must be a msgpack map, got {type(obj).__name__}.")
    if "v" not in obj:
        raise MalformedError("payload has no version field 'v'.")
    v = obj["v"]
    if isinstance(v, bool) or not isinstance(v, int) or v != PROTOCOL_VERSION:
        raise UnknownVersionError(f"protocol version {v!r} is not {PROTOCOL_VERSION}.")
    if set(obj) != {"v", "t", "e", "b"}:
        raise MalformedError(f"payload keys {sorted(map(str, obj))} must be exactly v, t, e, b.")
    tag = obj["t"]
    if not isinstance(tag, str) or tag not in MESSAGE_TYPES:
        raise UnknownTypeError(f"unknown message type {tag!r}.")
    e, b = obj["e"], obj["b"]
    if not isinstance(e, list) or len(e) != len(_ENVELOPE):
        raise SchemaError(f"{tag}.env must be [swarm, sender, epoch, round].")
    if not isinstance(b, dict):
        raise SchemaError(f"{tag} body must be a map.")
    env_vals = [spec(x, f"{tag}.env.{name}", {}) for (name, spec), x in zip(_ENVELOPE, e)]
    body = _check_body(tag, b, tag)
    env = Envelope(PROTOCOL_VERSION, *env_vals)
    return MESSAGE_TYPES[tag](env=env, **body)
