"""cover — rounds t = 0..iterations−1 of poricov.agent.swarm.swarm_round, agent by agent.

Lockstep round t (config.lockstep): publish PartitionState(ψ_i^t, p̂_i^t) (one message); when
the round-t values of every ring member are held, compute exactly what swarm_round computes for
this agent — m^t = workload of the full ψ^t, Ĵ_i and u_i from agent_motion on the full p^t,
ψ_i^{t+1} = partition_step(ψ^t, m^t)[i] with Alg. 2's anchor held for t < T_ε/Δt — and move to
t+1. Async mode: the same computation on a timer (config.round_period) with the latest values
held from each member, whatever their round (the ages go into Metrics).

A lockstep "kill at round R" is a Command(action="fault", kind="kill", params={"at_round": R}) to
the victim: it parks at the start of round R (publishes its departure notice and Metrics
{"parked_round": R}, enters stopped) and the supervisor then SIGKILLs it — so the failure lands
exactly where poricov.runtime.sim.simulate puts it, whatever the delivery order. A "crash" fault
(at once or at_round) emits poricov.agent.events.Crash.

Lockstep holds: a round waits (≤ merge_wait) while a peer that re-appeared has not told us its
ring, or while we are alone after losing every peer (so a resumed agent does not race through
the rounds alone before it learns it was left behind). After that wait a lone agent (a ring of
one in a swarm of N > 1) plays one round per "cover.alone" timer, config.round_period apart:
between two rounds it hears the peers that come back (their tokens, Hellos and views), and the
rings merge. Admissions and views of other rings: poricov.agent.machine.ring.RingKeeper.
"""
from __future__ import annotations

import numpy as np

from poricov.agent.events import PeerJoined, TimerFired
from poricov.agent.machine.body_loop import body_ready, body_waiting, measure as measure_own_body, plan_and_move
from poricov.agent.machine.phases.base import goto
from poricov.agent.machine.phases.plan import plan_unconfirmed, resend_plan
from poricov.agent.machine.ring import NEVER, RingKeeper
from poricov.agent.partition import unwrap_ring
from poricov.agent.planning import anchored
from poricov.agent.swarm import agent_round, ring_past
from poricov.protocol.messages import RingMembership


class Cover(RingKeeper):
    """placed_at: the round we were placed at by an admission (None: we come from planning).

    anchor      : Alg. 2's anchor (ring position), held for t < T_ε/Δt.
    unresolved  : lockstep: re-appeared peers whose view (their ring) a round waits for.
    alone_hold  : lockstep: alone in the ring, waiting merge_wait for peers to re-appear.
    alone_turn  : lockstep, alone after that wait: the "cover.alone" timer fired, one round is due.
    fresh_member: within merge_wait of our placement: members' views may predate it (stale_view).
    out_of_step : ring members whose round values came ahead of our window (we may be left behind).
    """

    NAME = "cover"
    TIMERS = ("cover.round", "cover.stall", "cover.merge_wait", "cover.probation", "cover.views",
              "cover.resend_plan", "cover.alone")
    HELLO_WHERE = "cover"
    IN_ROUNDS = True
    FLOOR = True

    def __init__(self, m, placed_at: int | None = None):
        super().__init__(m)
        self.placed_at = placed_at
        self.anchor: int | None = None
        self.unresolved: set[int] = set()
        self.alone_hold = False
        self.alone_turn = False
        self.fresh_member = False
        self.out_of_step: set[int] = set()
        self.stall_round = -1  # our round when the stall watch was (re-)armed
        self.disorder_round = -1  # lockstep: the last round whose members' bars were out of order

    def enter(self):
        m = self.m
        if self.placed_at is None:  # after planning: round 0 from the anchored state (Alg. 2)
            K = m.scenario.gains.K_star
            state, self.anchor, phase = anchored(m.state0, m.k_star, K, m.world if m.balanced else None)
            m.members.ids = state.ids
            i = state.ids.index(m.me)
            m.psi_own, m.p_own = float(state.psi[i]), state.p[i].copy()
            m.has_position = True
            m.log("info", "covering", k_star=m.k_star, anchor=self.anchor, anchor_phase=phase)
            m.metrics(0, k_star=m.k_star, anchor_index=self.anchor,
                      **{f"episode_cost.{k}": c for k, c in sorted(m.episodes.costs.items())})
            m.t = 0
            if plan_unconfirmed(m):
                m.set_timer("cover.resend_plan", m.config.hello_period)
        else:  # admitted: from round placed_at on
            R = self.placed_at
            self.fresh_member = True
            m.set_timer("cover.probation", m.config.merge_wait)
            m.metrics(R, joined_round=R, agents=len(m.members.ids), epoch=m.members.epoch)
            m.hello()
        return self.enter_round()

    # -- rounds ------------------------------------------------------------------------------
    def enter_round(self):
        """Start round m.t: re-link, maybe finish or park, publish ψ_i^t and p̂_i^t, try to compute."""
        m, cfg = self.m, self.m.config
        while True:
            if not body_ready(m, m.t):  # an external body: its pose after the last command first (pose_in)
                return None
            if m.t >= m.scenario.iterations:  # (peers that finish and exit now are no failure)
                # the state after the last round (poricov.runtime.sim.simulate's final ψ and p̂)
                m.metrics(m.t, converged=1, rounds=m.t, agents=len(m.members.ids), psi_final=m.psi_own,
                          x_final=float(m.p_own[0]), y_final=float(m.p_own[1]))
                m.log("info", "iterations done", rounds=m.t)
                return goto("converged", rounds_done=True)
            self.relink()
            if m.park_at is not None and m.t >= m.park_at:
                self.notice_departure(m.t)
                m.metrics(m.t, parked_round=m.t)
                m.log("warning", "parked by kill fault", round=m.t)
                return goto("stopped", say_stop=False)
            if m.crash_at is not None and m.t >= m.crash_at:
                m.crash_at = None
                m.crash()
                return None
            t = m.t
            measure_own_body(m, t)  # an inexact body: p̂_i^t is where it is measured
            m.publish_state(t)
            self.maybe_admit()
            if not cfg.lockstep:
                m.set_timer("cover.round", cfg.round_period)
                return None
            if not m.armed("cover.stall"):  # one watch; stall_timer re-arms it (not a timer a round)
                self.stall_round = t
                m.set_timer("cover.stall", cfg.stall_warning)
            if not self.lockstep_ready() or self.paced():
                return None
            self.apply_joins()
            if not self.lockstep_round():
                return None

    def relink(self):
        """Members gone by our round leave the ring: epoch + 1, RingMembership published."""
        m, members = self.m, self.m.members
        gone = tuple(i for i in members.ids if members.dead_at.get(i, NEVER) <= m.t)
        if not gone:
            return
        members.ids = tuple(i for i in members.ids if i not in gone)
        members.epoch += 1
        self.out_of_step.clear()  # evidence about the ring we had
        for j in gone:
            m.inbox.drop_sender(j)
        m.publish_ring(RingMembership(m.env(m.t), ids=members.ids, removed=gone))
        m.log("warning", "ring re-linked", removed=list(gone), ring=list(members.ids), round=m.t)
        if m.config.lockstep and members.ids == (m.me,):
            # alone: we may be the one who was cut off (SIGSTOP/SIGCONT); do not race through the
            # rounds before the others re-appear and we learn which ring to be in
            self.alone_hold = True
            m.set_timer("cover.merge_wait", m.config.merge_wait)

    def lockstep_ready(self) -> bool:
        """Round t can be computed: every member's (and every joiner placed from t on) values
        are in, and no re-appeared peer's ring is still unknown."""
        m = self.m
        members = m.members.alive(m.t)
        if m.me not in members or self.unresolved or self.alone_hold or body_waiting(m):
            return False
        joiners = tuple(x for x, R in m.members.join_at.items() if R <= m.t)
        psi, p = m.inbox.psi.get(m.t, {}), m.inbox.p.get(m.t, {})
        return all(j == m.me or (j in psi and j in p) for j in members + joiners)

    def lockstep_inputs(self):
        m = self.m
        psi_box, p_box = m.inbox.psi.get(m.t, {}), m.inbox.p.get(m.t, {})
        psi = np.array([m.psi_own if j == m.me else psi_box[j] for j in m.members.ids])
        p = np.array([m.p_own if j == m.me else p_box[j] for j in m.members.ids])
        return psi, p, {}

    def lockstep_round(self) -> bool:
        """Compute round t from the members' values — unless their bars are out of ring order:
        then the members' views of the ring differ (a re-link notice one of them has not heard
        yet, poricov.agent.machine.ring.RingKeeper.removal_notice), and no round is computed
        from them: counted `ring_disorder` once a round, our view published, and the round waits
        for the notice that mends it (the stall watch re-sends our state meanwhile)."""
        m = self.m
        psi, p, ages = self.lockstep_inputs()
        try:
            unwrap_ring(psi)
        except ValueError:
            if self.disorder_round != m.t:
                self.disorder_round = m.t
                m.count("ring_disorder")
                m.log("warning", "members' bars out of ring order: the ring views differ", round=m.t,
                      ring=list(m.members.ids))
                self.publish_view()
            return False
        self.compute_round(psi, p, ages)
        return True

    def compute_round(self, psi: np.ndarray, p: np.ndarray, ages: dict[int, int]):
        """What poricov.agent.swarm.swarm_round computes for this agent at round t (bit for bit)."""
        m = self.m
        t, ring = m.t, m.members.ids
        i = ring.index(m.me)
        a = self.anchor if (self.anchor is not None and t < m.steps and self.anchor < len(ring)) else None
        # the momentum update's past (ψ^{t−1}, m^{t−1}): none after planning, a re-link or an
        # admission; none in async mode either (values of mixed ages: eq. 5's step)
        last = m.history[-1] if (m.history and m.config.lockstep) else None
        psi_prev, m_prev = ring_past(ring, t, last)
        loop = m.body_loop
        if loop is None:
            mt, new_p, u, J_i, new_psi = agent_round(m.world, i, psi, p, m.gains, anchor=a, psi_prev=psi_prev,
                                                     m_prev=m_prev)
        else:
            mt, new_p, u, J_i, new_psi = plan_and_move(m, loop, i, psi, p, t, a, psi_prev=psi_prev)
        mt = np.asarray(mt)
        ml = mt.tolist()  # small: Python's max/min and indexing beat numpy's per-call cost (exact alike)
        u_norm = float(np.hypot(*u))
        m.record_round(dict(round=t, ids=ring, psi=psi.copy(), m=mt.copy(), u=u_norm, J=float(J_i),
                            p=m.p_own.copy()))
        every = m.config.metrics_every
        if every and t % every == 0:
            extra = {"max_age": max(ages.values(), default=0)} if not m.config.lockstep else {}
            if loop is not None:
                extra.update(loop.row)
            x, y = m.p_own.tolist()
            if min(ml) > 0:  # (an empty sector: bars that meet — async values of mixed ages)
                extra["imbalance"] = max(ml) / min(ml)
            m.metrics(t, psi=m.psi_own, m=ml[i], u=u_norm, J=float(J_i), x=x, y=y, agents=len(ring),
                      epoch=m.members.epoch, **extra)
        m.psi_own, m.p_own, m.m_last = float(new_psi[i]), np.asarray(new_p, dtype=float), ml[i]
        m.inbox.drop_through(t)
        m.t = t + 1

    def advance(self):
        """Lockstep: compute every round whose values are all in (alone: the one due, paced)."""
        if not self.m.config.lockstep:
            return None
        self.relink()
        if self.lockstep_ready() and not self.paced():
            self.apply_joins()
            if self.lockstep_round():
                return self.enter_round()
        return None

    def paced(self) -> bool:
        """Lockstep, alone in a ring of one while peers may come back (N > 1): True unless a
        round is due — one per "cover.alone" timer, config.round_period apart (armed here) — so
        the peers' tokens, Hellos and views are handled between rounds, not after the last."""
        m = self.m
        if m.n_agents == 1 or m.members.alive(m.t) != (m.me,) \
                or any(R <= m.t for R in m.members.join_at.values()):
            return False
        if self.alone_turn:
            self.alone_turn = False
            return False
        if not m.armed("cover.alone"):
            m.set_timer("cover.alone", m.config.round_period)
        return True

    def values_in(self):
        return self.advance()

    # -- table handlers ----------------------------------------------------------------------
    def round_timer(self, event: TimerFired):
        """Async: a round with the latest values held from every member, whatever their round."""
        m, inbox = self.m, self.m.inbox
        members = m.members.alive(m.t)
        missing = [j for j in members if j != m.me and not inbox.has_latest(j)]
        if missing:
            m.log("debug", "async round waits for first values", waiting_for=missing)
            m.publish_state(m.t)  # ours may be the values lost on the way to them
            m.set_timer("cover.round", m.config.round_period)
            return None
        self.relink()
        self.apply_joins()
        ring = m.members.ids
        if not all(j == m.me or inbox.has_latest(j) for j in ring):
            m.set_timer("cover.round", m.config.round_period)
            return None
        psi = np.array([m.psi_own if j == m.me else inbox.latest[j][1] for j in ring])
        try:
            unwrap_ring(psi)
        except ValueError:  # values of different ages can put bars out of order: wait for fresher
            m.count("async_disorder")
            m.publish_state(m.t)
            m.set_timer("cover.round", m.config.round_period)
            return None
        p = np.array([m.p_own if j == m.me else inbox.latest[j][2] for j in ring])
        ages = {j: m.t - min(inbox.latest[j][0], inbox.latest[j][3]) for j in ring if j != m.me}
        self.compute_round(psi, p, ages)
        return self.enter_round()

    def stall_timer(self, event: TimerFired):
        m = self.m
        if m.t > self.stall_round:  # the rounds went on: watch again
            self.stall_round = m.t
        else:
            m.log("warning", "still waiting", waiting_for=self.waiting_for())
            # ours may be the values lost on the way to them (a link that closed and came back
            # drops what it held): a duplicate of round t's state is the same state, ignored
            m.publish_state(m.t)
        m.set_timer("cover.stall", m.config.stall_warning)

    def merge_wait_timer(self, event: TimerFired):
        m = self.m
        if self.unresolved or self.alone_hold:
            m.log("warning", "going on without the views of re-appeared peers", unresolved=sorted(self.unresolved),
                  alone=self.alone_hold)
        self.unresolved = set()
        self.alone_hold = False
        return self.advance()

    def alone_timer(self, event: TimerFired):
        """Alone in the ring: the next round is due (paced)."""
        self.alone_turn = True
        return self.advance()

    def probation_timer(self, event: TimerFired):
        self.fresh_member = False

    def views_timer(self, event: TimerFired):
        m = self.m
        alive = m.members.alive(m.t)
        if m.members.live - set(alive) - set(m.members.join_at):  # a peer outside our ring: it may be in another
            self.publish_view()
            m.set_timer("cover.views", m.config.hello_period)

    def resend_plan_timer(self, event: TimerFired):
        m = self.m
        if plan_unconfirmed(m):
            resend_plan(m)
            m.set_timer("cover.resend_plan", m.config.hello_period)

    def on_peer_joined(self, event: PeerJoined):
        m, j = self.m, event.agent_id
        if not self.note_joined(j):
            return None
        m.hello()
        if j in m.members.alive(m.t):  # a member whose link came back may have lost our round's values
            m.publish_state(m.t)
        # it may hold another view of the ring (a healed partition, a resumed agent): tell it
        # ours, and in lockstep let no round pass until we know which ring it is in
        self.publish_view()
        if not m.armed("cover.views"):
            m.set_timer("cover.views", m.config.hello_period)
        # (unless its Hello "join" came first — data can overtake a token: it is in no other ring)
        if m.config.lockstep and j not in m.members.alive(m.t) and j not in m.members.join_fresh:
            self.unresolved.add(j)
            m.set_timer("cover.merge_wait", m.config.merge_wait)
        return None

    # -- hooks -------------------------------------------------------------------------------
    def hello_heard(self, sender, where, msg):
        return self.advance()

    def pose_in(self):
        """An external body's pose came in: the round start that waits for it goes on."""
        return self.enter_round() if body_waiting(self.m) else None

    def peer_planning(self, sender: int, choice: bool):
        """A peer still planning re-sends its plan every hello_period: it may be waiting for ours.
        (It saw us leave and come back while it planned; we re-send only while a member of our
        ring has not been seen covering, and it may not be in our ring.) Answered once per its
        re-send — on its repeated choice, or on its costs while it has none — unless we have seen
        it covering (two covering agents would answer each other for ever)."""
        m = self.m
        led = m.episodes
        if led.choice is None or sender in led.cover_heard or sender == m.me:
            return
        if choice or sender not in led.choices:
            m.count("plan_answered")
            resend_plan(m)

    def resolved(self, j: int):
        self.unresolved.discard(j)

    def accepts(self, msg, sender: int) -> bool:
        m = self.m
        ok = super().accepts(msg, sender)
        if not ok and sender in m.members.ids and msg.round > m.t + m.inbox.window:
            self.out_of_step.add(sender)  # evidence that we were left behind (a member far
            # behind us is the one left behind: a resumed agent alone in a ring of its own)
        members = m.members
        if not ok and sender in members.live and sender not in members.join_at \
                and sender not in members.alive(m.t) and not m.armed("cover.views"):
            # a live peer outside our ring covers: it is in a ring we are not in, or in ours
            # with an admission we missed — views go out until the rings agree (views_timer)
            self.publish_view()
            m.set_timer("cover.views", m.config.hello_period)
        return ok

    def final_near(self) -> bool:
        return self.m.t >= self.m.scenario.iterations - 2

    def departure_round(self, j: int) -> int:
        """First round without j: the current round, or later ones whose values j already sent.

        Messages of one sender arrive in order and before its liveliness token vanishes (one
        link), so every agent holds the same rounds of j when PeerLeft(j) arrives — all agree
        on this round without talking about it (in async mode: the current round)."""
        m = self.m
        r = m.t
        while m.config.lockstep and m.inbox.holds(j, r):
            r += 1
        return r

    def crash_due(self, at_round: int) -> bool:
        return self.m.t >= at_round

    def before_stop(self):
        self.notice_departure(self.m.t + 1)  # our round-t values are out: we count in round t

    def waiting_for(self) -> list[int]:
        m = self.m
        members = m.members.alive(m.t) + tuple(x for x, R in m.members.join_at.items() if R <= m.t)
        return [j for j in members if j != m.me and not m.inbox.holds(j, m.t)]
