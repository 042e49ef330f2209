"""Partition dynamics (eq. 5) in discrete time, its step-size stability bound, and the ring
re-linking that follows agent failures (Appendix F).

ψ_i ← ψ_i + Δt k_ψ (m_i − m_{i−1}),  m_{−1} = m_{N−1} (0-based ring indices), phases returned
mod 2π with the agents' ring order kept. Linearised about a balanced partition ψ*
(∂m_i/∂ψ_{i+1} = ω̂(ψ_{i+1}), ∂m_i/∂ψ_i = −ω̂(ψ_i)), δψ ← (I − Δt k_ψ L_cycle Ω) δψ with
Ω = diag ω̂(ψ_i); L_cycle Ω is similar to Ω^½ L_cycle Ω^½, whose eigenvalues lie in
[0, ω_max λ_max(L_cycle)], so the step is stable while Δt k_ψ ω_max λ_max(L_cycle) < 2.

The slowest mode of that diffusion has λ ≈ λ_2(L_cycle) ω̄ ~ (2π/N)² ω̄ (ω̄ = M/2π), so eq. 5
needs O(N²) rounds. `momentum_step` is accelerated (second-order) consensus on the ring, each
agent from its own past only — g_i = m_i − m_{i−1}, h = Δt k_ψ, a gain α (h' = α h):

  ψ_i^{t+1} = ψ_i^t + α h g_i^t + β (ψ_i^t − ψ_i^{t−1}) + γ α h (g_i^t − g_i^{t−1})   (eq. 5 + momentum)

γ = 0 is heavy-ball momentum, γ = β Nesterov's. Its fixed points are eq. 5's: at ψ^t = ψ^{t−1}
also g^t = g^{t−1} (m is a function of ψ), and the step is α times eq. 5's. Linearised, per
eigenvalue λ of L_cycle Ω and μ = α h λ, the iteration on (δψ^t, δψ^{t−1}) has the roots of

  z² − (1 + β − (1 + γ) μ) z + (β − γ μ) = 0,

both inside the unit circle iff |β − γμ| < 1 and 0 < (1 + 2γ) μ < 2 (1 + β) (Jury). So the
step is stable iff these hold for every non-zero eigenvalue λ of L_cycle Ω; as they are linear in
μ, sufficient (and at μ̂ necessary when ω̂ ≡ ω_max): they hold at μ → 0 (|β| < 1) and at
μ̂ = α h ω_max λ_max(L_cycle) (`momentum_stable`). (λ = 0, the rotation of the balanced family,
gives z = 1 and z = β: the equilibria form a curve, as for eq. 5.) The same holds for "every root
within radius r" with z = r w: |β − γμ| ≤ r² and |1 + β − (1 + γ)μ| ≤ r + (β − γμ)/r, again
linear in μ, so the two ends of [μ_min, μ̂] decide the rate of every mode between them.

`momentum_coefficients` uses that: with κ = λ̂/λ_min (λ̂ = ω_max λ_max(L_cycle), λ_min from the
shared map, poricov.agent.swarm.spectral_floor) it picks the rate r and (α, β, γ) so that the
slowest mode μ_min = α h λ_min has the double root r (then (1 − r)² = μ_min) and the fastest,
μ̂ = α h λ̂, the roots −r and −(1 − θ) r (θ = MOMENTUM_DAMPING): both ends sit on the radius-r
conditions, so every mode of every L_cycle Ω with ω̂ ≤ ω_max and λ ≥ λ_min has modulus ≤ r, and
r solves (1 − r)² κ = (1 + r)(1 + (1 − θ) r). θ = 0 is the optimal heavy-ball method,
r = (√κ − 1)/(√κ + 1); θ = 1 gives the fastest mode the roots 0 and −r. r ≈ 1 − c/√κ with
c = 2 (θ = 0), √3 (θ = ½), √2 (θ = 1): O(N) rounds, where eq. 5 decays like (1 − h λ_min)^t.
θ > 0 is kept because heavy-ball alone leaves every mode ringing at r, and at a jump of the
workloads (a detour or a buffer rank changing as a bar crosses a hole's span) that ringing keeps
a limit cycle going (θ = 0 stalls at imbalance 1.03 after the bench's kill at N = 48); γ > 0
damps the fast modes, which a jump excites. The step h' = α h follows from κ alone — μ̂ =
(1 + r)(1 + (1 − θ) r) whatever Δt k_ψ is — and may exceed eq. 5's bound (μ̂ < 2): the momentum
terms keep it stable (momentum_stable holds for every κ > 1).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Hashable, Sequence

import numpy as np

from poricov.agent.partition import TWO_PI, unwrap_ring

PARTITION_UPDATES = ("paper", "momentum")
"""Scenario key partition.update: "paper" — eq. 5 (partition_step); "momentum" — eq. 5 with
momentum (momentum_step, coefficients momentum_coefficients)."""
MOMENTUM_DAMPING = 0.5
"""θ of momentum_coefficients: at the fastest mode μ̂ the roots are −r and −(1 − θ) r (their
product (1 − θ) r²). 0: heavy-ball, fastest but ringing at workload jumps; 1: the fastest mode's
second root at 0; ½ keeps most of the heavy-ball rate (r ≈ 1 − √3/√κ against 1 − 2/√κ)."""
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


def momentum_stable(k_psi: float, dt: float, omega_max: float, n: int, beta: float, gamma: float = 0.0,
                    gain: float = 1.0) -> bool:
    """The momentum step's stability condition for every Ω with ω̂ ≤ ω_max: |β| < 1, and at
    μ̂ = α Δt k_ψ ω_max λ_max(L_cycle) (α = gain): |β − γ μ̂| < 1 and (1 + 2γ) μ̂ < 2 (1 + β)
    (module docstring; the conditions are linear in μ, so the ends of (0, μ̂] decide). Necessary
    at μ̂ when ω̂ ≡ ω_max."""
    mu_hat = float(gain) * step_stability_number(k_psi, dt, omega_max, n)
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


def momentum_coefficients(k_psi: float, dt: float, lam_min: float, omega_max: float, n: int,
                          damping: float = MOMENTUM_DAMPING) -> tuple[float, float, float]:
    """(β, γ, α) of the momentum step (α its gain: h' = α Δt k_ψ). With κ = ω_max λ_max(L_cycle)/λ_min
    (λ_min the smallest non-zero eigenvalue of the linearisation, linearised_lambda_min) and
    θ = damping, r is the root in (0, 1) of (1 − r)² κ = (1 + r)(1 + (1 − θ) r), and
    α = (1 − r)²/μ_min, γ = θ r²/(α (μ̂ − μ_min)), β = r² + α γ μ_min, where μ_min = Δt k_ψ λ_min and
    μ̂ = Δt k_ψ ω_max λ_max(L_cycle) (so α μ_min = (1 − r)², α μ̂ = (1 + r)(1 + (1 − θ) r)).
    (0, 0, 1) — eq. 5 — when μ_min ≤ 0 or κ ≤ 1.

    The slowest mode then has the double root r, the fastest the roots −r and −(1 − θ) r, and
    every mode between them modulus ≤ r (module docstring): the error decays like r^t,
    r ≈ 1 − √(3/κ) at θ = ½, O(N) rounds as λ_min ~ (2π/N)² ω̄. A λ_min estimated low only
    slows the rate (r is the rate for every λ ≥ the estimate); estimated high leaves the slowest
    mode on a real root, slower. Stable for every κ > 1 (momentum_stable with gain α)."""
    h = float(dt) * float(k_psi)
    mu_min, mu_hat = h * float(lam_min), h * float(omega_max) * cycle_lambda_max(n)
    if not (mu_min > 0.0 and mu_hat > mu_min):
        return 0.0, 0.0, 1.0
    kappa, theta = mu_hat / mu_min, float(damping)
    # (κ − 1 + θ) r² − (2κ + 2 − θ) r + (κ − 1) = 0, its smaller root (as c / q: no cancellation)
    b_, c_ = 2.0 * kappa + 2.0 - theta, kappa - 1.0
    r = 2.0 * c_ / (b_ + np.sqrt(b_ * b_ - 4.0 * (kappa - 1.0 + theta) * c_))
    alpha = (1.0 - r) ** 2 / mu_min
    gamma = theta * r * r / (alpha * (mu_hat - mu_min))
    return float(r * r + alpha * gamma * mu_min), float(gamma), float(alpha)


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
                  order_guard: bool = True, reach: float = MOMENTUM_REACH, gain: float = 1.0) -> np.ndarray:
    """One step of eq. 5 with momentum (module docstring), g_i = m_i − m_{i−1}, α = gain:
    ψ_i^{t+1} = ψ_i^t + α Δt k_ψ g_i^t + β (ψ_i^t − ψ_i^{t−1}) + γ α Δt k_ψ (g_i^t − g_i^{t−1}).

    psi_prev : (N,) ψ^{t−1} of the same ring members, m_prev (N,) their workloads m^{t−1} (None:
               no difference term). Pass psi, None and gain 1 where there is no past: the step is
               then eq. 5's wherever the guard is idle — near every fixed point — and bit for bit
               partition_step's with reach = ½. ψ_i^t − ψ_i^{t−1} is read mod 2π in [−π, π)
               (the order guard keeps every move under π).
    beta, gamma, gain : the coefficients (momentum_coefficients); stable iff momentum_stable.
    anchor, order_guard : as in partition_step — the anchor holds (no momentum either), and the
               guard clips the whole move, momentum included, to `reach` of the gap it moves
               into, so bars never cross and (reach < ½) never meet: each gap keeps ≥ 1 − 2 reach
               of itself. The clipped move is what the next step's momentum sees.
    Fixed points: a clip keeps a move's sign, so (ψ, ψ) is fixed iff eq. 5's step is zero there.
    """
    pt, step = _eq5_step(psi, m, k_psi, dt)
    step = float(gain) * step
    prev = np.asarray(psi_prev, dtype=float).reshape(-1)
    if prev.shape != pt.shape:
        raise ValueError(f"momentum_step needs one previous phase per phase: {pt.size} phases, "
                         f"{prev.size} previous.")
    velocity = np.mod(np.asarray(psi, dtype=float).reshape(-1) - prev + np.pi, TWO_PI) - np.pi
    move = step + float(beta) * velocity
    if m_prev is not None:
        _, step_prev = _eq5_step(prev, m_prev, k_psi, dt)
        move = move + float(gamma) * (step - float(gain) * step_prev)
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
