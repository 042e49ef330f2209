"""Fixtures shared by several agent test files."""
from __future__ import annotations

import pytest

from poricov.agent.map_phase import MapResult
from poricov.agent.scenario import scenario_from_dict
from poricov.agent.world import COARSE
from poricov.mapper.inverse import InverseMap
from poricov.runtime.setup.prepare import prepare


@pytest.fixture(scope="module")
def shared():
    """The map result (World and τ⁻¹, COARSE) every machine of the in-memory rejoin swarm
    (tests.agent.test_inmemory_rejoin.BASE) is given: built once per test module."""
    from tests.agent.test_inmemory_rejoin import BASE

    sc = scenario_from_dict(dict(BASE, iterations=60))  # the World does not depend on iterations
    cmap, world = prepare(sc, resolution=COARSE)
    return MapResult(world, InverseMap(cmap.mesh, cmap.W).to_surface)


@pytest.fixture
def close_phases():
    """Collects in-memory swarms whose patch map phases are closed at teardown (their script threads end)."""
    buses = []
    yield buses.append
    for bus in buses:
        for m in bus.machines.values():
            m.map_phase.close()
