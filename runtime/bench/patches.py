"""`poricov bench-patches`: per-patch solve time, rounds and interface bytes of the patch pipeline
(the benchmark itself is poricov.mapper.patches.benchmark, imported when the command runs)."""
from __future__ import annotations

import argparse


def _command(args: argparse.Namespace) -> int:
    from poricov.mapper.patches.benchmark import benchmark

    benchmark(vertices=args.vertices, holes=5, patch_counts=tuple(int(x) for x in args.patches.split(",")), compare=True,
              meshes=tuple(args.meshes))
    return 0


def register(sub) -> None:
    """`poricov bench-patches`."""
    bp = sub.add_parser("bench-patches", help="per-patch solve time, rounds and interface bytes of the patch pipeline")
    bp.add_argument("--vertices", type=int, default=200000)
    bp.add_argument("--patches", default="3,6,12")
    bp.add_argument("--meshes", nargs="*", default=[], help="also these mesh files (--vertices 0: only them)")
    bp.set_defaults(func=_command)
