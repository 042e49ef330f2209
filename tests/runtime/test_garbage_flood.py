"""Issue 6's garbage goal, scaled down: a flood of 2,000 payloads on EVERY key of the swarm (96,000 on 48 keys
in all, the matrix row's sender: one BLOCK publisher per key, no pacing) into a lockstep run of 4
real agent processes on loopback — 0 crashes, every payload counted by every agent that hears
its key under its expected reason (exact, reason by reason), the run converges. `poricov chaos
--only garbage` runs the full 10,000 per key (480,000).
"""
from __future__ import annotations

import pytest

from poricov.protocol import keys
from poricov.runtime.chaos.suite import ChaosCase, prepare_small, run_case
from poricov.runtime.chaos.faults import ChaosFault, garbage_corpus
from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit

PER_KEY = 2_000
N_KEYS = 4 * (len(keys.AGENT_KINDS) + 3) + 1 + 1 + 1 + 1
"""Keys of a 4-agent swarm: per agent its AGENT_KINDS keys, cmd/<id>, metrics/<id>, fault control;
plus ring, cmd/all, an unknown sender's partition key and the one nobody hears (a patch
assignment)."""
LIMIT = 150  # seconds, start-up included (two loaded cores)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return prepare_small(tmp_path_factory.mktemp("flood-prepared"))


def test_corpus_has_count_payloads_on_every_key():
    import random

    sent: dict[str, int] = {}
    for key, _payload, _reason in garbage_corpus("s", [1, 2, 3, 4], random.Random(0), 30):
        sent[key] = sent.get(key, 0) + 1
    assert len(sent) == N_KEYS and set(sent.values()) == {30}


def test_garbage_flood_on_every_key_counted_exactly_and_the_run_converges(small, tmp_path):
    scenario, scenario_path, prepared = small
    # 1000 lockstep rounds: the flood is over by round ~100–200 here; the run outlasts it
    case = ChaosCase("flood", lambda: [ChaosFault("garbage", 5, count=PER_KEY)], overrides=("iterations=1000",),
                     timeout=LIMIT - 20)
    with time_limit(LIMIT):
        row = run_case(case, scenario=scenario, scenario_path=scenario_path, prepared=prepared, out=tmp_path,
                       base_port=19540, swarm="h6flood")
    assert swarm_processes("h6flood") == []
    assert row["crashes"] == 0 and row["stuck"] == [] and set(row["exit_codes"].values()) == {0}, row
    g = row["garbage"]
    assert g["complete"] and g["per_key_min"] == PER_KEY and g["keys"] == N_KEYS, g
    assert g["sent"] == N_KEYS * PER_KEY
    assert g["done_round"] < 1000  # the flood was over while the agents still ran
    for a, acc in g["agents"].items():
        assert acc["exact"] and acc["counted"] == acc["expected"], (a, acc["diff"])
        assert acc["counted"] > 30 * PER_KEY  # every agent hears most of the swarm's keys
    assert g["exact"]
    assert row["imbalance"] is not None and row["imbalance"] <= 1.005 and row["rings"] == 1, row
