"""The nemesis' invariants, checked over a run's recorded history — every agent's row log and
events, the supervisor's events — each reported with the first swarm round that broke it.

    no_unscheduled_death  no agent process ends but by the schedule: a SIGKILL of a kill fault, the
                          exit 1 of a crash fault, exit 0 at the nemesis' stop
    rings_merge           no two live, connected agents stay in different rings longer than two
                          link leases (6 s at 3 s) after the last fault that separated them healed (a
                          partition between them, a pause of either, the start of either process,
                          the adversary's forged ring views)
    quiet_convergence     within 100 rounds of each quiet period's start (once every process the
                          burst started is up) the live agents form one ring, imbalance ≤ 1.005,
                          |u| ≤ 1e-3 (the scenario's convergence thresholds)
    bars_ordered          in every ring's round, the members' bars are in ring order (ψ cyclically
                          increasing around the ring): bars never cross
    positions_safe        no agent leaves S (Ξ: the unit disk minus the holes) or comes closer than
                          2 r_a to another agent of its ring
    accepted_values       lockstep: every member's m_i^t is the workload of its ring's ψ^t as the
                          members themselves published it (a forged, stale or premature value
                          accepted by anyone would show); async: every value used was within
                          the round window (max_age ≤ round_window)
    memory_flat           every agent's private memory (RssAnon) stays within 10 % of its value at
                          the end of the first quiet period it lived through; for an agent that
                          heard garbage, until its first garbage burst, and from then on within 10 %
                          of its value 5 s into the quiet period after that burst (Zenoh's
                          shared-memory reader is set up, once, by the first payload that comes
                          through shared memory: docs/faults.md) (RSS also counts the memory-mapped
                          distance table, paged in as agents move: reported, not held to the bound)
    rows_durable          every round row the supervisor heard live from an agent is in that agent's
                          row log — a killed process loses nothing it had written

A ring view is what an agent's own log says (the ring of its "ring re-linked", "peer took its place
in the ring", "took its place in the ring" events; none while it asks to join); the first ring of
the processes started with the swarm is all of them. History holds everything the checks read, so
tests build one by hand (load_history reads a run directory).
"""
from __future__ import annotations

import json
import math
import signal
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import msgpack
import numpy as np

LEASE_S = 3.0  # when the run's Zenoh configs do not say
QUIET_ROUNDS = 100
MEMORY_SLACK = 0.10
GARBAGE_SETTLE_S = 5.0  # into the quiet period after an agent's first garbage burst: its memory baseline
STEP_S = 0.25  # the time grid of the checks that compare agents at one moment
ROW_FIELDS = ("t", "round", "psi", "m", "u", "x", "y", "agents", "imbalance", "max_age")
VIEW_TEXTS = ("ring re-linked", "peer took its place in the ring", "took its place in the ring")
NO_RING_TEXTS = ("asking to join the swarm", "leaving our ring to join another")


@dataclass
class Incarnation:
    agent: int
    pid: int | None
    spawned: float  # wall clock (time.time())
    alive: float | None = None  # its liveliness token declared
    exited: float | None = None
    exit_code: int | None = None
    reason: str | None = None  # the error of its "crash" event


@dataclass
class Span:
    """A fault as it happened: kind (nemesis kinds), victims or groups, start and end (wall)."""

    kind: str
    start: float
    end: float | None = None
    agents: tuple[int, ...] = ()
    groups: tuple[tuple[int, ...], ...] = ()


@dataclass
class History:
    rows: dict[int, dict[str, np.ndarray]]  # agent → column → values, sorted by t (ROW_FIELDS)
    views: dict[int, list[tuple[float, tuple[int, ...] | None]]]  # agent → (t, ring) changes
    incarnations: list[Incarnation]
    faults: list[Span]
    quiet: list[tuple[float, float]]  # wall clock
    stop: float
    lockstep: bool = True
    rss: list[tuple[float, int, int | None, dict]] = field(default_factory=list)  # (t, agent, pid, {rss_kb, anon_kb})
    live_rows: list[tuple[float, int, int, float]] = field(default_factory=list)  # (t, agent, round, ψ) heard live
    r_a: float = 0.02
    holes: tuple[np.ndarray, np.ndarray] = (np.zeros((0, 2)), np.zeros(0))
    imbalance: float = 1.005
    u_max: float = 1e-3
    round_window: int = 100
    workload: Callable[[np.ndarray], np.ndarray] | None = None  # ψ in ring order → m (lockstep check)
    max_checked_rounds: int = 50_000
    lease_s: float = LEASE_S  # the agents' link lease (their Zenoh configs'; the loopback one scales with N)


def _result(held: bool, first_round: int | None, detail: str) -> dict:
    return {"held": bool(held), "first_broken_round": None if held else first_round, "detail": detail}


class _Timeline:
    """The swarm's round at a wall time (the highest round any agent had recorded by then)."""

    def __init__(self, rows):
        t = np.concatenate([c["t"] for c in rows.values()]) if rows else np.zeros(0)
        r = np.concatenate([c["round"] for c in rows.values()]) if rows else np.zeros(0)
        order = np.argsort(t, kind="stable")
        self.t, self.r = t[order], np.maximum.accumulate(r[order]) if len(r) else r

    def round_at(self, when: float) -> int | None:
        i = int(np.searchsorted(self.t, when, side="right")) - 1
        return None if i < 0 else int(self.r[i])

    def time_of_round(self, r: int) -> float | None:
        i = int(np.searchsorted(self.r, r, side="left"))
        return None if i >= len(self.r) else float(self.t[i])


def _view_at(views, when: float):
    best = None
    for t, v in views:
        if t > when:
            break
        best = v
    return best


def _incarnation_at(h: History, a: int, when: float) -> Incarnation | None:
    for inc in h.incarnations:
        if inc.agent == a and inc.spawned <= when and (inc.exited is None or when < inc.exited):
            return inc
    return None


def _paused(h: History, a: int, when: float) -> bool:
    return any(f.kind == "pause" and a in f.agents and f.start <= when < (f.end or math.inf) for f in h.faults)


def _separated(h: History, a: int, b: int, when: float) -> bool:
    for f in h.faults:
        if f.kind == "partition" and f.start <= when < (f.end or math.inf):
            ga = next((g for g in f.groups if a in g), None)
            if ga is None or b not in ga:
                return True
    return False


def _last_heal(h: History, a: int, b: int, when: float) -> float:
    """When the last fault that separated a and b ended (their partition, a pause of either, the
    start of either's process), up to `when`."""
    heals = [-math.inf]
    for f in h.faults:
        end = f.end if f.end is not None else f.start
        if end > when:
            continue
        if f.kind == "partition" and any((a in g) != (b in g) for g in f.groups):
            heals.append(end)
        elif f.kind == "pause" and (a in f.agents or b in f.agents):
            heals.append(end)
        elif f.kind == "garbage":  # the adversary's forged ring views start the protocol's recovery
            heals.append(end)
    for x in (a, b):
        inc = _incarnation_at(h, x, when)
        if inc is not None:
            heals.append(inc.alive if inc.alive is not None else inc.spawned)
    return max(heals)


def _live(h: History, when: float) -> list[int]:
    """Agents whose process is up (its token declared) and not paused at `when`."""
    out = []
    for inc in h.incarnations:
        if inc.spawned <= when and (inc.exited is None or when < inc.exited) and inc.alive is not None \
                and inc.alive <= when and not _paused(h, inc.agent, when):
            out.append(inc.agent)
    return sorted(set(out))


# -- the invariants -----------------------------------------------------------------------------
def no_unscheduled_death(h: History, tl: _Timeline) -> dict:
    bad = []
    for inc in h.incarnations:
        if inc.exited is None:
            if inc.exit_code is None and inc.spawned < h.stop:
                bad.append((h.stop, f"agent {inc.agent} (pid {inc.pid}) was never reaped"))
            continue
        scheduled = [f for f in h.faults if inc.agent in f.agents and inc.spawned <= f.start <= inc.exited + 0.5]
        if inc.exit_code == -signal.SIGKILL and any(f.kind == "kill" for f in scheduled):
            continue
        if inc.exit_code == 1 and any(f.kind == "crash" for f in scheduled):
            continue
        if inc.exit_code == 0 and inc.exited >= h.stop - 0.5:
            continue
        why = inc.reason or ("exited by itself before the end" if inc.exit_code == 0 else f"exit code {inc.exit_code}")
        bad.append((inc.exited, f"agent {inc.agent} (pid {inc.pid}) exit code {inc.exit_code}: {why}"))
    if not bad:
        return _result(True, None, f"{len(h.incarnations)} processes, every end scheduled")
    t, text = min(bad)
    return _result(False, tl.round_at(t), f"{len(bad)} unscheduled: {text}")


def rings_merge(h: History, tl: _Timeline, t0: float) -> dict:
    differ_since: dict[tuple[int, int], float] = {}
    checked = 0
    for when in np.arange(t0, h.stop, STEP_S):
        live = _live(h, when)
        views = {a: _view_at(h.views.get(a, []), when) for a in live}
        for i, a in enumerate(live):
            for b in live[i + 1:]:
                key = (a, b)
                if _separated(h, a, b, when) or (views[a] is not None and views[a] == views[b]):
                    differ_since.pop(key, None)
                    continue
                since = differ_since.setdefault(key, when)
                checked += 1
                if when - max(since, _last_heal(h, a, b, when)) > 2 * h.lease_s:
                    return _result(False, tl.round_at(when),
                                   f"agents {a} and {b} in different rings {when - since:.1f} s at t+{when - t0:.1f} s: "
                                   f"{views[a]} vs {views[b]}")
    return _result(True, None, f"no two live connected agents apart > {2 * h.lease_s:.0f} s after a heal "
                               f"({checked} pair-moments apart within the grace)")


def _latest_rows(h: History, when: float) -> dict[int, int]:
    """agent → index of its last row at or before `when`."""
    out = {}
    for a, c in h.rows.items():
        i = int(np.searchsorted(c["t"], when, side="right")) - 1
        if i >= 0:
            out[a] = i
    return out


def quiet_convergence(h: History, tl: _Timeline) -> dict:
    worst = []
    for k, (qs, qe) in enumerate(h.quiet):
        # the burst is over when its faults are undone (as they were, a poll later than planned)
        # and every process it started is up
        start = max([qs] + [f.end for f in h.faults if f.end is not None and f.start < qs < f.end + 1.0]
                    + [inc.alive or inc.spawned for inc in h.incarnations if inc.spawned <= qs
                       and (inc.exited is None or inc.exited > qs) and (inc.alive or inc.spawned) <= qe])
        r0 = tl.round_at(start)
        if r0 is None:
            continue
        t_end = tl.time_of_round(r0 + QUIET_ROUNDS)
        deadline = qe if t_end is None else min(t_end, qe)
        live = [a for a in _live(h, start) if all(a in _live(h, x) for x in (deadline, (start + deadline) / 2))]
        if len(live) < 1:
            continue
        ok_at, last = None, None
        times = np.unique(np.concatenate([h.rows[a]["t"][(h.rows[a]["t"] >= start) & (h.rows[a]["t"] <= deadline)]
                                          for a in live if a in h.rows] or [np.zeros(0)]))
        for when in times:
            idx = _latest_rows(h, when)
            if any(a not in idx or h.rows[a]["t"][idx[a]] < start for a in live):
                continue
            views = {_view_at(h.views.get(a, []), when) for a in live}
            ok = (len(views) == 1 and next(iter(views)) is not None and sorted(next(iter(views))) == live
                  and all(int(h.rows[a]["agents"][idx[a]]) == len(live)
                          and h.rows[a]["imbalance"][idx[a]] <= h.imbalance
                          and h.rows[a]["u"][idx[a]] <= h.u_max for a in live))
            if ok:
                ok_at = when
                break
            last = (views, {a: (int(h.rows[a]["agents"][idx[a]]), float(h.rows[a]["imbalance"][idx[a]]),
                                float(h.rows[a]["u"][idx[a]])) for a in live})
        if ok_at is None:
            worst.append((k, r0, f"quiet period {k} (from round {r0}): live {live} not one balanced ring by round "
                                 f"{r0 + QUIET_ROUNDS} (last seen: {last})"))
    if not worst:
        return _result(True, None, f"{len(h.quiet)} quiet periods, each converged within {QUIET_ROUNDS} rounds")
    k, r0, text = worst[0]
    return _result(False, r0, f"{len(worst)} of {len(h.quiet)}: {text}")


def _ring_rounds(h: History):
    """Lockstep: (round, view, {agent: row index}) of every ring round all of whose members recorded
    it in that view — in round order."""
    by_round: dict[int, dict[tuple, dict[int, int]]] = {}
    for a, c in h.rows.items():
        views = h.views.get(a, [])
        vt = [t for t, _ in views]
        for i in range(len(c["t"])):
            j = int(np.searchsorted(vt, c["t"][i], side="right")) - 1
            v = views[j][1] if j >= 0 else None
            if v is not None and a in v:
                by_round.setdefault(int(c["round"][i]), {}).setdefault(v, {})[a] = i
    for r in sorted(by_round):
        for v, members in by_round[r].items():
            if len(members) == len(v):
                yield r, v, members


def _cyclic_increasing(psi: np.ndarray) -> bool:
    if len(psi) < 2:
        return True
    d = np.mod(np.diff(np.r_[psi, psi[0]]), 2 * np.pi)
    return bool(np.all(d > 0) and abs(d.sum() - 2 * np.pi) < 1e-6)


def _async_groups(h: History, t0: float):
    """Async: (time, view, {agent: row index}) of each ring on the time grid (latest rows)."""
    for when in np.arange(t0, h.stop, STEP_S):
        idx = _latest_rows(h, when)
        seen = {}
        for a in _live(h, when):
            v = _view_at(h.views.get(a, []), when)
            if v is not None and a in idx:
                seen.setdefault(v, {})[a] = idx[a]
        for v, members in seen.items():
            if len(members) == len(v):
                yield when, v, members


def bars_and_positions(h: History, tl: _Timeline, t0: float) -> tuple[dict, dict]:
    centres, radii = h.holes
    bars_bad = pos_bad = None
    groups = 0
    source = _ring_rounds(h) if h.lockstep else _async_groups(h, t0)
    for key, v, members in source:
        groups += 1
        psi = np.array([h.rows[a]["psi"][members[a]] for a in v])
        if bars_bad is None and not _cyclic_increasing(psi):
            bars_bad = (key, f"ring {list(v)} at {'round' if h.lockstep else 't'} {key}: ψ {np.round(psi, 4).tolist()}")
        p = np.array([[h.rows[a]["x"][members[a]], h.rows[a]["y"][members[a]]] for a in v])
        if pos_bad is None and len(p) > 1:
            d = np.linalg.norm(p[:, None] - p[None], axis=2)[np.triu_indices(len(p), 1)]
            if d.min() < 2 * h.r_a:
                pos_bad = (key, f"ring {list(v)}: two agents {d.min():.4f} apart (< 2 r_a = {2 * h.r_a})")
        if bars_bad is not None and pos_bad is not None:
            break
    off = None
    for a, c in h.rows.items():
        P = np.c_[c["x"], c["y"]]
        bad = np.linalg.norm(P, axis=1) > 1 + 1e-9
        if len(radii):
            bad |= (np.linalg.norm(P[:, None] - centres[None], axis=2) < radii[None] - 1e-9).any(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            if off is None or c["t"][i] < off[0]:
                off = (c["t"][i], a, P[i], int(c["round"][i]))
    key_round = (lambda k: k) if h.lockstep else tl.round_at
    if pos_bad is not None:
        pos_bad = (key_round(pos_bad[0]), pos_bad[1])
    if off is not None and (pos_bad is None or off[3] < pos_bad[0]):
        pos_bad = (off[3], f"agent {off[1]} left S at {np.round(off[2], 4).tolist()}")
    bars = _result(bars_bad is None, None if bars_bad is None else key_round(bars_bad[0]),
                   bars_bad[1] if bars_bad else f"{groups} ring rounds, bars in ring order")
    pos = _result(pos_bad is None, None if pos_bad is None else pos_bad[0],
                  pos_bad[1] if pos_bad else f"{groups} ring rounds: inside S, ≥ 2 r_a apart")
    return bars, pos


def accepted_values(h: History, tl: _Timeline) -> dict:
    if not h.lockstep:
        worst = max(((float(np.nanmax(c["max_age"])) if len(c["max_age"]) else 0.0, a) for a, c in h.rows.items()),
                    default=(0.0, None))
        if worst[0] > h.round_window:
            a = worst[1]
            i = int(np.nanargmax(h.rows[a]["max_age"]))
            return _result(False, int(h.rows[a]["round"][i]), f"agent {a} used a value {worst[0]:.0f} rounds old "
                                                               f"(window {h.round_window})")
        return _result(True, None, f"every value used within the round window (oldest {worst[0]:.0f} rounds)")
    if h.workload is None:
        return _result(True, None, "not checked: no World to recompute the workloads with")
    rings = list(_ring_rounds(h))
    stride = max(1, -(-len(rings) // h.max_checked_rounds))
    checked = 0
    for r, v, members in rings[::stride]:
        psi = np.array([h.rows[a]["psi"][members[a]] for a in v])
        if not _cyclic_increasing(psi):
            continue  # bars_ordered reports it
        m = np.asarray(h.workload(psi))
        got = np.array([h.rows[a]["m"][members[a]] for a in v])
        imb = np.array([h.rows[a]["imbalance"][members[a]] for a in v])
        checked += 1
        if np.max(np.abs(m - got)) > 1e-9 or np.max(np.abs(imb - m.max() / m.min())) > 1e-9:
            k = int(np.argmax(np.abs(m - got)))
            return _result(False, r, f"ring {list(v)} round {r}: agent {v[k]} computed m = {got[k]!r}, the members' "
                                     f"own ψ give {m[k]!r}")
    return _result(True, None, f"{checked} ring rounds recomputed (every {stride}): m and imbalance from the "
                               "members' own ψ, to 1e-9")


def _memory_windows(h: History, first: float) -> list[tuple[float, float]]:
    """The (baseline time, until) windows memory_flat judges for a process whose first sample is
    at `first`: from the end of the first quiet period it saw whole — until its first garbage
    burst, if it lived through one, and then again from GARBAGE_SETTLE_S into the quiet period
    after that burst (the one-time native pools the first big payloads set up are there by
    then: docs/faults.md, the nemesis' memory baseline)."""
    q_end = next((qe for qs, qe in h.quiet if qs >= first - 1e-9), None)
    if q_end is None:
        return []
    g = next((f for f in sorted(h.faults, key=lambda f: f.start)
              if f.kind == "garbage" and (f.end if f.end is not None else f.start) >= first), None)
    if g is None:
        return [(q_end, math.inf)]
    g_end = g.end if g.end is not None else g.start
    out = [(q_end, g.start)] if g.start > q_end else []
    after = next(((qs, qe) for qs, qe in h.quiet if qs >= g_end - 1e-9), None)
    if after is not None:
        out.append((max(q_end, min(after[0] + GARBAGE_SETTLE_S, (after[0] + after[1]) / 2)), math.inf))
    return out


def memory_flat(h: History, tl: _Timeline) -> dict:
    per: dict[tuple[int, int | None], list[tuple[float, dict]]] = {}
    for t, a, pid, m in h.rss:
        per.setdefault((a, pid), []).append((t, m))
    worst, summary = None, []
    for (a, pid), samples in sorted(per.items(), key=lambda kv: (kv[0][0], kv[1][0][0])):
        parts = []
        for k, (since, until) in enumerate(_memory_windows(h, samples[0][0])):
            window = [(t, m) for t, m in samples if since <= t < until]
            if not window:
                continue
            base = window[0][1]
            key = "anon_kb" if "anon_kb" in base else "rss_kb"
            later = [(t, m.get(key, 0)) for t, m in window]
            peak = max(v for _, v in later)
            rss_peak = max(m.get("rss_kb", 0) for _, m in window)
            after = "after its first garbage burst " if until == math.inf and (k or since > samples[0][0]) \
                and any(f.kind == "garbage" and f.start < since for f in h.faults) else ""
            parts.append(f"{after}{base[key] / 1024:.1f}→{peak / 1024:.1f} MB (RSS ≤ {rss_peak / 1024:.0f} MB)")
            if peak > (1 + MEMORY_SLACK) * base[key]:
                over = next(t for t, v in later if v > (1 + MEMORY_SLACK) * base[key])
                if worst is None or over < worst[0]:
                    worst = (over, f"agent {a} (pid {pid}): {key} {base[key] / 1024:.1f} MB at its baseline, "
                                   f"{peak / 1024:.1f} MB later (> +{MEMORY_SLACK:.0%})")
        if parts:
            summary.append(f"{a}: " + ", ".join(parts))
    if worst is None:
        return _result(True, None, "private memory: " + ("; ".join(summary) or "no samples"))
    return _result(False, tl.round_at(worst[0]), worst[1] + "; all: " + "; ".join(summary))


def rows_durable(h: History, tl: _Timeline) -> dict:
    have = {a: set(zip(c["round"].tolist(), c["psi"].tolist())) for a, c in h.rows.items()}
    missing = [(t, a, r) for t, a, r, psi in h.live_rows if (r, psi) not in have.get(a, ())]
    if not missing:
        return _result(True, None, f"all {len(h.live_rows)} rows heard live are in the row logs")
    t, a, r = min(missing)
    return _result(False, r, f"{len(missing)} rows heard live missing from the logs (first: agent {a} round {r})")


def check(h: History, t0: float | None = None) -> dict[str, dict]:
    """Every invariant of the module docstring over History `h`; t0: the wall time the checks on
    the time grid start at (default: the first quiet period's start)."""
    tl = _Timeline(h.rows)
    t0 = h.quiet[0][0] if t0 is None and h.quiet else (t0 or 0.0)
    bars, pos = bars_and_positions(h, tl, t0)
    return {"no_unscheduled_death": no_unscheduled_death(h, tl), "rings_merge": rings_merge(h, tl, t0),
            "quiet_convergence": quiet_convergence(h, tl), "bars_ordered": bars, "positions_safe": pos,
            "accepted_values": accepted_values(h, tl), "memory_flat": memory_flat(h, tl),
            "rows_durable": rows_durable(h, tl)}


# -- reading a run directory ---------------------------------------------------------------------
def read_row_columns(path: Path) -> dict[str, np.ndarray]:
    """An agent's rows.msgpack (poricov.runtime.node.telemetry.RowLog) as columns, cover rows only, by time."""
    cols = {k: [] for k in ROW_FIELDS}
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        data = b""
    unpacker = msgpack.Unpacker(raw=False, strict_map_key=True)
    unpacker.feed(data)
    try:
        for rec in unpacker:
            if not (isinstance(rec, list) and len(rec) == 4 and isinstance(rec[3], dict) and "psi" in rec[3]):
                continue
            v = rec[3]
            cols["t"].append(float(rec[0]))
            cols["round"].append(int(rec[2]))
            for k in ROW_FIELDS[2:]:
                cols[k].append(float(v.get(k, 0.0 if k != "max_age" else np.nan)))
    except (ValueError, TypeError, msgpack.UnpackException):
        pass  # a record cut by a kill: what came before stands
    out = {k: np.array(v, dtype=np.int64 if k == "round" else float) for k, v in cols.items()}
    order = np.argsort(out["t"], kind="stable")
    return {k: v[order] for k, v in out.items()}


def _read(path: Path) -> list[dict]:
    from poricov.runtime.node.recorder import read_events

    return read_events(path) if path.exists() else []


def load_history(run_dir: str | Path) -> History:
    """A History from a nemesis run directory (poricov.runtime.chaos.nemesis.run_nemesis)."""
    run = Path(run_dir)
    schedule = _schedule(run)
    meta = json.loads((run / "nemesis-run.json").read_text())
    cover = meta["cover_wall"] or 0.0
    sup = _read(run / "events.jsonl")
    stop = next((e["t"] for e in sup if e.get("kind") == "nemesis_stop"), meta["stop_wall"])
    incs = []
    for e in sup:
        if e.get("kind") == "spawned":
            incs.append(Incarnation(int(e["agent"]), int(e["pid"]), float(e["t"])))
        elif e.get("kind") == "exited":
            inc = next((i for i in incs if i.pid == e.get("pid")), None)
            if inc is not None:
                inc.exited, inc.exit_code = float(e["t"]), e.get("exit_code")
    views: dict[int, list] = {}
    for a in sorted({i.agent for i in incs}):
        cur = None
        for e in _read(run / "agents" / str(a) / "events.jsonl"):
            kind = e.get("kind")
            if kind == "starting":
                cur = next((i for i in incs if i.pid == e.get("pid")), None)
                views.setdefault(a, []).append((float(e["t"]), None))
            elif cur is None:
                continue
            elif kind == "alive":
                cur.alive = float(e["t"])
            elif kind == "crash":
                cur.reason = str(e.get("error"))
            elif kind == "log" and e.get("text") in VIEW_TEXTS and e.get("ring"):
                views[a].append((float(e["t"]), tuple(int(x) for x in e["ring"])))
            elif kind == "log" and e.get("text") in NO_RING_TEXTS:
                views[a].append((float(e["t"]), None))
            elif kind == "log" and e.get("text") == "covering":  # after planning: the ring of the whole swarm
                views[a].append((float(e["t"]), tuple(range(1, schedule["agents"] + 1))))
    from poricov.runtime.swarm.report import death_reason

    for inc in incs:
        if inc.reason is None and inc.exit_code not in (None, 0, -signal.SIGKILL):
            inc.reason = death_reason(run, inc.agent, inc.pid, inc.exit_code)
    faults = []
    for f, fired in zip(schedule["faults"], meta["fired"]):
        if fired.get("fired_wall") is None:
            continue
        faults.append(Span(f["kind"], float(fired["fired_wall"]), fired.get("undone_wall"), tuple(f["agents"]),
                           tuple(tuple(g) for g in f["groups"])))
    rows = {a: read_row_columns(run / "agents" / str(a) / "rows.msgpack") for a in sorted({i.agent for i in incs})}
    rss = [(float(e["t"]), int(e["agent"]), e.get("pid"), {k: e[k] for k in ("rss_kb", "anon_kb", "file_kb") if k in e})
           for e in sup if e.get("kind") == "rss"]
    live = [(float(e["t"]), int(e["agent"]), int(e["round"]), float(e["value"]["psi"])) for e in sup
            if e.get("kind") == "metric" and e.get("name") == "agent" and "psi" in (e.get("value") or {})]
    scenario = json.loads((run / "scenario.json").read_text())
    h = History(rows=rows, views=views, incarnations=incs, faults=faults,
                quiet=[(cover + a, cover + b) for a, b in schedule["quiet"]], stop=float(stop),
                lockstep=bool(schedule["lockstep"]), rss=rss, live_rows=live, r_a=float(scenario["metric"]["r_a"]),
                imbalance=float(scenario["convergence"]["imbalance"]), u_max=float(scenario["convergence"]["u"]))
    h.lease_s = _lease_s(run)
    _attach_world(h, run)
    return h


def _lease_s(run: Path) -> float:
    """The longest link lease in the agents' Zenoh configs (LEASE_S when there are none)."""
    leases = []
    for path in sorted((run / "zenoh").glob("agent-*.json")):
        try:
            leases.append(float(json.loads(path.read_text())["transport"]["link"]["tx"]["lease"]) / 1000.0)
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return max(leases, default=LEASE_S)


def _attach_world(h: History, run: Path) -> None:
    """The holes and the workload function from the run's prepared World (when there is one)."""
    prepared = run / "prepared"
    if not (prepared / "map.npz").exists():
        return
    from poricov.runtime.setup.prepare import load_prepared
    from poricov.runtime.setup.scenario_file import load_scenario

    scenario = load_scenario(str(run / "scenario.json"))
    cmap, world = load_prepared(scenario, prepared / "map.npz", prepared / "world.npz")
    h.holes = (np.asarray(world.domain.centers).reshape(-1, 2), np.asarray(world.domain.radii))
    h.workload = world.workload.sector_workloads


def _schedule(run: Path) -> dict:
    """<run>/schedule.json as written by poricov.runtime.chaos.nemesis (Schedule.to_json)."""
    return json.loads((run / "schedule.json").read_text())


def check_run(run_dir: str | Path) -> dict:
    """The nemesis' JSON for a run directory: seed, agents, duration_s, schedule, invariants,
    crashes, exit_codes (and the rounds the swarm ran)."""
    run = Path(run_dir)
    schedule = _schedule(run)
    h = load_history(run)
    invariants = check(h)
    crashes = sum(1 for inc in h.incarnations if inc.exit_code == 1)  # an exception (injected ones too)
    rounds = max((int(c["round"].max()) for c in h.rows.values() if len(c["round"])), default=0)
    return {"seed": schedule["seed"], "agents": schedule["agents"], "duration_s": schedule["duration_s"],
            "lockstep": schedule["lockstep"], "schedule": schedule["faults"], "invariants": invariants,
            "crashes": crashes, "exit_codes": [dict(agent=i.agent, pid=i.pid, exit_code=i.exit_code)
                                               for i in h.incarnations], "rounds": rounds}
