"""partition.update = "momentum" in the in-process simulator: the trace is the momentum step
(reset at the start and at every re-link), each agent's share (agent_round with ψ^{t−1}) is
bit for bit the swarm's round, and "paper" stays eq. 5 bit for bit."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.partition_dynamics import momentum_coefficients, momentum_step, partition_step
from poricov.agent.scenario import ScenarioError, apply_overrides, default_scenario, scenario_from_dict
from poricov.agent.swarm import (ControlParams, agent_round, initial_state, remove_agents, ring_past, spectral_floor,
                                 swarm_round)
from poricov.agent.world import COARSE, build_world
from poricov.mapper.reference import reference_map
from poricov.runtime.setup.prepare import scenario_mesh
from poricov.runtime.sim.simulate import gains_of, simulate

SMALL = dict(agents=5, iterations=120, faults=[dict(at_iteration=70, kind="kill", agents=[2, 3])],
             gains=dict(K_star=3, T_eps=10), surface=dict(generator=dict(vertices=1000)),
             initial=dict(phases="agents"))


@pytest.fixture(scope="module")
def world():
    sc = scenario_from_dict(SMALL)
    cmap = reference_map(scenario_mesh(sc))
    return sc, cmap, build_world(sc, cmap, resolution=COARSE)


@pytest.fixture(scope="module")
def runs(world):
    sc, cmap, w = world
    out = {}
    for update in ("paper", "momentum"):
        s = scenario_from_dict(dict(SMALL, partition=dict(update=update)))
        out[update] = (s, *simulate(s, cmap, w))
    return out


def test_the_scenario_key(world):
    assert default_scenario().partition.update == "momentum"
    assert scenario_from_dict({}).partition.update == "momentum"
    assert scenario_from_dict({"partition": {"update": "paper"}}).partition.update == "paper"
    d = apply_overrides(default_scenario().to_dict(), ["partition.update=paper"])
    assert scenario_from_dict(d).to_dict()["partition"] == {"update": "paper"}
    with pytest.raises(ScenarioError) as err:
        scenario_from_dict({"partition": {"update": "chebyshev"}})
    assert 'partition.update = "chebyshev" is not allowed: must be one of "paper", "momentum"' in str(err.value)
    with pytest.raises(ScenarioError, match="unknown key 'partition.beta'"):
        scenario_from_dict({"partition": {"beta": 0.5}})
    with pytest.raises(ValueError, match="unknown"):
        ControlParams(0.2, 0.12, 1.0, 0.02, update="chebyshev")
    assert gains_of(scenario_from_dict({"partition": {"update": "momentum"}})).update == "momentum"


def _anchor_of(scenario, report, trace, t):
    """Alg. 2's anchor (ring index) in round t, from the plan and the first round's phases."""
    steps = int(round(scenario.gains.T_eps / scenario.dt))
    if t >= steps:
        return None
    psi0 = trace.records[0].psi
    return int(np.argmin(np.abs(np.angle(np.exp(1j * (psi0 - report["plan"]["anchor_phase"]))))))


def test_paper_trace_is_eq_5_bit_for_bit(runs):
    sc, report, trace = runs["paper"]
    recs = trace.records
    for t in range(len(recs) - 1):
        if trace.ids[t + 1] != trace.ids[t]:
            continue
        want = partition_step(recs[t].psi, recs[t].m, sc.gains.k_psi, sc.dt, anchor=_anchor_of(sc, report, trace, t))
        np.testing.assert_array_equal(recs[t + 1].psi, want)


def test_momentum_trace_is_the_momentum_step_reset_at_every_relink(runs, world):
    sc, report, trace = runs["momentum"]
    _, _, w = world
    recs = trace.records
    resets = 0
    for t in range(len(recs) - 1):
        if trace.ids[t + 1] != trace.ids[t]:
            continue
        fresh = t == 0 or trace.ids[t - 1] != trace.ids[t]  # no past: the start, a re-link
        resets += fresh
        prev, m_prev = (recs[t].psi, None) if fresh else (recs[t - 1].psi, recs[t - 1].m)
        a, n = _anchor_of(sc, report, trace, t), len(trace.ids[t])
        lam = spectral_floor(w, n, None if a is None else float(recs[t].psi[a]))
        beta, gamma, gain = momentum_coefficients(sc.gains.k_psi, sc.dt, lam, w.workload.omega_max, n)
        want = momentum_step(recs[t].psi, prev, recs[t].m, m_prev, sc.gains.k_psi, sc.dt, beta, gamma, anchor=a,
                             gain=1.0 if fresh else gain)
        np.testing.assert_array_equal(recs[t + 1].psi, want)
    assert resets == 2
    # and it is not eq. 5: the momentum moved the bars differently
    p_trace = runs["paper"][2]
    assert not np.allclose(p_trace.records[30].psi, recs[30].psi)


def test_both_updates_converge_to_the_same_balance(runs, world):
    _, _, w = world
    for update, (sc, report, trace) in runs.items():
        for ph in report["phases"]:
            assert ph["iterations"] is not None, (update, ph)
            assert ph["imbalance"] < sc.convergence.imbalance
    n_final = len(runs["momentum"][2].ids[-1])
    for update in runs:
        np.testing.assert_allclose(runs[update][2].records[-1].m, w.total_mass / n_final, rtol=2e-3)
    it = {u: [ph["iterations"] for ph in runs[u][1]["phases"]] for u in runs}
    print("iterations (nominal, pre-fault, post-fault):", it)


def test_each_agents_share_is_the_swarm_round_bit_for_bit(world):
    """The lockstep contract: agent i computes ψ_i^{t+1} with agent_round from ψ^t, p̂^t and ψ^{t−1}
    (None after a re-link), with m^{t−1} or without it (recomputed from ψ^{t−1}) — the same as
    swarm_round's, including the rounds right after a failure and the anchor's release."""
    sc, _, w = world
    g = ControlParams(sc.gains.k_psi, sc.gains.k_p, sc.dt, sc.metric.r_a, update="momentum")
    state = initial_state(w, 5, seed=1, r_a=sc.metric.r_a, phases="agents")
    checked = 0
    for t in range(14):
        if t == 8:
            state = remove_agents(state, (2,))
            assert state.psi_prev is None and state.m_prev is None
        a = 1 if t < 5 else None
        nxt, rec = swarm_round(w, state, g, anchor=a)
        if t in (0, 1, 4, 5, 6, 8, 9, 13):
            for i in range(len(state.ids)):
                m_prev = state.m_prev if i % 2 else None
                _, new_p, _, _, new_psi = agent_round(w, i, state.psi, state.p, g, anchor=a, psi_prev=state.psi_prev,
                                                      m_prev=m_prev)
                assert new_psi[i] == nxt.psi[i] and np.array_equal(new_p, nxt.p[i])
                checked += 1
        np.testing.assert_array_equal(nxt.psi_prev, state.psi)
        np.testing.assert_array_equal(nxt.m_prev, rec.m)
        state = nxt
    assert checked > 30


@pytest.mark.parametrize("n", [3, 5])  # (the World is built for 5 bars)
def test_spectral_floor_is_the_least_lambda_min_of_the_balanced_partitions(world, n):
    """spectral_floor (from the map alone) against λ_min of the linearisation measured on the
    workloads themselves (detours included) at balanced partitions reached by eq. 5 from several
    starts: not above their least (to a few %), and not far below it."""
    from poricov.agent.partition import TWO_PI, unwrap_ring
    from poricov.agent.partition_dynamics import balance_partition

    _, _, w = world
    wl = w.workload
    measured = []
    for s0 in np.linspace(0.0, 1.0, 4):
        run = balance_partition(wl.sector_workloads, np.mod(s0 + TWO_PI * np.arange(n) / n, TWO_PI), 0.2, 1.0,
                                1 + 1e-10, 20000)
        pt = unwrap_ring(run.psi)
        J = np.column_stack([(wl.sector_workloads(pt + e) - wl.sector_workloads(pt - e)) / 2e-7
                             for e in 1e-7 * np.eye(n)])
        measured.append(np.sort(np.linalg.eigvals(-(J - np.roll(J, 1, axis=0))).real)[1])
    floor = spectral_floor(w, n)
    print(f"n = {n}: floor {floor:.4f}, measured {np.round(measured, 4)}")
    assert 0.75 * min(measured) <= floor <= 1.05 * min(measured)
    assert spectral_floor(w, n) == floor and 0 < spectral_floor(w, n, 1.0) < floor  # cached; anchored lower


def test_ring_past_is_the_swarm_states_past(world):
    """An agent's record of its last round gives the SwarmState's psi_prev/m_prev: round t − 1 of
    the same ring, nothing across a re-link, an admission or a gap."""
    sc, _, w = world
    g = ControlParams(sc.gains.k_psi, sc.gains.k_p, sc.dt, sc.metric.r_a, update="momentum")
    state = initial_state(w, 5, seed=2, r_a=sc.metric.r_a)
    assert ring_past(state.ids, 0, None) == (None, None)
    nxt, rec = swarm_round(w, state, g)
    last = dict(round=0, ids=state.ids, psi=rec.psi, m=rec.m)
    psi_prev, m_prev = ring_past(nxt.ids, 1, last)
    np.testing.assert_array_equal(psi_prev, nxt.psi_prev)
    np.testing.assert_array_equal(m_prev, nxt.m_prev)
    assert ring_past(nxt.ids, 2, last) == (None, None)  # a gap
    assert ring_past(remove_agents(nxt, (3,)).ids, 1, last) == (None, None)  # re-linked
    assert ring_past(nxt.ids + (6,), 1, last) == (None, None)  # a joiner
