"""`poricov bench-map`: time, peak memory and quality of the reference mapper.

Each case runs `poricov map --json` in a fresh process so its peak RSS is its own (os.wait4).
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


def main(sizes: list[int], meshes_dir: Path | None, as_json: bool) -> int:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cases = []
        for n in sizes:
            path = Path(tmp) / f"generated_{n}.ply"
            subprocess.run(
                [sys.executable, "-m", "poricov.runtime.cli", "surface", "--holes", "5", "--vertices", str(n), "--out", str(path)],
                check=True, stdout=subprocess.DEVNULL,
            )
            cases.append((f"generated {n // 1000}k (5 holes)", path))
        if meshes_dir and meshes_dir.is_dir():
            for name in ("peaks_7.ply", "alex_3.ply", "lion_5.ply"):
                if (meshes_dir / name).exists():
                    cases.append((name, meshes_dir / name))
        for label, path in cases:
            print(f"mapping {label} …", file=sys.stderr, flush=True)
            q, rss = _run(["map", str(path), "--json"])
            floor = float("nan")
            if q["vertices"] <= 50_000:  # in its own process too: a fork inherits the parent's peak RSS
                floor = float(subprocess.run([sys.executable, "-m", "poricov.runtime.bench.map", "--floor", str(path)],
                                             check=True, capture_output=True, text=True).stdout)
            row = dict(mesh=label, peak_rss_mib=round(rss, 1), free_boundary_mean_deg=floor, **q)
            if path.name in PACM:
                row["pacm"] = dict(zip(("seconds", "mean_deg", "std_deg", "mu_max", "flips"), PACM[path.name]))
            rows.append(row)
    if as_json:
        print(json.dumps(rows))
        return 0
    hdr = f"{'mesh':<26}{'verts':>8}{'sec':>8}{'MiB':>8}{'mean°':>8}{'std°':>8}{'max°':>8}{'|μ|max':>8}{'flips':>6}{'circle err':>11}{'LSCM°':>7}{'PACM sec':>9}{'PACM mean°':>11}{'ratio':>7}"
    print(hdr)
    for r in rows:
        p = r.get("pacm")
        err = max(r["outer_circle_error"], r["hole_circle_error_max"])
        print(
            f"{r['mesh']:<26}{r['vertices']:>8}{r['seconds']:>8.2f}{r['peak_rss_mib']:>8.0f}{r['angle_distortion_mean_deg']:>8.3f}"
            f"{r['angle_distortion_std_deg']:>8.3f}{r['angle_distortion_max_deg']:>8.1f}{r['mu_max']:>8.3f}{r['flipped_faces']:>6}{err:>11.1e}"
            f"{r['free_boundary_mean_deg']:>7.2f}"
            + (f"{p['seconds']:>9.2f}{p['mean_deg']:>11.2f}{r['angle_distortion_mean_deg'] / p['mean_deg']:>7.2f}" if p else "")
        )
    print("ratio = our mean angle distortion / PACM's; LSCM = free-boundary floor of the same mesh (holes not round)")
    return 0


def _command(args: argparse.Namespace) -> int:
    sizes = [int(x) for x in args.sizes.split(",") if x]
    return main(sizes, Path(args.meshes) if args.meshes else None, args.json)


def register(sub) -> None:
    """`poricov bench-map`."""
    b = sub.add_parser("bench-map", help="time, peak memory and quality of the mapper (2k/20k/200k + shared meshes)")
    b.add_argument("--sizes", default="2000,20000,200000", help="generated surface sizes, comma separated")
    b.add_argument("--meshes", default=str(Path(__file__).resolve().parents[3] / "shared" / "meshes"))
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_command)


if __name__ == "__main__" and len(sys.argv) == 3 and sys.argv[1] == "--floor":
    print(free_boundary_floor(Path(sys.argv[2])))
