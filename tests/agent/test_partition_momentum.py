"""Eq. 5 with momentum (agent/partition_dynamics.momentum_step): its fixed points are eq. 5's, its
linearisation is stable exactly where the stated condition says, bars never cross (nor meet),
and it re-balances in O(N) rounds where eq. 5 needs O(N²)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.agent.partition import TWO_PI, ring_gaps, unwrap_ring
from poricov.agent.partition_dynamics import (
    MOMENTUM_DAMPING,
    MOMENTUM_REACH,
    balance_partition,
    cycle_lambda_max,
    imbalance,
    linearised_lambda_min,
    momentum_coefficients,
    momentum_stable,
    momentum_step,
    partition_step,
    remove_bars,
    stable_step_bound,
)
from poricov.agent.workload import WorkloadField
from poricov.mapper.circles import CircleDomain

K_PSI, DT = 0.2, 1.0  # Table I
MIX = CircleDomain([[0.4, 0.15], [-0.35, 0.4], [-0.3, -0.45], [0.3, -0.5]], [0.25, 0.12, 0.15, 0.1])


def paper_density(p: np.ndarray) -> np.ndarray:
    th = np.arctan2(p[:, 1], p[:, 0])
    return np.exp(np.sin(th) ** 2 + np.cos(th)) + 0.01 * np.hypot(p[:, 0], p[:, 1])


def wrap(x):
    return np.mod(x + np.pi, TWO_PI) - np.pi


# -- a smooth ring without holes: m_i = W(ψ_{i+1}) − W(ψ_i), W' = ω ------------------------------
A0, A1, A2 = 1.0, 0.5, 0.3  # ω(θ) = A0 + A1 cos θ + A2 sin 2θ > 0
OMEGA_MAX = float((A0 + A1 * np.cos(np.linspace(0, TWO_PI, 100001)) + A2 * np.sin(2 * np.linspace(0, TWO_PI, 100001))).max())


def omega(th):
    return A0 + A1 * np.cos(th) + A2 * np.sin(2 * th)


def cumulative(th):
    return A0 * th + A1 * np.sin(th) + A2 * (1 - np.cos(2 * th)) / 2


def smooth_workloads(psi):
    pt = unwrap_ring(psi)
    return cumulative(np.append(pt[1:], pt[0] + TWO_PI)) - cumulative(pt)


def balanced_smooth(n, start=0.3):
    grid = start + np.linspace(0, TWO_PI, 20001)
    w = cumulative(grid)
    return np.mod(np.interp(w[0] + np.arange(n) * A0 * TWO_PI / n, w, grid), TWO_PI)


def lap_omega_eigs(psi):
    """Eigenvalues of L_cycle Ω (via the similar Ω^½ L_cycle Ω^½), Ω = diag ω(ψ_i)."""
    n = psi.size
    lap = 2 * np.eye(n) - np.roll(np.eye(n), 1, axis=1) - np.roll(np.eye(n), -1, axis=1)
    s = np.sqrt(omega(psi))
    return np.sort(np.linalg.eigvalsh(s[:, None] * lap * s[None, :]))


def jacobian(psi_star, dt, beta, gamma, anchor=None, eps=1e-6, gain=1.0):
    """Central-difference Jacobian of the implemented (ψ^t, ψ^{t−1}) ↦ (momentum_step(…), ψ^t) at
    (ψ*, ψ*) on the smooth ring, restricted to Σ δψ^t = Σ δψ^{t−1} = 0 (invariant; its complement
    is the neutral rotation of the balanced family, z ∈ {1, β}) — or, with an anchor, to the
    other bars' coordinates."""
    n = psi_star.size
    pt = unwrap_ring(psi_star)

    def F(x):
        cur, prev = pt + x[:n], pt + x[n:]
        new = momentum_step(cur, prev, smooth_workloads(cur), smooth_workloads(prev), K_PSI, dt, beta, gamma,
                            anchor=anchor, order_guard=False, gain=gain)
        return np.concatenate([wrap(unwrap_ring(new) - pt), x[:n]])

    J = np.column_stack([(F(e) - F(-e)) / (2 * eps) for e in eps * np.eye(2 * n)])
    if anchor is not None:
        keep = [k for k in range(2 * n) if k % n != anchor]
        return J[np.ix_(keep, keep)]
    q, _ = np.linalg.qr(np.column_stack([np.ones(n), np.eye(n)[:, : n - 1]]))
    Q = np.kron(np.eye(2), q[:, 1:])
    return Q.T @ J @ Q


def char_roots(mu, beta, gamma):
    """Roots of z² − (1 + β − (1 + γ) μ) z + (β − γ μ) (partition_dynamics' module docstring)."""
    return np.roots([1.0, -(1 + beta - (1 + gamma) * mu), beta - gamma * mu])


def stated_condition(mus, beta, gamma):
    return all(abs(beta - gamma * mu) < 1 and 0 < (1 + 2 * gamma) * mu < 2 * (1 + beta) for mu in mus)


# -- eq. 5's fixed points, eq. 5's step without a past ------------------------------------------
@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 12), guard=st.booleans(), beta=st.floats(0, 0.99),
       gamma=st.floats(0, 2.0))
def test_without_a_past_the_step_is_eq_5_bit_for_bit(seed, n, guard, beta, gamma):
    rng = np.random.default_rng(seed)
    psi = np.sort(rng.uniform(0, TWO_PI, n))
    m = rng.uniform(0, rng.choice([1e-3, 1.0, 10.0]), n)
    anchor = int(rng.integers(n)) if rng.random() < 0.3 else None
    b = partition_step(psi, m, K_PSI, DT, anchor=anchor, order_guard=guard)
    for m_prev in (None, m):  # at rest m^{t−1} = m^t: no difference term either
        np.testing.assert_array_equal(
            momentum_step(psi, psi, m, m_prev, K_PSI, DT, beta, gamma, anchor=anchor, order_guard=guard, reach=0.5), b)
    # with its own (tighter) guard: the same wherever that guard is idle
    step = K_PSI * DT * (m - np.roll(m, 1))
    gaps = ring_gaps(psi)
    if not guard or n == 1 or np.all(np.abs(step) < MOMENTUM_REACH * np.minimum(gaps, np.roll(gaps, 1))):
        np.testing.assert_array_equal(momentum_step(psi, psi, m, m, K_PSI, DT, beta, gamma, anchor=anchor,
                                                    order_guard=guard), b)


def test_fixed_points_are_eq_5s():
    f = WorkloadField(MIX, paper_density, 6, 0.005)
    run = balance_partition(f.sector_workloads, TWO_PI * np.arange(6) / 6, K_PSI, DT, 1 + 1e-12, 2000)
    psi = run.psi
    beta, gamma, gain = momentum_coefficients(K_PSI, DT, linearised_lambda_min(f.marginal_density(psi)), f.omega_max, 6)
    assert 0 < beta < 1 and gamma > 0 and gain > 1
    # an eq. 5 equilibrium, at rest, stays put under the momentum step …
    m = f.sector_workloads(psi)
    out = momentum_step(psi, psi, m, m, K_PSI, DT, beta, gamma, gain=gain)
    np.testing.assert_allclose(wrap(out - psi), 0.0, atol=1e-10)
    # … and where the momentum step comes to rest (ψ^{t+1} = ψ^t = ψ^{t−1}) the sectors balance
    p, prev, m_prev = TWO_PI * np.arange(6) / 6 + 0.2, None, None
    for _ in range(400):
        m = f.sector_workloads(p)
        p, prev, m_prev = momentum_step(p, p if prev is None else prev, m, m_prev, K_PSI, DT, beta, gamma,
                                        gain=1.0 if prev is None else gain), p, m
    assert imbalance(f.sector_workloads(p)) < 1 + 1e-9
    np.testing.assert_allclose(wrap(p - prev), 0.0, atol=1e-10)


def test_momentum_step_by_hand():
    psi = np.array([0.01, 2.0, 4.0])
    prev = np.array([TWO_PI - 0.01, 2.05, 4.0])  # bar 0 moved +0.02 across 0, bar 1 moved −0.05
    m, m_prev = np.array([1.0, 1.2, 0.9]), np.array([1.1, 1.0, 0.9])
    out = momentum_step(psi, prev, m, m_prev, k_psi=0.1, dt=0.5, beta=0.5, gamma=0.3)
    g, g_prev = m - np.roll(m, 1), m_prev - np.roll(m_prev, 1)
    want = psi + 0.05 * g + 0.5 * np.array([0.02, -0.05, 0.0]) + 0.3 * 0.05 * (g - g_prev)
    np.testing.assert_allclose(out, want, atol=1e-15)
    held = momentum_step(psi, prev, m, m_prev, 0.1, 0.5, 0.5, 0.3, anchor=0)  # the anchor holds, momentum too
    assert held[0] == psi[0]
    with pytest.raises(ValueError, match="previous phase"):
        momentum_step(psi, prev[:2], m, None, 0.1, 0.5, 0.5)


# -- stability of the linearisation ------------------------------------------------------------
@pytest.mark.parametrize("n", [5, 8])
def test_linearised_spectrum_is_the_stated_one(n):
    """Eigenvalues of the implemented step's Jacobian = the stated roots over μ = Δt k_ψ λ,
    λ the non-zero eigenvalues of L_cycle Ω."""
    psi = balanced_smooth(n)
    lam = lap_omega_eigs(psi)[1:]
    for dt, beta, gamma in [(1.0, 0.3, 0.0), (2.0, 0.8, 0.0), (0.5, -0.4, 0.0), (1.0, 0.6, 0.6), (1.5, 0.7, 0.35)]:
        z = np.linalg.eigvals(jacobian(psi, dt, beta, gamma))
        roots = np.concatenate([char_roots(dt * K_PSI * l, beta, gamma) for l in lam])
        assert z.size == roots.size
        for r in roots:  # every stated root is an eigenvalue (double roots to FD accuracy)
            assert np.min(np.abs(z - r)) < 1e-4, (dt, beta, gamma, r)


@pytest.mark.parametrize("n", [5, 8])
def test_linearisation_is_stable_iff_the_stated_condition_holds(n):
    """ρ < 1 ⇔ |β − γμ| < 1 and 0 < (1 + 2γ) μ < 2 (1 + β) for every μ — tried 4 % on either side
    of the edge, heavy-ball (γ = 0), Nesterov (γ = β) and between."""
    psi = balanced_smooth(n)
    lam = lap_omega_eigs(psi)[1:]
    cases = []
    for beta, gamma in [(-0.96, 0.0), (-0.6, 0.0), (0.0, 0.0), (0.4, 0.0), (0.9, 0.0), (0.96, 0.0),
                        (0.5, 0.5), (0.9, 0.9), (0.8, 0.2), (0.3, 1.5)]:
        edge = 2 * (1 + beta) / ((1 + 2 * gamma) * K_PSI * lam[-1])  # the Δt where the fastest mode reaches z = −1
        cases += [(0.96 * edge, beta, gamma), (1.04 * edge, beta, gamma)]
    cases += [(0.3, 1.04, 0.0), (0.3, -1.04, 0.0)]  # |β| ≥ 1: the slow modes' roots multiply to ≈ β
    cases += [(4.0, 0.9, 1.2)]  # |β − γμ| ≥ 1 at the fastest mode
    seen = set()
    for dt, beta, gamma in cases:
        stable = stated_condition(dt * K_PSI * lam, beta, gamma)
        seen.add(stable)
        rho = np.abs(np.linalg.eigvals(jacobian(psi, dt, beta, gamma))).max()
        assert (rho < 1) == stable, (dt, beta, gamma, rho)
    assert seen == {True, False}


@pytest.mark.parametrize("n", [6, 7])
def test_momentum_stable_is_exact_at_mu_hat_on_a_uniform_disk(n):
    """ω̂ ≡ ω: m_i = ω gap_i exactly, so the step is linear and its fastest mode is μ̂; 3 % inside
    momentum_stable that mode decays, 3 % outside it grows."""
    w = 0.8
    for beta, gamma in [(0.5, 0.0), (0.7, 0.7), (0.85, 0.4)]:
        edge = 2 * (1 + beta) / ((1 + 2 * gamma) * K_PSI * w * cycle_lambda_max(n))
        if gamma == 0:
            assert edge == pytest.approx(stable_step_bound(K_PSI, w, n) * (1 + beta))
        assert momentum_stable(K_PSI, 0.97 * edge, w, n, beta, gamma)
        assert not momentum_stable(K_PSI, 1.03 * edge, w, n, beta, gamma)
        base = TWO_PI * np.arange(n) / n
        mode = np.cos(TWO_PI * (n // 2) * np.arange(n) / n)

        def run(dt):
            psi = base + 1e-4 * mode
            prev, m_prev = psi.copy(), None
            for _ in range(40):
                m = w * ring_gaps(psi)
                psi, prev, m_prev = momentum_step(psi, prev, m, m_prev, K_PSI, dt, beta, gamma, order_guard=False), psi, m
            d = unwrap_ring(psi) - base
            return np.abs(d - d.mean()).max()

        assert run(0.97 * edge) < 1e-4 * 0.8, (beta, gamma)
        assert run(1.03 * edge) > 1e-4 * 1.5, (beta, gamma)
    assert not momentum_stable(K_PSI, 0.1, w, n, 1.0) and not momentum_stable(K_PSI, 0.1, w, n, -1.0)


def test_the_coefficients_are_stable_for_every_step():
    """momentum_stable (the Jury conditions at μ̂ = α Δt k_ψ ω_max λ_max) holds for the coefficients
    inside eq. 5's bound and beyond it, and the gain puts μ̂ at (1 + r)(1 + (1 − θ) r), whatever Δt is."""
    for n in (2, 3, 6, 24, 96):
        for omega_max in (0.5, 1.75, 4.0):
            bound = stable_step_bound(K_PSI, omega_max, n)
            for dt in (0.01 * bound, 0.1 * bound, 0.5 * bound, 0.99 * bound, 3.0 * bound):
                for lam_min in (1e-4, 0.01, 0.3):
                    for theta in (0.0, MOMENTUM_DAMPING, 1.0):
                        beta, gamma, gain = momentum_coefficients(K_PSI, dt, lam_min, omega_max, n, damping=theta)
                        assert 0 <= beta < 1 and gamma >= 0 and gain > 0
                        assert momentum_stable(K_PSI, dt, omega_max, n, beta, gamma, gain=gain), (n, omega_max, dt,
                                                                                                  lam_min, theta)
                        h = gain * K_PSI * dt
                        r = 1 - np.sqrt(h * lam_min)
                        assert h * omega_max * cycle_lambda_max(n) == pytest.approx((1 + r) * (1 + (1 - theta) * r))
    assert momentum_coefficients(K_PSI, DT, 5.0, 1.0, 6) == (0.0, 0.0, 1.0)  # κ < 1: eq. 5


def stated_rate(kappa, theta):
    """The root in (0, 1) of (1 − r)² κ = (1 + r)(1 + (1 − θ) r) (partition_dynamics' module docstring)."""
    r = np.roots([kappa - 1 + theta, -(2 * kappa + 2 - theta), kappa - 1])
    return float(min(r.real[(r.real > 0) & (r.real < 1)]))


@pytest.mark.parametrize("anchored", [None, 3])
@pytest.mark.parametrize("theta", [0.0, MOMENTUM_DAMPING, 1.0])
def test_the_coefficients_give_the_stated_rate(anchored, theta):
    """On the smooth ring (ω̂ varying) with λ_min = linearised_lambda_min at the balanced bars —
    free and anchored — the implemented step's spectral radius is the stated r (κ = ω_max λ_max/λ_min),
    below eq. 5's 1 − Δt k_ψ λ_min and below the gain-1 double root 1 − √(Δt k_ψ λ_min); the
    fastest mode has the roots −r and −(1 − θ) r. θ = 0 is the optimal heavy-ball rate."""
    n = 10
    psi = balanced_smooth(n)
    lam_min = linearised_lambda_min(omega(psi), anchored=anchored)
    if anchored is None:
        assert lam_min == pytest.approx(lap_omega_eigs(psi)[1])
    beta, gamma, gain = momentum_coefficients(K_PSI, DT, lam_min, OMEGA_MAX, n, damping=theta)
    kappa = OMEGA_MAX * cycle_lambda_max(n) / lam_min
    r = stated_rate(kappa, theta)
    if theta == 0:
        assert r == pytest.approx((np.sqrt(kappa) - 1) / (np.sqrt(kappa) + 1)) and gamma == 0
    mu_min, mu_hat = gain * K_PSI * DT * lam_min, gain * K_PSI * DT * OMEGA_MAX * cycle_lambda_max(n)
    assert mu_min == pytest.approx((1 - r) ** 2)
    np.testing.assert_allclose(np.sort(char_roots(mu_hat, beta, gamma).real), [-r, -(1 - theta) * r], atol=1e-6)
    rho = np.abs(np.linalg.eigvals(jacobian(psi, DT, beta, gamma, anchor=anchored, gain=gain))).max()
    assert rho == pytest.approx(r, abs=3e-3)  # (a double root: FD √ε)
    assert rho < 1 - np.sqrt(K_PSI * DT * lam_min) - 0.01 < 1 - K_PSI * DT * lam_min
    assert momentum_coefficients(K_PSI, DT, 0.0, OMEGA_MAX, n) == (0.0, 0.0, 1.0)
    assert linearised_lambda_min(np.ones(1)) == 0.0


@settings(max_examples=200, deadline=None)
@given(kappa=st.floats(1.05, 1e5), theta=st.floats(0.0, 1.0), h=st.floats(0.01, 5.0))
def test_every_mode_between_the_bounds_decays_at_the_stated_rate(kappa, theta, h):
    """The radius-r conditions are linear in μ, so with both ends on them every μ ∈ [μ_min, μ̂] —
    any L_cycle Ω with ω̂ ≤ ω_max and λ ≥ λ_min — has both roots within r; below μ_min (λ_min
    estimated high) they stay inside the unit circle."""
    lam_min, omega_max, n = 1.0, kappa / 4.0, 6
    beta, gamma, gain = momentum_coefficients(K_PSI, h, lam_min, omega_max, n, damping=theta)
    r = stated_rate(kappa, theta)
    mus = gain * K_PSI * h * lam_min * np.linspace(1.0, kappa, 400)
    assert max(np.abs(char_roots(mu, beta, gamma)).max() for mu in mus) <= r + 1e-6 * (1 + kappa ** 0.5)
    assert max(np.abs(char_roots(mu, beta, gamma)).max() for mu in mus[0] * np.linspace(0.01, 1.0, 50)) < 1.0


def test_the_coefficients_on_a_uniform_ring():
    """ω̂ ≡ ω: λ_min = ω λ_2(L_cycle) exactly, and every mode's roots have modulus ≤ r, with equality
    at the slowest."""
    for n in (12, 24, 48):
        lam_min = linearised_lambda_min(np.full(n, 0.8))
        assert lam_min == pytest.approx(0.8 * (2 - 2 * np.cos(TWO_PI / n)))
        beta, gamma, gain = momentum_coefficients(K_PSI, DT, lam_min, 0.8, n)
        lam = 0.8 * (2 - 2 * np.cos(TWO_PI * np.arange(1, n) / n))
        rho = max(np.abs(char_roots(gain * K_PSI * DT * l, beta, gamma)).max() for l in lam)
        assert rho == pytest.approx(stated_rate(4 * 0.8 / lam_min, MOMENTUM_DAMPING), abs=1e-6)


# -- no crossing --------------------------------------------------------------------------------
ring_phases = st.lists(st.floats(0.0, TWO_PI, exclude_max=True), min_size=2, max_size=12).map(
    lambda xs: np.sort(np.array(xs)))


@settings(max_examples=300, deadline=None)
@given(psi=ring_phases, seed=st.integers(0, 2 ** 32 - 1), scale=st.sampled_from([1e-3, 0.1, 10.0]),
       roll=st.integers(0, 11), beta=st.floats(0.0, 0.999), gamma=st.floats(0.0, 2.0),
       kick=st.sampled_from([0.0, 0.01, 1.0, 3.0]))
def test_momentum_step_keeps_order(psi, seed, scale, roll, beta, gamma, kick):
    """Any past (velocities up to ±π, any previous workloads), any workloads: bars never pass
    each other, each moves at most MOMENTUM_REACH of the gap it moves into, every gap keeps at
    least half of itself (no sector empties), and with the guard idle the move is the formula and
    Σ ψ̃ moves by β Σ v."""
    psi = np.roll(psi, roll % psi.size)
    rng = np.random.default_rng(seed)
    m, m_prev = rng.uniform(0, scale, psi.size), rng.uniform(0, scale, psi.size)
    v = np.clip(rng.normal(0, kick, psi.size), -3.1, 3.1)
    prev = np.mod(psi - v, TWO_PI)
    try:
        unwrap_ring(prev)
    except ValueError:  # a past out of ring order is no past of a ring: take it in order
        prev = np.sort(prev)
    pt = unwrap_ring(psi)
    out = momentum_step(psi, prev, m, m_prev, K_PSI, DT, beta, gamma)
    new = unwrap_ring(out)  # raises if the ring order broke
    disp = wrap(new - pt)
    gaps = ring_gaps(psi)
    r = MOMENTUM_REACH
    assert np.all(ring_gaps(out) >= (1 - 2 * r) * gaps - 1e-12)
    assert np.all(disp <= r * gaps + 1e-12) and np.all(disp >= -r * np.roll(gaps, 1) - 1e-12)
    vel = wrap(psi - prev)
    g, g_prev = m - np.roll(m, 1), m_prev - np.roll(m_prev, 1)
    step = K_PSI * DT * g + beta * vel + gamma * K_PSI * DT * (g - g_prev)
    if np.all(np.abs(step) <= r * np.minimum(gaps, np.roll(gaps, 1))):  # guard idle
        np.testing.assert_allclose(disp, step, atol=1e-12)
        assert disp.sum() == pytest.approx(beta * vel.sum(), abs=1e-11)  # Σ (m_i − m_{i−1}) = 0


def test_momentum_trajectories_keep_order_with_random_workloads_and_anchors():
    """Many steps, the momentum carried from step to step, adversarial workloads each step
    (random, one sector heavy, or all mass in one sector), sometimes an anchor: order holds and
    no two bars meet."""
    rng = np.random.default_rng(7)
    for trial in range(200):
        n = int(rng.integers(2, 40))
        psi = np.sort(rng.uniform(0, TWO_PI, n)) if trial % 3 else np.sort(rng.uniform(1.0, 1.2, n))
        prev, m_prev = psi.copy(), None
        beta = float(rng.choice([0.5, 0.9, 0.99, rng.uniform(0, 1)]))
        gamma = float(rng.choice([0.0, beta, rng.uniform(0, 2)]))
        gain = float(rng.choice([1.0, 2.0, rng.uniform(0.5, 4.0)]))
        anchor = int(rng.integers(n)) if trial % 4 == 0 else None
        for t in range(60):
            kind = rng.integers(3)
            m = (rng.uniform(0, 10, n) if kind == 0 else
                 np.where(np.arange(n) == rng.integers(n), 50.0, 1.0) if kind == 1 else
                 np.eye(n)[rng.integers(n)] * 100.0)
            a = anchor if t < 30 else None
            new = momentum_step(psi, prev, m, m_prev, K_PSI, DT, beta, gamma, anchor=a, gain=gain)
            unwrap_ring(new)  # raises if the order broke
            assert np.all(ring_gaps(new) >= 0.5 * ring_gaps(psi) - 1e-12), (trial, t)  # and never meet
            if a is not None:
                assert abs(wrap(new[a] - psi[a])) < 1e-12  # (unwrap's rounding)
            psi, prev, m_prev = new, psi, m


def test_the_coefficients_keep_order_under_random_workload_jumps():
    """The coefficients momentum_coefficients gives (gain included), on the smooth ring plus
    random jumps of the workloads where bars cross random thresholds (a hole's span entering a
    sector): order holds, no two bars meet, no sector empties, and an equilibrium at rest of the
    jump-free ring moves by α times eq. 5's step (the same fixed points)."""
    rng = np.random.default_rng(11)
    for trial in range(60):
        n = int(rng.integers(3, 30))
        cuts, sizes = rng.uniform(0, TWO_PI, 5), rng.uniform(0.0, 0.3, 5)

        def workloads(p):
            base = smooth_workloads(p)
            pt = unwrap_ring(p)
            hi = np.append(pt[1:], pt[0] + TWO_PI)
            inside = ((np.mod(cuts[None, :] - pt[:, None], TWO_PI) < (hi - pt)[:, None]) * sizes).sum(axis=1)
            return base + inside

        psi = balanced_smooth(n, rng.uniform(0, TWO_PI))
        lam = linearised_lambda_min(omega(psi))
        beta, gamma, gain = momentum_coefficients(K_PSI, DT, lam, OMEGA_MAX, n, damping=float(rng.choice([0.0, 0.5, 1.0])))
        m = smooth_workloads(psi)
        at_rest = wrap(momentum_step(psi, psi, m, m, K_PSI, DT, beta, gamma, gain=gain) - psi)  # α × eq. 5's step
        np.testing.assert_allclose(at_rest, gain * wrap(partition_step(psi, m, K_PSI, DT) - psi), atol=1e-13)
        assert np.abs(at_rest).max() < 1e-7
        psi = np.sort(np.mod(psi + rng.normal(0, 0.3, n), TWO_PI)) if trial % 2 else np.sort(rng.uniform(0, 1.0, n))
        prev, m_prev = psi, None
        for t in range(120):
            m = workloads(psi)
            assert m.min() > 0
            new = momentum_step(psi, prev, m, m_prev, K_PSI, DT, beta, gamma, gain=gain if t else 1.0)
            unwrap_ring(new)  # raises if the order broke
            assert np.all(ring_gaps(new) >= 0.5 * ring_gaps(psi) - 1e-12), (trial, t)
            psi, prev, m_prev = new, psi, m


def test_momentum_keeps_order_on_a_domain_with_holes():
    """The real workloads (detours included) from bars bunched in one place, any momentum."""
    f = WorkloadField(MIX, paper_density, 12, 0.005)
    rng = np.random.default_rng(3)
    lam = linearised_lambda_min(f.marginal_density(TWO_PI * np.arange(12) / 12))
    for beta, gamma, gain in ((0.5, 0.0, 1.0), momentum_coefficients(K_PSI, DT, lam, f.omega_max, 12),
                              momentum_coefficients(K_PSI, DT, lam, f.omega_max, 12, damping=0.0), (0.99, 0.0, 3.0),
                              (0.99, 0.99, 1.0)):
        psi = np.sort(rng.uniform(2.0, 2.3, 12))
        prev, m_prev = np.sort(np.mod(psi + rng.normal(0, 0.5, 12), TWO_PI)), None
        for _ in range(150):
            m = f.sector_workloads(psi)
            assert m.min() > 0  # no sector empties
            new = momentum_step(psi, prev, m, m_prev, K_PSI, DT, beta, gamma, gain=gain)
            unwrap_ring(new)
            assert np.all(ring_gaps(new) >= 0.5 * ring_gaps(psi) - 1e-12)
            psi, prev, m_prev = new, psi, m


# -- O(N) instead of O(N²) ------------------------------------------------------------------------
def rounds_to(psi0, workloads, coefficients, tol=1.005, max_iter=5000):
    """Rounds until imbalance ≤ tol for good (50 more), from rest: the first step eq. 5's at gain 1
    (as swarm.partition_update after a re-link); coefficients (β, γ, α)."""
    beta, gamma, gain = coefficients
    p, prev, m_prev = psi0.copy(), psi0.copy(), None
    bad = -1
    for t in range(max_iter):
        m = workloads(p)
        if imbalance(m) > tol:
            bad = t
        elif t - bad > 50:
            return bad + 1
        p, prev, m_prev = momentum_step(p, prev, m, m_prev, K_PSI, DT, beta, gamma,
                                        gain=gain if t else 1.0), p, m
    return None


def unit_gain_coefficients(lam_min, omega_max, n):
    """The momentum step at gain 1 with the same two ends: slowest mode at the double root
    1 − √(Δt k_ψ λ_min), fastest at the roots 0 and 1 − μ̂ — no acceleration from the gain."""
    mu_min, mu_hat = K_PSI * DT * lam_min, K_PSI * DT * omega_max * cycle_lambda_max(n)
    beta = (1 - np.sqrt(mu_min)) ** 2 / (1 - mu_min / mu_hat)
    return beta, beta / mu_hat, 1.0


def test_rebalancing_after_a_quarter_fails_takes_o_n_rounds():
    """A quarter of the ring (one block) fails at a balanced partition of a domain with holes:
    eq. 5 needs ~N² rounds, the momentum step ~N (here ≤ 2.5 N_A, ≥ 5× fewer than eq. 5 at N = 24,
    and ≥ 15 % fewer than at gain 1, the same ends without the gain)."""
    f = WorkloadField(MIX, paper_density, 24, 0.005)
    out = {}
    for n in (12, 24):
        run = balance_partition(f.sector_workloads, TWO_PI * np.arange(n) / n, K_PSI, DT, 1 + 1e-9, 5000)
        surv = remove_bars(run.psi, range(n - n // 4, n))
        na = surv.size
        bal = balance_partition(f.sector_workloads, TWO_PI * np.arange(na) / na, K_PSI, DT, 1.001, 5000).psi
        lam = linearised_lambda_min(f.marginal_density(bal))
        coef = momentum_coefficients(K_PSI, DT, lam, f.omega_max, na)
        out[n] = tuple(rounds_to(surv, f.sector_workloads, c)
                       for c in ((0.0, 0.0, 1.0), unit_gain_coefficients(lam, f.omega_max, na), coef))
        print(f"N = {n} → {na}: eq. 5 {out[n][0]} rounds, gain 1 {out[n][1]}, momentum {out[n][2]} rounds")
        assert out[n][2] is not None and out[n][2] <= 2.5 * na  # (21 and 36)
        assert out[n][2] <= 0.85 * out[n][1]  # (gain 1: 27 and 48)
    assert 5 * out[24][2] <= out[24][0]
    assert out[24][0] / out[12][0] > 3.0 and out[24][2] / out[12][2] < 3.0  # N² against N
