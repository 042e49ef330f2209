"""Two swarms timed in alternating blocks on one machine, the one not running frozen (SIGSTOP).

bench-runtime compares the round period of the real swarm with a baseline's. Run one after the
other, the two compare windows seconds apart, and this shared 2-core VM's speed drifts by
10–25 % over seconds: one such pair measured the runtime's overhead anywhere from −0.2× to 3×
the raw round trip. Alternating the swarms every `block_s` (~0.15 s) makes both see the same
machine at that time scale; the frozen one uses no CPU, so each runs alone, as it would.

`alternate` runs the blocks and returns each swarm's windows (clock time from just after its
processes were resumed to just before they were paused); `periods_in_windows` keeps the round
periods that lie wholly inside one window, without the first `skip` of each (a resumed process's
first rounds run on cold caches — bench-runtime drops three — and the round in flight at the
switch straddles it). Both are applied the same way to both swarms. perf_counter is the host's monotonic clock, so the windows
and the processes' own round stamps compare.
"""
from __future__ import annotations

import bisect
import time
from dataclasses import dataclass
from typing import Callable


@dataclass
class Swarm:
    """How `alternate` drives one swarm. run_for(s) lets it run s seconds (the real swarm's
    supervisor watches it meanwhile; a baseline just sleeps); done() says it has finished."""

    name: str
    pause: Callable[[], None]
    resume: Callable[[], None]
    run_for: Callable[[float], None]
    done: Callable[[], bool]


def alternate(first: Swarm, second: Swarm, block_s: float, until: Callable[[], bool],
              clock: Callable[[], float] = time.perf_counter, max_blocks: int = 100_000) -> dict[str, list[tuple[float, float]]]:
    """Both swarms paused on entry. Run first, second, first, … one block each, until until() or
    either swarm is done (asked after every block). Both are paused on return; the caller
    resumes them. Returns {name: [(resumed, paused), …]}, one pair per block run."""
    if not block_s > 0:
        raise ValueError(f"block_s must be > 0 seconds, got {block_s!r}")
    if first.name == second.name:
        raise ValueError(f"the two swarms need different names (both {first.name!r})")
    windows: dict[str, list[tuple[float, float]]] = {first.name: [], second.name: []}
    turn = (first, second)
    for k in range(max_blocks):
        s = turn[k % 2]
        s.resume()
        t0 = clock()
        s.run_for(block_s)
        t1 = clock()
        s.pause()
        windows[s.name].append((t0, t1))
        if until() or first.done() or second.done():
            break
    return windows


def periods_in_windows(starts_by_agent: list[dict[int, float]], windows: list[tuple[float, float]],
                       skip: int) -> list[float]:
    """Round periods (per round the latest start among the agents, to the next round's) whose
    two starts lie in one window, the first `skip` periods of each window dropped."""
    if not starts_by_agent:
        return []
    common = set(starts_by_agent[0]).intersection(*starts_by_agent[1:])
    latest = sorted((max(s[r] for s in starts_by_agent), r) for r in common)
    times = [t for t, _ in latest]
    by_round = {r: t for t, r in latest}
    out = []
    for a, b in windows:
        lo, hi = bisect.bisect_left(times, a), bisect.bisect_right(times, b)
        inside = [latest[k][1] for k in range(lo, hi)]
        periods = [by_round[r + 1] - by_round[r] for r in inside if r + 1 in by_round and a <= by_round[r + 1] <= b]
        out.extend(periods[skip:])
    return out


def rounds_in_windows(starts: dict[int, float], windows: list[tuple[float, float]]) -> list[list[int]]:
    """Per window, the rounds (sorted) whose start lies in it."""
    return [sorted(r for r, t in starts.items() if a <= t <= b) for a, b in windows]
