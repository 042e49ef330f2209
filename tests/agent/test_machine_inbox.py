"""The round inbox's window rules and the ring view's rules (poricov.agent.machine.inbox, .ring),
without a machine: every refusal counted by its reason."""
from __future__ import annotations

from collections import Counter

import numpy as np

from poricov.agent.machine.inbox import FINAL_SLACK, RoundInbox
from poricov.agent.machine.ring import Membership
from poricov.protocol.messages import RingMembership, envelope


def _counting():
    c = Counter()
    return c, (lambda reason: c.update([reason]))


def test_the_window_refuses_and_counts_far_rounds():
    box, (c, count) = RoundInbox(2), _counting()
    assert [box.window_ok(r, 10, count) for r in (7, 8, 12, 13)] == [False, True, True, False]
    assert c == {"stale_round": 1, "future_round": 1}
    assert box.in_window(8, 10) and not box.in_window(13, 10) and c == {"stale_round": 1, "future_round": 1}


def test_values_only_from_members_and_fresh_joiners_from_their_round():
    members, (c, count) = Membership((1, 2, 3)), _counting()
    members.dead_at[3] = 5
    members.join_at[9] = 12
    box = RoundInbox(100)
    assert box.accepts(4, 3, members, t=4, floor=True, count=count)
    assert not box.accepts(5, 3, members, t=5, floor=True, count=count)  # gone from round 5 on
    assert not box.accepts(12, 9, members, t=11, floor=False, count=count)  # no "join" Hello yet
    members.join_fresh.add(9)
    assert not box.accepts(11, 9, members, t=11, floor=False, count=count)  # before its first round
    assert box.accepts(12, 9, members, t=11, floor=False, count=count)
    assert not box.accepts(3, 1, members, t=4, floor=True, count=count)  # lockstep: round 3 is computed
    assert box.accepts(3, 1, members, t=4, floor=False, count=count)
    assert c == {"not_member": 1, "before_admission": 2, "stale_round": 1}


def test_a_final_state_counts_only_from_a_member_near_the_end():
    members, (c, count) = Membership((1, 2)), _counting()
    box = RoundInbox(100)
    assert box.final_counts(2, members, True, 50, count) and not box.final_counts(7, members, True, 50, count)
    assert not box.final_counts(2, members, False, 50, count)
    # async: judged by the sender's own last ψ
    box.put_partition(50 - FINAL_SLACK - 1, 2, 1.0, None)
    assert not box.final_counts(2, members, None, 50, count)
    box.put_partition(50 - FINAL_SLACK, 2, 1.0, None)
    assert box.final_counts(2, members, None, 50, count)
    assert c == {"early_final": 3}


def test_latest_values_and_the_bounded_buffer_of_a_joiner():
    box = RoundInbox(2)
    box.put_partition(5, 4, 0.5, None)
    assert not box.has_latest(4)  # a ψ without a p̂
    box.put_position(3, 4, np.array([0.1, 0.2]))
    assert box.has_latest(4) and box.latest[4][:2] == (5, 0.5) and box.latest[4][3] == 3
    box.put_position(2, 4, np.array([9.0, 9.0]))  # older: kept by round, not as the latest
    assert box.latest[4][3] == 3 and box.holds(4, 5) is False and 4 in box.p[2]
    for r in range(100, 120):
        assert box.keeps_any(r)
        box.put_partition(r, 4, 0.0, np.zeros(2))
    assert len(set(box.psi) | set(box.p)) <= 4 * box.window  # a forged far round cannot flood it
    box.forget(4, from_round=110)
    assert all(4 not in box.psi[r] for r in box.psi if r >= 110) and 4 in box.latest


def test_a_joiners_view_keeps_what_it_knows_of_its_peers_and_nothing_of_its_ring():
    members = Membership((1, 2, 3), epoch=4)
    members.live |= {2, 3}
    members.dead_at[3] = 7
    members.join_at[5] = 9
    members.done_peers.add(2)
    fresh = members.for_joining()
    assert fresh.ids == () and fresh.dead_at == {} and fresh.join_at == {} and fresh.done_peers == set()
    assert fresh.epoch == 4 and fresh.live == {2, 3}
    assert members.alive(6) == (1, 2, 3) and members.alive(7) == (1, 2)


def test_an_admission_comes_from_the_coordinator_and_adds_one_peer():
    members = Membership((2, 3, 4))

    def notice(sender, ids, removed=()):
        return RingMembership(envelope("t", sender, 10), ids=ids, removed=removed)

    alive = members.alive(0)
    assert members.is_admission(notice(2, (2, 3, 4, 7)), 2, 3, alive, lockstep=True)
    assert not members.is_admission(notice(3, (2, 3, 4, 7)), 3, 4, alive, lockstep=True)  # not the coordinator
    assert not members.is_admission(notice(2, (2, 3, 7)), 2, 3, alive, lockstep=True)  # not our ring (lockstep)
    assert members.is_admission(notice(2, (2, 3, 7)), 2, 3, alive, lockstep=False)
    assert not members.is_admission(notice(2, (2, 3, 4, 7), removed=(4,)), 2, 3, alive, lockstep=True)
    assert not members.is_admission(notice(2, (2, 4, 3)), 2, 4, alive, lockstep=False)  # nobody new


def test_an_admission_names_a_first_round_a_coordinator_in_our_window_could_name():
    box, (c, count) = RoundInbox(2), _counting()
    # t_c ≤ t + 1 in lockstep: R = t_c + 2 ≤ t + 3; before the anchor window ends, R = steps
    assert [box.admission_ok(R, 100, 50, count) for R in (50, 99, 103, 104, 105, 100 + 10 ** 6)] \
        == [True, True, True, True, False, False]  # (late by up to LATE_ADMISSION: links that reorder)
    assert box.admission_ok(500, 10, 500, count) and not box.admission_ok(49, 100, 50, count)
    assert not RoundInbox(100).admission_ok(150, 300, 50, count)  # async: older than the window
    assert c == {"future_round": 2, "stale_round": 2}
