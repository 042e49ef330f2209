"""`poricov bench-patches`: per-patch solve time, rounds and interface bytes of the patch pipeline
(the benchmark itself is poricov.mapper.patches.benchmark, imported when the command runs). Its
rows go to stdout; on stderr one step per (mesh, M) run with the ETA (poricov.runtime.progress)."""
from __future__ import annotations

import argparse


def _command(args: argparse.Namespace) -> int:
    from poricov.mapper.patches.benchmark import benchmark
    from poricov.runtime.progress import Progress, Steps

    counts = tuple(int(x) for x in args.patches.split(","))
    meshes = tuple(args.meshes)
    names = ([f"generated {args.vertices:,} vertices"] if args.vertices else []) + [str(m) for m in meshes]
    plan = [f"{name}, M={m}" for name in names for m in counts]
    progress = Progress()
    steps = Steps(progress, "bench-patches", len(plan))

    def out(line: str) -> None:
        """benchmark's line: echoed to stdout; a run's result line ("  M=…") ends its step."""
        progress.echo(line)
        if line.startswith("  M="):
            steps.end()
            if steps.k < len(plan):
                steps.start(plan[steps.k], "the patch pipeline")
        else:
            steps.update("the patch pipeline")

    if plan:
        steps.start(plan[0], "generating the surface" if args.vertices else "loading the mesh")
    benchmark(vertices=args.vertices, holes=5, patch_counts=counts, compare=True, meshes=meshes, out=out)
    progress.done()
    return 0


def register(sub) -> None:
    """`poricov bench-patches`."""
    bp = sub.add_parser("bench-patches", help="per-patch solve time, rounds and interface bytes of the patch pipeline")
    bp.add_argument("--vertices", type=int, default=200000)
    bp.add_argument("--patches", default="3,6,12")
    bp.add_argument("--meshes", nargs="*", default=[], help="also these mesh files (--vertices 0: only them)")
    bp.set_defaults(func=_command)
