"""`poricov chaos`: the fault-injection matrix (poricov.runtime.chaos.suite), one table row per fault,
or one schedule from a chaos TOML."""
from __future__ import annotations


def cmd_chaos(args) -> int:
    from poricov.runtime.chaos.suite import main as chaos

    return chaos(args.json, out=args.out, base_port=args.base_port, faults=args.faults, lockstep=not args.async_,
                 only=args.only)


def register(sub) -> None:
    ch = sub.add_parser("chaos", help="fault-injection matrix: one table row per fault (kill, crash, pause, garbage, "
                                      "loss, partition, restart, join, supervisor killed)")
    ch.add_argument("--json", action="store_true")
    ch.add_argument("--out", help="run directory (default: a new temporary one)")
    ch.add_argument("--base-port", type=int, default=None, help="Zenoh ports from here, 10 per row (default: free ones)")
    ch.add_argument("--faults", help="chaos TOML ([[fault]] tables, poricov.runtime.chaos.faults.load_chaos): run this one schedule")
    ch.add_argument("--async", dest="async_", action="store_true", help="with --faults: async rounds (default lockstep)")
    ch.add_argument("--only", metavar="SUBSTRING", help="run only the matrix rows whose fault name contains SUBSTRING")
    ch.set_defaults(func=cmd_chaos)
