"""Chaos schedules from TOML (poricov.runtime.chaos.faults.load_chaos) and as one `poricov chaos` row."""
from __future__ import annotations

import pytest

from poricov.runtime.chaos.suite import case_from_file
from poricov.runtime.chaos.faults import load_chaos


def test_a_schedule_of_every_kind_is_read(tmp_path):
    f = tmp_path / "chaos.toml"
    f.write_text("""
[[fault]]
kind = "crash"
at_iteration = 30
agents = [4]

[[fault]]
kind = "restart"
at_iteration = 50
agents = [4]

[[fault]]
kind = "sigkill"
at_iteration = 20
agents = [3]

[[fault]]
kind = "join"
at_iteration = 60
agents = [5]

[[fault]]
kind = "net"
from_start = true
loss = 0.2
delay_s = 0.05
jitter_s = 0.02

[[fault]]
kind = "partition"
at_iteration = 10
groups = [[1, 2], [3, 4]]
duration_s = 5.0
""")
    faults = load_chaos(f)
    assert [x.kind for x in faults] == ["crash", "restart", "sigkill", "join", "net", "partition"]
    assert faults[4].from_start and faults[4].settings.loss == 0.2 and faults[4].settings.delay_s == 0.05
    assert faults[5].groups == ((1, 2), (3, 4)) and faults[5].duration_s == 5.0
    case = case_from_file(f)
    assert case.victims == (3,) and case.expected_crashes == 1  # 4 crashed but was restarted
    assert [x.kind for x in case.chaos()] == [x.kind for x in faults]


@pytest.mark.parametrize("text,message", [
    ('[[fault]]\nkind = "crash"\nat_iteration = 3\nagents = [1]\nspeed = 2\n', "unknown keys ['speed']"),
    ('[[fault]]\nkind = "crash"\nat_iteration = 3\nagents = [1]\nloss = 0.5\n', "belong to kind = \"net\""),
    ('[[fault]]\nkind = "melt"\nagents = [1]\n', "chaos fault kind 'melt'"),
    ('[[fault]]\nkind = "net"\nloss = 2.0\n', "must be a probability"),
    ('[[fault]]\nkind = "restart"\nat_iteration = 3\n', "needs agents"),
    ('[faults]\nkind = "crash"\n', "unknown top-level keys"),
])
def test_bad_schedules_are_refused_naming_the_problem(tmp_path, text, message):
    f = tmp_path / "bad.toml"
    f.write_text(text)
    with pytest.raises(ValueError) as err:
        load_chaos(f)
    assert message in str(err.value)
