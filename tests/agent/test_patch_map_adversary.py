"""The distributed map phase against well-formed messages with wrong content (docs/protocol.md,
adversary model): a forged copy of a peer's message, delivered to every agent before the real
one, is counted and dropped or starts the attempt again — it never raises, and the swarm still
ends at run_pipeline's τ to the last bit."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from poricov.agent.inmemory import InMemorySwarm
from poricov.agent.patch_map_phase import decode_records, encode_records
from poricov.agent.scenario import scenario_from_dict
from poricov.mapper.patches import run_pipeline
from poricov.runtime.setup.prepare import scenario_mesh
from tests.agent.test_patch_map_phase import _assert_same_tau, _Builder, _mapped, _swarm


class _Forger(InMemorySwarm):
    """Before the first message of `victim` that `target(msg)` picks, every agent gets a forged
    copy (forge(msg)) under the victim's name; the real message follows."""

    victim = 2

    def __init__(self, *a, target, forge, **kw):
        super().__init__(*a, **kw)
        self.target, self.forge, self.forged = target, forge, 0

    def _link(self, src, dst, event):
        msg = getattr(event, "message", None)
        if src == self.victim and dst != src and msg is not None and self.forged < self.agents_n and self.target(msg):
            self.forged += 1
            super()._link(src, dst, dataclasses.replace(event, message=self.forge(msg)))
        super()._link(src, dst, event)


def _run(default, close_phases, target, forge):
    sc, mesh, ref = default
    builder = _Builder()
    bus = _swarm(sc, mesh, builder, bus_cls=lambda ms, seed, latency: _Forger(ms, seed=seed, latency=latency,
                                                                              target=target, forge=forge))
    bus.agents_n = sc.agents - 1
    close_phases(bus)
    bus.start()
    bus.run(until=_mapped, max_time=3000.0)
    assert bus.forged == sc.agents - 1
    assert _mapped(bus), bus.states()
    _assert_same_tau(builder, ref, sc.agents)
    return builder


@pytest.fixture(scope="module")
def default():
    sc = scenario_from_dict({})  # the paper's scenario: 6 agents on the built-in 4-hole surface
    mesh = scenario_mesh(sc)
    return sc, mesh, run_pipeline(mesh, n_agents=sc.agents, compare=False)[0]


def test_a_patch_assignment_that_contradicts_ours_is_counted_and_dropped(default, close_phases):
    def forge(m):
        return dataclasses.replace(m, vertices=m.vertices[::-1].copy() + 1)

    builder = _run(default, close_phases, lambda m: getattr(m, "TYPE", "") == "patch_assignment", forge)
    rejected = [s.assignments_rejected for _, s in builder.maps]
    assert sum(rejected) == default[0].agents - 1 and max(rejected) == 1


def _first_records(m):
    return getattr(m, "TYPE", "") == "map_data" and m.slot >= 0 and m.part == 0 and m.parts == 1 and m.data.size > 2


def test_a_record_of_another_stage_waits_for_the_owners(default, close_phases):
    builder = _run(default, close_phases, _first_records, lambda m: dataclasses.replace(m, stage="forged stage"))
    assert sum(s.stage_mismatches for _, s in builder.maps) >= 1  # every agent that waited on that slot


def test_records_the_script_cannot_use_restart_the_attempt(default, close_phases):
    def forge(m):
        recs = decode_records(m.header, m.data)
        r = recs[0]
        f = next(f.name for f in dataclasses.fields(r) if isinstance(getattr(r, f.name), np.ndarray)
                 and getattr(r, f.name).size > 1)
        recs[0] = dataclasses.replace(r, **{f: getattr(r, f)[:-1]})  # one value short
        header, data = encode_records(recs)
        return dataclasses.replace(m, header=header, data=data)

    builder = _run(default, close_phases, _first_records, forge)
    errors = [s.script_errors for _, s in builder.maps]
    assert sum(errors) >= 1 and all(s.restarts >= e for (_, s), e in zip(builder.maps, errors))
