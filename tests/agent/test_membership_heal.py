"""Issue 6: a healed partition of hosts {1, 2} | {3, 4} (async, as the namespace-host test runs it)
re-admits every agent into ONE ring — the races that left agents outside it, each reproduced on
the in-memory bus (seeded: deterministic):

  * both halves re-balance over all of Ξ and equal halves end at nearly the same points: a joiner
    that kept its own p̂ 0.016 from a member (< 2 r_a) made safe_step raise — the agent crashed
    (the cause seen on the namespace hosts: agent 4 at (0.428, 0.397), agent 1 beside it);
  * the views exchanged when the link comes back can be lost (Zenoh re-declares routes after the
    liveliness token): views are re-published while a live peer is outside the ring;
  * a member's view sent before it placed a fresh joiner (async rounds say nothing about when)
    made the joiner leave again ("the ring went on without us"), and its departure notice was
    then dropped by a member that still held a dead_at of it from the partition — it stayed a
    member there, refused the joiner's new requests (join_while_member), and the joiner was
    never re-admitted.
"""
from __future__ import annotations

import numpy as np

from poricov.agent.events import MessageReceived
from poricov.agent.inmemory import InMemorySwarm
from poricov.protocol import keys
from poricov.protocol.messages import RingMembership, envelope
from tests.agent.test_inmemory_rejoin import SWARM, finished, machine, one_ring

PARTITION_S = 0.5  # 50 rounds of 0.01 s (the namespace test: 5 s of 0.1 s rounds)


class _Bus(InMemorySwarm):
    """Drops every message across the partition's groups until `blackout_until` (after the heal)."""

    blackout_until = -1.0
    side: frozenset[int] = frozenset()

    def _link(self, src, dst, event):
        if isinstance(event, MessageReceived) and self.now < self.blackout_until \
                and (src in self.side) != (dst in self.side):
            return
        super()._link(src, dst, event)


def _partitioned(result, seed, latency=None, **kw):
    bus = _Bus({i: machine(i, result, lockstep=False, **kw) for i in range(1, 5)}, seed=seed, latency=latency)
    bus.start()
    bus.run(until=lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= 10 for i in b.alive))
    bus.partition([(1, 2), (3, 4)])
    bus.side = frozenset((1, 2))
    bus.run(max_time=bus.now + PARTITION_S)
    assert bus.machines[1].ring == (1, 2) and bus.machines[3].ring == (3, 4)
    return bus


def test_a_joiner_beside_a_member_takes_an_entry_position_instead_of_crashing(shared):
    bus = _partitioned(shared, seed=0)
    m1, m4 = bus.machines[1], bus.machines[4]
    m4.p_own = m1.p_own + np.array([0.012, -0.01])  # where the namespace run had it: < 2 r_a from 1
    bus.heal()
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    assert m4.counters.get("entry_moved") == 1 and bus.crashed == []
    first = next(h for h in m4.history if h["round"] >= m4.member_since)  # its first round as a member
    assert np.hypot(*(first["p"] - m1.p_own)) > 0.1  # far off the member's point


def test_views_lost_at_the_heal_are_sent_again(shared):
    bus = _partitioned(shared, seed=1)
    bus.blackout_until = bus.now + 0.3  # every view sent as the tokens came back is lost
    bus.heal()
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    assert {i for i in range(1, 5) if bus.machines[i].counters.get("merge_join")} == {3, 4}


def test_stale_views_after_admission_do_not_drive_a_fresh_member_out(shared):
    """Seed 0 with 1–31 ms links (rounds of 10 ms): a member's view — sent before it heard of a
    joiner's admission, with a round past the joiner's — reached the joiner just after it took
    its place (first seen with seed 6: agent 2's view (1, 2) reaching agent 3)."""
    bus = _partitioned(shared, seed=0, latency=lambda r: 0.001 + 0.03 * r.random())
    bus.heal()
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    assert {i: bus.machines[i].counters.get("merge_join") for i in (3, 4)} == {3: 1, 4: 1}
    assert sum(bus.machines[i].counters.get("stale_view", 0) for i in (3, 4)) >= 1


def test_a_view_without_us_is_ignored_only_while_fresh(shared):
    bus = _partitioned(shared, seed=0, merge_wait=0.2)
    bus.heal()
    m3 = bus.machines[3]
    bus.run(until=lambda b: m3.state == "cover" and m3.member_since > 0 and 3 in m3.ring and len(m3.ring) >= 3)
    assert m3.fresh_member

    def view():  # member 2's view, leaving 3 out, from a round past ours
        return MessageReceived(keys.ring_key(SWARM), RingMembership(
            envelope(SWARM, 2, round=m3.t + 5, epoch=9), ids=tuple(j for j in m3.ring if j != 3)))

    m3.handle(view(), bus.now)
    assert m3.state == "cover" and m3.counters.get("stale_view") == 1
    bus.run(until=lambda b: not m3.fresh_member)  # merge_wait later: a member's word counts again
    assert m3.state == "cover"
    m3.handle(view(), bus.now)
    assert m3.state == "join" and m3.counters.get("merge_join") == 2


def test_departure_notice_of_an_admitted_joiner_cancels_its_admission(shared):
    """The coordinator still holds dead_at[3] from the partition; 3, admitted but not yet placed
    there, leaves again: its notice cancels the admission (before the fix it was dropped)."""
    bus = _partitioned(shared, seed=0)
    m1 = bus.machines[1]
    assert 3 in m1.dead_at
    bus.heal()
    bus.run(until=lambda b: 3 in m1.join_at)
    R = m1.join_at[3]
    notice = RingMembership(envelope(SWARM, 3, round=R + 1, epoch=9), ids=(1, 2), removed=(3,))
    m1.handle(MessageReceived(keys.ring_key(SWARM), notice), bus.now)
    assert 3 not in m1.join_at and 3 not in m1.ring and 3 not in m1.sent_admissions


def test_goodbye_to_the_old_ring_arriving_after_the_admission_does_not_cancel_it(shared):
    """CI, 2026-12-12: 3 said goodbye to ring (3, 4) at round 58 and was admitted by 1 at round
    60; member 2 heard the admission first (senders are not ordered with each other), then the
    goodbye — it cancelled the admission, went on without 3, and 3 had to leave and re-join."""
    bus = _partitioned(shared, seed=0)
    m2 = bus.machines[2]
    bus.heal()
    bus.run(until=lambda b: m2.join_at)  # the first of 3 and 4 admitted; the other is still in (3, 4)
    (x, R), = m2.join_at.items()
    other = 7 - x
    assert other not in m2.members.alive(m2.t)
    goodbye = RingMembership(envelope(SWARM, x, round=R - 2, epoch=9), ids=(other,), removed=(x,))
    m2.handle(MessageReceived(keys.ring_key(SWARM), goodbye), bus.now)
    assert x in m2.join_at and m2.counters.get("old_ring_departure") == 1
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    assert {i: bus.machines[i].counters.get("merge_join") for i in (3, 4)} == {3: 1, 4: 1}


def test_a_forged_or_replayed_admission_is_refused_and_later_joiners_are_admitted(shared):
    """Nemesis seed 11 (partition, garbage, kill, join): the adversary moved the coordinator's
    admission of agent 4 a million rounds ahead; members 2 and 3 admitted 4 from round 1,002,503
    — it never came — and refused every later admission (agent 5 re-joined for the rest of the run)."""
    from tests.agent.test_inmemory_rejoin import swarm

    bus = swarm(shared)
    bus.run(until=lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= 10 for i in b.alive))
    for i in (2, 3, 4):
        m = bus.machines[i]
        for R in (m.t + 10 ** 6, m.t - 500):  # a forged round, a replay
            notice = RingMembership(envelope(SWARM, 1, round=R, epoch=m.epoch), ids=m.ring + (9,))
            m.handle(MessageReceived(keys.ring_key(SWARM), notice), bus.now)
        assert 9 not in m.join_at and m.counters.get("future_round") == 1 and m.counters.get("stale_round") == 1
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
