"""Ring membership after failures, returns and joins (Appendix F, read forwards): pure rules.

Appendix F removes a failed agent's bar and lets the survivors re-balance to m̄ = M/N_A without
re-mapping τ. The same argument runs the other way: a bar inserted into the ring between two
neighbours splits one sector, and the partition dynamics (eq. 5) re-balance the N_A + 1 sectors
to M/(N_A + 1) — again without touching τ or η̂. The machine (poricov.agent.machine.ring and its
join phase) uses these rules:

  * view precedence — two rings that meet (a healed partition, a paused agent that ran on alone)
    merge into the one with precedence: more members first, then the lower smallest id. The
    epoch is NOT the first key: it counts re-links, and a lone agent that saw its peers vanish
    one by one has re-linked more often than the swarm it lost (measured: a SIGSTOPped agent
    gets three PeerLeft on SIGCONT).
  * entry phase — a joiner's bar goes half-way (in angle, counter-clockwise) across the sector
    that holds its position, so it takes over the part of that sector it stands in;
  * insertion by phase — the ring stays in counter-clockwise order of ψ;
  * entry position — a fresh process (restart, new id) has no position of its own: a seeded
    point of Ξ with the clearance of poricov.agent.swarm.initial_state, away from every member. So does
    a joiner whose own p̂ is not clear of the members (keeps_position): the two sides of a healed
    partition each covered all of Ξ, and equal halves run the same dynamics to nearly the same
    points — an agent 0.016 from a member (< 2 r_a) made safe_step raise (measured, 3 namespace
    hosts: the joiner crashed and stayed out of the ring).
"""
from __future__ import annotations

import numpy as np

TWO_PI = 2 * np.pi


def view_key(ids) -> tuple[int, int]:
    """Precedence of a ring view (larger wins): (members, −smallest id)."""
    ids = tuple(ids)
    return (len(ids), -min(ids)) if ids else (0, 0)


def ccw_gap(a: float, b: float) -> float:
    """Counter-clockwise angle from a to b, in (0, 2π]."""
    g = float(np.mod(b - a, TWO_PI))
    return g if g > 0 else TWO_PI


def entry_phase(sector_of, base_psi: np.ndarray, p: np.ndarray) -> float:
    """ψ of a joiner at position p (2,) in a ring with phases base_psi (ring order):
    the counter-clockwise midpoint of the sector that holds p (sector_of(points, psi) → index,
    −1 outside Ξ; then the widest sector)."""
    psi = np.asarray(base_psi, dtype=float)
    n = len(psi)
    if n == 1:
        return float(np.mod(psi[0] + np.pi, TWO_PI))
    k = int(sector_of(np.asarray(p, dtype=float)[None], psi)[0])
    if not 0 <= k < n:
        k = int(np.argmax([ccw_gap(psi[i], psi[(i + 1) % n]) for i in range(n)]))
    return float(np.mod(psi[k] + 0.5 * ccw_gap(psi[k], psi[(k + 1) % n]), TWO_PI))


def insert_by_phase(ring: tuple[int, ...], psi: dict[int, float], new: int) -> tuple[int, ...]:
    """`ring` (counter-clockwise) with `new` placed after the member whose ccw arc to its
    successor holds psi[new] (psi: id → phase, for every member and `new`)."""
    if new in ring:
        return ring
    if not ring:
        return (new,)
    x = psi[new]
    n = len(ring)
    for i, a in enumerate(ring):
        b = ring[(i + 1) % n]
        if n == 1 or ccw_gap(psi[a], x) < ccw_gap(psi[a], psi[b]):
            return ring[: i + 1] + (new,) + ring[i + 1:]
    return ring + (new,)  # x equals a member's phase: after the last one (never for a midpoint)


ENTRY_GAP = 8
"""A joiner keeps its own p̂ only ≥ ENTRY_GAP · r_a from every member (entry_position's gap)."""


def keeps_position(p: np.ndarray, others: np.ndarray, r_a: float) -> bool:
    """May a joiner at p (2,) keep its position among the members at others (k, 2)?"""
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    return not len(others) or float(np.min(np.hypot(*(others - np.asarray(p, dtype=float)).T))) >= ENTRY_GAP * r_a


def entry_position(domain, others: np.ndarray, seed: int, agent_id: int, r_a: float,
                   tries: int = 10_000) -> np.ndarray:
    """A seeded start in Ξ for a process that has no position: |p̂| ≤ 0.9, clearance ≥ 0.08 from
    every hole (as poricov.agent.swarm.initial_state), ≥ 8 r_a from every member (others (k, 2); ENTRY_GAP)."""
    rng = np.random.default_rng([int(seed), int(agent_id), 7919])
    others = np.asarray(others, dtype=float).reshape(-1, 2)
    best, best_d = None, -1.0
    for _ in range(tries):
        q = rng.uniform(-1, 1, 2)
        if np.hypot(*q) > 0.9 or domain.hole_clearance(q[None])[0] < 0.08:
            continue
        d = float(np.min(np.hypot(*(others - q).T))) if len(others) else np.inf
        if d >= ENTRY_GAP * r_a:
            return q
        if d > best_d:
            best, best_d = q, d
    if best is None:
        raise ValueError("no admissible entry position in Ξ")
    return best
