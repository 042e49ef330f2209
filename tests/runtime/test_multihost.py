"""The multi-host test and real network faults: agent processes on three
network-namespace hosts (poricov.runtime.chaos.netns), a Zenoh router per host (routers in a full mesh), each
agent a client of its own host's router; the supervisor watches from the root namespace through
host 1's router. Faults are real: a host's link set down, hosts split onto separate bridges,
tc tbf on a link. netem (delay/loss) is refused by this kernel — that test skips with the reason.

One small scenario for all (poricov.runtime.chaos.suite.CHAOS_OVERRIDES: 4 agents, 1000 vertices, K*=2,
T_ε=5, 120 rounds), prepared once; its one-process run (poricov.runtime.sim.simulate) is the one-host
reference: lockstep rounds across hosts must equal it to 1e-9 until the fault.
Every test is bounded by time_limit, leaves no namespace and no swarm process behind.
"""
from __future__ import annotations

import numpy as np
import pytest

from poricov.runtime.chaos import netns
from poricov.runtime.chaos.analysis import IMBALANCE_TARGET
from poricov.runtime.chaos.multihost import HostFault, run_hosts, spread
from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit

REASON = netns.skip_reason()
pytestmark = pytest.mark.skipif(REASON is not None, reason=REASON or "")
LIMIT = 150  # seconds per test, start-up included (two loaded cores)
PLACEMENT = {1: 1, 2: 1, 3: 2, 4: 3}  # host 1: agents 1, 2; host 2: agent 3; host 3: agent 4


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """(scenario, scenario_path, options, cmap, world, one-host reference report) — prepared and
    simulated before any Zenoh session is open in this process (the table build forks)."""
    from poricov.runtime.chaos.suite import prepare_small
    from poricov.runtime.setup.prepare import load_prepared, resolution_from_option
    from poricov.runtime.sim.simulate import simulate

    scenario, path, options = prepare_small(tmp_path_factory.mktemp("multihost-prepared"))
    cmap, world = load_prepared(scenario, options["map"], options["world"],
                                resolution=resolution_from_option(options["resolution"]))
    reference, _ = simulate(scenario, cmap, world)
    return scenario, path, options, cmap, world, reference


def _run(small, tmp_path, swarm, host_faults=(), lockstep=True, round_period=0.05):
    scenario, path, options, *_ = small
    opts = dict(options, lockstep="1" if lockstep else "0", round_period=str(round_period))
    with time_limit(LIMIT):
        row = run_hosts(scenario=scenario, scenario_path=path, options=opts, out=tmp_path / "run", swarm=swarm,
                        hosts=3, placement=PLACEMENT, host_faults=list(host_faults), timeout=LIMIT - 30)
    assert swarm_processes(swarm) == []
    assert not set(row["namespaces"]) & set(netns.our_namespaces())
    assert row["crashes"] == 0, row
    assert row["outcome"] == "exited" and set(row["exit_codes"].values()) == {0}, row
    return row


def test_spread_places_agents_in_contiguous_blocks():
    assert spread(range(1, 7), 3) == {1: 1, 2: 1, 3: 2, 4: 2, 5: 3, 6: 3}
    assert spread([1, 2, 3, 4], 3) == {1: 1, 2: 1, 3: 2, 4: 3}
    with pytest.raises(ValueError):
        spread([1, 2], 3)


def test_three_hosts_converge_like_one_host_then_a_cut_host_is_rebalanced_around(small, tmp_path):
    scenario, *_, reference = small
    cut_at = 40
    row = _run(small, tmp_path, "mh1", [HostFault("cut", cut_at, hosts=(3,))])
    # across hosts, every round before the cut is the one-host run's, to 1e-9
    first_without = row["reconverge_from_round"]
    assert first_without is not None and first_without >= cut_at
    m_one = reference["history"]["m"]
    compared = 0
    for t, m in enumerate(row["history_m"][:first_without]):
        if m is None:  # only the rounds the cut went through (the one seen, the one in flight)
            assert t >= first_without - 2, t  # may lack the far side's values
            continue
        assert np.allclose(m, m_one[t], rtol=0, atol=1e-9), t
        compared += 1
    assert compared >= cut_at - 2
    nominal = next(p for p in row["phases"] if p["name"] == "nominal")
    one = next(p for p in reference["phases"] if p["name"] == "nominal")
    assert nominal["iterations"] == one["iterations"] is not None and nominal["iterations"] < cut_at
    assert nominal["imbalance"] <= IMBALANCE_TARGET
    # the cut: hosts 1, 2 detect agent 4 gone (the 3 s link lease) and re-balance without it
    assert row["isolated"] == [4] and row["survivors"] == [1, 2, 3]
    assert row["detection_s"] is not None and 2.0 < row["detection_s"] < 6.0
    assert row["survivor_ring_sizes"] == [3]
    assert row["reconverge"] is not None and row["reconverge"] <= 100
    assert row["imbalance"] <= IMBALANCE_TARGET
    post = next(p for p in row["phases"] if p["name"] == "post-fault")
    assert post["agents"] == 3 and post["imbalance"] <= IMBALANCE_TARGET and post["iterations"] is not None
    # the cut-off host carried on alone, a ring of one, and finished its rounds
    assert row["isolated_agents"][4]["ring"] == [4] and row["isolated_agents"][4]["rounds"] == scenario.iterations
    assert [1, 2, 3] in row["rings"] and [4] in row["rings"]


def test_partition_of_hosts_for_5s_then_heal_no_agent_stuck(small, tmp_path):
    row = _run(small, tmp_path, "mh2", [HostFault("partition", 10, groups=((1,), (2, 3)), duration_s=5.0)],
               lockstep=False, round_period=0.1)
    f = row["faults"][0]
    assert f["fired_wall"] is not None and f["undone_wall"] - f["fired_wall"] >= 5.0 and f["error"] is None
    assert row["survivors"] == [1, 2] and row["isolated"] == [3, 4]
    assert row["detection_s"] is not None and row["detection_s"] < 6.0
    assert row["imbalance"] <= IMBALANCE_TARGET  # host 1's agents, at the end
    for a in (3, 4):  # … and the other side's, over the ring they hold
        assert row["isolated_agents"][a]["imbalance"] <= IMBALANCE_TARGET
    # after the heal the two sides are one swarm again: every agent re-admitted into one ring
    # (poricov.agent.machine's membership), re-balanced over it, no duplicate bars, no agent stuck
    assert row["ring_of"] == {a: [1, 2, 3, 4] for a in (1, 2, 3, 4)}, row["ring_of"]
    assert row["reconverge"] is not None


def test_rate_limited_host_link_delays_lockstep_but_changes_nothing(small, tmp_path):
    """tc tbf at 256 kbit/s on host 3's link (both directions) from round 5 on: the shaper holds
    the swarm's packets back, and the lockstep run still equals the one-host run at every round."""
    if not netns.capability().tbf:
        pytest.skip(f"tc tbf unavailable: {netns.capability().tbf_reason}")
    scenario, *_, reference = small
    row = _run(small, tmp_path, "mh3", [HostFault("rate", 5, hosts=(3,), rate="256kbit", burst="32kbit",
                                                  latency="500ms")])
    assert row["faults"][0]["fired_round"] is not None and row["faults"][0]["error"] is None
    assert row["isolated"] == [] and row["rings"] == [[1, 2, 3, 4]]
    q = row["faults"][0]["qdisc"][3]  # tc's own counters, read before the namespaces went
    for side in ("egress", "ingress"):
        assert q[side]["kind"] == "tbf" and q[side]["sent_bytes"] > 10_000, q
    assert q["egress"]["overlimits"] + q["ingress"]["overlimits"] > 0, q  # packets were held back
    m = row["history_m"]
    assert len(m) >= scenario.iterations - 1 and None not in m
    assert np.allclose(np.array(m), np.array(reference["history"]["m"][:len(m)]), rtol=0, atol=1e-9)
    assert row["imbalance"] <= IMBALANCE_TARGET


def test_netem_delay_and_loss_between_hosts(small, tmp_path):
    cap = netns.capability()
    if not cap.netem:
        pytest.skip(cap.netem_reason)
    row = _run(small, tmp_path, "mh4", [HostFault("netem", 1, hosts=(2, 3), delay_ms=50, jitter_ms=20, loss_pct=20)],
               lockstep=False)
    assert row["faults"][0]["error"] is None
    assert row["imbalance"] <= IMBALANCE_TARGET and row["rings"] == [[1, 2, 3, 4]]


def test_a_host_fault_the_kernel_cannot_do_is_recorded_not_faked(small, tmp_path):
    cap = netns.capability()
    if cap.netem:
        pytest.skip("this kernel has netem: nothing to refuse")
    row = _run(small, tmp_path, "mh5", [HostFault("netem", 5, hosts=(3,), delay_ms=50, loss_pct=20)])
    err = row["faults"][0]["error"]
    assert err is not None and "CONFIG_NET_SCH_NETEM" in err
    assert row["rings"] == [[1, 2, 3, 4]] and row["imbalance"] <= IMBALANCE_TARGET
