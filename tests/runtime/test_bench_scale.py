"""poricov.runtime.bench.scale (`poricov bench-scale`) and the receive-path counters it reads:
one real swarm end to end at small N, and the pure helpers (overrides, event tail, pooling,
verdicts) and counters (Transport per-kind, CoverWindow) on their own."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from poricov.runtime.bench import scale
from poricov.runtime.bench.echo_core import Ping, TinyCodec
from poricov.runtime.node.procmem import pid_alive
from poricov.runtime.node.session import LinkStatistics
from poricov.runtime.node.telemetry import CoverWindow, RowLog, RowPublisher
from poricov.runtime.node.transport import Transport
from tests.paths import REPO

N, ITERATIONS, KILL_AT = 4, 120, 60


class FakeLink:
    """A link that delivers nothing by itself: the test calls the transport's receive path."""

    def __init__(self):
        self.received = self.received_bytes = 0

    def subscribe(self, key_expr, on_bytes, max_bytes=None, on_oversize=None):
        pass

    def statistics(self):
        return LinkStatistics(0, 0, self.received, self.received_bytes)


# -- one real run ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def real_run(tmp_path_factory):
    """`poricov bench-scale --json` at N = 4 (one update, a small generated surface, the last
    agent killed at round 60 of 120), bounded: the command's own --max-seconds, and a hard
    timeout here after which every process it started is killed."""
    out = tmp_path_factory.mktemp("bench-scale")
    cmd = [sys.executable, "-m", "poricov.runtime.cli", "bench-scale", "--agents", str(N), "--updates", "momentum",
           "--holes", "2", "--vertices", "600", "--iterations", str(ITERATIONS), "--kill-at", str(KILL_AT),
           "--max-seconds", "240", "--out", str(out), "--json"]
    env = {**os.environ, "PYTHONPATH": str(REPO), "OPENBLAS_NUM_THREADS": "1"}
    p = subprocess.Popen(cmd, cwd=str(REPO), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         stdin=subprocess.DEVNULL, start_new_session=True)
    try:
        stdout, stderr = p.communicate(timeout=420)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, 9)
            p.wait()
        scale.stop_leftover_agents(out / f"n{N}-momentum")
    return dict(code=p.returncode, stdout=stdout.decode(), stderr=stderr.decode(), out=out / f"n{N}-momentum")


def test_a_real_run_prints_one_row_with_exactly_the_documented_keys(real_run):
    assert real_run["code"] == 0, real_run["stderr"][-2000:]
    lines = [ln for ln in real_run["stdout"].splitlines() if ln.strip()]
    assert len(lines) == 1
    row = json.loads(lines[0])
    assert tuple(row) == scale.ROW_KEYS
    assert (row["agents"], row["update"], row["converged"]) == (N, "momentum", True)
    assert isinstance(row["iterations_nominal"], int) and isinstance(row["iterations_after_kill"], int)
    assert 0 <= row["iterations_nominal"] < KILL_AT and 0 <= row["iterations_after_kill"] < ITERATIONS - KILL_AT


def test_the_measured_traffic_is_every_peers_partition_state_each_round(real_run):
    """All-to-all: a survivor hears N − 1 PartitionStates a round before the kill, N − 2 after;
    the pooled figure is their mix over the rounds measured (row intervals 1 … ITERATIONS − 1)."""
    row = json.loads(real_run["stdout"].splitlines()[-1])
    covers = [json.loads(p.read_text())["cover"] for p in sorted(real_run["out"].glob("agents/*/agent.json"))]
    assert len(covers) == N - 1  # the survivors; the killed agent wrote no agent.json
    rounds = ITERATIONS - 1
    expected = ((N - 1) * (KILL_AT - 1) + (N - 2) * (ITERATIONS - KILL_AT)) / rounds
    edge = 2 * (N - 1) / rounds  # a peer's next state may land either side of a window's end
    for c in covers:
        assert c["rounds"] == rounds
        ps = c["received_by_kind"]["PartitionState"]
        assert abs(ps["messages"] / rounds - expected) <= edge
        assert c["received"]["messages"] >= ps["messages"]  # the link delivers at least what was decoded
        assert ps["bytes"] >= 50 * ps["messages"]  # ψ, m, p̂ and the envelope
    assert expected - edge <= row["msgs_per_agent_round"] <= N
    pooled = sum(c["received"]["bytes"] for c in covers) / sum(c["rounds"] for c in covers)
    assert row["bytes_per_agent_round"] == pytest.approx(pooled)
    assert row["bytes_per_agent_round"] >= 50 * row["msgs_per_agent_round"]


def test_the_measured_cpu_memory_and_period_are_consistent(real_run):
    row = json.loads(real_run["stdout"].splitlines()[-1])
    assert row["round_s"] > 0 and row["wall_s"] > row["round_s"] * (ITERATIONS - 1)
    # an agent process cannot use more than the machine's cores in a round, and computes every round
    assert 0 < row["cpu_per_agent_round_s"] <= (os.cpu_count() or 1) * row["round_s"]
    assert row["rss_mb"] >= row["pss_mb"] > 10


def test_every_process_of_the_run_is_gone(real_run):
    pids = scale.spawned_pids(real_run["out"] / "events.jsonl")
    assert len(pids) == N
    assert not [p for p in pids if pid_alive(p)]


# -- the helpers -----------------------------------------------------------------------------
def test_kill_quarter_is_the_last_block_and_leaves_survivors():
    assert scale.kill_quarter(4) == [4]
    assert scale.kill_quarter(6) == [6]
    assert scale.kill_quarter(24) == list(range(19, 25))
    assert scale.kill_quarter(2) == [2]
    with pytest.raises(ValueError):
        scale.kill_quarter(1)


def test_overrides_make_the_scenario_poricov_run_validates():
    from poricov.runtime.setup.scenario_file import load_scenario

    sc = load_scenario(None, scale.scenario_overrides(12, "paper", {"holes": 8, "vertices": 1500, "seed": 3}, 150, 300))
    assert (sc.agents, sc.partition.update, sc.iterations) == (12, "paper", 300)
    assert (sc.surface.generator.holes, sc.surface.generator.vertices, sc.surface.generator.seed) == (8, 1500, 3)
    assert [(f.at_iteration, f.kind, tuple(f.agents)) for f in sc.faults] == [(150, "kill", (10, 11, 12))]
    assert sc.metric.r_a == pytest.approx(min(0.02, 0.1 / 12 ** 0.5))
    sc = load_scenario(None, scale.scenario_overrides(3, "momentum", {"holes": 2, "vertices": 600, "seed": 0}, None))
    assert sc.faults == () or list(sc.faults) == []


def test_run_command_passes_the_deadline_and_every_override():
    cmd = scale.run_command(Path("/tmp/x"), "sw", ["agents=4", "faults=[]"], 60)
    assert cmd[cmd.index("--timeout") + 1] == "60.0" and "--no-mcap" in cmd
    assert [cmd[i + 1] for i, a in enumerate(cmd) if a == "--set"] == ["agents=4", "faults=[]"]
    assert "--map-source" not in cmd  # the run's own default
    cmd = scale.run_command(Path("/tmp/x"), "sw", [], 60, map_source="reference")
    assert cmd[cmd.index("--map-source") + 1] == "reference"


def test_event_tail_reads_only_complete_new_lines(tmp_path):
    path = tmp_path / "events.jsonl"
    tail = scale.EventTail(path)
    assert tail.poll() == -1  # no file yet
    path.write_text(json.dumps({"kind": "metric", "round": 3}) + "\n" + '{"kind": "metric", "ro')
    assert tail.poll() == 3
    with open(path, "a") as fh:
        fh.write('und": 9}\n' + json.dumps({"kind": "fault"}) + "\nnot json\n")
    assert tail.poll() == 9 and tail.faults == 1


def _cover(rounds, msgs, nbytes, cpu, wall, ps=None):
    return dict(rounds=rounds, wall_s=wall, cpu_s=cpu, received=dict(messages=msgs, bytes=nbytes),
                received_by_kind={"PartitionState": dict(messages=ps if ps is not None else msgs, bytes=nbytes)})


def test_pool_cover_divides_totals_by_every_measured_round():
    pool = scale.pool_cover([_cover(100, 300, 30000, 0.5, 2.0), _cover(300, 600, 60000, 1.5, 6.0, ps=500), None,
                             dict(rounds=0)])
    assert (pool["agents"], pool["rounds"]) == (2, 400)
    assert pool["msgs_per_agent_round"] == pytest.approx(900 / 400)
    assert pool["bytes_per_agent_round"] == pytest.approx(90000 / 400)
    assert pool["cpu_per_agent_round_s"] == pytest.approx(2.0 / 400)
    assert pool["round_s"] == pytest.approx(8.0 / 400)
    assert pool["by_kind"] == {"PartitionState": pytest.approx(800 / 400)}
    empty = scale.pool_cover([None])
    assert empty["msgs_per_agent_round"] is None and empty["rounds"] == 0


def _report(pre=20, post=30, problems=(), outcome="exited"):
    return dict(verdict=dict(ok=not problems, problems=list(problems)), outcome=outcome,
                phases=[dict(name="nominal", iterations=pre), dict(name="pre-fault", iterations=pre),
                        dict(name="post-fault", iterations=post)],
                memory=dict(peak_rss_mb_mean=300.0, peak_pss_mb_mean=150.0))


def test_run_problems_name_every_way_a_row_fails():
    assert scale.run_problems(_report(), 0, kill=True, max_seconds=60) == []
    assert scale.run_problems(_report(post=None), 0, True, 60) == ["did not converge again after the kill (post-fault)"]
    assert scale.run_problems(_report(), 1, True, 60) == ["poricov run exited 1"]
    assert "did not converge before the kill (pre-fault)" in scale.run_problems(_report(pre=None), 1, True, 60)
    timed = scale.run_problems(_report(outcome="timeout", problems=["the swarm did not finish by itself"]), 1, True, 60)
    assert "the swarm ran past --max-seconds 60" in timed
    assert any("terminated" in p for p in scale.run_problems(_report(), None, True, 60))
    assert scale.run_problems(None, 2, True, 60, "error: bad key") == ["no report.json (the run process exited 2: error: bad key)"]
    died = scale.run_problems(_report(problems=["agent 2 died unexpectedly (exit code 1: boom)"]), 1, True, 60)
    assert died == ["agent 2 died unexpectedly (exit code 1: boom)"]
    many = [f"agent {i} died unexpectedly (exit code -9)" for i in range(1, 6)] + ["no phase converged"]
    assert scale.run_problems(_report(problems=many), 1, True, 60) == [
        many[0], many[1], "… 3 more agents died unexpectedly", "no phase converged"]


def test_make_row_without_a_kill_has_no_iterations_after_it():
    report = _report()
    report["phases"] = [dict(name="nominal", iterations=17)]
    row, extras = scale.make_row(3, "paper", 12.5, report, [_cover(10, 20, 2000, 0.1, 0.5)], [], kill=False)
    assert tuple(row) == scale.ROW_KEYS
    assert (row["iterations_nominal"], row["iterations_after_kill"], row["converged"]) == (17, None, True)
    assert (row["rss_mb"], row["pss_mb"], row["msgs_per_agent_round"]) == (300.0, 150.0, 2.0)
    assert extras["measured_rounds"] == 10
    row, _ = scale.make_row(3, "paper", 1.0, None, [], ["no report.json"], kill=True)
    assert row["converged"] is False and row["msgs_per_agent_round"] is None
    assert scale.table_line(row).split()[-1] == "NO"


def test_parse_agents_and_updates_refuse_bad_lists():
    assert scale.parse_agents("6, 12,24") == [6, 12, 24]
    assert scale.parse_updates("paper") == ["paper"]
    for bad in ("", "6,x", "1"):
        with pytest.raises(ValueError):
            scale.parse_agents(bad)
    with pytest.raises(ValueError):
        scale.parse_updates("paper,eq5")


# -- the counters in the agent's receive path ------------------------------------------------
def test_transport_counts_what_it_decodes_per_message_class():
    link = FakeLink()
    tr = Transport(link, TinyCodec, lambda e: None, swarm="s", agent_id=1)
    frames = [TinyCodec.encode(Ping(2, i, b"x" * i)) for i in range(3)]
    for f in frames:
        link.received += 1
        link.received_bytes += len(f)
        tr._on_bytes("poricov/s/agent/2/partition", f)
    link.received += 1
    tr._on_bytes("poricov/s/agent/2/partition", b"\xff garbage")  # rejected: delivered, not decoded
    n, b, kinds = tr.received_counters()
    assert (n, b) == (4, sum(map(len, frames)))
    assert kinds == {"Ping": (3, sum(map(len, frames)))}
    assert tr.statistics().received_by_kind == {"Ping": dict(messages=3, bytes=sum(map(len, frames)))}


def test_cover_window_differences_its_first_and_latest_row():
    state = {"t": 10.0, "cpu": 1.0, "n": (5, 500, {"Hello": (5, 500)})}
    w = CoverWindow(lambda: state["n"], clock=lambda: state["t"], cpu=lambda: state["cpu"])
    assert w.summary() is None
    w.row()
    assert w.summary() is None  # one row: no interval yet
    for r in range(1, 4):
        state.update(t=10.0 + 0.5 * r, cpu=1.0 + 0.1 * r,
                     n=(5 + 3 * r, 500 + 300 * r, {"Hello": (5, 500), "PartitionState": (3 * r, 300 * r)}))
        w.row()
    s = w.summary()
    assert s["rounds"] == 3
    assert s["wall_s"] == pytest.approx(1.5) and s["cpu_s"] == pytest.approx(0.3)
    assert s["received"] == dict(messages=9, bytes=900)
    assert s["received_by_kind"] == {"PartitionState": dict(messages=9, bytes=900)}  # Hello: none in the window


def test_row_publisher_tells_the_window_of_round_rows_only(tmp_path):
    from poricov.agent.events import Publish
    from poricov.protocol.messages import Metrics, envelope

    w = CoverWindow(lambda: (0, 0, {}), clock=lambda: 0.0, cpu=lambda: 0.0)
    pub = RowPublisher(lambda k, m: None, RowLog(tmp_path / "rows.msgpack"), 3, live_period=0.0, window=w)
    for r in range(3):
        pub(Publish("poricov/s/metrics/3", Metrics(envelope("s", 3, r), values=dict(psi=0.5, x=0.1, y=0.2, m=1.0))))
    pub(Publish("poricov/s/metrics/3", Metrics(envelope("s", 3, 3), values=dict(converged=1))))
    pub.log.close()
    assert w.rows == 3 and w.summary()["rounds"] == 2
