"""Defects of the agent core that the nemesis and the adversary found, each as the smallest
reproducer that fails today. They are marked xfail(strict=True): fixing the agent makes them
pass, and strict turns that pass into a failure here, so the mark is removed with the fix.
(agent/ is another engineer's; the runtime cannot work around them. The map phase's raises on a
contradicting PatchAssignment or a record of another stage, found the same way, are fixed:
tests/agent/test_patch_map_adversary.py.)"""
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


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="agent defect: a lockstep agent left alone computes every remaining round "
                                       "in one handler call once merge_wait ends (cover.enter_round's loop never "
                                       "returns), so a partition or pause longer than merge_wait makes it finish "
                                       "the run alone, deaf to the peers that come back")
def test_a_lone_lockstep_agent_does_not_race_through_its_rounds(world):
    bus = _bus(world, iterations=3000)
    bus.run(until=lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= 30 for i in range(1, 5)))
    bus.partition([[1], [2, 3, 4]])
    cut = bus.now
    bus.run(until=lambda b: b.now > cut + 4.0)  # twice merge_wait, alone
    bus.heal()
    bus.run(until=lambda b: all(b.machines[i].state in ("converged", "stopped") for i in b.alive))
    rings = {i: tuple(bus.machines[i].ring) for i in range(1, 5)}
    assert len(set(rings.values())) == 1, rings  # today: agent 1 finished its 3,000 rounds in a ring of one


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="agent defect: AgentMachine.history keeps one record per round forever "
                                       "(~1.3 KB: a 10-minute lockstep run grows each agent's heap by tens of MB)")
def test_a_covering_machine_keeps_no_state_per_round(world):
    bus = _bus(world, iterations=100_000, n=2)
    bus.run(until=lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= 500 for i in (1, 2)))
    at_500 = len(bus.machines[1].history)
    bus.run(until=lambda b: all(b.machines[i].t >= 1500 for i in (1, 2)))
    assert len(bus.machines[1].history) == at_500  # today: 1,000 more records
