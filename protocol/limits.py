"""The wire's numeric limits, in one place: what poricov.protocol.codec checks and
poricov.protocol.fastpath checks again, in straight-line code, for the per-round message."""
from __future__ import annotations

import math

MAX_MESSAGE_BYTES = 1 << 20
"""Largest payload decode accepts (1 MiB; the patch pipeline cuts its MapData into parts well under it)."""
MAX_INT = 1 << 62
"""Largest epoch, round and other counter on the wire."""
MAX_SENDER = 1 << 31
"""Largest envelope sender id."""
TWO_PI = 2.0 * math.pi
"""Phases ψ lie in [0, 2π)."""
XI_MAX_NORM = 1.0 + 1e-9
"""|p̂| ≤ 1 for a point of Ξ, with slack for the map's rounding (PartitionState, Position)."""
