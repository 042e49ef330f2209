"""Partition dynamics (eq. 5) in discrete time, its step-size stability bound, and the ring
re-linking that follows agent failures (Appendix F).

ψ_i ← ψ_i + Δt k_ψ (m_i − m_{i−1}),  m_{−1} = m_{N−1} (0-based ring indices), phases returned
mod 2π with the agents' ring order kept. Linearised about a balanced partition ψ*
(∂m_i/∂ψ_{i+1} = ω̂(ψ_{i+1}), ∂m_i/∂ψ_i = −ω̂(ψ_i)), δψ ← (I − Δt k_ψ L_cycle Ω) δψ with
Ω = diag ω̂(ψ_i); L_cycle Ω is similar to Ω^½ L_cycle Ω^½, whose eigenvalues lie in
[0, ω_max λ_max(L_cycle)], so the step is stable while Δt k_ψ ω_max λ_max(L_cycle) < 2.

The slowest mode of that diffusion has λ ≈ λ_2(L_cycle) ω̄ ~ (2π/N)² ω̄ (ω̄ = M/2π), so eq. 5
needs O(N²) rounds. `momentum_step` is accelerated (second-order) consensus on the ring, each
agent from its own past only — g_i = m_i − m_{i−1}, h = Δt k_ψ:

  ψ_i^{t+1} = ψ_i^t + h g_i^t + β (ψ_i^t − ψ_i^{t−1}) + γ h (g_i^t − g_i^{t−1})   (eq. 5 + momentum)

γ = 0 is heavy-ball momentum, γ = β Nesterov's. Its fixed points are eq. 5's: at ψ^t = ψ^{t−1}
also g^t = g^{t−1} (m is a function of ψ), and the step is eq. 5's. Linearised, per eigenvalue λ
of L_cycle Ω and μ = hλ, the iteration on (δψ^t, δψ^{t−1}) has the roots of

  z² − (1 + β − (1 + γ) μ) z + (β − γ μ) = 0,

both inside the unit circle iff |β − γμ| < 1 and 0 < (1 + 2γ) μ < 2 (1 + β) (Jury). So the
step is stable iff these hold for every non-zero eigenvalue λ of L_cycle Ω; as they are linear in
μ, sufficient (and at μ̂ necessary when ω̂ ≡ ω_max): they hold at μ → 0 (|β| < 1) and at
μ̂ = h ω_max λ_max(L_cycle) (`momentum_stable`). (λ = 0, the rotation of the balanced family,
gives z = 1 and z = β: the equilibria form a curve, as for eq. 5.)

`momentum_coefficients` puts the slowest mode μ_min = h λ_min at the double root 1 − √μ_min and
every faster one at a modulus no larger — O(N) rounds, where eq. 5 decays like (1 − μ_min)^t —
with γ = β/μ̂, which makes the fastest mode eq. 5's (roots 0 and 1 − μ̂): heavy-ball alone
(γ = 0) leaves every mode ringing at √β, and at a jump of the workloads (a detour or a buffer
rank changing as a bar crosses a hole's span) that ringing keeps a limit cycle going. With these
coefficients the step is stable whenever eq. 5's sufficient condition μ̂ < 2 holds. λ_min comes
from the shared map (poricov.agent.swarm.spectral_floor).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Hashable, Sequence

import numpy as np

from poricov.agent.partition import TWO_PI, unwrap_ring

PARTITION_UPDATES = ("paper", "momentum")
"""Scenario key partition.update: "paper" — eq. 5 (partition_step); "momentum" — eq. 5 with
momentum (momentum_step, coefficients momentum_coefficients)."""
MOMENTUM_REACH = 0.25
"""momentum_step's order guard: a bar moves at most this fraction of the gap on the side it moves
toward, so every gap keeps at least 1 − 2·0.25 = ½ of itself a step and no sector ever empties
(eq. 5's guard allows ½: two bars may meet, and an overshooting momentum makes them meet)."""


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


def momentum_stable(k_psi: float, dt: float, omega_max: float, n: int, beta: float, gamma: float = 0.0) -> bool:
    """The momentum step's stability condition for every Ω with ω̂ ≤ ω_max: |β| < 1, and at
    μ̂ = Δt k_ψ ω_max λ_max(L_cycle): |β − γ μ̂| < 1 and (1 + 2γ) μ̂ < 2 (1 + β) (module docstring;
    the conditions are linear in μ, so the ends of (0, μ̂] decide). Necessary at μ̂ when ω̂ ≡ ω_max."""
    mu_hat = step_stability_number(k_psi, dt, omega_max, n)
    b, g = float(beta), float(gamma)
    return abs(b) < 1.0 and abs(b - g * mu_hat) < 1.0 and (1.0 + 2.0 * g) * mu_hat < 2.0 * (1.0 + b)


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


def momentum_coefficients(k_psi: float, dt: float, lam_min: float, omega_max: float, n: int) -> tuple[float, float]:
    """(β, γ) of the momentum step: with μ_min = Δt k_ψ λ_min (λ_min the smallest non-zero
    eigenvalue of the linearisation, linearised_lambda_min) and μ̂ = Δt k_ψ ω_max λ_max(L_cycle),
    β = (1 − √μ_min)² / (1 − μ_min/μ̂), γ = β/μ̂; (0, 0) — eq. 5 — when μ_min ∉ (0, 1) or μ̂ ≤ μ_min.

    The slowest mode then has the double root 1 − √μ_min (the discriminant of its characteristic
    polynomial vanishes: β − γμ_min = (1 − √μ_min)²), a faster one with complex roots has modulus
    √(β (1 − μ/μ̂)) < 1 − √μ_min, and the fastest (μ = μ̂) has the roots 0 and 1 − μ̂, as eq. 5.
    The error decays like (1 − √μ_min)^t (while |1 − μ̂| is smaller, as at Table I's step: μ̂ ≈ 1.4);
    as μ_min ~ (2π/N)² ω̄ that is O(N) rounds. A λ_min
    estimated low only slows the rate to 1 − √(Δt k_ψ λ_estimate); estimated high leaves the
    slowest mode on a real root, slower still. Stable whenever μ̂ < 2 (momentum_stable)."""
    h = float(dt) * float(k_psi)
    mu_min, mu_hat = h * float(lam_min), h * float(omega_max) * cycle_lambda_max(n)
    if not (0.0 < mu_min < 1.0 and mu_hat > mu_min):
        return 0.0, 0.0
    beta = float((1.0 - np.sqrt(mu_min)) ** 2 / (1.0 - mu_min / mu_hat))
    return (beta, beta / mu_hat) if beta < 1.0 else (0.0, 0.0)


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


def momentum_step(psi: np.ndarray, psi_prev: np.ndarray, m: np.ndarray, m_prev: np.ndarray | None,
                  k_psi: float, dt: float, beta: float, gamma: float = 0.0, anchor: int | None = None,
                  order_guard: bool = True, reach: float = MOMENTUM_REACH) -> np.ndarray:
    """One step of eq. 5 with momentum (module docstring), g_i = m_i − m_{i−1}:
    ψ_i^{t+1} = ψ_i^t + Δt k_ψ g_i^t + β (ψ_i^t − ψ_i^{t−1}) + γ Δt k_ψ (g_i^t − g_i^{t−1}).

    psi_prev : (N,) ψ^{t−1} of the same ring members, m_prev (N,) their workloads m^{t−1} (None:
               no difference term). Pass psi and None where there is no past: the step is then
               eq. 5's wherever the guard is idle — near every fixed point — and bit for bit
               partition_step's with reach = ½. ψ_i^t − ψ_i^{t−1} is read mod 2π in [−π, π)
               (the order guard keeps every move under π).
    beta, gamma : the coefficients (momentum_coefficients); stable iff momentum_stable.
    anchor, order_guard : as in partition_step — the anchor holds (no momentum either), and the
               guard clips the whole move, momentum included, to `reach` of the gap it moves
               into, so bars never cross and (reach < ½) never meet: each gap keeps ≥ 1 − 2 reach
               of itself. The clipped move is what the next step's momentum sees.
    Fixed points: a clip keeps a move's sign, so (ψ, ψ) is fixed iff eq. 5's step is zero there.
    """
    pt, step = _eq5_step(psi, m, k_psi, dt)
    prev = np.asarray(psi_prev, dtype=float).reshape(-1)
    if prev.shape != pt.shape:
        raise ValueError(f"momentum_step needs one previous phase per phase: {pt.size} phases, "
                         f"{prev.size} previous.")
    velocity = np.mod(np.asarray(psi, dtype=float).reshape(-1) - prev + np.pi, TWO_PI) - np.pi
    move = step + float(beta) * velocity
    if m_prev is not None:
        _, step_prev = _eq5_step(prev, m_prev, k_psi, dt)
        move = move + float(gamma) * (step - step_prev)
    return _advance(pt, move, anchor, order_guard, float(reach))


def _eq5_step(psi: np.ndarray, m: np.ndarray, k_psi: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(ψ̃ unwrapped, Δt k_ψ (m_i − m_{i−1})): eq. 5's move of every bar."""
    pt = unwrap_ring(psi)
    mm = np.asarray(m, dtype=float).reshape(-1)
    if mm.shape != pt.shape:
        raise ValueError(f"partition_step needs one workload per phase: {pt.size} phases, "
                         f"{mm.size} workloads.")
    return pt, (dt * k_psi) * (mm - np.roll(mm, 1))  # eq. (5): ψ̇_i = k_ψ (m_i − m_{i−1})


def _advance(pt: np.ndarray, step: np.ndarray, anchor: int | None, order_guard: bool,
             reach: float = 0.5) -> np.ndarray:
    """ψ̃ + step with the anchor held and the order guard (partition_step; reach: the fraction of
    a gap a bar may move into), mod 2π."""
    if anchor is not None:
        step[int(anchor)] = 0.0
    if order_guard and pt.size > 1:
        gap_next = np.empty_like(pt)
        gap_next[:-1] = np.diff(pt)
        gap_next[-1] = pt[0] + TWO_PI - pt[-1]
        gap_prev = np.roll(gap_next, 1)
        step = np.clip(step, -reach * gap_prev, reach * gap_next)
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
