"""Key table: every builder parses back to what built it; foreign and malformed keys are named errors."""
from __future__ import annotations

import pytest

from poricov.protocol import keys
from poricov.protocol.keys import ForeignKeyError, KeyExprError, MalformedKeyError, ParsedKey, key_matches, parse_key
from poricov.protocol.messages import MESSAGE_TYPES


@pytest.mark.parametrize("key,parsed", [
    (keys.agent_key("s1", 4, "partition"), ParsedKey("s1", "partition", agent=4)),
    (keys.agent_key("s1", 4, "episode_cost"), ParsedKey("s1", "episode_cost", agent=4)),
    (keys.agent_key("s1", 12, "episode_choice"), ParsedKey("s1", "episode_choice", agent=12)),
    (keys.agent_key("s1", 2, "map_data"), ParsedKey("s1", "map_data", agent=2)),
    (keys.patch_key("s1", 3, "patch_assignment"), ParsedKey("s1", "patch_assignment", patch=3)),
    (keys.ring_key("s1"), ParsedKey("s1", "ring")),
    (keys.cmd_key("s1", 2), ParsedKey("s1", "cmd", agent=2)),
    (keys.cmd_key("s1", "all"), ParsedKey("s1", "cmd", all_agents=True)),
    (keys.metrics_key("s1", 7), ParsedKey("s1", "metrics", agent=7)),
    (keys.alive_key("s1", 7), ParsedKey("s1", "alive", agent=7)),
])
def test_build_then_parse(key, parsed):
    assert key.startswith("poricov/s1/")
    assert parse_key(key) == parsed
    assert parse_key(key, swarm="s1") == parsed


def test_every_kind_names_a_message_type():
    for kind, tag in keys.KIND_MESSAGE.items():
        assert tag is None or tag in MESSAGE_TYPES, kind
    for kind in keys.AGENT_KINDS:
        pk = parse_key(keys.agent_key("x", 1, kind))
        assert pk.kind == kind and pk.message_type == ("map_data" if kind == "map_final" else kind)
    # agent/*/map does not match agent/<id>/map/final: an agent may hear one without the other
    assert not keys.key_matches(keys.agent_wildcard("x", "map_data"), keys.agent_key("x", 1, "map_final"))


def test_table_example_keys():
    assert keys.agent_key("demo", 3, "position") == "poricov/demo/agent/3/position"
    assert keys.patch_key("demo", 5, "patch_assignment") == "poricov/demo/patch/5/assignment"
    assert keys.alive_key("demo", 3) == "poricov/demo/alive/3"


@pytest.mark.parametrize("key", ["other/s1/ring", "ring", "poricov", "poricov/s1"])
def test_outside_our_root_is_foreign(key):
    with pytest.raises(ForeignKeyError):
        parse_key(key)


def test_other_swarm_is_foreign():
    with pytest.raises(ForeignKeyError, match="belongs to swarm 'b'"):
        parse_key(keys.ring_key("b"), swarm="a")


@pytest.mark.parametrize("key", [
    "poricov/s1/agent/0/partition", "poricov/s1/agent/01/partition", "poricov/s1/agent/x/partition",
    "poricov/s1/agent/1/teleport", "poricov/s1/agent/1", "poricov/s1/patch/-1/assignment",
    "poricov/s1/patch/0/interface", "poricov/s1/welding/0", "poricov/s1/rectification",  # no such messages
    "poricov/s1/ring/extra", "poricov/s1/cmd/everyone", "poricov/s1/metrics", "poricov/s!/ring",
    "poricov/s1/agent/*/partition", "poricov/s1/nothing",
])
def test_malformed(key):
    with pytest.raises(MalformedKeyError):
        parse_key(key)


def test_builders_validate():
    with pytest.raises(KeyExprError):
        keys.agent_key("s", 0, "partition")
    with pytest.raises(KeyExprError):
        keys.agent_key("bad swarm", 1, "partition")
    with pytest.raises(KeyExprError):
        keys.agent_key("s", 1, "nope")
    with pytest.raises(KeyExprError):
        keys.cmd_key("s", True)


def test_wildcards_match_like_zenoh():
    w = keys.agent_wildcard("s", "partition")
    assert key_matches(w, keys.agent_key("s", 3, "partition"))
    assert not key_matches(w, keys.agent_key("s", 3, "position"))
    assert not key_matches(w, keys.agent_key("t", 3, "partition"))
    assert key_matches(keys.swarm_wildcard("s"), keys.agent_key("s", 3, "episode_cost"))
    assert key_matches(keys.swarm_wildcard("s"), keys.ring_key("s"))
    assert not key_matches(keys.swarm_wildcard("s"), keys.ring_key("s2"))
    assert key_matches(keys.alive_wildcard("s"), keys.alive_key("s", 9))
    assert not key_matches("poricov/s/agent/*", keys.agent_key("s", 3, "episode_cost"))
