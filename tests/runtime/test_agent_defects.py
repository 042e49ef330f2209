"""Defects of the agent core that the nemesis and the adversary found, each as the smallest
reproducer, kept as regression tests: a lockstep agent left alone (a partition or a pause longer
than merge_wait) plays its rounds paced, one per "cover.alone" timer, and merges back into the
ring when its peers return instead of finishing the run alone; a covering machine keeps no state
per round (AgentMachine.history holds the latest config.keep_rounds records); a lockstep round
whose values were lost on a link that closed and came back is re-sent when it stalls, so a
swarm frozen past the lease goes on. The map phase's
raises on a contradicting PatchAssignment or a record of another stage, found the same way:
tests/agent/test_patch_map_adversary.py."""
from __future__ import annotations

import pytest

from poricov.agent.inmemory import InMemorySwarm
from poricov.agent.machine import AgentConfig, AgentMachine
from poricov.agent.map_phase import MapResult
from poricov.agent.scenario import scenario_from_dict
from poricov.agent.world import COARSE

SWARM = "defects"
BASE = dict(agents=4, surface=dict(generator=dict(holes=2, vertices=1000, seed=0)), gains=dict(K_star=2, T_eps=5.0),
            faults=[])


@pytest.fixture(scope="module")
def world():
    from poricov.mapper.inverse import InverseMap
    from poricov.runtime.setup.prepare import prepare

    sc = scenario_from_dict(dict(BASE, iterations=60))  # the World does not depend on iterations
    cmap, w = prepare(sc, resolution=COARSE)
    return MapResult(w, InverseMap(cmap.mesh, cmap.W).to_surface)


def _bus(world, iterations, n=4):
    sc = scenario_from_dict(dict(BASE, agents=n, iterations=iterations))
    bus = InMemorySwarm({i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=world,
                                                     lockstep=True)) for i in range(1, n + 1)}, seed=1)
    bus.start()
    return bus


def test_a_lone_lockstep_agent_does_not_race_through_its_rounds(world):
    """Cut off for twice merge_wait, agent 1 goes on alone one round per event at most (paced),
    hears its peers when the partition heals, leaves its ring of one and is admitted to theirs."""
    bus = _bus(world, iterations=3000)
    bus.run(until=lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= 30 for i in range(1, 5)))
    bus.partition([[1], [2, 3, 4]])
    cut, m1 = bus.now, bus.machines[1]
    t_cut = m1.t
    while bus.now <= cut + 4.0:  # twice merge_wait, alone
        before = m1.t
        assert bus.step()
        assert m1.t - before <= 1
    assert t_cut < m1.t < 3000  # it went on alone, and did not finish the run
    bus.heal()
    bus.run(until=lambda b: all(b.machines[i].state in ("converged", "stopped") for i in b.alive))
    rings = {i: tuple(bus.machines[i].ring) for i in range(1, 5)}
    assert len(set(rings.values())) == 1 and sorted(rings[1]) == [1, 2, 3, 4], rings
    assert m1.counters.get("merge_join") == 1 and m1.state == "converged"


def test_a_covering_machine_keeps_no_state_per_round(world):
    bus = _bus(world, iterations=100_000, n=2)
    bus.run(until=lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= 500 for i in (1, 2)))
    m1 = bus.machines[1]
    at_500, computed = len(m1.history), m1.rounds_computed
    bus.run(until=lambda b: all(b.machines[i].t >= 1500 for i in (1, 2)))
    assert len(m1.history) == at_500 == 1
    assert m1.rounds_computed - computed >= 1000
    report = m1.report()
    assert report["rounds"] == m1.rounds_computed == m1.t
    assert report["last_round"]["round"] == m1.history[-1]["round"] == m1.t - 1



def test_round_values_lost_on_a_link_are_sent_again(world):
    """A link that closes and comes back drops what it held, with no liveliness change the
    agents see (both ends were stopped past the lease together, e.g. a benchmark freezing the
    swarm): each agent's round values are lost on the way. The stalled round re-sends them."""
    import heapq

    from poricov.agent.events import MessageReceived

    bus = _bus(world, iterations=80, n=2)

    def in_flight(b):
        return [e for e in b._queue if isinstance(e[3], MessageReceived) and e[3].key.endswith("/partition")]

    bus.run(until=lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= 10 for i in (1, 2))
            and len(in_flight(b)) > 0)
    lost = in_flight(bus)
    bus._queue[:] = [e for e in bus._queue if e not in lost]  # the link drops what it held
    heapq.heapify(bus._queue)
    bus.run(until=lambda b: all(b.machines[i].state in ("converged", "stopped") for i in b.alive), max_time=bus.now + 120)
    assert all(bus.machines[i].state == "converged" and bus.machines[i].t == 80 for i in (1, 2)), \
        {i: (bus.machines[i].state, bus.machines[i].t) for i in (1, 2)}


def test_a_whole_swarm_paused_past_the_lease_resumes_its_rounds(world):
    """Every agent stopped together past the link lease (a host suspended, a benchmark freezing
    the swarm): each link drops what it held, so each agent's last round values are lost on the
    way. On resume the agents re-find each other, re-send their round's values and go on."""
    bus = _bus(world, iterations=120, n=2)
    bus.run(until=lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= 10 for i in (1, 2)))
    for i in (1, 2):
        bus.pause(i)
    for i in (1, 2):
        bus.expire(i)
    t_stop = bus.now
    bus.run(until=lambda b: b.now > t_stop + 1.0)
    for i in (1, 2):
        bus.resume(i)
    bus.run(until=lambda b: all(b.machines[i].state in ("converged", "stopped") for i in b.alive), max_time=bus.now + 120)
    assert all(bus.machines[i].state == "converged" and bus.machines[i].t == 120 for i in (1, 2)), \
        {i: (bus.machines[i].state, bus.machines[i].t) for i in (1, 2)}
    assert tuple(bus.machines[1].ring) == tuple(bus.machines[2].ring) == (1, 2)
