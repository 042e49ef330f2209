"""The garbage goal, scaled down: a flood of up to 2,000 payloads on EVERY key of the swarm (the
matrix row's sender: one BLOCK publisher per key, no pacing, stopped at a round so it is over
before the run) into a lockstep run of 4 real agent processes on loopback — 0 crashes, every
payload an agent received counted under its expected reason (exact, reason by reason, on the
received set), the run converges. `poricov chaos --only garbage` runs 10,000 per key.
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
    # 1500 lockstep rounds; the flood stops at round 700 whatever is left to send (a slow
    # machine sends less), so it is over before the run, and the 800 rounds after it let every
    # agent count what it still had in hand
    case = ChaosCase("flood", lambda: [ChaosFault("garbage", 5, count=PER_KEY, until_round=700)],
                     overrides=("iterations=1500",), timeout=LIMIT - 20)
    with time_limit(LIMIT):
        row = run_case(case, scenario=scenario, scenario_path=scenario_path, prepared=prepared, out=tmp_path,
                       base_port=19540, swarm="h6flood")
    assert swarm_processes("h6flood") == []
    assert row["crashes"] == 0 and row["stuck"] == [] and set(row["exit_codes"].values()) == {0}, row
    g = row["garbage"]
    assert g["keys"] == N_KEYS and g["per_key_max"] <= PER_KEY, g
    assert g["sent"] <= N_KEYS * PER_KEY and g["sent"] > 10 * N_KEYS
    assert g["ended_before_run"] and g["done_round"] < 1500  # the flood was over while the agents still ran
    for a, acc in g["agents"].items():
        assert acc["exact"] and acc["counted"] == acc["expected"], (a, acc["diff"])  # exact on what it received
        # it cannot receive what was not sent; most of it arrives (BLOCK publishers on loopback; a
        # loaded machine's run lost ~1 % on the way to one agent: not counted, not expected)
        assert 0.5 * acc["sent"] < acc["expected"] <= acc["sent"], (a, acc)
        assert acc["counted"] > 30 * g["per_key_min"]  # every agent hears most of the swarm's keys
    assert g["exact"]
    assert row["imbalance"] is not None and row["imbalance"] <= 1.005 and row["rings"] == 1, row


def test_accounting_is_on_what_an_agent_received_not_on_what_was_sent():
    """An agent that received only part of the flood (it ended first, or the link lost some) is
    exact on what it received; a counter that misses one received payload is not."""
    from poricov.runtime.chaos.suite import _garbage_accounting

    f = ChaosFault("garbage", 5, count=2)
    key = keys.agent_key("s", 2, "partition")
    f.sent_by_key = {(key, "transport.malformed"): 10, (key, "machine.sender_mismatch"): 4}
    f.sent = {"transport.malformed": 10, "machine.sender_mismatch": 4}
    f.garbage_s, f.garbage_done_round = 1.0, 50

    def summary(received: dict, counted: dict):
        return {"transport": {"tagged": {key: received}, "rejected": {"malformed": counted.get("malformed", 0)}},
                "core": {"counters": {"sender_mismatch": counted.get("sender_mismatch", 0)}}}

    agents = {1: summary({"transport.malformed": 6, "machine.sender_mismatch": 1}, {"malformed": 6, "sender_mismatch": 1}),
              3: summary({"transport.malformed": 10, "machine.sender_mismatch": 4}, {"malformed": 9, "sender_mismatch": 4})}
    g = _garbage_accounting("s", [f], agents, iterations=100)
    assert g["agents"][1]["exact"] and g["agents"][1]["expected"] == 7 and g["agents"][1]["sent"] == 14
    assert not g["agents"][3]["exact"] and g["agents"][3]["diff"] == {"transport.malformed": -1}
    assert not g["exact"] and g["ended_before_run"]
    assert not _garbage_accounting("s", [f], agents, iterations=40)["ended_before_run"]
