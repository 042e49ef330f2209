"""`poricov bench-bodies`: the default scenario in-process with robot bodies — ideal against
unicycle (and integrator), and the unicycle pushed or blocked — side by side from one start.

Every row plays poricov.agent.bodies.coupled_round from the same Algorithm 2 start (planned once,
on the model, as `poricov simulate` does) with the scenario's faults, and prints the final
imbalance, the iterations to convergence, J at the bodies' true positions and its ratio to the
ideal row's, the steps off S (true positions outside the mesh image), the smallest distance
between two agents, the largest tracking error. A disturbed row also prints how many rounds after
the disturbance ended the swarm was back: from then on J stays within RECOVERY_TOL of the same
model's undisturbed row (J depends on the positions; the imbalance is ψ's alone and no body
disturbance moves it). The numerics are imported when it runs.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace

import numpy as np

RECOVERY_TOL = 0.02  # J within 2 % of the undisturbed run's, round for round
RECOVERY_DIST = 0.02  # every agent within r_a (default) of where the undisturbed run has it
PUSH = dict(at_iteration=100, agent=2, kind="push", offset=[0.2, 0.0])
# Blocked from the paper's fault on (agents 4–6 fail at 200): the survivors must re-deploy while
# agent 1 cannot move — blocked while converged, a robot misses nothing.
BLOCK = dict(at_iteration=200, agent=1, kind="block", duration=50)


def run_row(scenario, world, cmap, start, body: dict, disturbances: list[dict]) -> dict:
    """One run of the scenario with this [body] and these [[disturbances]]: the rounds of
    `poricov simulate --body` (poricov.runtime.sim.simulate.run_rounds with the bodies of
    poricov.runtime.sim.closed_loop — the ideal row too, so J is taken at the bodies alike), its
    figures and traces."""
    from poricov.agent.bodies import body_model, start_bodies
    from poricov.agent.scenario import scenario_from_dict
    from poricov.runtime.sim.closed_loop import ClosedLoop, bodies_section
    from poricov.runtime.sim.simulate import Trace, converged_after, fault_schedule, gains_of, run_rounds

    d = scenario.to_dict()
    d.update(body={**d["body"], **body}, disturbances=disturbances)
    sc = scenario_from_dict(d)
    faults = fault_schedule(sc)
    state, a, steps, _ = start
    loop = ClosedLoop(body_model(sc.body, world.domain), sc, start_bodies(state))
    trace = Trace()
    run_rounds(world, state, gains_of(sc), 0, sc.iterations, (a, steps), faults, trace, loop=loop)
    b = bodies_section(sc, cmap, trace, loop.records, loop.projections)
    records = trace.records
    first_fault = min(faults) if faults else sc.iterations
    imb = [float(r.m.max() / r.m.min()) for r in records]
    conv = sc.convergence
    costs = b["history"]["J"]
    return dict(
        body=body, disturbances=disturbances,
        imbalance=imb[-1], imbalance_pre_fault=imb[first_fault - 1],
        iterations=converged_after(records[:first_fault], conv.imbalance, conv.u),
        iterations_imbalance=converged_after(records[:first_fault], conv.imbalance, np.inf),
        first_fault=first_fault,
        J=costs[-1], J_pre_fault=costs[first_fault - 1],
        steps_off_S=b["steps_off_S"], min_agent_distance=b["min_agent_distance"], r_a=sc.metric.r_a,
        max_tracking_error=b["max_tracking_error"], projections=b["projections"],
        separations=b["separations"], faults=sorted(faults), costs=costs,
        actual=[r.actual for r in loop.records], plan_offset=plan_offset(world, state, trace, loop.records, sc.disturbances),
    )


def plan_offset(world, state, trace, records, disturbances) -> float:
    """max over rounds and agents of |p̂ − body|: the position each agent planned from against
    where its body was when it measured (after the round's push). Measurement noise alone puts it
    at a few σ; an agent planning from a stale position (where the plan sent it, not where the
    robot is) would put it at the tracking error or the push."""
    from poricov.agent.bodies import contain, disturbance_effect

    where = {aid: p for aid, p in zip(state.ids, state.p)}
    worst = 0.0
    for t, (ids, rec) in enumerate(zip(trace.ids, records)):
        for k, aid in enumerate(ids):
            push, _ = disturbance_effect(disturbances, aid, t)
            body = where[aid] if push is None else contain(world.domain, where[aid] + push)[0]
            worst = max(worst, float(np.hypot(*(rec.measured[k] - body))))
        where.update({aid: p for aid, p in zip(ids, rec.actual)})
    return worst


def _settled(ok: list[bool]) -> int | None:
    """Index from which ok holds to the end (None: not at the end)."""
    bad = [k for k, good in enumerate(ok) if not good]
    if not bad:
        return 0
    return None if bad[-1] == len(ok) - 1 else bad[-1] + 1


def recovery(row: dict, reference: dict, end: int) -> tuple[int | None, int | None]:
    """(by J, by position): rounds after `end` from which row's J stays within RECOVERY_TOL of
    reference's, and every agent within RECOVERY_DIST of its place in reference, up to the next
    fault (or the run's end); None when that never holds or there is no round to judge."""
    stop = min([f for f in row["faults"] if f > end] + [len(row["costs"])])
    if end >= stop:  # the run (or the next fault) comes before the disturbance ends: nothing to measure
        return None, None
    by_j = _settled([row["costs"][t] <= (1 + RECOVERY_TOL) * reference["costs"][t] for t in range(end, stop)])
    by_p = _settled([float(np.max(np.hypot(*(row["actual"][t] - reference["actual"][t]).T))) <= RECOVERY_DIST
                     for t in range(end, stop)])
    return by_j, by_p


def main(scenario_path: str | None = None, iterations: int | None = None, noise: float = 0.005,
         prepared: str | None = None, resolution: str = "default", as_json: bool = False) -> int:
    from poricov.runtime.setup.prepare import load_prepared, prepare, resolution_from_option
    from poricov.runtime.setup.scenario_file import load_scenario
    from poricov.runtime.sim.simulate import planned_start

    scenario = load_scenario(scenario_path)
    if iterations is not None:
        scenario = replace(scenario, iterations=iterations)
    print("building the map and the World once …", file=sys.stderr, flush=True)
    if prepared:
        cmap, world = load_prepared(scenario, f"{prepared}/map.npz", f"{prepared}/world.npz")
    else:
        cmap, world = prepare(scenario, resolution=resolution_from_option(resolution))
    print("planning Algorithm 2's episodes once …", file=sys.stderr, flush=True)
    start = planned_start(scenario, world)
    uni = dict(model="unicycle", v_max=0.2, omega_max=1.0, noise_sigma=noise)
    rows = {
        "ideal": (dict(model="ideal", noise_sigma=0.0), []),
        "integrator": (dict(model="integrator", v_max=0.2, lag=0.5, noise_sigma=noise), []),
        "unicycle": (uni, []),
        "unicycle+push": (uni, [PUSH]),
        "unicycle+block": (uni, [BLOCK]),
    }
    out = {}
    for name, (body, dist) in rows.items():
        print(f"  {name} …", file=sys.stderr, flush=True)
        out[name] = run_row(scenario, world, cmap, start, body, dist)
    ideal = out["ideal"]
    for name, row in out.items():
        ok = [c <= (1 + RECOVERY_TOL) * ci for c, ci in zip(row["costs"][:row["first_fault"]], ideal["costs"])]
        row["iterations_J"] = _settled(ok)
        row["J_ratio"] = row["J"] / ideal["J"]
        row["J_ratio_pre_fault"] = row["J_pre_fault"] / ideal["J_pre_fault"]
        if row["disturbances"]:
            d = row["disturbances"][0]
            end = d["at_iteration"] + d.get("duration", 1)
            row["recovered_after"], row["recovered_after_position"] = recovery(row, out["unicycle"], end)
    goal_rows = goals(out, scenario, noise)
    if as_json:
        skip = ("costs", "actual")
        rows_out = {k: {kk: vv for kk, vv in v.items() if kk not in skip} for k, v in out.items()}
        print(json.dumps(dict(rows=rows_out, goals=goal_rows), indent=2))
        return 0
    dash = lambda v: "—" if v is None else str(v)  # noqa: E731
    print(f"{'row':<16}{'imbalance':>10}{'iters':>7}{'iters(m)':>9}{'iters(J)':>9}{'J pre':>9}{'J end':>9}{'J/ideal':>9}"
          f"{'off S':>7}{'min dist':>10}{'track':>8}{'|p̂−body|':>10}{'proj':>6}{'sep':>5}{'back(J)':>9}{'back(p)':>9}")
    for name, r in out.items():
        dist = bool(r["disturbances"])
        print(f"{name:<16}{r['imbalance']:>10.5f}{dash(r['iterations']):>7}{dash(r['iterations_imbalance']):>9}"
              f"{dash(r['iterations_J']):>9}{r['J_pre_fault']:>9.4f}{r['J']:>9.4f}"
              f"{r['J_ratio']:>9.4f}{r['steps_off_S']:>7}{r['min_agent_distance']:>10.4f}{r['max_tracking_error']:>8.4f}"
              f"{r['plan_offset']:>10.4f}"
              f"{r['projections']:>6}{r['separations']:>5}{dash(r['recovered_after']) if dist else '':>9}"
              f"{dash(r['recovered_after_position']) if dist else '':>9}")
    print(f"iters = rounds to imbalance ≤ {scenario.convergence.imbalance} and max |u| ≤ {scenario.convergence.u} "
          "before the first fault (iters(m): imbalance alone; iters(J): J within "
          f"{100 * RECOVERY_TOL:g} % of the ideal row's from then on); J at the bodies' true positions, 'pre' the round "
          f"before the first fault; min dist against 2 r_a = {2 * scenario.metric.r_a:g}; track = max |position − "
          "target| after a round; |p̂−body| = max distance from the position planned from to the body when measured; "
          "proj = steps projected back into Ξ; sep = separation steps; back(J), back(p) = "
          f"rounds after the disturbance ended until J stays within {100 * RECOVERY_TOL:g} % of the undisturbed "
          f"unicycle's, every agent within {RECOVERY_DIST:g} of its place there. Noise σ = {noise:g}; "
          f"push {PUSH}; block {BLOCK}.")
    print("goals (unicycle v ≤ 0.2, ω ≤ 1.0, noise σ = %g, against the ideal row of this run):" % noise)
    for g in goal_rows:
        print(f"  {g['goal']:<68} {g['value']:<24} {'met' if g['met'] else 'NOT MET'}")
    return 0


def goals(out: dict, scenario, noise: float) -> list[dict]:
    """The issue's goals, each with the figure measured and met or not."""
    u, thr, two_ra = out["unicycle"], scenario.convergence.imbalance, 2 * scenario.metric.r_a
    res = [
        dict(goal=f"unicycle: imbalance at the end ≤ {thr}", value=f"{u['imbalance']:.5f}", met=u["imbalance"] <= thr),
        dict(goal=f"unicycle: final J within {100 * RECOVERY_TOL:g} % of ideal", value=f"ratio {u['J_ratio']:.4f}",
             met=abs(u["J_ratio"] - 1) <= RECOVERY_TOL),
        dict(goal="unicycle: 0 steps off S", value=str(u["steps_off_S"]), met=u["steps_off_S"] == 0),
        dict(goal=f"unicycle: min agent distance ≥ 2 r_a = {two_ra:g}", value=f"{u['min_agent_distance']:.4f}",
             met=u["min_agent_distance"] >= two_ra),
    ]
    for name in ("unicycle+push", "unicycle+block"):
        r = out[name]
        back = [r.get("recovered_after"), r.get("recovered_after_position")]
        worst = None if None in back else max(back)
        res.append(dict(goal=f"{name}: re-converged ≤ 60 rounds after the disturbance ended",
                        value=f"J {back[0]} / positions {back[1]} rounds", met=worst is not None and worst <= 60))
        res.append(dict(goal=f"{name}: imbalance at the end ≤ {thr}", value=f"{r['imbalance']:.5f}", met=r["imbalance"] <= thr))
        lim = 6 * noise if noise > 0 else 1e-12
        res.append(dict(goal=f"{name}: no plan from a stale position (|p̂−body| ≤ 6σ)", value=f"{r['plan_offset']:.4f}",
                        met=r["plan_offset"] <= lim))
    return res


def _command(args: argparse.Namespace) -> int:
    return main(args.scenario, args.iterations, args.noise, args.prepared, args.resolution, args.json)


def register(sub) -> None:
    """`poricov bench-bodies`."""
    b = sub.add_parser("bench-bodies", help="ideal vs integrator vs unicycle bodies, pushed and blocked, side by side")
    b.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the paper's)")
    b.add_argument("--iterations", type=int, default=None)
    b.add_argument("--noise", type=float, default=0.005, help="position noise σ of the non-ideal rows (Ξ units)")
    b.add_argument("--prepared", metavar="DIR", help="load map.npz and world.npz from DIR (poricov.runtime.setup.prepare.prepare_run)")
    b.add_argument("--resolution", default="default", help="World resolution: default | coarse")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_command)
