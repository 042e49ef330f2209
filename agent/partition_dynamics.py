"""Partition dynamics (eq. 5) in discrete time, its step-size stability bound, and the ring
re-linking that follows agent failures (Appendix F).

ψ_i ← ψ_i + Δt k_ψ (m_i − m_{i−1}),  m_{−1} = m_{N−1} (0-based ring indices), phases returned
mod 2π with the agents' ring order kept. Linearised about a balanced partition ψ*
(∂m_i/∂ψ_{i+1} = ω̂(ψ_{i+1}), ∂m_i/∂ψ_i = −ω̂(ψ_i)), δψ ← (I − Δt k_ψ L_cycle Ω) δψ with
Ω = diag ω̂(ψ_i); L_cycle Ω is similar to Ω^½ L_cycle Ω^½, whose eigenvalues lie in
[0, ω_max λ_max(L_cycle)], so the step is stable while Δt k_ψ ω_max λ_max(L_cycle) < 2.

The slowest mode of that diffusion has λ ≈ λ_2(L_cycle) ω̄ ~ (2π/N)² ω̄ (ω̄ = M/2π), so eq. 5
needs O(N²) rounds. `momentum_step` adds heavy-ball momentum, each agent from its own past only:

  ψ_i^{t+1} = ψ_i^t + Δt k_ψ (m_i − m_{i−1}) + β (ψ_i^t − ψ_i^{t−1})            (eq. 5 + momentum)

Its fixed points are eq. 5's (ψ^t = ψ^{t−1} makes it eq. 5). Linearised, per eigenvalue λ of
L_cycle Ω and μ = Δt k_ψ λ, the iteration (δψ^{t+1}, δψ^t) ← [[(1+β)I − Δt k_ψ L_cycle Ω, −βI],
[I, 0]] (δψ^t, δψ^{t−1}) has the roots of z² − (1 + β − μ) z + β = 0, both inside the unit
circle iff |β| < 1 and 0 < μ < 2(1 + β) (Jury). So the step is stable iff |β| < 1 and
Δt k_ψ λ_max(L_cycle Ω) < 2(1 + β); sufficient: Δt k_ψ ω_max λ_max(L_cycle) < 2(1 + β) — for
0 ≤ β < 1 wider than eq. 5's bound. (λ = 0, the rotation of the balanced family, gives z = 1 and
z = β: the equilibria form a curve, as for eq. 5.) With β = (1 − √μ_min)² (`momentum_beta`,
μ_min = Δt k_ψ λ_min) the roots of every mode in [μ_min, (1 + √β)²] have modulus ≤ √β =
1 − √μ_min: O(N) rounds. λ_min comes from the shared map (poricov.agent.swarm.spectral_floor).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Hashable, Sequence

import numpy as np

from poricov.agent.partition import TWO_PI, unwrap_ring

PARTITION_UPDATES = ("paper", "momentum")
"""Scenario key partition.update: "paper" — eq. 5 (partition_step); "momentum" — eq. 5 with
heavy-ball momentum (momentum_step, β = momentum_beta)."""


def cycle_laplacian_eigenvalues(n: int) -> np.ndarray:
    """(n,) eigenvalues 2 − 2 cos(2πk/n) of the unweighted cycle Laplacian L_cycle (sorted)."""
    n = int(n)
    if n < 1:
        raise ValueError(f"A ring needs at least one agent, got n = {n}.")
    return np.sort(2.0 - 2.0 * np.cos(TWO_PI * np.arange(n) / n))


def cycle_lambda_max(n: int) -> float:
    """λ_max(L_cycle) = 2 − 2 cos(2π⌊n/2⌋/n) (= 4 for even n; 0 for n = 1)."""
    n = int(n)
    return float(2.0 - 2.0 * np.cos(TWO_PI * (n // 2) / n)) if n > 1 else 0.0


def step_stability_number(k_psi: float, dt: float, omega_max: float, n: int) -> float:
    """Δt k_ψ ω_max λ_max(L_cycle): the discrete eq. 5 is stable while this is < 2."""
    return float(dt) * float(k_psi) * float(omega_max) * cycle_lambda_max(n)


def stable_step_bound(k_psi: float, omega_max: float, n: int) -> float:
    """Largest Δt for which eq. 5 is stable: 2 / (k_ψ ω_max λ_max(L_cycle)); inf for n = 1."""
    den = float(k_psi) * float(omega_max) * cycle_lambda_max(n)
    return 2.0 / den if den > 0 else float("inf")


def momentum_stable(k_psi: float, dt: float, omega_max: float, n: int, beta: float) -> bool:
    """The momentum step's stability condition: |β| < 1 and Δt k_ψ ω_max λ_max(L_cycle) < 2(1 + β).
    Sufficient for every Ω with ω̂ ≤ ω_max; also necessary when ω̂ ≡ ω_max (a uniform disk)."""
    return abs(float(beta)) < 1.0 and step_stability_number(k_psi, dt, omega_max, n) < 2.0 * (1.0 + float(beta))


def linearised_lambda_min(omega: np.ndarray, anchored: int | None = None) -> float:
    """Smallest non-zero eigenvalue of L_cycle Ω, Ω = diag(omega) — eq. 5's linearisation at bars
    where ω̂ takes these values — computed on the similar Ω^½ L_cycle Ω^½. anchored: the index of
    a bar held fixed (Alg. 2's anchor): its row and column go, and the smallest eigenvalue of
    what is left (all > 0) is returned (0 for a single bar)."""
    w = np.asarray(omega, dtype=float).reshape(-1)
    n = w.size
    if n < 2:
        return 0.0
    eye = np.eye(n)
    s = np.sqrt(w)
    a = s[:, None] * (2.0 * eye - np.roll(eye, 1, axis=1) - np.roll(eye, -1, axis=1)) * s[None, :]
    if anchored is not None:
        keep = np.arange(n) != int(anchored) % n
        return float(np.linalg.eigvalsh(a[np.ix_(keep, keep)])[0])
    return float(np.linalg.eigvalsh(a)[1])


def momentum_beta(k_psi: float, dt: float, lam_min: float) -> float:
    """β = (1 − √μ_min)² of the momentum step, μ_min = Δt k_ψ λ_min, λ_min the smallest non-zero
    eigenvalue of the linearisation L_cycle Ω (linearised_lambda_min; 0 when μ_min ∉ (0, 1)).

    Then the slowest mode sits at the double root z = √β and every faster one up to
    μ = (1 + √β)² has complex roots of modulus √β: the error decays like (1 − √μ_min)^t, and as
    μ_min ~ (2π/N)² ω̄ that is O(N) rounds. A λ_min estimated low only makes the rate
    1 − √(Δt k_ψ λ_estimate) (still every mode complex); estimated high leaves the slowest mode
    with a real root, slower. β ≥ 0: the step is stable wherever eq. 5's is (momentum_stable)."""
    mu_min = float(dt) * float(k_psi) * float(lam_min)
    return float((1.0 - np.sqrt(mu_min)) ** 2) if 0.0 < mu_min < 1.0 else 0.0


def partition_step(psi: np.ndarray, m: np.ndarray, k_psi: float, dt: float,
                   anchor: int | None = None, order_guard: bool = True) -> np.ndarray:
    """One step of eq. 5. psi (N,) phases in ring order, m (N,) their sector workloads.

    anchor      : index whose phase stays fixed (Algorithm 2 pins the agent nearest an
                  anchor phase); the others follow eq. 5 unchanged.
    order_guard : limit each bar's move to half the gap on the side it moves toward, so no two
                  bars can pass each other (each agent can apply this knowing only its ring
                  neighbours). Inactive whenever every |Δψ_i| is below half its gaps — always
                  near equilibrium within the stable step — and then the step is exactly eq. 5,
                  which conserves Σ ψ̃_i. Set False for the literal update.
    Returns (N,) phases in [0, 2π), same ring order.
    """
    pt, step = _eq5_step(psi, m, k_psi, dt)
    return _advance(pt, step, anchor, order_guard)


def momentum_step(psi: np.ndarray, psi_prev: np.ndarray, m: np.ndarray, k_psi: float, dt: float,
                  beta: float, anchor: int | None = None, order_guard: bool = True) -> np.ndarray:
    """One step of eq. 5 with heavy-ball momentum (module docstring):
    ψ_i^{t+1} = ψ_i^t + Δt k_ψ (m_i − m_{i−1}) + β (ψ_i^t − ψ_i^{t−1}).

    psi_prev : (N,) ψ^{t−1} of the same ring members (pass psi itself where there is no past:
               the step is then eq. 5's, bit for bit). ψ_i^t − ψ_i^{t−1} is read mod 2π in
               [−π, π) (the order guard keeps every move under π).
    beta     : the momentum factor (momentum_beta); stable iff momentum_stable.
    anchor, order_guard : as in partition_step — the anchor holds (no momentum either), and the
               guard clips the whole move, momentum included, so bars still never cross; the
               clipped move is what the next step's momentum sees.
    """
    pt, step = _eq5_step(psi, m, k_psi, dt)
    prev = np.asarray(psi_prev, dtype=float).reshape(-1)
    if prev.shape != pt.shape:
        raise ValueError(f"momentum_step needs one previous phase per phase: {pt.size} phases, "
                         f"{prev.size} previous.")
    velocity = np.mod(np.asarray(psi, dtype=float).reshape(-1) - prev + np.pi, TWO_PI) - np.pi
    return _advance(pt, step + float(beta) * velocity, anchor, order_guard)


def _eq5_step(psi: np.ndarray, m: np.ndarray, k_psi: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(ψ̃ unwrapped, Δt k_ψ (m_i − m_{i−1})): eq. 5's move of every bar."""
    pt = unwrap_ring(psi)
    mm = np.asarray(m, dtype=float).reshape(-1)
    if mm.shape != pt.shape:
        raise ValueError(f"partition_step needs one workload per phase: {pt.size} phases, "
                         f"{mm.size} workloads.")
    return pt, (dt * k_psi) * (mm - np.roll(mm, 1))  # eq. (5): ψ̇_i = k_ψ (m_i − m_{i−1})


def _advance(pt: np.ndarray, step: np.ndarray, anchor: int | None, order_guard: bool) -> np.ndarray:
    """ψ̃ + step with the anchor held and the order guard (partition_step), mod 2π."""
    if anchor is not None:
        step[int(anchor)] = 0.0
    if order_guard and pt.size > 1:
        gap_next = np.empty_like(pt)
        gap_next[:-1] = np.diff(pt)
        gap_next[-1] = pt[0] + TWO_PI - pt[-1]
        gap_prev = np.roll(gap_next, 1)
        step = np.clip(step, -0.5 * gap_prev, 0.5 * gap_next)
        new = np.maximum.accumulate(pt + step)  # two bars that meet may not swap by rounding
        return np.mod(np.minimum(new, new[0] + TWO_PI), TWO_PI)
    return np.mod(pt + step, TWO_PI)


def imbalance(m: np.ndarray) -> float:
    """max m / min m (the paper's workload imbalance); inf if some sector is empty."""
    mm = np.asarray(m, dtype=float)
    lo = float(mm.min())
    return float(mm.max()) / lo if lo > 0 else float("inf")


@dataclass(frozen=True)
class PartitionRun:
    """Result of `balance_partition`.

    psi        : (N,) final phases.
    m          : (N,) final workloads.
    iterations : steps taken.
    converged  : imbalance ≤ the tolerance was reached.
    imbalances : (iterations + 1,) max m / min m before each step and at the end.
    """

    psi: np.ndarray
    m: np.ndarray
    iterations: int
    converged: bool
    imbalances: np.ndarray


def balance_partition(workloads: Callable[[np.ndarray], np.ndarray], psi0: np.ndarray,
                      k_psi: float, dt: float, imbalance_tol: float, max_iter: int,
                      anchor: int | None = None) -> PartitionRun:
    """Iterate eq. 5 with m = workloads(ψ) until max m / min m ≤ imbalance_tol."""
    psi = np.mod(unwrap_ring(psi0), TWO_PI)
    m = workloads(psi)
    hist = [imbalance(m)]
    it = 0
    while hist[-1] > imbalance_tol and it < max_iter:
        psi = partition_step(psi, m, k_psi, dt, anchor=anchor)
        m = workloads(psi)
        hist.append(imbalance(m))
        it += 1
    return PartitionRun(psi=psi, m=m, iterations=it, converged=hist[-1] <= imbalance_tol,
                        imbalances=np.array(hist))


# -- failures (Appendix F) ------------------------------------------------------------------
def remove_bars(psi: np.ndarray, positions: Sequence[int]) -> np.ndarray:
    """Phases of the survivors, still in ring order, when the bars at these ring positions fail:
    each failed bar disappears, so its predecessor's sector now reaches the next surviving bar.
    (The swarm's state by agent id: poricov.agent.swarm.remove_agents.)"""
    p = np.asarray(psi, dtype=float).reshape(-1)
    idx = sorted({int(i) % p.size for i in positions})
    if len(idx) >= p.size:
        raise ValueError(f"Removing {len(idx)} of {p.size} agents leaves no one to cover Ξ.")
    return np.delete(p, idx)


def ring_neighbors(ring: Sequence[Hashable]) -> dict[Hashable, tuple[Hashable, Hashable]]:
    """agent id → (predecessor, successor) on the ring given in counter-clockwise order."""
    ids = list(ring)
    if len(set(ids)) != len(ids):
        raise ValueError(f"Ring has repeated agent ids: {ids}.")
    n = len(ids)
    return {a: (ids[(i - 1) % n], ids[(i + 1) % n]) for i, a in enumerate(ids)}


def relink_ring(ring: Sequence[Hashable], failed: Sequence[Hashable]
                ) -> tuple[tuple[Hashable, ...], dict[Hashable, tuple[Hashable, Hashable]]]:
    """Survivors in ring order and their new (predecessor, successor) links."""
    dead = set(failed)
    unknown = dead - set(ring)
    if unknown:
        raise ValueError(f"Cannot remove agents {sorted(map(str, unknown))}: not on the ring {list(ring)}.")
    alive = tuple(a for a in ring if a not in dead)
    if not alive:
        raise ValueError("Every agent on the ring failed; nothing to re-link.")
    return alive, ring_neighbors(alive)
