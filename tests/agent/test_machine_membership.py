"""poricov.agent.membership's rules and the machine's membership decisions that need no World."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.events import MessageReceived, Stop
from poricov.agent.machine import AgentConfig, AgentMachine
from poricov.agent.membership import ccw_gap, entry_phase, entry_position, insert_by_phase, view_key
from poricov.agent.scenario import scenario_from_dict
from poricov.protocol import keys
from poricov.protocol.messages import Hello, PartitionState, envelope

SC = scenario_from_dict(dict(agents=3, iterations=50, faults=[]))


def never(_sc):
    pytest.fail("the map builder must not run in these tests")


def machine(agent_id=1, **kw) -> AgentMachine:
    m = AgentMachine(AgentConfig(agent_id=agent_id, swarm="t", scenario=SC, map_builder=never, **kw))
    m.start(0.0)
    return m


def hello(sender, where=None, round=0):
    caps = ("lockstep", "map.ReferenceMapPhase") + ((where,) if where else ())
    return MessageReceived(keys.agent_key("t", sender, "hello"), Hello(envelope("t", sender, round), capabilities=caps))


# -- pure rules ------------------------------------------------------------------------------
def test_view_precedence_more_members_then_the_lowest_id():
    assert view_key((3, 1, 2)) > view_key((4,))  # a lone agent loses, whatever its epoch
    assert view_key((1, 2)) > view_key((3, 4))  # equal halves: the one holding the lowest id
    assert view_key((2, 5, 6)) > view_key((1, 3))
    assert max([(3, 4), (1, 2)], key=view_key) == (1, 2)


def test_ccw_gap_wraps():
    assert ccw_gap(6.0, 0.5) == pytest.approx(0.5 + 2 * np.pi - 6.0)
    assert ccw_gap(1.0, 1.0) == pytest.approx(2 * np.pi)


def test_entry_phase_is_the_midpoint_of_the_sector_holding_the_point():
    psi = np.array([0.5, 2.0, 4.0])
    assert entry_phase(lambda p, s: np.array([1]), psi, np.zeros(2)) == pytest.approx(3.0)
    assert entry_phase(lambda p, s: np.array([0]), np.array([6.0, 1.0]), np.zeros(2)) == \
        pytest.approx((6.0 + (1.0 + 2 * np.pi - 6.0) / 2) - 2 * np.pi)  # the midpoint wraps past 2π
    # the last sector runs through 2π: from 4.0 to 0.5 + 2π
    assert entry_phase(lambda p, s: np.array([2]), psi, np.zeros(2)) == pytest.approx((4.0 + 0.5 + 2 * np.pi) / 2)
    # outside Ξ (−1): the widest sector
    assert entry_phase(lambda p, s: np.array([-1]), psi, np.zeros(2)) == pytest.approx((4.0 + 0.5 + 2 * np.pi) / 2)
    assert entry_phase(lambda p, s: pytest.fail("one member: no sector look-up"), np.array([1.0]), np.zeros(2)) \
        == pytest.approx(1.0 + np.pi)


def test_insert_by_phase_keeps_counter_clockwise_order():
    psi = {1: 0.3, 2: 2.0, 3: 5.0}
    assert insert_by_phase((1, 2, 3), {**psi, 9: 1.0}, 9) == (1, 9, 2, 3)
    assert insert_by_phase((1, 2, 3), {**psi, 9: 6.0}, 9) == (1, 2, 3, 9)  # between 5.0 and 0.3 + 2π
    assert insert_by_phase((2, 3, 1), {**psi, 9: 0.1}, 9) == (2, 3, 9, 1)  # rotation of the ring is kept
    assert insert_by_phase((4,), {4: 1.0, 9: 4.0}, 9) == (4, 9)
    assert insert_by_phase((1, 2), {1: 0.0, 2: 1.0}, 2) == (1, 2)


class _Disk:
    """Unit disk with one hole of radius 0.3 at (0.5, 0)."""

    def hole_clearance(self, q):
        return np.hypot(q[:, 0] - 0.5, q[:, 1]) - 0.3


def test_entry_position_clears_holes_and_members_and_is_seeded():
    others = np.array([[-0.5, 0.0], [0.0, 0.5]])
    p = entry_position(_Disk(), others, seed=0, agent_id=5, r_a=0.02)
    assert np.hypot(*p) <= 0.9 and _Disk().hole_clearance(p[None])[0] >= 0.08
    assert np.min(np.hypot(*(others - p).T)) >= 8 * 0.02
    assert np.array_equal(p, entry_position(_Disk(), others, seed=0, agent_id=5, r_a=0.02))
    assert not np.array_equal(p, entry_position(_Disk(), others, seed=0, agent_id=6, r_a=0.02))


# -- the machine -----------------------------------------------------------------------------
def test_a_covering_swarm_makes_a_discovering_agent_join_without_waiting_for_everyone():
    m = machine(2)
    m.handle(hello(1, "cover", round=40), 0.1)
    assert m.state == "map" and m.phase.joining  # agent 3 never said Hello: no matter


def test_a_finished_swarm_stops_a_latecomer():
    m = machine(2)
    acts = m.handle(hello(1, "converged", round=50), 0.1)
    assert m.state == "converged" and Stop("converged") in acts


def test_a_new_id_needs_join_and_waits_for_the_covering_swarm():
    with pytest.raises(ValueError, match="join=True"):
        machine(7)
    m = machine(7, join=True)
    m.handle(hello(1), 0.1)
    m.handle(hello(2), 0.1)
    m.handle(hello(3), 0.1)
    assert m.state == "discover"  # an assembling swarm is not one to join
    m.handle(hello(1, "cover", round=12), 0.2)
    assert m.state == "map"


def test_forged_rounds_are_counted_per_reason_before_cover():
    m = machine(1)
    for r in (SC.iterations, SC.iterations + 1, 10 ** 8, 3):
        m.handle(MessageReceived(keys.agent_key("t", 2, "partition"), PartitionState(envelope("t", 2, r), psi=1.0)), 0.1)
    assert m.done_peers == set()
    assert m.counters == {"early_final": 1, "future_round": 3}  # round 3 > 0 + 2 (lockstep window)
    a = machine(1, lockstep=False, round_window=10)
    a.handle(MessageReceived(keys.agent_key("t", 2, "partition"), PartitionState(envelope("t", 2, 8), psi=1.0)), 0.1)
    a.handle(MessageReceived(keys.agent_key("t", 2, "partition"), PartitionState(envelope("t", 2, 11), psi=1.0)), 0.1)
    assert a.counters == {"future_round": 1} and a.latest[2][0] == 8


def test_round_window_is_checked():
    with pytest.raises(ValueError, match="round_window"):
        machine(1, round_window=1)
