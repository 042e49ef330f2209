"""`poricov bench-rebalance`: how fast the partition re-balances, for eq. 5 (partition.update =
"paper") and its momentum form ("momentum") side by side, in the in-process simulator (the rounds
of poricov.runtime.sim.simulate.run_rounds from its Algorithm 2 start, planned_start).

Kill rows: N agents on a generated surface (--holes, --vertices, --seed; the coarse cost table:
ψ's dynamics do not depend on it), bars from the balanced start, K* = 1 (Algorithm 2 only picks
the start; it does not touch re-balancing), and at round --kill-at the last quarter of the ring
fails (ids 3N/4 + 1 … N: one block, the slowest case for a diffusion on the ring, as the
paper's 4–6 of 6). r_a = min(0.02, 0.1/√N), so that N agents can be seeded apart (8 r_a). A row
prints the rounds after the kill until max m / min m ≤ convergence.imbalance for good, against
the goal 4 N, and until |u| ≤ convergence.u too (the scenario's convergence). A run stops once
both have held for HOLD rounds, or --max-after N rounds after the kill.

Nominal rows: the default scenario with initial.phases = "agents" (each bar half a sector behind
its agent, the paper's kind of start), no faults, N = --nominal-agents: the scenario's
iterations to convergence (`poricov simulate`'s nominal row), against the goal --nominal-goal.
The numerics are imported when it runs.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time

UPDATES = ("paper", "momentum")
HOLD = 50  # rounds the convergence must hold before a kill run stops early
CHUNK = 25  # rounds between those checks


def kill_row(cmap, world, base: dict, n: int, update: str, kill_at: int, max_after: int) -> dict:
    """One kill run (module docstring)."""
    import numpy as np

    from poricov.agent.scenario import scenario_from_dict
    from poricov.runtime.sim.simulate import Trace, converged_after, fault_schedule, gains_of, planned_start, run_rounds

    d = dict(base, agents=n, iterations=kill_at + max_after, partition={"update": update},
             metric=dict(base.get("metric", {}), r_a=min(0.02, 0.1 / math.sqrt(n))),
             faults=[{"at_iteration": kill_at, "kind": "kill", "agents": list(range(n - n // 4 + 1, n + 1))}])
    sc = scenario_from_dict(d)
    conv = sc.convergence
    t0 = time.perf_counter()
    state, a, steps, _ = planned_start(sc, world)
    g, faults, trace = gains_of(sc), fault_schedule(sc), Trace()
    state = run_rounds(world, state, g, 0, kill_at, (a, steps), {}, trace)
    t = kill_at
    while t < sc.iterations:
        stop = min(t + CHUNK, sc.iterations)
        state = run_rounds(world, state, g, t, stop, (a, steps), faults, trace)
        t = stop
        tail = trace.records[-HOLD:]
        if len(trace.records) - kill_at >= HOLD and all(
                r.m.max() / r.m.min() <= conv.imbalance and r.u.max() <= conv.u for r in tail):
            break
    post = trace.records[kill_at:]
    imb = [float(r.m.max() / r.m.min()) for r in trace.records]
    return dict(agents=n, survivors=len(state.ids), update=update, kill_at=kill_at,
                imbalance_before=imb[kill_at - 1], imbalance_at_kill=imb[kill_at],
                rounds_after_kill=converged_after(post, conv.imbalance, np.inf),
                rounds_after_kill_u=converged_after(post, conv.imbalance, conv.u),
                goal=4 * n, rounds_run=len(post), final_imbalance=imb[-1],
                wall_s=time.perf_counter() - t0)


def nominal_row(cmap, world, base: dict, update: str) -> dict:
    from poricov.agent.scenario import scenario_from_dict
    from poricov.runtime.sim.simulate import simulate

    sc = scenario_from_dict(dict(base, partition={"update": update}))
    t0 = time.perf_counter()
    report, _ = simulate(sc, cmap, world)
    ph = report["phases"][0]
    return dict(agents=sc.agents, update=update, iterations=ph["iterations"], imbalance=ph["imbalance"],
                k_star=report["plan"]["k_star"], wall_s=time.perf_counter() - t0)


def _rounds(v, cap) -> str:
    return f"> {cap}" if v is None else str(v)


def main(agents: list[int], holes: int, vertices: int, seed: int, kill_at: int, max_after_factor: float,
         nominal_agents: int, nominal_iterations: int, nominal_goal: int, as_json: bool) -> int:
    from poricov.agent.scenario import default_scenario, scenario_from_dict
    from poricov.runtime.setup.prepare import RESOLUTIONS, prepare

    from poricov.runtime.progress import Progress, Steps

    progress = None if as_json else Progress()
    say = (lambda *a: None) if as_json else (lambda *a: progress.echo(" ".join(map(str, a))))
    steps = None if progress is None else Steps(progress, "bench-rebalance",
                                                len(agents) * len(UPDATES) + (len(UPDATES) if nominal_agents else 0))
    rows: list[dict] = []
    if agents:
        base = default_scenario().to_dict()
        base.update(surface={"generator": {"holes": holes, "vertices": vertices, "seed": seed}},
                    gains=dict(base["gains"], K_star=1), initial=dict(base["initial"], phases="balanced"))
        big = scenario_from_dict(dict(base, agents=max(agents), faults=[],
                                      metric=dict(base["metric"], r_a=min(0.02, 0.1 / math.sqrt(max(agents))))))
        if progress is not None:
            progress.update("bench-rebalance: the map and the World", f"{holes} holes, {vertices} vertices, seed {seed}")
        cmap, world = prepare(big, resolution=RESOLUTIONS["coarse"], progress=progress)
        say(f"re-balancing after the last quarter of the ring fails at round {kill_at} "
            f"(generated surface: {holes} holes, {vertices} vertices, seed {seed}; imbalance ≤ "
            f"{big.convergence.imbalance}, |u| ≤ {big.convergence.u})")
        say(f"{'N':>4}{'N_A':>5}  {'update':<9}{'imb before':>11}{'imb at kill':>12}{'rounds':>8}{'4N':>6}"
            f"{'goal':>6}{'+ |u|':>7}{'final imb':>11}{'wall s':>8}")
        for n in agents:
            cap = int(max_after_factor * n)
            for update in UPDATES:
                if steps is not None:
                    steps.start(f"N = {n}, {update}", f"kill at round {kill_at}, up to {cap} rounds after")
                r = kill_row(cmap, world, base, n, update, kill_at, cap)
                if steps is not None:
                    steps.end(f"{_rounds(r['rounds_after_kill'], r['rounds_run'])} rounds to balance")
                r["kind"] = "kill"
                rows.append(r)
                met = r["rounds_after_kill"] is not None and r["rounds_after_kill"] <= r["goal"]
                say(f"{n:>4}{r['survivors']:>5}  {update:<9}{r['imbalance_before']:>11.4f}{r['imbalance_at_kill']:>12.3f}"
                    f"{_rounds(r['rounds_after_kill'], r['rounds_run']):>8}{r['goal']:>6}{'met' if met else '—':>6}"
                    f"{_rounds(r['rounds_after_kill_u'], r['rounds_run']):>7}{r['final_imbalance']:>11.5f}"
                    f"{r['wall_s']:>8.1f}")
    if nominal_agents:
        base = default_scenario().to_dict()
        base.update(agents=nominal_agents, faults=[], iterations=nominal_iterations,
                    initial=dict(base["initial"], phases="agents"))
        if progress is not None:
            progress.update("bench-rebalance: the default map and World")
        cmap, world = prepare(scenario_from_dict(base), progress=progress)
        say(f"\nnominal iterations from initial.phases = \"agents\" (default scenario, N = {nominal_agents}, "
            f"no faults; goal ≤ {nominal_goal})")
        say(f"  {'update':<9}{'iterations':>11}{'goal':>6}{'imbalance':>11}{'k*':>4}{'wall s':>8}")
        for update in UPDATES:
            if steps is not None:
                steps.start(f"nominal, {update}", f"N = {nominal_agents}")
            r = nominal_row(cmap, world, base, update)
            if steps is not None:
                steps.end(f"{_rounds(r['iterations'], nominal_iterations)} iterations")
            r.update(kind="nominal", goal=nominal_goal)
            rows.append(r)
            met = r["iterations"] is not None and r["iterations"] <= nominal_goal
            say(f"  {update:<9}{_rounds(r['iterations'], nominal_iterations):>11}{'met' if met else '—':>6}"
                f"{r['imbalance']:>11.5f}{r['k_star']:>4}{r['wall_s']:>8.1f}")
    if as_json:
        for r in rows:
            print(json.dumps(r))
    return 0


def _command(args: argparse.Namespace) -> int:
    agents = [int(x) for x in args.agents.split(",") if x.strip()]
    if any(n < 4 for n in agents):
        print("error: --agents: each N must be ≥ 4 (a quarter of the ring fails)", file=sys.stderr)
        return 2
    return main(agents, args.holes, args.vertices, args.seed, args.kill_at, args.max_after, args.nominal_agents,
                args.nominal_iterations, args.nominal_goal, args.json)


def register(sub) -> None:
    """`poricov bench-rebalance`."""
    b = sub.add_parser("bench-rebalance", help="re-balancing after a quarter fails, eq. 5 and its momentum form side by side")
    b.add_argument("--agents", default="24,48,96", help="N of the kill runs, comma-separated ('' for none)")
    b.add_argument("--holes", type=int, default=8)
    b.add_argument("--vertices", type=int, default=1500)
    b.add_argument("--seed", type=int, default=0)
    b.add_argument("--kill-at", type=int, default=200)
    b.add_argument("--max-after", type=float, default=10.0, help="rounds after the kill, at most, in units of N")
    b.add_argument("--nominal-agents", type=int, default=6, help="N of the nominal runs (0: none)")
    b.add_argument("--nominal-iterations", type=int, default=150)
    b.add_argument("--nominal-goal", type=int, default=30)
    b.add_argument("--json", action="store_true", help="one JSON object per row")
    b.set_defaults(func=_command)
