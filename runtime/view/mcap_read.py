"""Read a recording back: every message of an MCAP file as plain Python values — JSON channels
parsed, protobuf channels (the foxglove.* schemas) decoded with the FileDescriptorSet the file
carries — so a recording can be checked without protobuf installed (tests, scripts)."""
from __future__ import annotations

import json
import struct
from pathlib import Path
from typing import Iterator

from mcap.reader import make_reader

# descriptor.proto field numbers (FileDescriptorSet.file, FileDescriptorProto.{package,
# message_type}, DescriptorProto.{name, field, nested_type}, FieldDescriptorProto.{name, number,
# label, type, type_name})
_REPEATED = 3
_DOUBLE, _FLOAT, _MESSAGE, _STRING, _BYTES, _BOOL = 1, 2, 11, 9, 12, 8
_FIXED64 = {1: "<d", 6: "<Q", 16: "<q"}
_FIXED32 = {2: "<f", 7: "<I", 15: "<i"}
_SIGNED_VARINT = {3, 5, 17, 18}  # int64, int32, sint32, sint64


def _varint(b: bytes, i: int) -> tuple[int, int]:
    shift = out = 0
    while True:
        c = b[i]
        i += 1
        out |= (c & 0x7F) << shift
        if c < 0x80:
            return out, i
        shift += 7


def _fields(b: bytes) -> Iterator[tuple[int, int, object]]:
    """(field number, wire type, raw value) of one serialized message."""
    i = 0
    while i < len(b):
        key, i = _varint(b, i)
        num, wt = key >> 3, key & 7
        if wt == 0:
            v, i = _varint(b, i)
        elif wt == 1:
            v, i = b[i:i + 8], i + 8
        elif wt == 2:
            n, i = _varint(b, i)
            v, i = b[i:i + n], i + n
        elif wt == 5:
            v, i = b[i:i + 4], i + 4
        else:
            raise ValueError(f"protobuf wire type {wt} is not supported")
        yield num, wt, v


class ProtoDecoder:
    """Messages of a FileDescriptorSet (an MCAP protobuf schema's data) decoded to dicts."""

    def __init__(self, descriptor_set: bytes):
        self.types: dict[str, dict[int, tuple[str, int, int, str]]] = {}
        for num, _, file in _fields(descriptor_set):
            if num != 1:
                continue
            package = ""
            messages = []
            for n, _, v in _fields(file):
                if n == 2:
                    package = v.decode()
                elif n == 4:
                    messages.append(v)
            for m in messages:
                self._message(package, m)

    def _message(self, scope: str, data: bytes) -> None:
        name, fields, nested = "", {}, []
        for n, _, v in _fields(data):
            if n == 1:
                name = v.decode()
            elif n == 2:
                f = dict((k, x) for k, _, x in _fields(v))
                fields[f.get(3)] = (f.get(1, b"").decode(), f.get(4, 1), f.get(5, 0), f.get(6, b"").decode().lstrip("."))
            elif n == 3:
                nested.append(v)
        full = f"{scope}.{name}" if scope else name
        self.types[full] = fields
        for m in nested:
            self._message(full, m)

    def decode(self, type_name: str, data: bytes) -> dict:
        spec = self.types[type_name]
        out: dict = {}
        for num, wt, raw in _fields(data):
            if num not in spec:
                continue
            name, label, ftype, sub = spec[num]
            values = self._values(ftype, wt, raw, sub)
            if label == _REPEATED:
                out.setdefault(name, []).extend(values)
            else:
                out[name] = values[-1]
        for name, label, ftype, _ in spec.values():  # proto3 leaves defaults out of the bytes
            if name not in out:
                out[name] = [] if label == _REPEATED else None if ftype == _MESSAGE else "" if ftype == _STRING else 0
        return out

    def _values(self, ftype: int, wt: int, raw, sub: str) -> list:
        if ftype == _MESSAGE:
            return [self.decode(sub, raw)]
        if ftype == _STRING:
            return [raw.decode()]
        if ftype == _BYTES:
            return [bytes(raw)]
        if wt == 2:  # packed repeated scalars
            if ftype in _FIXED64:
                return list(struct.unpack(f"<{len(raw) // 8}{_FIXED64[ftype][1]}", raw))
            if ftype in _FIXED32:
                return list(struct.unpack(f"<{len(raw) // 4}{_FIXED32[ftype][1]}", raw))
            vals, i = [], 0
            while i < len(raw):
                v, i = _varint(raw, i)
                vals.append(self._scalar(ftype, v))
            return vals
        if wt == 1:
            return [struct.unpack(_FIXED64[ftype], raw)[0]]
        if wt == 5:
            return [struct.unpack(_FIXED32[ftype], raw)[0]]
        return [self._scalar(ftype, raw)]

    @staticmethod
    def _scalar(ftype: int, v: int):
        if ftype == _BOOL:
            return bool(v)
        if ftype in (17, 18):  # zigzag
            return (v >> 1) ^ -(v & 1)
        if ftype in _SIGNED_VARINT and v >= 1 << 63:
            return v - (1 << 64)
        return v


def read_messages(path: str | Path, topics=None) -> Iterator[tuple[str, int, object]]:
    """(topic, log_time ns, message) of every message in the file (of `topics` only, if given),
    in log-time order; JSON messages as parsed JSON, protobuf ones as dicts of their fields."""
    decoders: dict[int, ProtoDecoder] = {}
    with open(path, "rb") as f:
        for schema, channel, msg in make_reader(f).iter_messages(topics=topics, log_time_order=True):
            if channel.message_encoding == "json":
                yield channel.topic, msg.log_time, json.loads(msg.data)
            elif channel.message_encoding == "protobuf" and schema is not None:
                if schema.id not in decoders:
                    decoders[schema.id] = ProtoDecoder(schema.data)
                yield channel.topic, msg.log_time, decoders[schema.id].decode(schema.name, msg.data)
            else:
                yield channel.topic, msg.log_time, bytes(msg.data)
