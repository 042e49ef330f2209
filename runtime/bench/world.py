"""`poricov bench-world`: how long the World takes to build (the workload tables, the geodesic grid,
the distance table's Dijkstras) and how accurate its distances are, on a 5k-vertex 8-hole sheet
of the generated family (poricov.mapper.family, seed 10 by default) and on the default scenario's
surface.

Each case is mapped once (τ: not part of the World), then the World is built by the steps of
poricov.agent.world.build_world with one process and with the forked workers of
poricov.runtime.setup.parallel side by side: wall and CPU seconds (this process and its workers),
Dijkstras and CPU milliseconds each, and whether the tables are the same bit for bit.

Accuracy is measured as tests/agent/test_length_metric.py measures it, on the case's own Ξ:
against a finer grid (step 0.01, stencil 6, one refinement level), pairs with d̂ > 0.1 — the
grid's distances from 8 lattice nodes to a 0.03 grid of points (both points ≥ 2/μ from ∂Ξ, and
anywhere), and the table's C¹ interpolation at 40 off-lattice agent positions ≥ 2/μ from ∂Ξ (99th
percentile and worst of |error|). The test asserts ≤ 1 %, ≤ 4 %, mean ≤ 0.3 %, p99 ≤ 1 %, max ≤ 2 %
on a 4-hole Ξ.
"""
from __future__ import annotations

import json
import os
import time

import numpy as np

REFERENCE = dict(step=0.01, stencil_radius=6, layer_stencil_radius=6, refine_levels=1)


def _cpu() -> float:
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _cases(seeds: list[int], default: bool, agents: int):
    from poricov.mapper.family import family_surface
    from poricov.mapper.validate import validate_mesh
    from poricov.runtime.setup.prepare import scenario_mesh
    from poricov.runtime.setup.scenario_file import load_scenario

    for seed in seeds:
        V, F, spec = family_surface(seed)
        yield spec.name, validate_mesh(V, F), load_scenario(None, [f"agents={agents}", "faults=[]"])
    if default:
        sc = load_scenario(None, [])
        yield "default scenario", scenario_mesh(sc), sc


def _build(scenario, cmap, resolution, workers: int) -> dict:
    from poricov.agent.geodesic import DistanceTable, GeodesicGrid
    from poricov.agent.world import world_parts
    from poricov.runtime.setup.parallel import fork_runner

    runner = fork_runner(workers)
    t0, c0 = time.perf_counter(), _cpu()
    _, workload, metric, quad, _, _ = world_parts(scenario, cmap, resolution=resolution, runner=runner)
    t1 = time.perf_counter()
    grid = GeodesicGrid(metric, step=resolution.grid_step, runner=runner)
    t2, c2 = time.perf_counter(), _cpu()
    table = DistanceTable.build(metric, quad, grid=grid, lattice_step=resolution.lattice_step)
    t3, c3 = time.perf_counter(), _cpu()
    rows = int(table.valid_rows.sum())
    return dict(workers=workers, parts_s=t1 - t0, grid_s=t2 - t1, table_s=t3 - t2, world_s=t3 - t0, cpu_s=c3 - c0,
                dijkstras=rows, ms_per_dijkstra=1e3 * (c3 - c2) / max(rows, 1), nodes=grid.n_nodes,
                edges=grid.n_edges, _table=table, _grid=grid, _metric=metric, _quad=quad)


def _accuracy(metric, grid, table, quad, workers: int) -> dict:
    from poricov.agent.geodesic import GeodesicGrid
    from poricov.runtime.setup.parallel import fork_runner

    t0 = time.perf_counter()
    ref = GeodesicGrid(metric, runner=fork_runner(workers), **REFERENCE)
    layer = 2.0 / metric.mu
    rng = np.random.default_rng(8)
    lattice = np.round(rng.uniform(-1, 1, (8000, 2)) / 0.04) * 0.04
    src = lattice[metric.clearance(lattice) > 0.005][:8]
    h = 0.03
    x = np.arange(-1 + h / 2, 1, h)
    xx, yy = np.meshgrid(x, x, indexing="ij")
    tgt = np.column_stack([xx.ravel(), yy.ravel()])
    tgt = tgt[metric.clearance(tgt) > 0]
    d, r = grid.distances(src, tgt), ref.distances(src, tgt)
    far = r > 0.1
    rel = (d - r) / r
    out = (metric.clearance(src)[:, None] >= layer) & (metric.clearance(tgt)[None] >= layer)
    p = rng.uniform(-1, 1, (4000, 2))
    p = p[metric.clearance(p) >= layer][:40]
    di = np.array([table.distances(x) for x in p])
    ri = ref.distances(p, quad)
    far_i = (ri > 0.1) & (metric.clearance(quad)[None] >= layer)
    reli = np.abs(di - ri)[far_i] / ri[far_i]
    return dict(grid_out_min=float(rel[far & out].min()), grid_out_max=float(rel[far & out].max()),
                grid_min=float(rel[far].min()), grid_max=float(rel[far].max()), grid_mean_abs=float(np.abs(rel[far]).mean()),
                table_p99=float(np.percentile(reli, 99)), table_p999=float(np.percentile(reli, 99.9)),
                table_max=float(reli.max()), reference_s=time.perf_counter() - t0)


def run(seeds: list[int], default: bool = True, workers: list[int] | None = None, accuracy: bool = True,
        agents: int = 8, steps=None) -> list[dict]:
    """steps: a poricov.runtime.progress.Steps the cases and builds report to (None: quiet)."""
    from poricov.agent.world import Resolution
    from poricov.mapper.reference import reference_map

    workers = workers or [1, os.cpu_count() or 1]
    resolution = Resolution()
    out = []
    for name, mesh, scenario in _cases(seeds, default, agents):
        if steps is not None:
            steps.start(name, "τ (reference map)")
        t = time.perf_counter()
        cmap = reference_map(mesh)
        case = dict(case=name, vertices=int(mesh.vertices.shape[0]), holes=int(cmap.domain.n_holes),
                    agents=scenario.agents, map_s=time.perf_counter() - t, builds=[])
        first = None
        for k, w in enumerate(workers):
            if steps is not None:
                steps.update(f"the World with {w} worker{'s' if w > 1 else ''}", frac=(1 + k) / (len(workers) + 2))
            b = _build(scenario, cmap, resolution, w)
            b["same_table"] = True if first is None else bool(np.array_equal(b["_table"].table, first["_table"].table))
            first = first or b
            case["builds"].append(b)
        if accuracy:
            if steps is not None:
                steps.update("accuracy against the fine reference", frac=(1 + len(workers)) / (len(workers) + 2))
            case["accuracy"] = _accuracy(first["_metric"], first["_grid"], first["_table"], first["_quad"], max(workers))
        for b in case["builds"]:
            for k in [k for k in b if k.startswith("_")]:
                del b[k]
        out.append(case)
        if steps is not None:
            steps.end(f"World {case['builds'][-1]['world_s']:.1f} s")
    return out


def print_table(cases: list[dict]) -> None:
    print(f"{'case':<24}{'vertices':>9}{'holes':>6}{'map s':>7}  {'workers':>7}{'parts s':>8}{'grid s':>7}{'table s':>8}"
          f"{'World s':>8}{'CPU s':>7}{'Dijkstras':>10}{'ms each':>8}  same table")
    for c in cases:
        for i, b in enumerate(c["builds"]):
            head = f"{c['case']:<24}{c['vertices']:>9,}{c['holes']:>6}{c['map_s']:>7.2f}" if i == 0 else " " * 46
            print(f"{head}  {b['workers']:>7}{b['parts_s']:>8.2f}{b['grid_s']:>7.2f}{b['table_s']:>8.2f}{b['world_s']:>8.2f}"
                  f"{b['cpu_s']:>7.2f}{b['dijkstras']:>10,}{b['ms_per_dijkstra']:>8.2f}  {'yes' if b['same_table'] else 'NO'}")
    acc = [c for c in cases if "accuracy" in c]
    if acc:
        print("\naccuracy against a step-0.01 stencil-6 grid, pairs with d̂ > 0.1 (test bounds on a 4-hole Ξ: "
              "≤ 1 %, ≤ 4 %, mean ≤ 0.3 %; table p99 ≤ 1 %, max ≤ 2 %)")
        print(f"{'case':<24}{'grid, ≥ 2/μ from ∂Ξ':>22}{'grid, anywhere':>18}{'mean |e|':>10}"
              f"{'table p99':>11}{'p99.9':>8}{'max':>8}")
        for c in acc:
            a = c["accuracy"]
            print(f"{c['case']:<24}{100 * a['grid_out_min']:>+10.2f} … {100 * a['grid_out_max']:>+6.2f} %"
                  f"{100 * a['grid_min']:>+8.2f} … {100 * a['grid_max']:>+5.2f} %{100 * a['grid_mean_abs']:>9.3f}%"
                  f"{100 * a['table_p99']:>10.2f}%{100 * a['table_p999']:>7.2f}%{100 * a['table_max']:>7.2f}%")


def _command(args) -> int:
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    workers = [int(w) for w in args.workers.split(",")] if args.workers else None
    steps = None
    if not args.json:
        from poricov.runtime.progress import Progress, Steps

        steps = Steps(Progress(), "bench-world", len(seeds) + (0 if args.no_default else 1))
    cases = run(seeds, default=not args.no_default, workers=workers, accuracy=not args.no_accuracy, agents=args.agents,
                steps=steps)
    if args.json:
        print(json.dumps(cases))
    else:
        print_table(cases)
    return 0


def register(sub) -> None:
    """`poricov bench-world`."""
    b = sub.add_parser("bench-world", help="World build time (one process vs forked workers) and distance accuracy")
    b.add_argument("--seeds", default="10", help="family sheets (poricov.mapper.family seeds), comma separated")
    b.add_argument("--no-default", action="store_true", help="leave out the default scenario's surface")
    b.add_argument("--workers", default=None, help="worker counts side by side (default: 1 and the CPU count)")
    b.add_argument("--agents", type=int, default=8, help="N for the family sheets (the workload tables hold ranks 1…N)")
    b.add_argument("--no-accuracy", action="store_true", help="skip the fine reference grid (the slow part)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_command)
