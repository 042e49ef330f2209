"""The attachment every rmw_zenoh sample carries (a subscriber drops a sample without one).

rmw_zenoh docs/design.md ("Publishers"): 8 bytes sequence number (int64, little-endian), 8 bytes
source timestamp (ns since the UNIX epoch, int64, little-endian), 1 byte the GID's length (16),
the 16 bytes of the publisher's GID — 33 bytes, what zenoh-ext's serializer writes for
(int64, int64, uint8[16]) (the length byte is its sequence prefix).
"""
from __future__ import annotations

import hashlib
import struct
from dataclasses import dataclass

GID_SIZE = 16
ATTACHMENT = struct.Struct("<qqB16s")
ATTACHMENT_SIZE = ATTACHMENT.size  # 33


@dataclass(frozen=True)
class Attachment:
    """sequence: the publisher's message counter (from 1); timestamp_ns: when it was published;
    gid: the publisher's 16-byte global id."""

    sequence: int
    timestamp_ns: int
    gid: bytes


def encode_attachment(sequence: int, timestamp_ns: int, gid: bytes) -> bytes:
    """The 33 attachment bytes of one sample."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(gid)}")
    return ATTACHMENT.pack(int(sequence), int(timestamp_ns), GID_SIZE, bytes(gid))


def decode_attachment(data: bytes) -> Attachment:
    """The attachment of a received sample; ValueError when it is not rmw_zenoh's."""
    data = bytes(data)
    if len(data) != ATTACHMENT_SIZE:
        raise ValueError(f"an rmw_zenoh attachment has {ATTACHMENT_SIZE} bytes, got {len(data)}")
    seq, ts, n, gid = ATTACHMENT.unpack(data)
    if n != GID_SIZE:
        raise ValueError(f"attachment GID length byte is {n}, not {GID_SIZE}")
    return Attachment(seq, ts, gid)


def gid_of(token: str) -> bytes:
    """A 16-byte GID for the entity whose liveliness token is `token`. rmw_zenoh hashes the
    token with XXH3-128; the GID is opaque to every reader (it only tells publishers apart), so a
    16-byte BLAKE2b of the same string serves."""
    return hashlib.blake2b(token.encode(), digest_size=GID_SIZE).digest()
