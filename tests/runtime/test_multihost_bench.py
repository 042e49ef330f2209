"""`poricov bench-hosts` (poricov.runtime.bench.hosts) on the chaos suite's small scenario with a SIGKILL of
agent 4 at 40: one host, 3 namespace hosts, 3 hosts with agent 4's host cut — the hosts rows reach
the one-host targets, the printed table carries the extra wall time and ratio. Real processes,
real namespaces; skips with the reason where namespaces cannot be made."""
from __future__ import annotations

import pytest

from poricov.runtime.chaos import netns
from poricov.runtime.bench.hosts import format_table, run_bench
from poricov.runtime.chaos.suite import CHAOS_OVERRIDES
from tests.runtime.test_zenoh_helpers import time_limit

REASON = netns.skip_reason()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")
SMALL = [o for o in CHAOS_OVERRIDES if not o.startswith("faults=")] + [
    'faults=[{at_iteration=40, kind="kill", agents=[4]}]']


def test_bench_hosts_rows_reach_the_one_host_targets_and_print_the_extra_wall_time(tmp_path):
    before = set(netns.our_namespaces())
    with time_limit(300):
        result = run_bench(None, SMALL, hosts=3, cut=True, out=tmp_path, resolution="coarse", timeout=120)
    one, hosts, cut = result["rows"]
    assert [r["outcome"] for r in result["rows"]] == ["exited"] * 3
    assert one["nominal_iterations"] is not None and one["post_agents"] == 3
    # the same scenario across 3 hosts (SIGKILL as on one host): the same phases
    for k in ("nominal_iterations", "post_agents", "post_iterations"):
        assert hosts[k] == one[k], k
    assert hosts["nominal_imbalance"] <= 1.005 and hosts["post_imbalance"] <= 1.005
    # the cut instead of the SIGKILL: detected (lease), re-balanced by the other hosts
    assert cut["detection_s"] is not None and cut["post_agents"] == 3 and cut["post_imbalance"] <= 1.005
    assert cut["nominal_iterations"] == one["nominal_iterations"]
    assert cut["isolated_rings"] == [(4,)]
    for r in (hosts, cut):
        assert r["extra_wall_s"] == pytest.approx(r["wall_s"] - one["wall_s"])
        assert r["ratio"] == pytest.approx(r["wall_s"] / one["wall_s"])
        assert r["setup_s"] > 0
    text = format_table(result)
    assert "extra wall time over one host, 3 hosts:" in text and "cut detected after" in text
    assert not (set(netns.our_namespaces()) - before)
