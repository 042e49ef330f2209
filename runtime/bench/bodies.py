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
    """One run of the scenario with this [body] and these [[disturbances]]: figures and traces."""
    from poricov.agent.bodies import body_model, coupled_round, remove_bodies, start_bodies
    from poricov.agent.scenario import scenario_from_dict
    from poricov.mapper.inverse import InverseMap
    from poricov.runtime.sim.simulate import converged_after, fault_schedule, gains_of

    d = scenario.to_dict()
    d.update(body={**d["body"], **body}, disturbances=disturbances)
    sc = scenario_from_dict(d)
    g = gains_of(sc)
    model = body_model(sc.body, world.domain)
    faults = fault_schedule(sc)
    state, a, steps, _ = start
    bs = start_bodies(state)
    records, costs, actual, track, seps = [], [], [], [], 0
    for t in range(sc.iterations):
        if t in faults:
            bs = remove_bodies(bs, faults[t])
        bs, rec, brec = coupled_round(world, bs, g, model, sc.disturbances, sc.body.seed, anchor=a if t < steps else None)
        records.append(rec)
        costs.append(brec.cost)
        actual.append(brec.actual)
        track.append(float(brec.tracking_error.max()))
        seps += len(brec.separated)
    first_fault = min(faults) if faults else sc.iterations
    faces, _ = InverseMap(cmap.mesh, cmap.W).locate(np.vstack(actual))
    min_pair = min(float(np.min(np.linalg.norm(p[:, None] - p[None], axis=2)[np.triu_indices(len(p), 1)]))
                   for p in actual if len(p) > 1)
    imb = [float(r.m.max() / r.m.min()) for r in records]
    conv = sc.convergence
    return dict(
        body=body, disturbances=disturbances,
        imbalance=imb[-1], imbalance_pre_fault=imb[first_fault - 1],
        iterations=converged_after(records[:first_fault], conv.imbalance, conv.u),
        iterations_imbalance=converged_after(records[:first_fault], conv.imbalance, np.inf),
        first_fault=first_fault,
        J=costs[-1], J_pre_fault=costs[first_fault - 1],
        steps_off_S=int(np.sum(faces < 0)), min_agent_distance=min_pair, r_a=sc.metric.r_a,
        max_tracking_error=max(track), projections=int(sum(b.projections for b in bs.bodies)),
        separations=seps, faults=sorted(faults), costs=costs, actual=actual,
    )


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
    if as_json:
        skip = ("costs", "actual")
        print(json.dumps({k: {kk: vv for kk, vv in v.items() if kk not in skip} for k, v in out.items()}, indent=2))
        return 0
    dash = lambda v: "—" if v is None else str(v)  # noqa: E731
    print(f"{'row':<16}{'imbalance':>10}{'iters':>7}{'iters(m)':>9}{'iters(J)':>9}{'J pre':>9}{'J end':>9}{'J/ideal':>9}"
          f"{'off S':>7}{'min dist':>10}{'track':>8}{'proj':>6}{'sep':>5}{'back(J)':>9}{'back(p)':>9}")
    for name, r in out.items():
        dist = bool(r["disturbances"])
        print(f"{name:<16}{r['imbalance']:>10.5f}{dash(r['iterations']):>7}{dash(r['iterations_imbalance']):>9}"
              f"{dash(r['iterations_J']):>9}{r['J_pre_fault']:>9.4f}{r['J']:>9.4f}"
              f"{r['J_ratio']:>9.4f}{r['steps_off_S']:>7}{r['min_agent_distance']:>10.4f}{r['max_tracking_error']:>8.4f}"
              f"{r['projections']:>6}{r['separations']:>5}{dash(r['recovered_after']) if dist else '':>9}"
              f"{dash(r['recovered_after_position']) if dist else '':>9}")
    print(f"iters = rounds to imbalance ≤ {scenario.convergence.imbalance} and max |u| ≤ {scenario.convergence.u} "
          "before the first fault (iters(m): imbalance alone; iters(J): J within "
          f"{100 * RECOVERY_TOL:g} % of the ideal row's from then on); J at the bodies' true positions, 'pre' the round "
          f"before the first fault; min dist against 2 r_a = {2 * scenario.metric.r_a:g}; track = max |position − "
          "target| after a round; proj = steps projected back into Ξ; sep = separation steps; back(J), back(p) = "
          f"rounds after the disturbance ended until J stays within {100 * RECOVERY_TOL:g} % of the undisturbed "
          f"unicycle's, every agent within {RECOVERY_DIST:g} of its place there. Noise σ = {noise:g}; "
          f"push {PUSH}; block {BLOCK}.")
    return 0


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
