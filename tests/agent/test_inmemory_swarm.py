"""A whole swarm of AgentMachines on the in-memory bus reproduces poricov.runtime.sim.simulate exactly.

One World is built per module (the slow part, ~15 s) and handed to every machine.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from poricov.agent.consensus import consensus_step
from poricov.agent.inmemory import InMemorySwarm
from poricov.agent.machine import AgentConfig, AgentMachine
from poricov.agent.map_phase import MapResult
from poricov.agent.scenario import scenario_from_dict
from poricov.mapper.inverse import InverseMap
from poricov.protocol.messages import CentreConsensus, Command, RingMembership, envelope
from poricov.agent.world import COARSE
from poricov.runtime.setup.prepare import prepare
from poricov.agent.planning import anchored, plan_episodes
from poricov.agent.swarm import initial_state
from poricov.runtime.sim.simulate import Trace, gains_of, run_rounds, simulate

SWARM = "mem"
BASE = dict(agents=4, iterations=60, surface=dict(generator=dict(holes=2, vertices=1000, seed=0)),
            gains=dict(K_star=3, T_eps=5.0))
TOL = 1e-9


def scenario(faults):
    return scenario_from_dict(dict(BASE, faults=faults))


@pytest.fixture(scope="module")
def shared():
    sc = scenario([])
    cmap, world = prepare(sc, resolution=COARSE)
    return cmap, world, MapResult(world, InverseMap(cmap.mesh, cmap.W).to_surface)


def make_swarm(sc, result, seed=0, **config):
    """The machines keep every round's record (keep_rounds=None): the tests compare each with simulate."""
    config.setdefault("keep_rounds", None)
    ms = {i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=result, **config))
          for i in range(1, sc.agents + 1)}
    return InMemorySwarm(ms, seed=seed)


def finished(bus):
    return all(m.state in ("converged", "stopped") for m in bus.machines.values())


def compare_with_simulation(bus, report, trace):
    """Max deviation of ψ, p̂, m, |u| and J per round over the whole run (and the ring per round)."""
    dev = dict(psi=0.0, p=0.0, m=0.0, u=0.0, J=0.0)
    hist = {i: {h["round"]: h for h in m.history} for i, m in bus.machines.items()}
    for t, rec in enumerate(trace.records):
        ids = trace.ids[t]
        J = 0.0
        for i, a in enumerate(ids):
            h = hist[a].get(t)
            if h is None and a not in bus.alive and t == len(bus.machines[a].history):
                # killed after publishing round-t values but before computing round t: the others
                # used its ψ^t and p̂^t; its own Ĵ and u of round t were never computed
                J = math.nan
                continue
            assert h is not None, f"agent {a} has no round {t}"
            assert h["ids"] == ids, f"round {t}: agent {a} ring {h['ids']} ≠ simulator {ids}"
            dev["psi"] = max(dev["psi"], float(np.max(np.abs(h["psi"] - rec.psi))))
            dev["m"] = max(dev["m"], float(np.max(np.abs(h["m"] - rec.m))))
            dev["p"] = max(dev["p"], float(np.max(np.abs(h["p"] - trace.positions[t][i]))))
            dev["u"] = max(dev["u"], abs(h["u"] - rec.u[i]))
            J += h["J"]
        if not math.isnan(J):
            dev["J"] = max(dev["J"], abs(J - rec.cost))
    for a, m in bus.machines.items():
        if m.state == "converged":
            assert len(m.history) == len(trace.records)
            assert m.k_star == report["plan"]["k_star"]
            assert [m.episode_costs[k] for k in sorted(m.episode_costs)] == report["plan"]["costs"]
    return dev


def test_lockstep_with_a_kill_equals_simulate(shared):
    """Agent 2 killed at round 40 (parked by the fault command, then SIGKILLed by the bus), links jittered."""
    cmap, world, result = shared
    sc = scenario([dict(at_iteration=40, agents=[2])])
    report, trace = simulate(sc, cmap, world)
    bus = make_swarm(sc, result, seed=7)
    bus.start()
    bus.command(2, Command(envelope(SWARM, 0), action="fault", kind="kill", params={"at_round": 40}))
    bus.run(until=finished)
    assert bus.states() == {1: "converged", 2: "stopped", 3: "converged", 4: "converged"}
    dev = compare_with_simulation(bus, report, trace)
    print("lockstep deviations", dev, "messages", bus.stats.messages, "bytes", bus.stats.bytes)
    assert all(v <= TOL for v in dev.values()), dev
    assert len(bus.machines[2].history) == 40
    survivors = [bus.machines[i] for i in (1, 3, 4)]
    assert all(m.ring == (1, 3, 4) and m.epoch == 1 for m in survivors)
    final = np.array([m.history[-1]["m"] for m in survivors])
    assert np.allclose(final, trace.records[-1].m, rtol=0, atol=TOL)
    # final state = the simulator's report
    assert np.allclose([m.psi_own for m in survivors], report["psi"], rtol=0, atol=TOL)
    assert np.allclose([m.p_own for m in survivors], report["positions_xi"], rtol=0, atol=TOL)


def test_order_of_delivery_does_not_matter(shared):
    """Other latency seeds, much wider jitter: bit-identical histories."""
    cmap, world, result = shared
    sc = scenario([dict(at_iteration=40, agents=[2])])
    runs = []
    for seed, spread in ((1, 0.0), (2, 0.05)):
        bus = InMemorySwarm({i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=result,
                                                         keep_rounds=None))
                             for i in range(1, 5)}, seed=seed, latency=lambda r, s=spread: 1e-4 + s * r.random())
        bus.start()
        bus.command(2, Command(envelope(SWARM, 0), action="fault", kind="kill", params={"at_round": 40}))
        bus.run(until=finished)
        runs.append({i: m.history for i, m in bus.machines.items()})
    for i in range(1, 5):
        assert len(runs[0][i]) == len(runs[1][i])
        for a, b in zip(runs[0][i], runs[1][i]):
            assert a["psi"].tobytes() == b["psi"].tobytes() and a["p"].tobytes() == b["p"].tobytes()


def test_unannounced_kill_mid_run_lands_on_one_round_for_everyone(shared):
    """A real crash (no parking): agent 3 vanishes while the swarm is mid-round. The survivors
    agree on the round it left from, and the run equals simulate with the fault at that round."""
    cmap, world, result = shared
    bus = make_swarm(scenario([]), result, seed=3)
    bus.start()
    bus.run(until=lambda b: b.machines[1].state == "cover" and b.machines[1].t == 25)
    bus.run(max_events=5)  # somewhere inside round 25's traffic
    bus.kill(3)
    bus.run(until=finished)
    survivors = [bus.machines[i] for i in (1, 2, 4)]
    assert all(m.state == "converged" and m.ring == (1, 2, 4) for m in survivors)
    left = {next(h["round"] for h in m.history if 3 not in h["ids"]) for m in survivors}
    assert len(left) == 1, left
    R = left.pop()
    assert 24 <= R <= 27
    report, trace = simulate(scenario([dict(at_iteration=R, agents=[3])]), cmap, world)
    dev = compare_with_simulation(bus, report, trace)
    assert all(v <= TOL for v in dev.values()), dev


def test_follower_consensus_matches_the_global_iteration(shared):
    """Only agent 1 knows c*: the followers' published ĉ_j^r are the synchronous iteration of
    poricov.agent.consensus on the ring, they stop within tol of c*, and coverage is unchanged."""
    cmap, world, result = shared
    sc = scenario([])
    bus = make_swarm(sc, result, centre_leaders=(1,), centre_tol=1e-10)
    bus.start()
    bus.run(until=finished)
    assert all(m.state == "converged" for m in bus.machines.values())
    pub = {}
    for _, src, key, msg in bus.published:
        if isinstance(msg, CentreConsensus):
            pub[(src, msg.round)] = msg
    m1 = bus.machines[2]
    x = np.array([[0.0, 0.0]] + [m1.state0.p[i] for i in range(1, 4)])
    ring = [[1, 3], [0, 2], [1, 3], [2, 0]]
    leaders = np.array([True, False, False, False])
    first_done = min(r for (s, r), msg in pub.items() if msg.done and s != 1)
    for r in range(first_done + 1):
        for j in (2, 3, 4):
            assert np.allclose(pub[(j, r)].value, x[j - 1], rtol=0, atol=1e-13), (j, r)
        x = consensus_step(x, ring, leaders, np.zeros(2))
    for j in (2, 3, 4):
        m = bus.machines[j]
        assert m.centre_round > 10 and np.linalg.norm(m.centre_value) < 1e-8
    report, trace = simulate(sc, cmap, world)
    dev = compare_with_simulation(bus, report, trace)
    assert all(v <= TOL for v in dev.values()), dev


def test_async_mode_covers(shared):
    """Async rounds on a timer with the latest values: not the simulator's numbers, but the
    same method — the survivors re-balance after a kill."""
    cmap, world, result = shared
    sc = scenario([dict(at_iteration=30, agents=[4])])
    bus = make_swarm(sc, result, seed=5, lockstep=False, round_period=0.01)
    bus.start()
    bus.command(4, Command(envelope(SWARM, 0), action="fault", kind="kill", params={"at_round": 30}))
    bus.run(until=finished)
    survivors = [bus.machines[i] for i in (1, 2, 3)]
    assert all(m.state == "converged" and m.ring == (1, 2, 3) for m in survivors)
    last = survivors[0].history[-1]
    assert last["m"].max() / last["m"].min() < 1.01
    assert {h["ids"] for m in survivors for h in list(m.history)[35:]} == {(1, 2, 3)}


def test_ring_notice_published(shared):
    cmap, world, result = shared
    sc = scenario([dict(at_iteration=40, agents=[2])])
    bus = make_swarm(sc, result)
    bus.start()
    bus.command(2, Command(envelope(SWARM, 0), action="fault", kind="kill", params={"at_round": 40}))
    bus.run(until=finished)
    rings = [(src, m) for _, src, _, m in bus.published if isinstance(m, RingMembership)]
    assert (2, ) == rings[0][1].removed and rings[0][0] == 2 and rings[0][1].round == 40
    relinks = [m for src, m in rings if src != 2]
    assert {(m.ids, m.removed, m.round, m.env.epoch) for m in relinks} == {((1, 3, 4), (2,), 40, 1)}
    assert math.isfinite(bus.stats.bytes) and bus.stats.messages > 60 * 4 * 2


def test_an_agent_lost_while_planning_is_absent_from_round_0(shared):
    """Agent 1 dies as it starts planning: its episode goes to agent 2, all survivors pick the
    same k*, and coverage equals simulate with agent 1 failing at iteration 0."""
    cmap, world, result = shared
    bus = make_swarm(scenario([]), result, seed=11)
    bus.start()
    bus.run(until=lambda b: b.machines[1].state == "plan")
    bus.kill(1)
    bus.run(until=finished)
    survivors = [bus.machines[i] for i in (2, 3, 4)]
    assert all(m.state == "converged" and m.ring == (2, 3, 4) for m in survivors)
    # poricov.runtime.sim.simulate cannot report a fault at iteration 0 (its "pre-fault" phase is empty and
    # phase_summary indexes recs[-1]), so run its own pieces: plan, anchor, run_rounds
    sc = scenario([])
    g = gains_of(sc)
    state0 = initial_state(world, sc.agents, sc.initial.seed, sc.metric.r_a, None, sc.initial.phases)
    steps = int(round(sc.gains.T_eps / sc.dt))
    plan = plan_episodes(world, state0, sc.gains.K_star, steps, g, True)
    state, a, _ = anchored(state0, plan.k_star + 1, sc.gains.K_star, world)
    trace = Trace()
    run_rounds(world, state, g, 0, sc.iterations, (a, steps), {0: (1,)}, trace)
    report = dict(plan=dict(k_star=plan.k_star + 1, costs=plan.costs.tolist()))
    dev = compare_with_simulation(bus, report, trace)
    assert all(v <= TOL for v in dev.values()), dev
    assert any(m.counters == {} for m in survivors)
    r = survivors[0].report()
    assert r["phase"] == "converged" and r["rounds"] == 60 and r["k_star"] == report["plan"]["k_star"]
    assert r["departed"] == {"1": 0}


class _LosesFirstPlanCopies(InMemorySwarm):
    """Drops the first copy of every EpisodeCost/EpisodeChoice on every link: planning must
    survive lost messages by re-sending (poricov.agent.machine re-sends every hello_period)."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.dropped = 0
        self._seen: set = set()

    def _link(self, src, dst, event):
        msg = getattr(event, "message", None)
        tag = getattr(type(msg), "TYPE", "")
        if tag in ("episode_cost", "episode_choice"):
            key = (src, dst, tag, getattr(msg, "k", None), getattr(msg, "k_star", None))
            if key not in self._seen:
                self._seen.add(key)
                self.dropped += 1
                return
        super()._link(src, dst, event)


def test_planning_survives_lost_messages(shared):
    cmap, world, result = shared
    sc = scenario([])
    report, trace = simulate(sc, cmap, world)
    ms = {i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=result, keep_rounds=None))
          for i in range(1, sc.agents + 1)}
    bus = _LosesFirstPlanCopies(ms, seed=3)
    bus.start()
    bus.run(until=finished, max_time=120.0)
    assert bus.dropped > 0
    assert set(bus.states().values()) == {"converged"}
    dev = compare_with_simulation(bus, report, trace)
    assert all(v <= TOL for v in dev.values()), dev
