"""join (Appendix F, forwards; poricov.agent.machine.ring) — a restarted or new agent, or one the
swarm went on without, asks to be admitted (Hello "join", again every hello_period), adopts the
swarm's round R from its coordinator's admission and enters the ring: from the members' round-R
values (async: their latest) it takes its position (its own p̂ when clear of the members,
poricov.agent.membership.keeps_position, else poricov.agent.membership.entry_position), its bar
half-way across the sector it stands in, and its place in the ring by phase; every member places it
the same way from the same ψ^R."""
from __future__ import annotations

import numpy as np

from poricov.agent.events import PeerLeft, Reconnect, TimerFired
from poricov.agent.machine.inbox import RoundInbox
from poricov.agent.machine.phases.base import Phase, goto
from poricov.agent.machine.ring import NEVER
from poricov.agent.membership import entry_phase, entry_position, insert_by_phase, keeps_position
from poricov.protocol.messages import RingMembership


ADMISSION_STALLS = 2
"""Stall warnings (config.stall_warning apart) an admission may wait to be placed."""


class Join(Phase):
    """why: the reason we join (logged); target: the ring we leave ours for (None: any that
    admits us); admission: (R, base ring, epoch) once admitted, until we take our place."""

    NAME = "join"
    TIMERS = ("join.request", "join.stall")
    HELLO_WHERE = "join"
    IN_ROUNDS = True
    FLOOR = True

    def __init__(self, m, why: str, target: frozenset[int] | None = None):
        super().__init__(m)
        self.why = why
        self.target = target
        self.admission: tuple[int, tuple[int, ...], int] | None = None
        self.stalls = 0  # stall warnings since the admission
        self.reconnected = False  # a Reconnect was asked for in this join

    def enter(self):
        m = self.m
        m.members = m.members.for_joining()
        m.inbox = RoundInbox(m.inbox.window)
        m.log("info", "asking to join the swarm", reason=self.why)
        m.hello()
        m.set_timer("join.request", m.config.hello_period)
        m.set_timer("join.stall", m.config.stall_warning)

    # -- table handlers ----------------------------------------------------------------------
    def request_timer(self, event: TimerFired):
        m = self.m
        if self.admission is None:
            m.hello()
        m.set_timer("join.request", m.config.hello_period)

    def stall_timer(self, event: TimerFired):
        """Log what we wait for. At the first warning, members we wait for whose tokens we do not
        hold ask for a Reconnect (once a join). An admission not placed after ADMISSION_STALLS
        warnings is given up (a departure notice cancels it at the members,
        poricov.agent.machine.phases.base departure_notice) and we ask again: its round's values
        are not coming (a member died with them, or the notice was forged)."""
        m, adm = self.m, self.admission
        m.log("warning", "still not admitted", admission=None if adm is None else dict(round=adm[0], ring=list(adm[1])),
              waiting_for=self.waiting_for())
        m.set_timer("join.stall", m.config.stall_warning)
        if adm is None:
            return None
        self.stalls += 1
        unheard = [j for j in self.waiting_for() if j not in m.members.live]
        if unheard and not self.reconnected:
            # members whose values we wait for and whose tokens we do not hold: the others hear
            # them (they are in the ring that admitted us), our links to them did not come back
            # (a peer that dialled us before we were stopped). A new session is re-dialled by
            # everyone; their values come again with their stall watch's re-sends.
            self.reconnected = True
            m.count("reconnect")
            m.log("warning", "members we wait for are not heard here: re-dialling every link",
                  unheard=unheard, round=adm[0])
            m.emit(Reconnect(f"agent {m.me}: no link to members {unheard} of the ring that admitted it"))
            return None
        if self.stalls < ADMISSION_STALLS:
            return None
        R, base, _ = adm
        m.count("admission_abandoned")
        m.log("warning", "giving the admission up: asking again", round=R, ring=list(base))
        m.publish_ring(RingMembership(m.env(R), ids=base, removed=(m.me,)))
        return goto("join", why="an admission was given up", target=self.target)

    def on_peer_left(self, event: PeerLeft):
        m, j = self.m, event.agent_id
        self.note_left(j)
        if self.admission is not None:
            R, base, _ = self.admission
            if j in base and j not in m.members.dead_at:
                m.members.dead_at[j] = R  # it will not send the values we wait for
            return self.place()
        return None

    # -- hooks -------------------------------------------------------------------------------
    def ring_view(self, msg: RingMembership, sender: int):
        ids = tuple(msg.ids)
        base = set(ids[:-1])
        if (ids[-1] == self.m.me and not msg.removed and self.admission is None and base
                and sender == min(base) and (self.target is None or base & self.target)):
            if not self.plausible_round(msg.round, base):
                return None
            return self.adopt(msg, sender)
        return None

    def plausible_round(self, R: int, base: set[int]) -> bool:
        """Could a coordinator have named R, judged by the latest round values we hold of the
        members it names (`base`)? It names max(t + 2, T_ε/Δt) (RingKeeper.maybe_admit). A forged
        round far ahead (or a replay far behind) adopted would have us wait for round-R values
        that never come. Those members' values count first: the last values of the ring we left
        (a smaller ring, rounds ahead of the one we join after a partition) say nothing of theirs.
        With none of theirs held, any round values we hold judge it (a forged admission naming
        a member we have not heard — one just killed — is still refused). With no round values at
        all there is nothing to judge by (the stall watch gives up on it)."""
        m = self.m
        held = [(r, set(by)) for box in (m.inbox.psi, m.inbox.p) for r, by in box.items()]
        rounds = {r for r, by in held if base & by} or {r for r, _ in held}
        return not rounds or m.inbox.admission_ok(R, max(rounds), m.steps, m.count)

    def accepts(self, msg, sender: int) -> bool:
        if self.admission is None:
            return self.m.inbox.keeps_any(msg.round)
        return super().accepts(msg, sender)

    def final_notice(self, msg, sender: int):
        if self.admission is not None:
            return super().final_notice(msg, sender)
        if sender in self.m.members.live:  # the swarm is finishing: no admission will come
            self.m.members.done_peers.add(sender)
            self.m.log("info", "the swarm is finishing: nothing left to join")
            return goto("converged", rounds_done=False)
        return None

    def values_in(self):
        return self.place()

    def advance(self):
        return self.place()

    def waiting_for(self) -> list[int]:
        if self.admission is None:
            return []
        m, R = self.m, self.admission[0]
        return [j for j in m.members.ids if m.members.dead_at.get(j, NEVER) > R and not m.inbox.holds(j, R)]

    # -- admission and placement -------------------------------------------------------------
    def adopt(self, msg: RingMembership, sender: int):
        m = self.m
        R, base = msg.round, tuple(msg.ids[:-1])
        self.admission = (R, base, msg.env.epoch)
        self.stalls = 0
        m.t = R
        m.members.ids = base
        m.members.dead_at = {}  # (not from liveliness: a member's token can reach us after its notice)
        m.inbox.drop_before(R)
        m.cancel_timer("join.request")
        m.log("info", "admitted", round=R, ring=list(base), by=sender)
        return self.place()

    def place(self):
        """Once the members' values of our first round are in: take our position, our bar and our
        place in the ring (module docstring) — and cover from the swarm's round on."""
        if self.admission is None:
            return None
        m, members = self.m, self.m.members
        R, _, epoch = self.admission
        alive = tuple(j for j in members.ids if members.dead_at.get(j, NEVER) > R)
        if not alive:
            return goto("join", why="the ring we were admitted to has gone")
        if m.config.lockstep:
            psi_box, p_box = m.inbox.psi.get(R, {}), m.inbox.p.get(R, {})
            if any(j not in psi_box or j not in p_box for j in alive):
                return None
            psi = {j: psi_box[j] for j in alive}
            pos = [p_box[j] for j in alive]
        else:
            if not all(m.inbox.has_latest(j) for j in alive):
                return None
            psi = {j: m.inbox.latest[j][1] for j in alive}
            pos = [m.inbox.latest[j][2] for j in alive]
        sc = m.scenario
        if not m.has_position or not keeps_position(m.p_own, np.array(pos), sc.metric.r_a):
            if m.has_position:
                m.count("entry_moved")
                m.log("info", "own position too near a member: taking an entry position",
                      x=float(m.p_own[0]), y=float(m.p_own[1]))
            m.p_own = entry_position(m.world.domain, np.array(pos), sc.initial.seed, m.me, sc.metric.r_a)
            m.has_position = True
        base_psi = np.array([psi[j] for j in alive])
        psi[m.me] = entry_phase(m.world.workload.sector_of, base_psi, m.p_own)
        members.ids = insert_by_phase(alive, psi, m.me)
        m.psi_own, m.m_last = psi[m.me], None
        members.member_since = R
        members.epoch = epoch + 1
        members.dead_at = {}
        m.log("info", "took its place in the ring", ring=list(members.ids), psi=m.psi_own, round=R,
              x=float(m.p_own[0]), y=float(m.p_own[1]))
        return goto("cover", placed_at=R)
