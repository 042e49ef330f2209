"""The agent's view of the ring and its membership (Appendix F, both ways; the pure rules are
poricov.agent.membership): who is in the ring, who left from which round, who is being admitted.

Failures (Appendix F; poricov.agent.swarm.remove_agents semantics): an agent j leaves the ring from
round R on, where R is the round named in j's departure notice (a RingMembership whose `removed`
holds its own sender — published by an agent parked by a "kill" fault, stopped, or leaving for
another ring), or else the round this agent is in when PeerLeft(j) arrives. The ring re-links
(epoch + 1, RingMembership published) and the round goes on without j.

Membership, read forwards. A ring changes shape without re-mapping in both directions:
  * join phase — an agent that finds the swarm covering (a "cover" Hello while discovering: a
    restart with an old id, or config.join for a new id) maps (loads the same map) and joins; so
    does a covering agent that learns its ring lost: a view (RingMembership, nothing removed)
    from a member of its ring that leaves it out ("the ring went on without us": a SIGSTOPped
    agent after its lease), or from a disjoint ring with precedence (poricov.agent.membership.view_key:
    more members, then the lower smallest id — a healed partition). It says goodbye to its ring
    (departure notice), then sends Hello "join" every hello_period.
  * admission — the coordinator (the lowest id of the ring) admits one joiner at a time:
    RingMembership(round R, ids = its ring + (joiner,)) with R = max(t + 2, T_ε/Δt) (every member
    hears it before it can enter round R: FIFO behind our round-(R−1) values). The joiner adopts
    round R and the swarm's state (poricov.agent.machine.phases.join). Its values count only after
    its "join" Hello (older ones were sent before). For merge_wait after taking its place it
    ignores views of members that leave it out: async members' rounds say nothing about when they
    heard of the admission, and one that had not yet placed it sends such a view (stale_view). A
    departure notice from an admitted joiner not yet placed cancels its admission (the coordinator
    admits it again when it asks). The World's tables hold N bars: a full ring refuses joiners
    (ring_full).
  * views — a covering agent publishes its view when a peer re-appears and again every
    hello_period while a live peer is outside its ring (poricov.agent.machine.phases.cover).
"""
from __future__ import annotations

from poricov.agent.machine.phases.base import Next, Phase, goto
from poricov.agent.membership import insert_by_phase, view_key
from poricov.protocol.messages import RingMembership

NEVER = 1 << 62
"""dead_at of a member that has not left."""
LATE_ADMISSION = 50
"""Rounds an admission or re-link notice may arrive after its round (links that reorder — a delay
with jitter — can let round values overtake it; counted late_admission / late_removal); an older
one is a replay."""


class Membership:
    """What an agent knows of the ring and its peers.

    ids           : the ring, counter-clockwise (ring positions 0…n−1).
    epoch         : re-links and admissions so far (carried by every envelope we send).
    dead_at       : id → the first round it is no longer a member.
    join_at       : admitted joiner → its first round as a member (until it is placed).
    join_requests : peers asking to be admitted (Hello "join"), waiting for the coordinator.
    join_fresh    : joiners whose "join" Hello we saw: their later values are new.
    done_peers    : members that published their final state (round `iterations`).
    member_since  : the round we (last) took our place in the ring.
    live          : peers whose liveliness token we hold (PeerJoined, not PeerLeft).
    known         : peers whose Hello we heard.
    moved_on      : peers whose Hello said they are past discovery (until their token goes).
    answered_views: (sender, epoch, size) of disjoint views we answered with ours (once each).
    sent_admissions: coordinator: our admission notices by joiner, re-sent when it asks again.
    followed      : peer → the round we removed it from by following a member's re-link notice.
    placed_at     : admitted joiner → the round it took its place from (the latest admission).
    """

    def __init__(self, ids=(), *, epoch: int = 0, member_since: int = 0, live: set[int] | None = None,
                 known: set[int] | None = None, answered_views: set | None = None,
                 sent_admissions: dict[int, RingMembership] | None = None, moved_on: set[int] | None = None):
        self.ids: tuple[int, ...] = tuple(ids)
        self.epoch = epoch
        self.dead_at: dict[int, int] = {}
        self.join_at: dict[int, int] = {}
        self.join_requests: set[int] = set()
        self.join_fresh: set[int] = set()
        self.done_peers: set[int] = set()
        self.member_since = member_since
        self.live: set[int] = set() if live is None else live
        self.known: set[int] = set() if known is None else known
        self.moved_on: set[int] = set() if moved_on is None else moved_on
        self.answered_views: set[tuple[int, int, int]] = set() if answered_views is None else answered_views
        self.sent_admissions: dict[int, RingMembership] = {} if sent_admissions is None else sent_admissions
        self.followed: dict[int, int] = {}
        self.placed_at: dict[int, int] = {}

    def for_joining(self) -> Membership:
        """The view of an agent that leaves its ring to join one: no ring yet. What it knows of
        its peers stays, and so does the epoch (our envelopes carry it until we take our place)."""
        return Membership(epoch=self.epoch, member_since=self.member_since, live=self.live, known=self.known,
                          answered_views=self.answered_views, sent_admissions=self.sent_admissions,
                          moved_on=self.moved_on)

    def alive(self, at_round: int) -> tuple[int, ...]:
        """The ring members at round `at_round` (ring order)."""
        return tuple(i for i in self.ids if self.dead_at.get(i, NEVER) > at_round)

    def is_peer(self, j: int, n_agents: int) -> bool:
        """A sender we may hear: a scenario id, a ring member, or a peer whose token we hold."""
        return 1 <= j <= n_agents or j in self.live or j in self.ids

    def is_admission(self, msg: RingMembership, sender: int, me: int, alive: tuple[int, ...], lockstep: bool) -> bool:
        """An admission notice: from our coordinator (the lowest id of our ring and of the joiners
        it admitted: one just placed at its own end may admit the next before we placed it),
        nothing removed, our ring (lockstep: exactly) followed by one peer that is not in it."""
        ids = tuple(msg.ids)
        x = ids[-1]
        if msg.removed or not alive or sender != min(set(alive) | set(self.join_at)) or me not in ids:
            return False
        if x in alive or x == me:
            return False
        return not lockstep or set(ids[:-1]) == set(alive) | set(self.join_at)

    def first_new_round(self, x: int) -> int:
        """x said Hello "join": its values from this round on are new (those it sent as a member
        of our ring, before it left, stay)."""
        return self.dead_at.get(x, NEVER) if x in self.ids else 0


class RingKeeper(Phase):
    """A covering agent's part in membership: departure notices, admissions (as coordinator or
    member), placing admitted joiners, and comparing views with other rings (module docstring).
    Mixed into the cover phase, whose `fresh_member`, `unresolved`, `out_of_step` it reads."""

    fresh_member: bool
    unresolved: set[int]
    out_of_step: set[int]

    # -- departures --------------------------------------------------------------------------
    def notice_departure(self, at_round: int):
        """Our departure notice: the ring without us from `at_round` on."""
        m = self.m
        alive = tuple(i for i in m.members.alive(at_round) if i != m.me) or (m.me,)
        if alive != (m.me,):
            m.publish_ring(RingMembership(m.env(at_round), ids=alive, removed=(m.me,)))

    def leave_for(self, ids: tuple[int, ...], sender: int, why: str) -> Next:
        """Our ring loses to (or was left by) the ring `ids`: say goodbye to ours, then join theirs."""
        m = self.m
        m.log("warning", "leaving our ring to join another", reason=why, theirs=list(ids), by=sender,
              ours=list(m.members.alive(m.t)), round=m.t)
        m.count("merge_join")
        self.notice_departure(m.t + 1)
        return goto("join", why=why, target=frozenset(ids))

    # -- admissions --------------------------------------------------------------------------
    def join_requested(self, x: int):
        """Hello "join" from x: the coordinator — the lowest id of the ring — admits it."""
        m, members = self.m, self.m.members
        if x in members.join_at:
            notice = members.sent_admissions.get(x)
            if notice is not None and members.join_at[x] >= m.t:
                m.publish_ring(notice)  # the joiner may have missed it
            return
        if x in members.alive(m.t):
            m.count("join_while_member")
            return
        members.join_requests.add(x)
        self.maybe_admit()

    def admission_lapsed(self):
        self.maybe_admit()

    def maybe_admit(self):
        """Coordinator: admit one waiting joiner at a time, from round R = max(t + 2, T_ε/Δt) —
        every member is at most one round ahead of us in lockstep and hears the notice (our link)
        before our round-(R−1) values; after Alg. 2's anchor window the ring may change shape."""
        m, members = self.m, self.m.members
        if not members.join_requests or members.join_at:
            return
        alive = members.alive(m.t)
        if not alive or m.me != min(alive):
            return
        cands = sorted(j for j in members.join_requests if j in members.live and j not in alive)
        if not cands:
            return
        if len(alive) >= m.n_agents:  # the World's tables hold ranks 1…N (poricov.agent.workload)
            m.count("ring_full")
            m.log("warning", "ring is full: join refused", waiting=cands, capacity=m.n_agents)
            members.join_requests = set()
            return
        x = cands[0]
        R = max(m.t + 2, m.steps)
        members.join_requests.discard(x)
        if R >= m.scenario.iterations:
            m.count("join_too_late")
            return
        notice = RingMembership(m.env(R), ids=alive + (x,))
        members.sent_admissions[x] = notice
        self.admit(x, R, m.me)
        m.publish_ring(notice)

    def admit(self, x: int, R: int, by: int):
        m = self.m
        if x in m.members.join_at:
            return
        if R < m.t:
            m.count("late_admission")
            R = m.t
        m.members.join_at[x] = R
        m.members.join_requests.discard(x)
        m.log("info", "peer admitted", peer=x, from_round=R, by=by)

    def apply_joins(self):
        """Place admitted joiners whose first values are in (lockstep: round t; async: latest),
        by phase (poricov.agent.membership.insert_by_phase): the same place at every member."""
        m, members, inbox = self.m, self.m.members, self.m.inbox
        placed = False
        for x, R in sorted(members.join_at.items()):
            if R > m.t:
                continue
            if m.config.lockstep:
                box = inbox.psi.get(m.t, {})
                if x not in box or any(j != m.me and j not in box for j in members.ids):
                    continue
                psi = {j: (m.psi_own if j == m.me else box[j]) for j in members.ids}
                psi[x] = box[x]
            else:
                if not inbox.has_latest(x) or not all(j == m.me or inbox.has_latest(j) for j in members.ids):
                    continue
                psi = {j: (m.psi_own if j == m.me else inbox.latest[j][1]) for j in members.ids}
                psi[x] = inbox.latest[x][1]
            members.ids = insert_by_phase(members.ids, psi, x)
            members.placed_at[x] = R
            del members.join_at[x]
            if members.dead_at.get(x, NEVER) <= R:
                del members.dead_at[x]  # its old departure (a new notice, from a later round, stays)
            members.sent_admissions.pop(x, None)
            members.epoch += 1
            self.out_of_step.clear()  # evidence about the ring we had
            placed = True
            m.log("info", "peer took its place in the ring", peer=x, ring=list(members.ids), round=m.t)
        if placed:
            self.maybe_admit()

    # -- re-link notices ---------------------------------------------------------------------
    def removal_notice(self, msg: RingMembership, sender: int) -> Next | None:
        """A member re-linked its ring without msg.removed from round msg.round on: we follow it.

        Liveliness is per link: when the one link between members a and b lapses (a starved host,
        the rest of the mesh up), a sees b leave and b sees a leave, nobody else does. Followed
        only by each agent's own liveliness, the ring would split into overlapping rings ([a, …],
        [b, …] and the full one at the others) whose bars cross within a few rounds. So a notice
        from a member of our ring (or one it removed: dead_at is never forgotten) that keeps us
        in its ring removes the same peers here too, from its round — the earliest any notice
        names, so the members agree whatever order the notices arrive in (a notice comes before
        its sender's values of that round: a lockstep member cannot have passed it; later than
        our round it is counted `late_removal` and taken from our round). A notice that removes
        us says the ring went on without us: we leave and join again (poricov.agent.machine.phases.join).
        The sender counts if it is in our ring at the notice's round, or if we removed it by
        following a notice (members.followed) at most a round window before: the two ends of a
        lapsed link each remove the other, and whichever notice comes first, the other still
        counts. Ignored: a notice from anyone else (a resumed agent that lost every link, removed
        by our own liveliness long ago), outside the rounds of the window and LATE_ADMISSION, or
        of a ring without us. In a partition notices do not cross; a kill's all name one round."""
        m, members = self.m, self.m.members
        member = sender in members.ids and members.dead_at.get(sender, NEVER) > msg.round
        if not member and not msg.round <= members.followed.get(sender, -NEVER) + m.inbox.window:
            return None
        if not m.inbox.notice_ok(msg.round, m.t, m.count):
            return None
        if m.me in msg.removed:
            if sender not in members.alive(m.t) or self.fresh_member or msg.round < members.member_since:
                m.count("stale_view")
                return None
            return self.leave_for(tuple(msg.ids), sender, "a member re-linked without us")
        if m.me not in msg.ids:
            return None
        changed = []
        for x in msg.removed:
            if x == sender or x not in members.ids or members.placed_at.get(x, -1) > msg.round:
                continue  # (placed after the notice's round: a replay from before its admission)
            R = msg.round if m.config.lockstep else m.t
            if R < m.t:
                m.count("late_removal")
                R = m.t
            if members.dead_at.get(x, NEVER) > R:
                members.dead_at[x] = R
                members.followed[x] = R
                changed.append(x)
        if not changed:
            return None
        m.count("removal_followed")
        m.log("warning", "member re-linked without peers: following it", by=sender, removed=changed,
              from_round=msg.round, round=m.t)
        return self.advance()

    # -- views -------------------------------------------------------------------------------
    def publish_view(self):
        m = self.m
        alive = m.members.alive(m.t)
        if alive:
            m.publish_ring(RingMembership(m.env(m.t), ids=alive))

    def ring_view(self, msg: RingMembership, sender: int) -> Next | None:
        """An admission notice, or another agent's view of the ring: does ours still stand?"""
        m, members = self.m, self.m.members
        ids = tuple(msg.ids)
        alive = members.alive(m.t)
        if members.is_admission(msg, sender, m.me, alive, m.config.lockstep):
            if not m.inbox.admission_ok(msg.round, m.t, m.steps, m.count):
                return None  # a forged or replayed notice: its joiner would hold every later admission
            self.admit(ids[-1], msg.round, sender)
            return self.advance()
        self.unresolved.discard(sender)
        # (no liveliness check: a view can arrive before the token of its sender)
        if msg.removed:
            return self.removal_notice(msg, sender)
        elif msg.round < members.member_since:
            m.count("stale_view")  # sent before we took our place (e.g. when we re-appeared)
        elif m.me not in ids and (sender in alive or set(ids) & self.out_of_step):
            # the sender — or a member of ours whose rounds are out of our window — is in a ring
            # without us: ours is stale (a member's own word, or two pieces of evidence) — unless we
            # have only just taken our place: then it may not have placed us yet
            if self.fresh_member:
                m.count("stale_view")
            else:
                return self.leave_for(ids, sender, "the ring went on without us")
        elif sender not in alive and set(ids).isdisjoint(alive):
            if view_key(ids) > view_key(alive):
                return self.leave_for(ids, sender, "another ring has precedence")
            answer = (sender, msg.env.epoch, len(ids))
            if answer not in members.answered_views:  # make sure the other ring hears ours
                members.answered_views.add(answer)
                self.publish_view()
        elif sender in alive and msg.env.epoch == members.epoch and ids != alive:
            m.count("ring_disagreement")
            m.log("warning", "ring views differ at the same epoch", peer=sender, theirs=list(ids),
                  ours=list(members.ids))
        return self.advance()
