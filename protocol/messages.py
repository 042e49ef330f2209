"""The vocabulary agents, supervisor and recorder speak: one frozen record per exchange.

Every message is `Envelope` + body (pykka: transport metadata in an envelope, not in the body):
the first field `env` of every message is the Envelope; the body fields follow. `round` and
`epoch` live in the envelope only (the `round` property reads it); each message's docstring
says what its round means. Messages compare equal field by field (arrays by value) and are not
hashable. Construction coerces arrays to their wire dtype and makes them read-only; it does not
validate ranges — `poricov.protocol.codec.encode` and `decode` do (one validator, both directions), so
a message that cannot be decoded can never be sent.

Agent ids are the paper's 1-based ids (≥ 1); envelope sender 0 means "not an agent" (the
supervisor, a recorder, a test harness).
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

PROTOCOL_VERSION = 1
"""Wire version; decode rejects every other value (UnknownVersionError)."""

SUPERVISOR_ID = 0
"""Envelope sender of messages that do not come from an agent."""

ROLES = ("agent", "supervisor", "recorder")
COMMAND_ACTIONS = ("start", "stop", "fault")


@dataclass(frozen=True)
class Envelope:
    """Transport metadata carried by every message."""

    version: int
    """Protocol version (PROTOCOL_VERSION)."""
    swarm: str
    """Swarm id: the <swarm> of the key space; 1–64 chars of [A-Za-z0-9_-]."""
    sender: int
    """Sender's agent id (≥ 1), or SUPERVISOR_ID (0) for non-agents."""
    epoch: int
    """Sender's ring epoch: 0 at the start of coverage, +1 at every ring re-link (≥ 0)."""
    round: int
    """Round the message belongs to (≥ 0); the meaning is per message type."""


def envelope(swarm: str, sender: int, round: int = 0, epoch: int = 0) -> Envelope:
    """An Envelope of the current PROTOCOL_VERSION."""
    return Envelope(PROTOCOL_VERSION, swarm, int(sender), int(epoch), int(round))


WIRE_DTYPES: dict[str, np.dtype] = {"<f8": np.dtype("<f8"), "<i8": np.dtype("<i8")}
"""The array dtypes of the wire (ARRAYS values), parsed once: messages are built every round."""


class _Message:
    """Base of all messages: array-aware equality, the `round` shortcut, array coercion."""

    TYPE: ClassVar[str]
    ARRAYS: ClassVar[dict[str, str]] = {}  # field → wire dtype ('<f8' or '<i8')

    env: Envelope

    def __post_init__(self):
        for name, dtype in self.ARRAYS.items():
            v = getattr(self, name)
            if v is None:
                continue
            a = np.array(v, dtype=WIRE_DTYPES[dtype], copy=True)
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def round(self) -> int:
        return self.env.round

    def __eq__(self, other: Any) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if a is None or b is None or not (a.shape == b.shape and np.array_equal(a, b)):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


# -- discovery -----------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Hello(_Message):
    """Announce: "I am env.sender, this is my role and what I can do". round 0.

    Agents publish it on start, again on a timer while discovering, and in reply to every Hello
    from a peer they did not know (so late joiners learn everyone)."""

    TYPE: ClassVar[str] = "hello"
    env: Envelope
    role: str = "agent"
    """One of ROLES."""
    capabilities: tuple[str, ...] = ()
    """Short feature tags (e.g. "lockstep", "map.reference"); ≤ 32 tags of ≤ 64 chars."""


# -- distributed mapping (Alg. 3) ----------------------------------------------------------
@dataclass(frozen=True, eq=False)
class PatchAssignment(_Message):
    """Patch `patch` of S is mapped by agent `owner`. round = mapping iteration (0 at assignment)."""

    TYPE: ClassVar[str] = "patch_assignment"
    ARRAYS: ClassVar[dict[str, str]] = {"vertices": "<i8"}
    env: Envelope
    patch: int
    """Patch id (≥ 0)."""
    owner: int
    """Agent id (≥ 1) that maps this patch."""
    vertices: np.ndarray
    """(k,) int64 mesh vertex indices of the patch (≥ 0)."""
    neighbours: tuple[int, ...] = ()
    """Ids (≥ 0) of the patches sharing an interface with this one."""


@dataclass(frozen=True, eq=False)
class MapData(_Message):
    """One agent's contribution to exchange `seq` of the distributed patch pipeline (agent.
    patch_map_phase): the record of patch/piece `slot` (a poricov.mapper.patches.messages record, or a
    replicated solution block), flattened into an int64 `header` and a float64 `data` stream,
    cut into `parts` messages when large. round = seq."""

    TYPE: ClassVar[str] = "map_data"
    ARRAYS: ClassVar[dict[str, str]] = {"header": "<i8", "data": "<f8"}
    env: Envelope
    attempt: int
    """Map attempt (≥ 0): 0 with every agent mapping, else a digest of the agents left out
    (poricov.agent.patch_map_phase.attempt_of); messages of other attempts are kept apart."""
    seq: int
    """Exchange number (≥ 0) in the pipeline's fixed sequence of exchanges."""
    stage: str
    """The exchange's stage name (≤ 128 chars), checked against the receiver's own."""
    slot: int
    """Patch or piece id (≥ 0) whose record this is; −1: no record (a progress marker)."""
    reply: bool
    """A re-send answering a peer that is behind (never answered in turn)."""
    part: int
    """0 ≤ part < parts: which cut of the header/data streams this message carries."""
    parts: int
    """Number of messages the record is cut into (≥ 1)."""
    header: np.ndarray
    """(h,) int64 layout and integer fields of the record (this part's cut)."""
    data: np.ndarray
    """(d,) float64 float fields of the record (this part's cut), finite."""
    excluded: tuple[int, ...] = ()
    """Agent ids (≥ 1) whose patches the sender's attempt deals to others: every failure the
    sender has seen or heard of (receivers take the union, so the swarm agrees on one attempt)."""


# -- virtual centre (Prop. 3.1) ------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class CentreConsensus(_Message):
    """ĉ_j at consensus round env.round (ĉ_j^r, the value the sender's neighbours average)."""

    TYPE: ClassVar[str] = "centre"
    ARRAYS: ClassVar[dict[str, str]] = {"value": "<f8"}
    env: Envelope
    value: np.ndarray
    """(2,) float64 estimate ĉ_j of the virtual centre in Ξ (finite)."""
    residual: float
    """Sender's last step |ĉ_j^r − ĉ_j^{r−1}| (0 for a leader), ≥ 0."""
    leader: bool
    """The sender knows c* (its sector touches the outer circle)."""
    done: bool
    """Final value: the sender has left the consensus; neighbours use `value` for every later round."""


# -- ring and partition (Alg. 1, eq. 5) -----------------------------------------------------
@dataclass(frozen=True, eq=False)
class RingMembership(_Message):
    """The sender's view of the ring at epoch env.epoch, from round env.round on."""

    TYPE: ClassVar[str] = "ring"
    env: Envelope
    ids: tuple[int, ...]
    """Alive agent ids (≥ 1, distinct) in ring (counter-clockwise) order; non-empty."""
    removed: tuple[int, ...] = ()
    """Ids (≥ 1) removed since the previous epoch (Appendix F re-link)."""


@dataclass(frozen=True, eq=False)
class PartitionState(_Message):
    """ψ_i^t, the sender's bar phase at round t = env.round — and, from agents that send both in
    one message (one publication per round instead of two), its position p̂_i^t."""

    TYPE: ClassVar[str] = "partition"
    ARRAYS: ClassVar[dict[str, str]] = {"p_xi": "<f8"}
    env: Envelope
    psi: float
    """ψ_i^t in [0, 2π)."""
    m: float | None = None
    """m_i^{t−1}: the sector workload the sender measured in the previous round (None at t = 0); ≥ 0."""
    p_xi: np.ndarray | None = None
    """(2,) float64 p̂_i^t in Ξ (|p̂| ≤ 1), the same value a Position of this round carries; None
    (absent on the wire) when the position travels in its own Position message."""


@dataclass(frozen=True, eq=False)
class Position(_Message):
    """The sender's position at round t = env.round."""

    TYPE: ClassVar[str] = "position"
    ARRAYS: ClassVar[dict[str, str]] = {"p_xi": "<f8", "p_s": "<f8"}
    env: Envelope
    p_xi: np.ndarray
    """(2,) float64 p̂_i^t in Ξ (|p̂| ≤ 1)."""
    p_s: np.ndarray | None = None
    """(3,) float64 p_i^t = τ⁻¹(p̂_i^t) on S — sent with the final state (round = iterations) only;
    None in the per-round messages (peers use p̂) and when the agent has no inverse map."""


# -- Algorithm 2 ---------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class EpisodeCost(_Message):
    """J^k of episode k of Algorithm 2, evaluated whole by the sender (episodes are shared out
    over the ring; each is evaluated by one agent on its full model). round 0."""

    TYPE: ClassVar[str] = "episode_cost"
    env: Envelope
    k: int
    """Episode, 1 ≤ k ≤ K."""
    K: int
    """K*, the number of episodes (≥ 1)."""
    cost: float
    """J^k = J(p̂ after T_ε rounds of episode k), finite, ≥ 0."""


@dataclass(frozen=True, eq=False)
class EpisodeChoice(_Message):
    """The sender's result of the min-consensus: k* = argmin_k J^k (lowest k on ties). round 0."""

    TYPE: ClassVar[str] = "episode_choice"
    env: Envelope
    k_star: int
    """Winning episode, 1 ≤ k_star ≤ K."""
    K: int
    """K* (≥ 1)."""
    cost: float
    """J^{k*}, finite, ≥ 0."""


# -- supervisor and recorder ---------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Command(_Message):
    """A supervisor order. action "start" | "stop" | "fault"; for "fault", `kind` names the fault
    and `params` its settings (e.g. kind "kill", params {"at_round": 200}). round 0."""

    TYPE: ClassVar[str] = "command"
    env: Envelope
    action: str
    """One of COMMAND_ACTIONS."""
    kind: str = ""
    """Fault kind ("" unless action is "fault"); ≤ 64 chars."""
    params: dict[str, int | float | str | bool] = field(default_factory=dict)
    """≤ 64 settings; keys ≤ 64 chars, values finite numbers, bools or strings ≤ 256 chars."""


@dataclass(frozen=True, eq=False)
class Metrics(_Message):
    """Numbers the sender reports at round env.round (free-form; the recorder writes them)."""

    TYPE: ClassVar[str] = "metrics"
    env: Envelope
    values: dict[str, int | float]
    """≤ 256 entries; keys ≤ 64 chars of [A-Za-z0-9_.-], values finite numbers."""


MESSAGE_TYPES: dict[str, type] = {
    cls.TYPE: cls
    for cls in (Hello, PatchAssignment, MapData, CentreConsensus, RingMembership, PartitionState, Position,
                EpisodeCost, EpisodeChoice, Command, Metrics)
}
"""Wire type tag → message class."""
