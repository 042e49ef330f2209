"""The distributed map phase: the swarm computes τ between them by the patch pipeline (Alg. 3).

Every agent decomposes S the same way (poricov.mapper.patches.algorithm3.decomposition, as run_pipeline,
with N = the scenario's agents: same input, same decomposition) and runs the same script,
poricov.mapper.patches.algorithm3.map_surface, with an Exchange that is the network: the per-patch work of a
patch (disk/annulus map, private factorisation and Schur complement, reduced right-hand sides,
back-substitution, per-patch sums) is done only by the agent the decomposition assigns the
patch to, and each of the script's exchanges is one all-gather of MapData messages on
poricov/<swarm>/agent/<id>/map (poricov.protocol.messages.MapData): each agent publishes its own slots'
records and waits for every slot's. The small global steps (interface Cholesky solve, CG of the
similarity least squares, the Nelder–Mead of eq. tfm, the boundary Newton on the assembled
Dirichlet-to-Neumann matrix, untangling, normalisation) run on every agent from the same
received interface-sized data — the coordinator of a gather-and-broadcast scheme would compute
exactly these numbers and send them one round later — so every agent ends with the same τ, to the
last bit, and equal to poricov.mapper.patches.run_pipeline's (tests/agent/test_patch_map_phase.py).

The script is ordinary sequential code (it calls scipy's Nelder–Mead and the angle correction's
Levenberg–Marquardt loop, which call back into the exchanges), so it runs as a coroutine
(poricov.agent.patch_exchange): a worker thread that runs only while the machine waits for it and
hands every exchange back as a request — one thread runs at a time, nothing here reads a clock, and
the phase stays a pure function of the events it is fed. Records travel as MapData payloads
(poricov.agent.patch_records).

Loss: while waiting at exchange s an agent re-publishes its own exchange-s records every
`resend_period` (timer "map.resend"); an agent that is past s (or done mapping — the machine
keeps forwarding map messages after the map phase) and hears such a re-send answers with its own
exchange-s records (reply=True; replies are never answered). So a lost message costs one period;
re-sends that bring nothing back off (RESEND_DOUBLINGS), as do the owners' attempt beacons and
the followers' requests for the final τ.
Failure: PeerLeft of an agent while mapping makes it a suspect; if its liveliness token is not
back within `restart_grace` seconds (timer "map.restart": a loaded host's tokens flap) and it
owns a patch of this attempt (a follower's departure changes nothing the script needs: it is
left out at the next restart, if any), the script restarts with a new patch assignment (the left-out agents' patches dealt to the others —
their mirrors first, then the least loaded, lowest id on ties) under attempt = attempt_of(that
assignment) — unless more than half of the peers are gone at once: then the agent waits up
to ISOLATION_GRACES graces for its own links to come back first. Agents need not see the same failures: every MapData carries the sender's
left-out set, a receiver takes the union and restarts under it, so the whole swarm ends on one
attempt (the union only grows; an agent left out by the others' view while alive just owns no
patch and keeps following the script). The result does not depend on the assignment (every
computation is the same function of the same data), and an agent already done answers a peer
of another attempt with its final τ, which the peer adopts. At the start every agent announces
its patches (PatchAssignment on poricov/<swarm>/patch/<p>/assignment); a peer whose
decomposition differs is refused by name.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Callable

import numpy as np

from poricov.agent.events import Log, Publish, SetTimer, Subscribe, Unsubscribe
from poricov.agent.map_phase import MapResult, MapStep
from poricov.agent.patch_exchange import NetExchange, ScriptCoroutine
from poricov.agent.patch_records import FinalMap, decode_records, encode_records
from poricov.agent.scenario import Scenario
from poricov.protocol import keys
from poricov.protocol.messages import MapData, PatchAssignment, envelope

RESEND_TIMER = "map.resend"
RESTART_TIMER = "map.restart"
FINAL_REQUEST = "final map request"
"""Stage of a follower's request for the final τ (slot −1, no record): a done agent answers it."""
BEACON = "attempt"
"""Stage of an owner's attempt beacon (slot −1, no record, every resend period while mapping):
followers, which do not hear the exchanges, learn the left-out set from it."""
RESEND_DOUBLINGS = 4
"""A re-send, beacon or follower's request that brings nothing waits twice as long as the one
before, up to resend_period × 2^RESEND_DOUBLINGS (0.5 s → 8 s): on a loaded host a swarm of
many agents would otherwise spend its cores on re-sends (every follower's request reaches every
agent). Progress (the next exchange, a restart) starts again from resend_period."""
ISOLATION_GRACES = 8
"""An agent that sees more than half of its peers gone at once is more likely cut off itself (its
own links closed under load) than they dead: it waits this many restart_graces before mapping
without them, so one isolated agent does not leave the whole swarm out (its left-out set would
become every agent's, by the union)."""
BUILD_TIMER = "map.build"
"""Fired right after τ is computed: the World is built after the τ has been published."""
FINAL_KIND = "map_final"
"""Key kind (agent/<id>/map/final) of final τ, requests and beacons: all an agent without a
patch subscribes to while the owners exchange on agent/<id>/map."""
PART_VALUES = 1 << 15
"""Largest header/data cut per MapData: 32 Ki values = 256 KiB each, so a part's header and data
together stay well under the codec's 1 MiB (MAX_MESSAGE_BYTES)."""


def reassign(patch_agent: np.ndarray, served: list[list[int]], dead: set[int]) -> dict[int, int]:
    """Patch → agent id (1-based) with the dead agents' patches dealt to live ones: to a live
    agent that mirrors the patch first (decomposition.agent_order), else the least loaded live
    agent, lowest id on ties. Deterministic in `dead`."""
    owner = {p: int(a) + 1 for p, a in enumerate(patch_agent)}
    live = [a for a in range(1, len(served) + 1) if a not in dead]
    if not live:
        raise RuntimeError("no live agent is left to map the surface.")
    load = {a: sum(1 for p in owner if owner[p] == a) for a in live}
    for p in sorted(owner):
        if owner[p] not in dead:
            continue
        mirrors = [a for a in live if p in served[a - 1]]
        pick = min(mirrors or live, key=lambda a: (load[a], a))
        owner[p] = pick
        load[pick] += 1
    return owner


def left_out(excluded: set[int], n_agents: int) -> set[int]:
    """The agents an attempt maps without: `excluded`, except that somebody must map — when every
    agent is excluded (each saw the others leave) the lowest id stays in. Same input, same set."""
    if n_agents >= 1 and set(range(1, n_agents + 1)) <= excluded:
        return set(excluded) - {1}
    return set(excluded)


def attempt_of(owner: dict[int, int], initial: dict[int, int]) -> int:
    """The attempt id of a patch assignment (patch → agent): 0 for the decomposition's own
    (`initial`), else a 56-bit digest of the assignment. Named by who owns what, not by who is
    left out: leaving out an agent that owns no patch changes nothing the script computes, so
    it is the same attempt — no restart (a swarm larger than its patch count loses and regains
    followers under load)."""
    if owner == initial:
        return 0
    return 1 + int.from_bytes(hashlib.blake2b(repr(sorted(owner.items())).encode(), digest_size=7).digest(), "big")


# -- the phase ---------------------------------------------------------------------------------
@dataclass
class PatchMapStats:
    """What the phase did: exchanges (mapping rounds), messages/bytes published, re-sends."""

    attempt: int = 0
    restarts: int = 0
    rounds: int = 0
    messages: int = 0
    bytes: int = 0
    resends: int = 0
    replies: int = 0
    dropped: int = 0
    adopted_final: bool = False
    followed: bool = False  # owned no patch in some attempt (waited for the owners' τ)
    assignments_checked: int = 0
    assignments_rejected: int = 0  # a PatchAssignment that contradicts our decomposition
    stage_mismatches: int = 0      # a record of an exchange whose stage is not ours
    script_errors: int = 0         # exchanges whose records the script could not use: restarted


class PatchMapPhase:
    """poricov.agent.map_phase.MapPhase computing τ with the swarm by the patch pipeline (module docstring).

    mesh_loader(scenario) -> SurfaceMesh   : S (the runtime loads the scenario's surface).
    result_builder(scenario, cmap, stats) -> MapResult : the World from the agreed τ (the
                                             runtime builds or loads it; tests pass a builder).
    n_patches     : M for the decomposition (None: the fewest admissible, as run_pipeline).
    resend_period : seconds between re-sends while waiting at an exchange.
    restart_grace : seconds a peer that left may take to come back before its patches are
                    re-assigned (a token that flaps on a loaded host costs no restart).
    """

    def __init__(self, mesh_loader: Callable, result_builder: Callable, n_patches: int | None = None,
                 resend_period: float = 0.5, restart_grace: float = 1.0):
        self._mesh_loader = mesh_loader
        self._builder = result_builder
        self._n_patches = n_patches
        self.resend_period = float(resend_period)
        self.restart_grace = float(restart_grace)
        self.stats = PatchMapStats()
        self.cmap = None
        self.result: MapResult | None = None
        self._co: ScriptCoroutine | None = None
        self._excluded: set[int] = set()  # every failure seen here or heard of (only grows)
        self._suspects: set[int] = set()  # left, within restart_grace
        self._absent: set[int] = set()  # peers whose token is gone now (PeerLeft, no PeerJoined since)
        self._isolated_waits = 0  # restart timers that waited because most peers were gone at once
        self._resend_k = 0  # re-sends since the last progress (the back-off's exponent)
        self._idle_gone: set[int] = set()  # left past the grace owning no patch: out at the next restart
        self._waiting = None  # (seq, stage, expect)
        self._seq = 0
        self._sent: dict[tuple[int, int], list[MapData]] = {}  # (attempt, seq) → own messages
        self._stage_of: dict[tuple[int, int], str] = {}
        self._parts: dict[tuple, dict[int, MapData]] = {}
        self._inbox: dict[tuple[int, int], dict[int, tuple[int, str, list]]] = {}
        self._final = None
        self.following = False  # no patch of ours in this attempt: waiting for the owners' τ
        self._hearing = True  # subscribed to agent/*/map (the machine subscribes at start)
        self._owner: dict[int, int] = {}  # patch → owner of this attempt
        self._responder = 0  # the lowest-id owner of this attempt: it alone answers FINAL_REQUEST
        self._followers = False  # some live agent owns no patch in this attempt

    # -- MapPhase protocol --------------------------------------------------------------------
    def subscriptions(self, swarm: str, agent_id: int) -> list[str]:
        # agent/*/map is one of keys.AGENT_KINDS (the machine subscribes to it already)
        return [keys.swarm_prefix(swarm) + "/patch/*/assignment"]

    def begin(self, swarm: str, agent_id: int, scenario: Scenario) -> MapStep:
        from poricov.mapper.patches.algorithm3 import decomposition

        self.swarm, self.me, self.scenario = swarm, agent_id, scenario
        self.mesh = self._mesh_loader(scenario)
        self.dec = decomposition(self.mesh, self._n_patches, scenario.agents)
        off, order = self.dec.agent_patches, self.dec.agent_order
        self._served = [[int(p) for p in order[off[a] : off[a + 1]]] for a in range(scenario.agents)]
        self._initial_owner = reassign(self.dec.patch_agent, self._served, set())  # attempt 0's
        out: list = [Log("info", "patch map: decomposed", dict(agent=agent_id, patches=self.dec.n_patches,
                                                                own=self._own_patches()))]
        out += self._announce()
        return self._start(out)

    def _announce(self) -> list:
        """PatchAssignment of our patches: peers check that they decomposed S the same way (a
        different surface or code on another host is refused by name, not computed into noise)."""
        owner = reassign(self.dec.patch_agent, self._served, self._dead)
        adj = self.dec.adjacency
        out = []
        for p in sorted(q for q, a in owner.items() if a == self.me):
            nb = tuple(sorted({int(v) for u, v in adj if u == p} | {int(u) for u, v in adj if v == p}))
            out.append(Publish(keys.patch_key(self.swarm, p, "patch_assignment"),
                               PatchAssignment(envelope(self.swarm, self.me, round=0), patch=p, owner=self.me,
                                               vertices=self.dec.patches[p].vertices, neighbours=nb)))
        return out

    def _check_assignment(self, m: PatchAssignment) -> list:
        """A peer's PatchAssignment against our decomposition. A contradiction (another surface,
        other code, or a forgery) is counted and dropped: the records that matter are checked
        again, exchange by exchange, by the slot owners and stages they must carry."""
        p, sender = m.patch, m.env.sender
        if p < self.dec.n_patches and np.array_equal(m.vertices, self.dec.patches[p].vertices):
            self.stats.assignments_checked += 1
            return []
        self.stats.assignments_rejected += 1
        if sender == self.me or sender in self._excluded or not 1 <= sender <= self.scenario.agents:
            return []
        # the sender maps another S (or a forger speaks for it): map without it, as if it had
        # left — its patches are re-assigned once, and it follows our τ if it maps ours after all
        self._excluded.add(sender)
        self._suspects.discard(sender)
        out = [Log("warning", "patch map: a PatchAssignment contradicts our decomposition; mapping without its sender",
                   dict(agent=self.me, sender=sender, patch=int(p), left_out=sorted(self._dead)))]
        if self._owners_changed():
            self._restart(out)
        return out

    def on_message(self, key: str, message) -> MapStep:
        if isinstance(message, PatchAssignment):
            if self.result is None and self._final is None and getattr(self, "dec", None) is not None:
                out = self._check_assignment(message)
                return self._advance(out) if out else MapStep()
            return MapStep()
        if not isinstance(message, MapData):
            return MapStep()
        out: list = []
        sender = message.env.sender
        if message.stage == BEACON and (self.result is not None or self._final is not None):
            return MapStep(out)
        if message.stage == FINAL_REQUEST and self._final is not None:
            if message.part == 0 and self.me == self._responder:
                out += self._publish_final()  # one publication answers every follower
            return MapStep(out)
        if self.result is not None or self._final is not None:
            # done: answer a peer still mapping — our records of its exchange, or our final τ
            if not message.reply and message.part == 0:
                if message.attempt == self.stats.attempt and (message.attempt, message.seq) in self._sent:
                    out += self._republish(message.attempt, message.seq, reply=True)
                elif message.attempt != self.stats.attempt:
                    out += self._publish_final()
            return MapStep(out)
        if message.stage == "final map" and message.slot == -1:
            rec = self._collect(message)
            if rec is not None:
                return self._adopt_final(rec, out)
            return MapStep(out)
        extra = set(message.excluded) - self._excluded
        if extra and getattr(self, "dec", None) is not None:
            # the sender has seen failures we have not: map without them too (the union) — a
            # new attempt only if one of them owns a patch of ours
            self._excluded |= extra
            self._suspects -= self._excluded
            if not self._owners_changed():
                out.append(Log("info", "patch map: a peer left out agents that own no patch; no restart",
                               dict(agent=self.me, peer=sender, peers=sorted(extra))))
            else:
                out.append(Log("warning", "patch map: a peer left more agents out; restarting with them",
                               dict(agent=self.me, peer=sender, left_out=sorted(self._dead))))
                self._restart(out)
        if message.stage in (FINAL_REQUEST, BEACON):
            return self._advance(out)  # requests are answered once we are done; beacons carry only the union
        if message.attempt != self.stats.attempt:
            self.stats.dropped += 1  # an older attempt: its sender takes our union when it hears us
            return self._advance(out)
        a, s = message.attempt, message.seq
        if not message.reply and message.part == 0 and a == self.stats.attempt and (a, s) in self._sent \
                and (self._waiting is None or s < self._waiting[0]):
            out += self._republish(a, s, reply=True)  # the sender is behind: it may lack ours
        if message.slot >= 0:
            rec = self._collect(message)
            if rec is not None:
                box = self._inbox.setdefault((a, s), {})
                box.setdefault(message.slot, (sender, message.stage, rec))
        return self._advance(out)

    def on_timer(self, name: str) -> MapStep:
        if name == BUILD_TIMER and self.result is None and self._final is not None:
            self._result_now()
            return MapStep([], self.result)
        if name == RESTART_TIMER and self.result is None and self._final is None:
            gone = self._suspects - self._excluded
            if not gone:
                self._suspects.clear()
                return MapStep()
            peers = self.scenario.agents - 1 - len(self._excluded - {self.me})
            if len(self._absent - self._excluded) >= 2 and 2 * len(self._absent - self._excluded) > peers \
                    and self._isolated_waits < ISOLATION_GRACES:
                self._isolated_waits += 1
                return MapStep([Log("warning", "patch map: most peers gone at once; waiting for our own links",
                                    dict(agent=self.me, gone=len(self._absent), peers=peers,
                                         waits=self._isolated_waits)),
                                SetTimer(RESTART_TIMER, self.restart_grace)])
            self._isolated_waits = 0
            self._suspects.clear()
            if not gone & set(self._owner.values()):
                # followers: this attempt needs nothing of them (a larger swarm than patches
                # loses and regains followers under load); they are left out at the next restart
                self._idle_gone |= gone
                return MapStep([Log("info", "patch map: a peer that owns no patch left; no restart",
                                    dict(agent=self.me, peers=sorted(gone)))])
            self._excluded |= gone
            out = [Log("warning", "patch map: peer gone; restarting with its patches re-assigned",
                       dict(agent=self.me, peers=sorted(gone), left_out=sorted(self._dead)))]
            self._restart(out)
            return self._advance(out)
        if name != RESEND_TIMER or self.result is not None:
            return MapStep()
        out: list = []
        if self._waiting is not None:
            self.stats.resends += 1
            out += self._republish(self.stats.attempt, self._waiting[0], reply=False)
            out += self._beacon()
        elif self.following:
            self.stats.resends += 1
            out += self._request_final()
        self._resend_k = min(self._resend_k + 1, RESEND_DOUBLINGS)
        out.append(SetTimer(RESEND_TIMER, self.resend_wait()))
        return MapStep(out)

    def resend_wait(self) -> float:
        """Seconds to the next re-send: resend_period doubled per fruitless re-send (RESEND_DOUBLINGS)."""
        return self.resend_period * (1 << self._resend_k)

    def on_peer_left(self, agent_id: int) -> MapStep:
        """A peer's liveliness token vanished while mapping: a suspect until restart_grace ends."""
        if self.result is not None or self._final is not None or agent_id in self._excluded or agent_id == self.me:
            return MapStep()
        self._suspects.add(agent_id)
        self._absent.add(agent_id)
        # the restart runs from a timer: a map step that ends the phase must come from a message
        # or a timer (the machine's transition table), never from PeerLeft
        return MapStep([Log("warning", "patch map: peer left", dict(agent=self.me, peer=agent_id,
                                                                      grace_s=self.restart_grace)),
                        SetTimer(RESTART_TIMER, self.restart_grace)])

    def on_peer_joined(self, agent_id: int) -> MapStep:
        """A suspect's token is back within the grace: no restart for it."""
        self._idle_gone.discard(agent_id)
        self._absent.discard(agent_id)
        if agent_id in self._suspects:
            self._suspects.discard(agent_id)
            return MapStep([Log("info", "patch map: peer back within the grace; no restart",
                                dict(agent=self.me, peer=agent_id))])
        return MapStep()

    def _owners_changed(self) -> bool:
        """Whether the left-out set now deals a patch to another agent than this attempt does."""
        return reassign(self.dec.patch_agent, self._served, self._dead) != self._owner

    def attempt_without(self, dead: set[int]) -> int:
        """The attempt id of mapping without `dead` (left_out of it), for this decomposition."""
        owner = reassign(self.dec.patch_agent, self._served, left_out(set(dead), self.scenario.agents))
        return attempt_of(owner, self._initial_owner)

    @property
    def _dead(self) -> set[int]:
        """The agents this attempt maps without (left_out of every failure seen or heard of)."""
        return left_out(self._excluded, self.scenario.agents)

    def _restart(self, out: list) -> None:
        self._excluded |= self._idle_gone  # a new assignment must not deal them a patch
        self._idle_gone.clear()
        if self._co is not None:
            self._co.abort()
            self._co = None
        self.stats.restarts += 1
        self._start(out)

    def close(self) -> None:
        """End the script's worker thread if it is still waiting (a machine being discarded)."""
        if self._co is not None:
            self._co.abort()

    # -- internals ----------------------------------------------------------------------------
    def _own_patches(self) -> list[int]:
        owner = reassign(self.dec.patch_agent, self._served, self._dead)
        return [p for p, a in sorted(owner.items()) if a == self.me]

    def _start(self, out: list) -> MapStep:
        from poricov.mapper.patches.algorithm3 import map_surface

        owner = reassign(self.dec.patch_agent, self._served, self._dead)
        self.stats.attempt = attempt_of(owner, self._initial_owner)
        self._owner = owner
        self._waiting = None
        self._resend_k = 0
        self._seq = 0
        owners = set(owner.values())
        self.following = self.me not in owners
        self._responder = min(owners)  # the one owner that answers followers' requests
        self._followers = bool(set(range(1, self.scenario.agents + 1)) - self._dead - owners)
        wildcard = keys.agent_wildcard(self.swarm, "map_data")
        if self.following:
            # no patch of ours in this attempt: nobody waits for us, so we do not run the script
            # (the owners' global steps would be repeated here for nothing) nor hear its
            # exchanges — we wait for the owners' final τ on agent/*/map/final, asking again every
            # resend_period; a restart (our own, or an owner's beacon) may make us an owner
            self.stats.followed = True
            if self._hearing:
                out.append(Unsubscribe(wildcard))
                self._hearing = False
            out += self._request_final()
            out.append(SetTimer(RESEND_TIMER, self.resend_period))
            return MapStep(out, self.result)

        if not self._hearing:
            out.append(Subscribe(wildcard))
            self._hearing = True
        if self.stats.restarts:
            out += self._beacon()  # followers learn the new attempt (and whether they own a patch now)

        def script(suspend):
            return map_surface(self.mesh, self.dec, NetExchange(owner, self.me, suspend))

        self._co = ScriptCoroutine(script)
        self._handle(self._co.start(), out)
        if self.result is None and self._final is None:
            out.append(SetTimer(RESEND_TIMER, self.resend_period))
        return self._advance(out)

    def _request_final(self) -> list:
        return self._final_key(self._messages(self.stats.attempt, 0, FINAL_REQUEST, -1, []))

    def _beacon(self) -> list:
        import dataclasses

        return self._final_key([dataclasses.replace(m, reply=True)
                                for m in self._messages(self.stats.attempt, 0, BEACON, -1, [])])

    def _final_key(self, msgs: list) -> list:
        self.stats.messages += len(msgs)
        self.stats.bytes += sum(m.header.nbytes + m.data.nbytes for m in msgs)
        return [Publish(keys.agent_key(self.swarm, self.me, FINAL_KIND), m) for m in msgs]

    def _handle(self, reply, out: list):
        kind, value = reply
        if kind == "done":
            self._finish(value, out)
            return
        stage, mine, expect = value
        seq = self._seq
        self._seq += 1
        if self._resend_k:  # progress: re-sends start again from resend_period
            self._resend_k = 0
            out.append(SetTimer(RESEND_TIMER, self.resend_period))
        self.stats.rounds += 1
        a = self.stats.attempt
        self._waiting = (seq, stage, expect)
        self._stage_of[(a, seq)] = stage
        msgs = []
        for slot, recs in sorted(mine.items()):
            if expect.get(slot) != self.me:
                raise RuntimeError(f"patch map: agent {self.me} computed slot {slot} of {stage!r}, owned by {expect.get(slot)}.")
            msgs += self._messages(a, seq, stage, slot, recs)
        if not msgs:  # nothing of ours in this exchange: a progress marker (peers answer re-sends)
            msgs = self._messages(a, seq, stage, -1, [])
        self._sent[(a, seq)] = msgs
        out += [Publish(keys.agent_key(self.swarm, self.me, "map_data"), m) for m in msgs]
        self.stats.messages += len(msgs)
        self.stats.bytes += sum(m.header.nbytes + m.data.nbytes for m in msgs)
        # our own records count as received
        for slot, recs in mine.items():
            self._inbox.setdefault((a, seq), {})[slot] = (self.me, stage, recs)

    def _messages(self, attempt, seq, stage, slot, recs) -> list[MapData]:
        header, data = encode_records(recs) if recs else (np.zeros(0, np.int64), np.zeros(0))
        parts = max(1, -(-header.size // PART_VALUES), -(-data.size // PART_VALUES))
        env = envelope(self.swarm, self.me, round=seq)
        return [MapData(env, attempt=attempt, seq=seq, stage=stage[:128], slot=slot, reply=False, part=k, parts=parts,
                        header=header[k * PART_VALUES : (k + 1) * PART_VALUES],
                        data=data[k * PART_VALUES : (k + 1) * PART_VALUES],
                        excluded=tuple(sorted(self._excluded))) for k in range(parts)]

    def _republish(self, attempt: int, seq: int, reply: bool) -> list:
        import dataclasses

        msgs = self._sent.get((attempt, seq), [])
        if reply:
            self.stats.replies += 1
        self.stats.messages += len(msgs)
        self.stats.bytes += sum(m.header.nbytes + m.data.nbytes for m in msgs)
        return [Publish(keys.agent_key(self.swarm, self.me, "map_data"), dataclasses.replace(m, reply=reply)) for m in msgs]

    def _collect(self, m: MapData):
        """Assemble a record's parts; the records once complete (None until then / if malformed)."""
        k = (m.attempt, m.seq, m.slot, m.env.sender, m.stage)
        box = self._parts.setdefault(k, {})
        box[m.part] = m
        if len(box) < m.parts:
            return None
        del self._parts[k]
        try:
            if sorted(box) != list(range(m.parts)):
                raise ValueError("map record parts disagree.")
            header = np.concatenate([box[i].header for i in range(m.parts)])
            data = np.concatenate([box[i].data for i in range(m.parts)])
            return decode_records(header, data)
        except (ValueError, TypeError) as exc:
            self.stats.dropped += 1
            self._bad = str(exc)
            return None

    def _advance(self, out: list) -> MapStep:
        while self._waiting is not None and self.result is None:
            seq, stage, expect = self._waiting
            a = self.stats.attempt
            box = self._inbox.get((a, seq), {})
            ready = {}
            for slot, owner in expect.items():
                got = box.get(slot)
                if got is None:
                    break
                sender, their_stage, recs = got
                if sender != owner:  # not from the slot's owner under this attempt: ignore it
                    del box[slot]
                    self.stats.dropped += 1
                    break
                if their_stage != stage[:128]:  # not this exchange's record: wait for the owner's
                    del box[slot]
                    self.stats.stage_mismatches += 1
                    break
                ready[slot] = recs
            else:
                self._waiting = None
                self._inbox.pop((a, seq), None)  # consumed (our own records stay in _sent)
                try:
                    reply = self._co.resume(ready)
                except Exception as exc:  # noqa: BLE001 — records off the wire the script cannot use
                    self._script_error(seq, exc, out)
                    return MapStep(out, self.result)
                self._handle(reply, out)
                continue
            break
        return MapStep(out, self.result)

    def _script_error(self, seq: int, exc: Exception, out: list) -> None:
        """The script raised on an exchange's records: records that are well-formed but wrong
        (a forged sender in plain mode, a peer with other data). The attempt starts again from
        its first exchange; the owners' records are asked for again (our re-sent records prompt
        their replies), so a forgery that won a slot once does not win it for good. This waits
        for peers, it never spins: each retry needs new messages to get anywhere."""
        self.stats.script_errors += 1
        out.append(Log("warning", "patch map: an exchange's records were unusable; restarting the attempt",
                       dict(agent=self.me, seq=seq, error=f"{type(exc).__name__}: {exc}"[:300],
                            errors=self.stats.script_errors)))
        self._co = None  # the script died with the exception
        self._parts.clear()
        self._inbox = {k: v for k, v in self._inbox.items() if k[0] != self.stats.attempt}
        self._restart(out)
        self._advance(out)

    def _finish(self, value, out: list):
        from poricov.mapper.reference import ConformalMap

        W, dom, norm, cmap, report, _system = value
        self._final = (W, dom, norm, cmap)
        self.cmap = ConformalMap(self.mesh, W, dom, norm, 0.0)
        self.report = report
        self._waiting = None
        out.append(Log("info", "patch map: τ computed", dict(agent=self.me, rounds=self.stats.rounds,
                                                               messages=self.stats.messages, bytes=self.stats.bytes,
                                                               restarts=self.stats.restarts)))
        if self.me == self._responder and self._followers:
            out += self._publish_final()  # followers are waiting for it
        out.append(SetTimer(BUILD_TIMER, 0.0))  # the World after these are out (it takes a while)

    def _result_now(self):
        self.result = self._builder(self.scenario, self.cmap, self.stats)
        if not isinstance(self.result, MapResult):
            raise TypeError(f"the result builder must return a MapResult, got {type(self.result).__name__}.")

    def _publish_final(self) -> list:
        W, dom, norm, cmap = self._final
        rec = FinalMap(0, W, dom.centers, dom.radii,
                     np.array([norm.varsigma.real, norm.varsigma.imag, norm.phi, cmap.energy, cmap.iterations], float))
        return self._final_key(self._messages(self.stats.attempt, 0, "final map", -1, [rec]))

    def _adopt_final(self, recs, out: list) -> MapStep:
        from poricov.mapper.circles import CircleDomain
        from poricov.mapper.normalize import Normalisation
        from poricov.mapper.reference import ConformalMap

        r = recs[0]
        if not isinstance(r, FinalMap) or r.W.shape != (self.mesh.n_vertices, 2):
            self.stats.dropped += 1
            return MapStep(out)
        if self._co is not None:
            self._co.abort()
        dom = CircleDomain(np.asarray(r.centers).reshape(-1, 2), np.asarray(r.radii))
        norm = Normalisation(complex(r.norm[0], r.norm[1]), float(r.norm[2]))
        self.cmap = ConformalMap(self.mesh, np.asarray(r.W), dom, norm, 0.0)
        from poricov.mapper.conformal import CircleMap

        self._final = (self.cmap.W, dom, norm, CircleMap(self.cmap.W, dom, float(r.norm[3]), int(r.norm[4])))
        self.stats.adopted_final = True
        self._waiting = None
        out.append(Log("warning", "patch map: adopted a finished peer's τ", dict(agent=self.me)))
        self._result_now()
        return MapStep(out, self.result)
