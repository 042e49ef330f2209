"""`poricov nemesis`: a seeded random schedule of overlapping faults over a long run, checked
against invariants (poricov.runtime.chaos.nemesis, poricov.runtime.chaos.checker)."""
from __future__ import annotations


def cmd_nemesis(args) -> int:
    from poricov.runtime.chaos.nemesis import main

    return main(agents=args.agents, duration_s=args.duration, seed=args.seed, faults=args.faults,
                lockstep=not args.async_, as_json=args.json, out=args.out, replay=args.replay,
                base_port=args.base_port)


def register(sub) -> None:
    n = sub.add_parser("nemesis", help="random overlapping faults over a long run, checked against invariants")
    n.add_argument("--agents", type=int, default=8, help="agents N (default 8)")
    n.add_argument("--duration", type=float, default=600.0, help="seconds of faults and quiet periods (default 600)")
    n.add_argument("--seed", type=int, default=0, help="the schedule's seed")
    n.add_argument("--faults", help="comma-separated kinds: kill,crash,pause,restart,join,partition,loss,delay,"
                                    "garbage,supervisor (default: all; lockstep leaves loss out)")
    n.add_argument("--async", dest="async_", action="store_true", help="async rounds (default lockstep)")
    n.add_argument("--replay", metavar="DIR", help="run the schedule.json of an earlier run directory again")
    n.add_argument("--json", action="store_true", help="print the result as one JSON object")
    n.add_argument("--out", help="run directory (default: a new temporary one)")
    n.add_argument("--base-port", type=int, default=None, help="first loopback port (default: a free block)")
    n.set_defaults(func=cmd_nemesis)
