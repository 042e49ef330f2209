"""`poricov simulate`: the whole swarm in one process on the pure functions of agent/.

This is the reference the distributed runtime must reproduce: the same rounds (poricov.agent.swarm),
Algorithm 2's planning (poricov.agent.planning), failures as in Appendix F. The clock is read here, in
runtime/, only to report t_avg (compute time per agent per round).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from poricov.agent.iss import iss_numbers_for_field
from poricov.agent.planning import anchored, plan_episodes
from poricov.agent.scenario import Scenario
from poricov.agent.swarm import ControlParams, RoundRecord, SwarmState, initial_state, remove_agents, swarm_round
from poricov.agent.world import World
from poricov.mapper.inverse import InverseMap
from poricov.mapper.reference import ConformalMap
from poricov.runtime.sim.closed_loop import ClosedLoop, bodies_section, closed_loop


@dataclass
class Trace:
    """Per-round history of one run (lists indexed by round)."""

    records: list[RoundRecord] = field(default_factory=list)
    positions: list[np.ndarray] = field(default_factory=list)
    ids: list[tuple[int, ...]] = field(default_factory=list)
    seconds: list[float] = field(default_factory=list)


def gains_of(scenario: Scenario) -> ControlParams:
    """The round's constants; partition.update selects eq. 5 or its momentum form (swarm.partition_update)."""
    return ControlParams(scenario.gains.k_psi, scenario.gains.k_p, scenario.dt, scenario.metric.r_a,
                         update=scenario.partition.update)


def run_rounds(world: World, state: SwarmState, g: ControlParams, start: int, stop: int, anchor: tuple[int, int] | None,
               faults: dict[int, tuple[int, ...]], trace: Trace, progress=None, on_round=None,
               loop: ClosedLoop | None = None) -> SwarmState:
    """Rounds start … stop−1; anchor = (ring index, last anchored round + 1) or None.
    on_round(t, ids, p, record) after each round, p the positions the round started from
    (watchers: progress, the live view). loop: the bodies (poricov.runtime.sim.closed_loop) —
    each round planned from their measured positions, which the trace's positions then are."""
    for t in range(start, stop):
        if t in faults:
            state = remove_agents(state, faults[t])
            if loop is not None:
                loop.remove(faults[t])
        a = anchor[0] if anchor is not None and t < anchor[1] else None
        if loop is None:
            trace.positions.append(state.p.copy())
        trace.ids.append(state.ids)
        t0 = time.perf_counter()
        if loop is None:
            state, rec = swarm_round(world, state, g, anchor=a)
        else:
            state, rec, measured = loop.round(world, state, g, a)
        trace.seconds.append(time.perf_counter() - t0)
        if loop is not None:
            trace.positions.append(measured)
        trace.records.append(rec)
        if on_round is not None:
            on_round(t, trace.ids[-1], trace.positions[-1], rec)
        if progress and t % 20 == 0:
            progress("rounds", (t + 1) / stop)
    return state


def converged_after(records: list[RoundRecord], imbalance: float, u_max: float) -> int | None:
    """First index after which every record has imbalance ≤ threshold and max |u| ≤ u_max."""
    ok = [float(r.m.max() / r.m.min()) <= imbalance and float(r.u.max()) <= u_max for r in records]
    last_bad = max((i for i, good in enumerate(ok) if not good), default=-1)
    return None if last_bad == len(ok) - 1 else last_bad + 1


def phase_summary(name: str, world: World, trace: Trace, lo: int, hi: int, scenario: Scenario,
                  seconds_per_agent: bool = False) -> dict:
    """One row of the phases table over rounds lo … hi−1. t_avg_s is the mean of trace.seconds
    divided by the agents (seconds are the whole swarm's compute per round), or the mean itself
    when seconds_per_agent (the runtime's agents compute their shares in parallel)."""
    recs = trace.records[lo:hi]
    last = recs[-1]
    n = len(last.m)
    m_bar = world.total_mass / n
    it = converged_after(recs, scenario.convergence.imbalance, scenario.convergence.u)
    t_mean = float(np.mean(trace.seconds[lo:hi]))
    return dict(
        name=name,
        agents=n,
        m_bar=m_bar,
        imbalance=float(last.m.max() / last.m.min()),
        rmse=float(np.sqrt(np.mean((last.m - m_bar) ** 2))),
        iterations=it,
        t_avg_s=t_mean if seconds_per_agent else t_mean / n,
        cost=float(last.cost),
    )


def safety(world: World, cmap: ConformalMap, trace: Trace) -> dict:
    P = np.vstack(trace.positions)
    inv = InverseMap(cmap.mesh, cmap.W)
    faces, _ = inv.locate(P)
    min_pair = np.inf
    for p in trace.positions:
        if len(p) > 1:
            d = np.linalg.norm(p[:, None] - p[None], axis=2)
            min_pair = min(min_pair, float(d[np.triu_indices(len(p), 1)].min()))
    return dict(
        min_hole_clearance=float(world.domain.hole_clearance(P).min()) if world.domain.n_holes else None,
        min_outer_clearance=float(1 - np.linalg.norm(P, axis=1).max()),
        min_agent_distance=min_pair,
        outside_steps=int(np.sum(faces < 0)),
    )


def fault_schedule(scenario: Scenario) -> dict[int, tuple[int, ...]]:
    """Round → ids failing at the start of it (the scenario's faults, merged per round)."""
    faults: dict[int, tuple[int, ...]] = {}
    for f in scenario.faults:
        faults.setdefault(f.at_iteration, ())
        faults[f.at_iteration] += tuple(f.agents)
    return faults


def assemble_report(scenario: Scenario, cmap: ConformalMap, world: World, trace: Trace, final: SwarmState,
                    plan: dict, nominal: Trace | None = None, seconds_per_agent: bool = False) -> dict:
    """The report of a run, from its per-round trace and final state (shared by simulate and
    poricov.runtime.swarm.report). With faults: phases nominal, pre-fault (rounds before the first fault),
    post-fault (from it on); `nominal` is a fault-free trace of the whole run (simulate runs one
    as an extra continuation) — without it the nominal phase is the pre-fault rounds."""
    faults = fault_schedule(scenario)
    n_rounds = len(trace.records)
    first_fault = min(faults) if faults else n_rounds
    phases = []
    if faults:
        if nominal is not None:
            phases.append(phase_summary("nominal", world, nominal, 0, len(nominal.records), scenario, seconds_per_agent))
        else:
            phases.append(phase_summary("nominal", world, trace, 0, first_fault, scenario, seconds_per_agent))
        phases.append(phase_summary("pre-fault", world, trace, 0, first_fault, scenario, seconds_per_agent))
        phases.append(phase_summary("post-fault", world, trace, first_fault, n_rounds, scenario, seconds_per_agent))
    else:
        phases.append(phase_summary("nominal", world, trace, 0, n_rounds, scenario, seconds_per_agent))
    inv = InverseMap(cmap.mesh, cmap.W)
    iss = iss_numbers_for_field(world.workload, k_psi=scenario.gains.k_psi,
                                eps_max=(scenario.convergence.imbalance - 1) * world.total_mass / scenario.agents)
    return dict(
        scenario=scenario.name,
        total_mass=world.total_mass,
        phases=phases,
        psi=final.psi.tolist(),
        ids=list(final.ids),
        positions_xi=final.p.tolist(),
        positions_s=inv.to_surface(final.p).tolist(),
        safety=safety(world, cmap, trace),
        plan=plan,
        theorem_3_1=dict(gamma=iss.gamma, c_delta=iss.c_delta, ultimate_bound=iss.ultimate_bound,
                         final_error_norm=float(np.linalg.norm(trace.records[-1].m - world.total_mass / len(final.ids))),
                         n_max=iss.n_max, binding=iss.binding),
        history=dict(
            ids=[list(i) for i in trace.ids],
            m=[r.m.tolist() for r in trace.records],
            u=[r.u.tolist() for r in trace.records],
            psi=[r.psi.tolist() for r in trace.records],
            J=[r.cost for r in trace.records],
        ),
    )


def planned_start(scenario: Scenario, world: World):
    """(state at round 0, anchor ring index, anchored rounds, Algorithm 2's plan): the initial
    state, the episodes of Algorithm 2, and the chosen episode's anchored phases."""
    g = gains_of(scenario)
    points = np.array(scenario.initial.points) if scenario.initial.rule == "explicit" else None
    state0 = initial_state(world, scenario.agents, scenario.initial.seed, scenario.metric.r_a, points,
                           scenario.initial.phases)
    steps = int(round(scenario.gains.T_eps / scenario.dt))
    balanced = scenario.initial.phases == "balanced"
    plan = plan_episodes(world, state0, scenario.gains.K_star, steps, g, balanced)
    state, a, _ = anchored(state0, plan.k_star + 1, scenario.gains.K_star, world if balanced else None)
    return state, a, steps, plan


def simulate(scenario: Scenario, cmap: ConformalMap, world: World, progress=None,
             on_round=None) -> tuple[dict, Trace]:
    """Run the scenario; returns (report dict as printed by --json, the full trace). on_round: see
    run_rounds (not called for the fault-free continuation). Bodies that are not exact
    (scenario.body, scenario.disturbances) close the loop (poricov.runtime.sim.closed_loop) and add
    the report's `bodies` section."""
    g = gains_of(scenario)
    t0 = time.perf_counter()
    state, a, steps, plan = planned_start(scenario, world)
    plan_seconds = time.perf_counter() - t0
    if progress:
        progress("Algorithm 2 episodes", 1.0)
    faults = fault_schedule(scenario)
    trace = Trace()
    first_fault = min(faults) if faults else scenario.iterations
    loop = closed_loop(scenario, world, state)
    mid = run_rounds(world, state, g, 0, first_fault, (a, steps), {}, trace, progress, on_round, loop)
    fork = None if loop is None else loop.fork()
    final = run_rounds(world, mid, g, first_fault, scenario.iterations, (a, steps), faults, trace, progress, on_round, loop)
    nominal = None
    if faults:
        nominal = Trace(trace.records[:first_fault], trace.positions[:first_fault], trace.ids[:first_fault], trace.seconds[:first_fault])
        run_rounds(world, mid, g, first_fault, scenario.iterations, (a, steps), {}, nominal, loop=fork)
    plan_info = dict(k_star=plan.k_star + 1, anchor_phase=plan.anchor_phase, costs=plan.costs.tolist(), seconds=plan_seconds)
    report = assemble_report(scenario, cmap, world, trace, final, plan_info, nominal)
    if loop is not None:
        report["bodies"] = bodies_section(scenario, cmap, trace, loop.records, loop.projections)
    return report, trace
