"""Issue 6 with real agent processes on loopback (fixed ports, multicast off): kill, crash, pause,
garbage, loss+delay from the start, partition, restart, a new agent joining, and the supervisor
killed — each bounded by its own time limit,
every process it started stopped and reaped (ChaosSupervisor's context manager; the
supervisor-kill case kills leftover agents by pid), no swarm process left behind.

One small scenario for all (poricov.runtime.chaos.suite.CHAOS_OVERRIDES: 4 agents, 1000 vertices, K*=2,
T_ε=5, 120 rounds), its COARSE map/World prepared once for the module and loaded by every agent.
"""
from __future__ import annotations

import signal

import pytest

from poricov.runtime.chaos.suite import ChaosCase, prepare_small, run_case
from poricov.runtime.chaos.faults import ChaosFault
from poricov.runtime.node.transport import FaultSettings
from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit

LIMIT = 120  # seconds per test, start-up included (two loaded cores)


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return prepare_small(tmp_path_factory.mktemp("chaos-prepared"))


def _run(small, tmp_path, case, port, swarm):
    scenario, scenario_path, prepared = small
    with time_limit(LIMIT):
        row = run_case(case, scenario=scenario, scenario_path=scenario_path, prepared=prepared, out=tmp_path,
                       base_port=port, swarm=swarm)
    assert swarm_processes(swarm) == []
    assert row["crashes"] == case.expected_crashes, row
    return row


def _one_ring(row, ids):
    """Recovered: every survivor finished in the same ring of exactly `ids`, balanced."""
    assert row["stuck"] == [], row
    assert len(row["ring_views"]) == 1 and sorted(row["ring_views"][0]) == sorted(ids), row["ring_views"]
    assert row["rings"] == 1
    assert row["imbalance"] is not None and row["imbalance"] <= 1.005, row
    assert row["reconverge"] is not None and row["reconverge"] <= 100, row


def test_kill_two_of_four_survivors_rebalance_within_100_rounds(small, tmp_path):
    case = ChaosCase("kill", lambda: [ChaosFault("sigkill", 30, agents=(3, 4))], victims=(3, 4), timeout=100)
    row = _run(small, tmp_path, case, 16170, "h6kill")
    assert row["exit_codes"] == {1: 0, 2: 0, 3: -signal.SIGKILL, 4: -signal.SIGKILL}
    assert row["detection_s"] is not None and row["detection_s"] < 1.0
    assert row["reconverge"] is not None and row["reconverge"] <= 100
    assert row["imbalance"] <= 1.005
    assert row["rings"] == 1 and row["ring_views"] == [[1, 2]]


def test_pause_5s_then_resume_is_readmitted_into_one_ring(small, tmp_path):
    # 3000 lockstep rounds (~10–30 s here): the run still goes on when agent 4 resumes (5 s after the pause)
    case = ChaosCase("pause", lambda: [ChaosFault("pause", 20, agents=(4,), duration_s=5.0)],
                     overrides=("iterations=3000",), timeout=110)
    row = _run(small, tmp_path, case, 16100, "h6pause")
    assert row["outcome"] == "exited"  # every agent finished: no deadlock
    assert set(row["exit_codes"].values()) == {0}
    assert 2.0 < row["detection_s"] < 5.0  # the 3 s link lease, not the pause's end
    assert row["counters"][4].get("merge_join") == 1  # it found the swarm had gone on, and joined it
    assert len(row["readmitted_rounds"]) == 1 and row["readmitted_rounds"][0] > 20
    _one_ring(row, (1, 2, 3, 4))


def test_garbage_on_every_key_is_counted_per_reason_and_the_run_converges(small, tmp_path):
    # (`poricov chaos` sends 10,000 on every key; 20 per key — every variant of every key at least
    # twice — keep this test short; tests/runtime/test_garbage_flood.py floods 2,000 per key)
    # 400 lockstep rounds: the run outlasts the flood, so every payload meets a running agent
    case = ChaosCase("garbage", lambda: [ChaosFault("garbage", 5, count=20)], overrides=("iterations=400",),
                     timeout=100)
    row = _run(small, tmp_path, case, 16110, "h6garb")
    assert set(row["exit_codes"].values()) == {0}
    g = row["garbage"]
    assert g["complete"] and g["per_key_min"] == g["per_key_max"] == 20 and g["keys"] >= 40, g
    for a, acc in g["agents"].items():
        assert acc["counted"] == acc["expected"] == acc["sent"], (a, acc)  # every one received and counted, none fatal
        assert acc["exact"], (a, acc["diff"])  # … each under its expected reason
        reasons = {k.split(".", 1)[1] for k in acc["by_reason"]}
        assert {"malformed", "version", "type", "schema", "nonfinite", "range", "oversize", "fault_settings",
                "foreign_swarm", "sender_mismatch", "wrong_type", "unsupported_fault", "future_round",
                "unknown_sender"} <= reasons, reasons
    assert row["imbalance"] <= 1.005 and row["rings"] == 1


def test_loss_20pc_and_50ms_delay_from_the_start_async_still_converges(small, tmp_path):
    lossy = FaultSettings(loss=0.2, delay_s=0.05, jitter_s=0.02, seed=3)
    # from the first Hello on: discovery, planning and the final-state notices lose messages too
    case = ChaosCase("loss", lambda: [ChaosFault("net", from_start=True, settings=lossy)], lockstep=False,
                     timeout=100)
    row = _run(small, tmp_path, case, 16120, "h6loss")
    assert set(row["exit_codes"].values()) == {0}
    assert row["dropped_by_faults"] > 0.1 * 4 * 120  # about a fifth of everything heard was lost
    _one_ring(row, (1, 2, 3, 4))


def test_partition_in_two_halves_for_5s_then_heal_no_agent_stuck(small, tmp_path):
    case = ChaosCase("partition", lambda: [ChaosFault("partition", 10, groups=((1, 2), (3, 4)), duration_s=5.0)],
                     lockstep=False, round_period=0.1, timeout=100)
    row = _run(small, tmp_path, case, 16130, "h6part")
    assert set(row["exit_codes"].values()) == {0}
    assert row["detection_s"] is not None and row["detection_s"] < 1.0
    # equal halves: the one holding the lowest id has precedence; 3 and 4 joined it after heal
    assert {a for a, c in row["counters"].items() if (c or {}).get("merge_join")} == {3, 4}
    assert len(row["readmitted_rounds"]) == 2
    _one_ring(row, (1, 2, 3, 4))


def test_crash_is_an_exception_in_the_agent_logged_counted_and_survived(small, tmp_path):
    case = ChaosCase("crash", lambda: [ChaosFault("crash", 30, agents=(4,))], victims=(4,), expected_crashes=1,
                     timeout=100)
    row = _run(small, tmp_path, case, 16140, "h6crash")
    assert row["exit_codes"] == {1: 0, 2: 0, 3: 0, 4: 1} and row["crash_events"] == {1: 0, 2: 0, 3: 0, 4: 1}
    assert "InjectedCrash" in (tmp_path / "agents" / "4" / "stderr.log").read_text()  # the traceback
    assert row["detection_s"] is not None and row["detection_s"] < 1.0
    _one_ring(row, (1, 2, 3))


# lockstep rounds run ~100/s: 1500 of them outlast a restarted process's start-up (a few seconds)
MODES = [pytest.param(False, "iterations=400", id="async"), pytest.param(True, "iterations=1500", id="lockstep")]


@pytest.mark.parametrize("lockstep, iterations", MODES)
def test_a_killed_agent_restarted_with_its_id_is_readmitted(small, tmp_path, lockstep, iterations):
    case = ChaosCase("restart", lambda: [ChaosFault("sigkill", 20, agents=(4,)), ChaosFault("restart", 40, agents=(4,))],
                     lockstep=lockstep, overrides=(iterations,), timeout=110)
    row = _run(small, tmp_path, case, 16200 if lockstep else 16150, "h6rest" + "ls"[:2 * lockstep])
    assert row["exit_codes"] == {1: 0, 2: 0, 3: 0, 4: 0}  # the restarted incarnation finished
    assert len(row["readmitted_rounds"]) == 1 and row["readmitted_rounds"][0] > 40
    _one_ring(row, (1, 2, 3, 4))


@pytest.mark.parametrize("lockstep, iterations", MODES)
def test_a_new_agent_joins_mid_run(small, tmp_path, lockstep, iterations):
    case = ChaosCase("join", lambda: [ChaosFault("sigkill", 20, agents=(4,)), ChaosFault("join", 40, agents=(5,))],
                     victims=(4,), lockstep=lockstep, overrides=(iterations,), timeout=110)
    row = _run(small, tmp_path, case, 16210 if lockstep else 16160, "h6join" + "ls"[:2 * lockstep])
    assert row["exit_codes"] == {1: 0, 2: 0, 3: 0, 4: -signal.SIGKILL, 5: 0}
    assert len(row["readmitted_rounds"]) == 1 and row["readmitted_rounds"][0] > 40
    _one_ring(row, (1, 2, 3, 5))


def test_supervisor_killed_mid_run_agents_finish_and_leave_reports(small, tmp_path):
    case = ChaosCase("supervisor", supervisor_kill_at=20, timeout=100)
    row = _run(small, tmp_path, case, 16180, "h6sup")
    assert row["supervisor_exit"] == -signal.SIGKILL and row["supervisor_killed_round"] < 119
    assert row["stuck"] == []
    assert row["agents_finished"] == {1: True, 2: True, 3: True, 4: True}
    assert set(row["rounds"].values()) == {120}
