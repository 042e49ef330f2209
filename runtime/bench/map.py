"""`poricov bench-map`: time, peak memory, success and quality of the mapper.

Each case runs `poricov map --json` in a fresh process so its peak RSS is its own (os.wait4); a
failed case (non-zero exit, a traceback or not) is a row, not an abort. --family K adds the first
K sheets of poricov.mapper.family, with a summary per group (success rate, share of meshes
within 1.25× the free-boundary floor, slowest time up to 10k vertices).
Side by side: the free-boundary least-squares conformal map of the same mesh (holes left
unround — the floor any conformal map of the triangulation can reach), and PACM's published
figures as measured once (GNU Octave 7.3, 2 cores; not re-run here).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

PACM = {  # mesh: (seconds, mean deg, std deg, max |mu|, flips) — PACM measured once in GNU Octave
    "peaks_7.ply": (0.89, 5.24, 8.26, 0.87, 0),
    "alex_3.ply": (3.72, 1.27, 2.12, 0.92, 0),
    "lion_5.ply": (6.52, 6.75, 6.79, 0.94, 0),
}


def _run(args: list[str]) -> tuple[dict, float]:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    p = subprocess.Popen([sys.executable, "-m", "poricov.runtime.cli", *args], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env)
    out = p.stdout.read()
    _, status, usage = os.wait4(p.pid, 0)
    if status != 0:
        raise RuntimeError(f"poricov {' '.join(args)} failed with status {status}")
    return json.loads(out), usage.ru_maxrss / 1024.0  # MiB


def _try(args: list[str]) -> tuple[dict | None, float, str]:
    """Like _run, but a failure is a result: (report or None, MiB, '' | 'exit N: last stderr line'
    with ' (traceback)' when Python printed one)."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    with tempfile.TemporaryFile() as errf:
        p = subprocess.Popen([sys.executable, "-m", "poricov.runtime.cli", *args], stdout=subprocess.PIPE, stderr=errf, env=env)
        out = p.stdout.read()
        _, status, usage = os.wait4(p.pid, 0)
        errf.seek(0)
        err = errf.read().decode(errors="replace")
    code = os.waitstatus_to_exitcode(status)
    rss = usage.ru_maxrss / 1024.0
    if code != 0:
        lines = [ln for ln in err.splitlines() if ln.strip()]
        tb = " (traceback)" if any(ln.startswith("Traceback") for ln in lines) else ""
        return None, rss, f"exit {code}{tb}: {lines[-1][:90] if lines else ''}"
    return json.loads(out), rss, ""


def free_boundary_floor(path: Path) -> float:
    """Mean angle distortion of the reduced free-boundary LSCM map (two outer vertices pinned)."""
    import numpy as np

    from poricov.mapper.conformal import _BoundaryProblem
    from poricov.mapper.quality import angle_distortion_deg
    from poricov.mapper.validate import load_mesh

    mesh = load_mesh(path)
    prob = _BoundaryProblem(mesh)
    u = prob.free_boundary()
    W = np.empty((mesh.n_vertices, 2))
    W[prob.B, 0], W[prob.B, 1] = u[: prob.nB], u[prob.nB :]
    W[prob.I] = prob.interior(u)
    return float(angle_distortion_deg(mesh.vertices, mesh.faces, W).mean())


def _floor(path: Path) -> float:
    # in its own process too: a fork inherits the parent's peak RSS
    out = subprocess.run([sys.executable, "-m", "poricov.runtime.bench.map", "--floor", str(path)],
                         capture_output=True, text=True, env=dict(os.environ, OPENBLAS_NUM_THREADS="1"))
    return float(out.stdout) if out.returncode == 0 else float("nan")


def main(sizes: list[int], meshes_dir: Path | None, as_json: bool, family: int = 0, pipeline: str = "reference") -> int:
    from poricov.runtime.progress import Progress, Steps

    progress = None if as_json else Progress()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = []
        for k, n in enumerate(sizes):
            if progress is not None:
                progress.update("bench-map: generating the surfaces", f"{n:,} vertices", frac=k / len(sizes))
            path = Path(tmp) / f"generated_{n}.ply"
            subprocess.run(
                [sys.executable, "-m", "poricov.runtime.cli", "surface", "--holes", "5", "--vertices", str(n), "--out", str(path)],
                check=True, stdout=subprocess.DEVNULL,
            )
            cases.append((f"generated {n // 1000}k (5 holes)", path, "generated"))
        if family:
            from poricov.mapper.family import family_surface
            from poricov.mapper.mesh_io import write_mesh

            for seed in range(family):
                if progress is not None:
                    progress.update("bench-map: generating the family", f"sheet {seed + 1}/{family}", frac=seed / family)
                V, F, spec = family_surface(seed)
                path = Path(tmp) / f"{spec.name}.ply"
                write_mesh(path, V, F)
                cases.append((spec.name, path, "family"))
        if meshes_dir and meshes_dir.is_dir():
            for name in ("peaks_7.ply", "alex_3.ply", "lion_5.ply", "amoeba2.ply"):
                if (meshes_dir / name).exists():
                    cases.append((name, meshes_dir / name, "shared"))
        steps = None if progress is None else Steps(progress, "bench-map", len(cases))
        for label, path, group in cases:
            if steps is not None:
                steps.start(label, f"poricov map --pipeline {pipeline}")
            q, rss, failure = _try(["map", str(path), "--json", "--pipeline", pipeline])
            row = dict(mesh=label, group=group, peak_rss_mib=round(rss, 1), failure=failure)
            if q is not None:
                row.update(q)
                if steps is not None and q["vertices"] <= 50_000:
                    steps.update("the free-boundary floor (LSCM)")
                row["free_boundary_mean_deg"] = _floor(path) if q["vertices"] <= 50_000 else float("nan")
                err = max(q["outer_circle_error"], q["hole_circle_error_max"])
                row["success"] = q["flipped_faces"] == 0 and err <= 1e-9
            else:
                row["success"] = False
            if path.name in PACM:
                row["pacm"] = dict(zip(("seconds", "mean_deg", "std_deg", "mu_max", "flips"), PACM[path.name]))
            rows.append(row)
            if steps is not None:
                steps.end(f"{row['seconds']:.2f} s, {rss:.0f} MiB, {'ok' if row['success'] else 'not ok'}"
                          if q is not None else "", failure=failure or None)
    if progress is not None:
        progress.done()
    if as_json:
        print(json.dumps(rows))
        return 0
    _table(rows)
    return 0


def _table(rows: list[dict]) -> None:
    hdr = (f"{'mesh':<26}{'ok':>4}{'verts':>8}{'holes':>6}{'sec':>7}{'MiB':>6}{'mean°':>7}{'std°':>7}{'max°':>7}{'|μ|max':>7}"
           f"{'flips':>6}{'circle err':>11}{'LSCM°':>8}{'÷LSCM':>9}{'PACM sec':>9}{'PACM mean°':>11}")
    print(hdr)
    for r in rows:
        if "vertices" not in r:
            print(f"{r['mesh']:<26}{'no':>4}  {r['failure']}")
            continue
        p = r.get("pacm")
        err = max(r["outer_circle_error"], r["hole_circle_error_max"])
        floor = r["free_boundary_mean_deg"]
        ratio = r["angle_distortion_mean_deg"] / floor if floor > 0 else float("nan")
        print(
            f"{r['mesh']:<26}{'yes' if r['success'] else 'no':>4}{r['vertices']:>8}{r['holes']:>6}{r['seconds']:>7.2f}"
            f"{r['peak_rss_mib']:>6.0f}{r['angle_distortion_mean_deg']:>7.2f}{r['angle_distortion_std_deg']:>7.2f}"
            f"{r['angle_distortion_max_deg']:>7.1f}{r['mu_max']:>7.3f}{r['flipped_faces']:>6}{err:>11.1e}{floor:>8.3f}{ratio:>9.3g}"
            + (f"{p['seconds']:>9.2f}{p['mean_deg']:>11.2f}" if p else "")
        )
    for group in ("family", "shared", "generated"):
        rs = [r for r in rows if r["group"] == group]
        if not rs:
            continue
        ok = [r for r in rs if r["success"]]
        within = [r for r in ok if r.get("free_boundary_mean_deg", 0) > 0
                  and r["angle_distortion_mean_deg"] <= 1.25 * r["free_boundary_mean_deg"]]
        small = [r for r in ok if r["vertices"] <= 10_000]
        slowest = max((r["seconds"] for r in small), default=float("nan"))
        print(f"{group}: success {len(ok)}/{len(rs)} ({100 * len(ok) / len(rs):.0f} %), mean distortion within 1.25× LSCM "
              f"{len(within)}/{len(rs)} ({100 * len(within) / len(rs):.0f} %), slowest ≤10k vertices {slowest:.2f} s, "
              f"tracebacks {sum('traceback' in r['failure'] for r in rs)}")
    print("ok = 0 flipped faces and circles to 1e-9; LSCM = free-boundary floor of the same mesh (holes not round); "
          "÷LSCM = our mean / that floor")


def _command(args: argparse.Namespace) -> int:
    sizes = [int(x) for x in args.sizes.split(",") if x]
    return main(sizes, Path(args.meshes) if args.meshes else None, args.json, family=args.family,
                pipeline=args.pipeline)


def register(sub) -> None:
    """`poricov bench-map`."""
    b = sub.add_parser("bench-map", help="time, peak memory and quality of the mapper (2k/20k/200k + shared meshes)")
    b.add_argument("--sizes", default="2000,20000,200000", help="generated surface sizes, comma separated")
    b.add_argument("--meshes", default=str(Path(__file__).resolve().parents[3] / "shared" / "meshes"))
    b.add_argument("--json", action="store_true")
    b.add_argument("--family", type=int, default=0, metavar="K",
                   help="also map the first K sheets of the generated hard family (poricov.mapper.family)")
    b.add_argument("--pipeline", choices=["reference", "patches"], default="reference", help="which mapper `poricov map` runs")
    b.set_defaults(func=_command)


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "--floor":
    print(free_boundary_floor(Path(sys.argv[2])))
