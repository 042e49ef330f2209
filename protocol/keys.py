"""Key expressions of a swarm: every key lives under poricov/<swarm>/…, so two swarms never mix.

  key                                         message               published by
  ------------------------------------------  --------------------  ------------------------------
  poricov/<swarm>/agent/<id>/hello            Hello                 agent <id> (start, timer, reply)
  poricov/<swarm>/agent/<id>/centre           CentreConsensus       agent <id>, each consensus round
  poricov/<swarm>/agent/<id>/partition        PartitionState        agent <id>, each coverage round (ψ, p̂)
  poricov/<swarm>/agent/<id>/position         Position              agent <id>, its final state (p̂, p on S)
  poricov/<swarm>/agent/<id>/episode/cost     EpisodeCost           agent <id>, per episode it evaluates
  poricov/<swarm>/agent/<id>/episode/choice   EpisodeChoice         agent <id>, once (min-consensus)
  poricov/<swarm>/agent/<id>/map             MapData               agent <id>, each patch-pipeline exchange
  poricov/<swarm>/agent/<id>/map/final       MapData               agent <id>: final τ, requests, attempt beacons
  poricov/<swarm>/patch/<patch>/assignment    PatchAssignment       patch owner / supervisor
  poricov/<swarm>/ring                        RingMembership        every agent, on each re-link
  poricov/<swarm>/cmd/<id>                    Command               supervisor → agent <id>
  poricov/<swarm>/cmd/all                     Command               supervisor → every agent
  poricov/<swarm>/metrics/<id>                Metrics               agent <id> (recorder listens)
  poricov/<swarm>/alive/<id>                  (liveliness token)    agent <id>'s session

<swarm> is 1–64 chars of [A-Za-z0-9_-]; <id> a decimal agent id ≥ 1; <patch> a decimal ≥ 0.
Wildcards follow Zenoh: `*` is one chunk, `**` any number of chunks (`key_matches`).
`parse_key` turns a key back into a `ParsedKey`; a key outside poricov/ or of another swarm
raises ForeignKeyError, a malformed one MalformedKeyError (both KeyExprError, a ValueError).
"""
from __future__ import annotations

import re
from dataclasses import dataclass

ROOT = "poricov"
SWARM_RE = re.compile(r"^[A-Za-z0-9_-]{1,64}$")

AGENT_KINDS = {
    "hello": "hello",
    "centre": "centre",
    "partition": "partition",
    "position": "position",
    "episode_cost": "episode/cost",
    "episode_choice": "episode/choice",
    "map_data": "map",
    "map_final": "map/final",
}
"""Kind name → key suffix under agent/<id>/; the kind names equal the message TYPE tags, except
map_final (MapData too: the few messages an agent without a patch still listens to)."""
PATCH_KINDS = {"patch_assignment": "assignment"}

KIND_MESSAGE = {
    "hello": "hello", "centre": "centre", "partition": "partition", "position": "position",
    "episode_cost": "episode_cost", "episode_choice": "episode_choice", "map_data": "map_data",
    "map_final": "map_data",
    "patch_assignment": "patch_assignment", "ring": "ring",
    "cmd": "command", "metrics": "metrics", "alive": None,
}
"""Key kind → TYPE tag of the message that key carries (None: liveliness, no payload)."""


class KeyExprError(ValueError):
    """A key expression that is not one of ours."""


class ForeignKeyError(KeyExprError):
    """The key is outside poricov/ or belongs to another swarm."""


class MalformedKeyError(KeyExprError):
    """The key is under poricov/<swarm>/ but matches no row of the table."""


def _swarm(swarm: str) -> str:
    if not isinstance(swarm, str) or not SWARM_RE.match(swarm):
        raise MalformedKeyError(f"swarm id {swarm!r} must be 1–64 characters of [A-Za-z0-9_-].")
    return swarm


def _agent(agent_id: int) -> str:
    if isinstance(agent_id, bool) or not isinstance(agent_id, int) or agent_id < 1:
        raise MalformedKeyError(f"agent id {agent_id!r} must be an integer ≥ 1.")
    return str(agent_id)


def _patch(patch: int) -> str:
    if isinstance(patch, bool) or not isinstance(patch, int) or patch < 0:
        raise MalformedKeyError(f"patch id {patch!r} must be an integer ≥ 0.")
    return str(patch)


def swarm_prefix(swarm: str) -> str:
    return f"{ROOT}/{_swarm(swarm)}"


def agent_key(swarm: str, agent_id: int, kind: str) -> str:
    """poricov/<swarm>/agent/<id>/<suffix of kind> (kind in AGENT_KINDS)."""
    if kind not in AGENT_KINDS:
        raise MalformedKeyError(f"unknown agent key kind {kind!r}; known: {', '.join(AGENT_KINDS)}.")
    return f"{swarm_prefix(swarm)}/agent/{_agent(agent_id)}/{AGENT_KINDS[kind]}"


def agent_wildcard(swarm: str, kind: str) -> str:
    """poricov/<swarm>/agent/*/<suffix>: the kind from every agent."""
    if kind not in AGENT_KINDS:
        raise MalformedKeyError(f"unknown agent key kind {kind!r}; known: {', '.join(AGENT_KINDS)}.")
    return f"{swarm_prefix(swarm)}/agent/*/{AGENT_KINDS[kind]}"


def patch_key(swarm: str, patch: int, kind: str) -> str:
    """poricov/<swarm>/patch/<patch>/assignment (kind patch_assignment)."""
    if kind not in PATCH_KINDS:
        raise MalformedKeyError(f"unknown patch key kind {kind!r}; known: {', '.join(PATCH_KINDS)}.")
    return f"{swarm_prefix(swarm)}/patch/{_patch(patch)}/{PATCH_KINDS[kind]}"


def ring_key(swarm: str) -> str:
    return f"{swarm_prefix(swarm)}/ring"


def cmd_key(swarm: str, agent_id: int | str) -> str:
    """poricov/<swarm>/cmd/<id>, or cmd/all for agent_id == "all"."""
    return f"{swarm_prefix(swarm)}/cmd/{'all' if agent_id == 'all' else _agent(agent_id)}"  # type: ignore[arg-type]


def metrics_key(swarm: str, agent_id: int) -> str:
    return f"{swarm_prefix(swarm)}/metrics/{_agent(agent_id)}"


def alive_key(swarm: str, agent_id: int) -> str:
    """Liveliness token key of one agent."""
    return f"{swarm_prefix(swarm)}/alive/{_agent(agent_id)}"


def alive_wildcard(swarm: str) -> str:
    return f"{swarm_prefix(swarm)}/alive/*"


def swarm_wildcard(swarm: str) -> str:
    """Everything of one swarm (the recorder's subscription)."""
    return f"{swarm_prefix(swarm)}/**"


@dataclass(frozen=True)
class ParsedKey:
    """A key of the table, taken apart. kind is a KIND_MESSAGE key; agent / patch when present."""

    swarm: str
    kind: str
    agent: int | None = None
    patch: int | None = None
    all_agents: bool = False
    """True for cmd/all."""

    @property
    def message_type(self) -> str | None:
        """TYPE tag of the message this key carries (None for liveliness)."""
        return KIND_MESSAGE[self.kind]


def _int_chunk(text: str, key: str, what: str, minimum: int) -> int:
    if not text.isdigit() or (len(text) > 1 and text[0] == "0") or len(text) > 12:
        raise MalformedKeyError(f"key {key!r}: {what} {text!r} is not a decimal integer.")
    v = int(text)
    if v < minimum:
        raise MalformedKeyError(f"key {key!r}: {what} {v} must be ≥ {minimum}.")
    return v


_AGENT_SUFFIX = {v: k for k, v in AGENT_KINDS.items()}
_PATCH_SUFFIX = {v: k for k, v in PATCH_KINDS.items()}


def parse_key(key: str, swarm: str | None = None) -> ParsedKey:
    """Take a concrete key (no wildcards) apart; with `swarm`, a key of another swarm is foreign."""
    if not isinstance(key, str):
        raise MalformedKeyError(f"key {key!r} is not a string.")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != ROOT:
        raise ForeignKeyError(f"key {key!r} is not under {ROOT}/<swarm>/.")
    sw = parts[1]
    if not SWARM_RE.match(sw):
        raise MalformedKeyError(f"key {key!r}: swarm id {sw!r} must be 1–64 characters of [A-Za-z0-9_-].")
    if swarm is not None and sw != swarm:
        raise ForeignKeyError(f"key {key!r} belongs to swarm {sw!r}, not {swarm!r}.")
    rest = parts[2:]
    head = rest[0]
    if head == "agent" and len(rest) >= 3:
        agent = _int_chunk(rest[1], key, "agent id", 1)
        suffix = "/".join(rest[2:])
        if suffix in _AGENT_SUFFIX:
            return ParsedKey(sw, _AGENT_SUFFIX[suffix], agent=agent)
    elif head == "patch" and len(rest) == 3:
        patch = _int_chunk(rest[1], key, "patch id", 0)
        if rest[2] in _PATCH_SUFFIX:
            return ParsedKey(sw, _PATCH_SUFFIX[rest[2]], patch=patch)
    elif head == "ring" and len(rest) == 1:
        return ParsedKey(sw, head)
    elif head == "cmd" and len(rest) == 2:
        if rest[1] == "all":
            return ParsedKey(sw, "cmd", all_agents=True)
        return ParsedKey(sw, "cmd", agent=_int_chunk(rest[1], key, "agent id", 1))
    elif head in ("metrics", "alive") and len(rest) == 2:
        return ParsedKey(sw, head, agent=_int_chunk(rest[1], key, "agent id", 1))
    raise MalformedKeyError(f"key {key!r} matches no key of the table (poricov.protocol.keys docstring).")


def key_matches(expr: str, key: str) -> bool:
    """Does the key expression `expr` (with Zenoh `*` / `**` chunks) match the concrete `key`?"""
    e, k = expr.split("/"), key.split("/")

    def match(i: int, j: int) -> bool:
        if i == len(e):
            return j == len(k)
        if e[i] == "**":
            return any(match(i + 1, jj) for jj in range(j, len(k) + 1))
        if j == len(k):
            return False
        return (e[i] == "*" or e[i] == k[j]) and match(i + 1, j + 1)

    return match(0, 0)
