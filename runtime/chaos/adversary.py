"""The adversary: well-formed messages with wrong content, made from the swarm's own live traffic.

DESIGN §7 — a message that decodes is not therefore true. A stranger on the swarm's endpoints
hears what the agents publish (poricov/<swarm>/**), keeps a sample (Adversary.capture: the
recent payloads of every key, and an older one now and then), and publishes mutated copies:

  forged_sender     an agent key's payload with another agent's id as sender (plain mode:
                    anyone may write any sender) — the key names the real one: sender_mismatch
  replay            an old payload, verbatim, on its own key: a round (or view) long gone
  future_round      a payload moved 10**6 rounds ahead: outside every round window
  absurd_number     a finite number no agent could send: ψ = 1e300, p̂ = (1e300, 0), an epoch
                    past the wire's largest (the codec's range checks)
  view_without      a member's ring view with one member left out — a view that disagrees with
                    ours (the protocol's recovery: the left-out agent leaves and re-joins, or the
                    disagreement is counted); not in DEFAULT_MUTATIONS (below)
  assignment_wrong  a PatchAssignment whose vertices are not the patch's (a decomposition that
                    disagrees with ours; heard only by agents in the patch map phase)
  mapdata_contradiction  a MapData part whose stream contradicts the others' (parts disagree)
  hello_forged      a Hello on one agent's key in another's name: sender_mismatch

Out of the model in plain mode, and so never sent: a copy on the sender's own key, in its
round window and in range (indistinguishable from the sender: secure mode's certificates and
access control are the answer, docs/security.md), and commands (the supervisor's key; the
same answer). Every payload carries the tag adversary.<mutation> (poricov.runtime.node.session.TAG_PREFIX),
so each agent's link counts what it received of them.
"""
from __future__ import annotations

import random
import threading
import time
from collections import deque
from typing import Iterator

import msgpack

from poricov.runtime.node.session import TAG_PREFIX

MUTATIONS = ("forged_sender", "replay", "future_round", "absurd_number", "view_without", "assignment_wrong",
             "mapdata_contradiction", "hello_forged")
DEFAULT_MUTATIONS = tuple(m for m in MUTATIONS if m != "view_without")
"""What the nemesis sends: view_without is out of the plain-mode model (the ring key does not name
its sender, so a member's forged view is indistinguishable from its own); a storm of them wedged a
lockstep ring (nemesis seed 2: an agent waiting for two members' rounds for good) — secure mode is
the answer; Adversary(mutations=MUTATIONS) sends it anyway."""
RECENT = 32  # recent payloads kept per key
OLD = 8  # older payloads kept per key (one every OLD_EVERY_S)
OLD_EVERY_S = 5.0
MAX_KEYS = 2048  # keys sampled (a forged flood of new keys cannot grow us without bound)
AHEAD = 10 ** 6


def _key_agent(key: str) -> int | None:
    """The agent id of poricov/<swarm>/agent/<id>/…, else None."""
    parts = key.split("/")
    if len(parts) >= 4 and parts[2] == "agent" and parts[3].isdigit():
        return int(parts[3])
    return None


class Adversary:
    """Capture the swarm's traffic and make mutated copies of it (module docstring).

    capture(key, payload) is the Zenoh callback (cheap: two deque appends under a lock);
    mutations(rng, ids) yields (key, payload, tag) forever, cycling through `mutations`."""

    def __init__(self, swarm: str, mutations=DEFAULT_MUTATIONS, clock=time.monotonic):
        unknown = set(mutations) - set(MUTATIONS)
        if unknown:
            raise ValueError(f"unknown adversary mutations {sorted(unknown)}; known: {', '.join(MUTATIONS)}")
        self.swarm, self.mutation_names, self.clock = swarm, tuple(mutations), clock
        self._recent: dict[str, deque] = {}
        self._old: dict[str, deque] = {}
        self._old_t: dict[str, float] = {}
        self._lock = threading.Lock()
        self.captured = 0
        self.made: dict[str, int] = {}

    # -- listening ------------------------------------------------------------------------
    def capture(self, key: str, payload: bytes) -> None:
        """Keep a sample of what the swarm publishes (the agents' keys and the ring key)."""
        if "/metrics/" in key or "/runtime/" in key or "/cmd/" in key:
            return
        now = self.clock()
        with self._lock:
            q = self._recent.get(key)
            if q is None:
                if len(self._recent) >= MAX_KEYS:
                    return
                q = self._recent[key] = deque(maxlen=RECENT)
                self._old[key] = deque(maxlen=OLD)
                self._old_t[key] = now
            q.append(payload)
            if now - self._old_t[key] >= OLD_EVERY_S:
                self._old_t[key] = now
                self._old[key].append(payload)
            self.captured += 1

    def _sample(self, rng: random.Random, want: str, old: bool = False) -> tuple[str, dict, bytes] | None:
        """A captured payload of message type `want` (decoded to its wire map), or None."""
        with self._lock:
            pool = [(k, p) for k, q in (self._old if old else self._recent).items() for p in list(q)[-4:]]
        rng.shuffle(pool)
        for key, payload in pool[:64]:
            try:
                d = msgpack.unpackb(payload, raw=False)
            except Exception:  # noqa: BLE001 — a payload someone else forged
                continue
            if isinstance(d, dict) and d.get("t") == want and isinstance(d.get("e"), list) and len(d["e"]) == 4:
                return key, d, payload
        return None

    # -- making ---------------------------------------------------------------------------
    def mutations(self, rng: random.Random, ids) -> Iterator[tuple[str, bytes, str]]:
        """(key, payload, tag) forever, one mutation after the other (those that have nothing to
        mutate yet are skipped this time round)."""
        ids = sorted(int(i) for i in ids)
        while True:
            made = False
            for name in self.mutation_names:
                got = getattr(self, "_" + name)(rng, ids)
                if got is not None:
                    made = True
                    self.made[name] = self.made.get(name, 0) + 1
                    key, payload = got
                    yield key, payload, f"adversary.{name}"
            if not made:
                yield "", b"", ""  # nothing captured yet: the caller waits

    @staticmethod
    def _pack(d: dict) -> bytes:
        return msgpack.packb(d, use_bin_type=True)

    def _forged_sender(self, rng, ids):
        for want in ("partition", "position"):
            got = self._sample(rng, want)
            if got is None:
                continue
            key, d, _ = got
            real = _key_agent(key)
            others = [i for i in ids if i != real]
            if real is None or not others:
                continue
            d["e"][1] = rng.choice(others)
            return key, self._pack(d)
        return None

    def _replay(self, rng, ids):
        got = self._sample(rng, rng.choice(("partition", "ring", "position", "hello")), old=True)
        return None if got is None else (got[0], got[2])

    def _future_round(self, rng, ids):
        got = self._sample(rng, rng.choice(("partition", "position", "ring")))
        if got is None:
            return None
        key, d, _ = got
        d["e"][3] = int(d["e"][3]) + AHEAD
        return key, self._pack(d)

    def _absurd_number(self, rng, ids):
        got = self._sample(rng, "partition")
        if got is None:
            return None
        key, d, _ = got
        what = rng.randrange(3)
        if what == 0:
            d["b"]["psi"] = 1e300
        elif what == 1:
            d["b"]["p_xi"] = ["<f8", [2], _f8(1e300, 0.0)]
        else:
            d["e"][2] = (1 << 62) + 1
        return key, self._pack(d)

    def _view_without(self, rng, ids):
        got = self._sample(rng, "ring")
        if got is None:
            return None
        key, d, _ = got
        members = list(d["b"].get("ids") or [])
        if d["b"].get("removed") or len(members) < 3:
            return None
        sender = d["e"][1]
        drop = rng.choice([i for i in members if i != sender])
        d["b"]["ids"] = [i for i in members if i != drop]
        return key, self._pack(d)

    def _assignment_wrong(self, rng, ids):
        got = self._sample(rng, "patch_assignment")
        if got is not None:
            key, d, _ = got
            v = d["b"].get("vertices")
            if isinstance(v, list) and len(v) == 3 and isinstance(v[2], (bytes, bytearray)) and len(v[2]) >= 16:
                raw = bytes(v[2])
                v[2] = raw[8:] + raw[:8]  # the same vertices, rolled by one: not the patch's order
                return key, self._pack(d)
        a = rng.choice(ids) if ids else 1
        d = {"v": 1, "t": "patch_assignment", "e": [self.swarm, a, 0, 0],
             "b": {"patch": 0, "owner": a, "vertices": ["<i8", [3], _i8(2, 1, 0)], "neighbours": [1]}}
        return f"poricov/{self.swarm}/patch/0/assignment", self._pack(d)

    def _mapdata_contradiction(self, rng, ids):
        got = self._sample(rng, "map_data")
        if got is not None:
            key, d, _ = got
            d["b"]["parts"] = int(d["b"].get("parts", 1)) + 1  # a part count the others do not have
            return key, self._pack(d)
        a = rng.choice(ids) if ids else 1
        d = {"v": 1, "t": "map_data", "e": [self.swarm, a, 0, 0],
             "b": {"attempt": 0, "seq": 0, "stage": "boundary", "slot": 0, "reply": True, "part": 1, "parts": 2,
                   "header": ["<i8", [1], _i8(7)], "data": ["<f8", [1], _f8(0.5)], "excluded": []}}
        return f"poricov/{self.swarm}/agent/{a}/map", self._pack(d)

    def _hello_forged(self, rng, ids):
        got = self._sample(rng, "hello")
        if got is None:
            return None
        key, d, _ = got
        real = _key_agent(key)
        others = [i for i in ids if i != real]
        if real is None or not others:
            return None
        d["e"][1] = rng.choice(others)
        return key, self._pack(d)


def _f8(*values: float) -> bytes:
    import struct

    return struct.pack(f"<{len(values)}d", *values)


def _i8(*values: int) -> bytes:
    import struct

    return struct.pack(f"<{len(values)}q", *values)


def tagged(tag: str) -> bytes:
    """The attachment of a fault injector's payload with expected counter / mutation `tag`."""
    return TAG_PREFIX + tag.encode()
