"""MapData payloads: the patch pipeline's records (poricov.mapper.patches.messages, and a finished
agent's τ) as an int64 header and a float64 data array — bit-exact both ways, every defect of a
peer's message a ValueError (poricov.agent.patch_map_phase counts and drops it)."""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


def _record_types() -> list[type]:
    from poricov.mapper.patches import messages as m
    from poricov.mapper.patches.algorithm3 import Block

    return [m.InterfaceValues, m.NormalEquations, m.SimilarityEstimate, m.SchurContribution, m.InterfaceSolution,
            m.PartialSums, Block, FinalMap]


@dataclass(frozen=True)
class FinalMap:
    """A finished agent's τ, for a peer that restarted after it finished (adopted as is)."""

    sender: int
    W: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    norm: np.ndarray  # (ς re, ς im, rotation, energy, iterations)


_INT, _F8, _I8, _C16 = 0, 1, 2, 3


def encode_records(records: list) -> tuple[np.ndarray, np.ndarray]:
    """Records (dataclasses of ints and float64/int64/complex128 arrays) → int64 header, float64 data."""
    types = _record_types()
    head: list[int] = [len(records)]
    ints: list[np.ndarray] = []
    data: list[np.ndarray] = []
    for r in records:
        fs = fields(r)
        head += [types.index(type(r)), len(fs)]
        for f in fs:
            v = getattr(r, f.name)
            if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
                head += [_INT, int(v)]
                continue
            a = np.asarray(v)
            if a.dtype.kind == "c":
                tag, flat = _C16, np.ascontiguousarray(a, dtype=np.complex128).view(np.float64).ravel()
            elif a.dtype.kind in "iu":
                tag, flat = _I8, None
            else:
                tag, flat = _F8, np.ascontiguousarray(a, dtype=np.float64).ravel()
            head += [tag, a.ndim, *a.shape]
            if tag == _I8:
                head.append(len(ints))
                ints.append(np.ascontiguousarray(a, dtype=np.int64).ravel())
            else:
                data.append(flat)
    header = np.concatenate([np.array(head, np.int64)] + ints) if ints else np.array(head, np.int64)
    return header, (np.concatenate(data) if data else np.zeros(0))


def decode_records(header: np.ndarray, data: np.ndarray) -> list:
    """Inverse of encode_records; ValueError on any inconsistency (a malformed peer message)."""
    types = _record_types()
    h = np.asarray(header, np.int64)
    pos, dpos = 1, 0
    if h.size < 1 or not 0 <= h[0] <= 1 << 16:
        raise ValueError("map record header: bad record count.")
    pending = []  # (record index, field name, shape, int array index)

    def take(k=1):
        nonlocal pos
        if pos + k > h.size:
            raise ValueError("map record header is truncated.")
        out = h[pos : pos + k]
        pos += k
        return out

    recs = []
    for _ in range(int(h[0])):
        kind, nf = (int(x) for x in take(2))
        if not 0 <= kind < len(types):
            raise ValueError(f"map record kind {kind} is unknown.")
        cls = types[kind]
        fs = fields(cls)
        if nf != len(fs):
            raise ValueError(f"map record {cls.__name__} has {nf} fields, expected {len(fs)}.")
        vals = {}
        for f in fs:
            tag = int(take()[0])
            if tag == _INT:
                vals[f.name] = int(take()[0])
                continue
            if tag not in (_F8, _I8, _C16):
                raise ValueError(f"map record field tag {tag} is unknown.")
            ndim = int(take()[0])
            if not 0 <= ndim <= 4:
                raise ValueError("map record array rank out of range.")
            shape = tuple(int(x) for x in take(ndim))
            if any(s < 0 for s in shape):
                raise ValueError("map record array shape is negative.")
            size = int(np.prod(shape)) if shape else 1
            if tag == _I8:
                pending.append((len(recs), f.name, shape, int(take()[0])))
                vals[f.name] = None
                continue
            k = size * (2 if tag == _C16 else 1)
            if dpos + k > data.size:
                raise ValueError("map record data is truncated.")
            a = np.array(data[dpos : dpos + k])
            dpos += k
            vals[f.name] = (a.view(np.complex128) if tag == _C16 else a).reshape(shape)
        recs.append((cls, vals))
    if dpos != data.size:
        raise ValueError("map record data has trailing values.")
    # int arrays follow the layout in the header, in order
    for ri, name, shape, idx in pending:
        size = int(np.prod(shape)) if shape else 1
        if pos + size > h.size:
            raise ValueError("map record int arrays are truncated.")
        recs[ri][1][name] = np.array(h[pos : pos + size]).reshape(shape)
        pos += size
    if pos != h.size:
        raise ValueError("map record header has trailing values.")
    return [cls(**vals) for cls, vals in recs]
