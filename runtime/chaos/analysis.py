"""A fault run, read back: the survivors' Metrics by round, the round they re-converge from, the
crashes and how soon the survivors saw the victims go — what the chaos matrix (suite) and the
namespace hosts (multihost) report alike."""
from __future__ import annotations

import signal
from pathlib import Path
from typing import Iterable, Sequence

from poricov.runtime.node.recorder import read_events

IMBALANCE_TARGET = 1.005
"""A run has re-converged from the round where the survivors' max imbalance stays at or below this."""

ByRound = dict[int, dict[int, dict]]
"""round → agent id → the values of that agent's cover Metrics of the round."""


def metrics_by_round(history: Iterable[dict]) -> ByRound:
    """The cover rounds' Metrics (those with an imbalance) of a supervisor's history, by round."""
    by_round: ByRound = {}
    for h in history:
        v = h.get("values") or {}
        if h.get("type") == "Metrics" and "imbalance" in v:
            by_round.setdefault(int(h["round"]), {})[int(h["agent"])] = v
    return by_round


def last_complete_round(by_round: ByRound, survivors: Sequence[int]) -> int | None:
    """The last round every survivor reported but one (finishing peers exit, and may be seen
    leaving before their last values arrive); the only one if there is one; None if none."""
    complete = sorted(r for r, d in by_round.items() if all(a in d for a in survivors))
    return (complete[-2] if len(complete) > 1 else complete[-1]) if complete else None


def first_shrunk_round(by_round: ByRound, survivors: Sequence[int], n: int) -> int | None:
    """The first round a survivor computed with fewer than `n` agents in its ring, or None."""
    shrunk = [r for r, d in by_round.items() if any(int(d[a]["agents"]) < n for a in survivors if a in d)]
    return min(shrunk) if shrunk else None


def rounds_to_reconverge(by_round: ByRound, survivors: Sequence[int], start: int | None, r_final: int | None,
                         target: float = IMBALANCE_TARGET) -> int | None:
    """Rounds from `start` to the round from which the survivors' max reported imbalance stays
    ≤ target up to r_final (rounds no survivor reported are skipped); None if it never does."""
    if start is None or r_final is None:
        return None
    first = None
    for r in sorted(by_round):
        if r < start or r > r_final:
            continue
        seen = [float(v["imbalance"]) for a, v in by_round[r].items() if a in survivors]
        if not seen:
            continue
        ok = max(seen) <= target
        if ok and first is None:
            first = r
        elif not ok:
            first = None
    return None if first is None else first - start


def _agent_events(out: Path, a: int) -> list[dict]:
    p = Path(out) / "agents" / str(a) / "events.jsonl"
    return read_events(p) if p.exists() else []


def crash_events(out: Path, a: int) -> int:
    """The "crash" events (a traceback each) in agent a's log under the run directory `out`."""
    return sum(1 for e in _agent_events(out, a) if e.get("kind") == "crash")


def count_crashes(out: Path, exit_codes: dict[int, int | None], killed: Iterable[int]) -> tuple[int, dict[int, int]]:
    """(crashes, "crash" events per agent): every "crash" event (a traceback) in an agent's log,
    plus each agent that logged none but exited with a code nobody asked for (not 0, not the
    SIGKILL of an agent in `killed`)."""
    killed = set(killed)
    events = {a: crash_events(out, a) for a in exit_codes}
    unexplained = sum(1 for a, c in exit_codes.items() if c not in (0, None)
                      and not (a in killed and c == -signal.SIGKILL) and not events[a])
    return sum(events.values()) + unexplained, events


def departure_latency(out: Path, survivors: Sequence[int], victims: set[int], fired_wall: float) -> float | None:
    """Seconds from `fired_wall` (time.time()) to the first survivor logging "peer left" or
    "departure notice" for one of `victims`, or None if none did."""
    firsts = []
    for a in survivors:
        for e in _agent_events(out, a):
            if e.get("kind") == "log" and e.get("text") in ("peer left", "departure notice") \
                    and e.get("peer") in victims and e["t"] >= fired_wall - 0.5:
                firsts.append(e["t"])
                break
    return max(0.0, min(firsts) - fired_wall) if firsts else None
