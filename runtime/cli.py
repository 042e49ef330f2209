"""The `poricov` command line: one subcommand per job, thin wrappers over the packages.

Bad input (a malformed mesh, a broken scenario) prints one `error: …` line and exits 2.
Each command module adds its own sub-parser (`register(subparsers)`, which sets `func`); this
module lists them in the order `poricov --help` shows them, and runs the one asked for
(poricov.runtime.commands.common.dispatch).
"""
from __future__ import annotations

import argparse
import sys

from poricov.runtime.bench import bodies as bench_bodies
from poricov.runtime.bench import coverage as bench_coverage
from poricov.runtime.bench import hosts as bench_hosts
from poricov.runtime.bench import map as bench_map
from poricov.runtime.bench import patches as bench_patches
from poricov.runtime.bench import rebalance as bench_rebalance
from poricov.runtime.bench import runtime as bench_runtime
from poricov.runtime.bench import scale as bench_scale
from poricov.runtime.bench import secure as bench_secure
from poricov.runtime.bench import view as bench_view
from poricov.runtime.bench import world as bench_world
from poricov.runtime.commands import chaos, mesh, nemesis, replay, run, simulate
from poricov.runtime.commands.common import dispatch
from poricov.runtime.swarm import router

COMMAND_MODULES = (mesh, bench_map, bench_patches, chaos, nemesis, simulate, bench_coverage, run, replay, router, bench_runtime,
                   bench_secure, bench_hosts, bench_view, bench_bodies, bench_world, bench_rebalance, bench_scale)
"""surface and map, bench-map, bench-patches, chaos, nemesis, simulate, bench-coverage, run and agent,
replay, router, bench-runtime, bench-secure, bench-hosts, bench-view, bench-bodies, bench-world, bench-rebalance, bench-scale."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="poricov", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)
    for module in COMMAND_MODULES:
        module.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    return dispatch(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
