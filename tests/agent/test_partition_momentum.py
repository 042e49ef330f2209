"""Eq. 5 with heavy-ball momentum (agent/partition_dynamics.momentum_step): its fixed points are
eq. 5's, its linearisation is stable exactly where the stated condition says, bars never cross,
and it re-balances in O(N) rounds where eq. 5 needs O(N²)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.agent.partition import TWO_PI, ring_gaps, unwrap_ring
from poricov.agent.partition_dynamics import (
    balance_partition,
    cycle_lambda_max,
    imbalance,
    linearised_lambda_min,
    momentum_beta,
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


# -- a smooth ring without holes: m_i = W(ψ_{i+1}) − W(ψ_i), W' = ω ------------------------------
A0, A1, A2 = 1.0, 0.5, 0.3  # ω(θ) = A0 + A1 cos θ + A2 sin 2θ > 0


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


def reduced_jacobian(psi_star, dt, beta, eps=1e-6):
    """Central-difference Jacobian of (ψ^t, ψ^{t−1}) ↦ (momentum_step(...), ψ^t) at (ψ*, ψ*),
    restricted to Σ δψ = 0 (invariant; its complement is the neutral rotation of the balanced
    family, z ∈ {1, β})."""
    n = psi_star.size
    pt = unwrap_ring(psi_star)

    def F(x):
        cur, prev = pt + x[:n], pt + x[n:]
        new = momentum_step(cur, prev, smooth_workloads(cur), K_PSI, dt, beta, order_guard=False)
        return np.concatenate([np.mod(unwrap_ring(new) - pt + np.pi, TWO_PI) - np.pi, x[:n]])

    J = np.empty((2 * n, 2 * n))
    for k in range(2 * n):
        e = np.zeros(2 * n)
        e[k] = eps
        J[:, k] = (F(e) - F(-e)) / (2 * eps)
    q, _ = np.linalg.qr(np.column_stack([np.ones(n), np.eye(n)[:, : n - 1]]))
    Q = np.kron(np.eye(2), q[:, 1:])  # orthonormal basis of {Σ δψ^t = Σ δψ^{t−1} = 0}
    return Q.T @ J @ Q


# -- eq. 5's fixed points, eq. 5's step without a past ------------------------------------------
@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2 ** 32 - 1), n=st.integers(1, 12), guard=st.booleans(), beta=st.floats(0, 0.99))
def test_without_a_past_the_step_is_eq_5_bit_for_bit(seed, n, guard, beta):
    rng = np.random.default_rng(seed)
    psi = np.sort(rng.uniform(0, TWO_PI, n))
    m = rng.uniform(0, rng.choice([1e-3, 1.0, 10.0]), n)
    anchor = int(rng.integers(n)) if rng.random() < 0.3 else None
    a = momentum_step(psi, psi, m, K_PSI, DT, beta, anchor=anchor, order_guard=guard)
    b = partition_step(psi, m, K_PSI, DT, anchor=anchor, order_guard=guard)
    np.testing.assert_array_equal(a, b)


def test_fixed_points_are_eq_5s():
    f = WorkloadField(MIX, paper_density, 6, 0.005)
    run = balance_partition(f.sector_workloads, TWO_PI * np.arange(6) / 6, K_PSI, DT, 1 + 1e-12, 2000)
    psi = run.psi
    beta = momentum_beta(K_PSI, DT, linearised_lambda_min(f.marginal_density(psi)))
    # an eq. 5 equilibrium, at rest, stays put under the momentum step …
    out = momentum_step(psi, psi, f.sector_workloads(psi), K_PSI, DT, beta)
    np.testing.assert_allclose(np.mod(out - psi + np.pi, TWO_PI) - np.pi, 0.0, atol=1e-10)
    # … and a momentum fixed point (ψ^{t+1} = ψ^t = ψ^{t−1}) has eq. 5's step zero: its sectors balance
    p, prev = TWO_PI * np.arange(6) / 6 + 0.2, None
    for _ in range(400):
        m = f.sector_workloads(p)
        p, prev = momentum_step(p, p if prev is None else prev, m, K_PSI, DT, beta), p
    assert imbalance(f.sector_workloads(p)) < 1 + 1e-9
    np.testing.assert_allclose(np.mod(p - prev + np.pi, TWO_PI) - np.pi, 0.0, atol=1e-10)


def test_momentum_step_by_hand():
    psi = np.array([0.01, 2.0, 4.0])
    prev = np.array([TWO_PI - 0.01, 2.05, 4.0])  # bar 0 moved +0.02 across 0, bar 1 moved −0.05
    m = np.array([1.0, 1.2, 0.9])
    out = momentum_step(psi, prev, m, k_psi=0.1, dt=0.5, beta=0.5)
    want = psi + 0.05 * (m - np.roll(m, 1)) + 0.5 * np.array([0.02, -0.05, 0.0])
    np.testing.assert_allclose(out, want, atol=1e-15)
    held = momentum_step(psi, prev, m, 0.1, 0.5, 0.5, anchor=0)  # the anchor holds, momentum too
    assert held[0] == psi[0]
    with pytest.raises(ValueError, match="previous phase"):
        momentum_step(psi, prev[:2], m, 0.1, 0.5, 0.5)


# -- stability of the linearisation ------------------------------------------------------------
@pytest.mark.parametrize("n", [5, 8])
def test_linearised_spectrum_is_the_stated_one(n):
    """Eigenvalues of the implemented step's Jacobian = roots of z² − (1 + β − μ) z + β over
    μ = Δt k_ψ λ, λ the non-zero eigenvalues of L_cycle Ω."""
    psi = balanced_smooth(n)
    lam = lap_omega_eigs(psi)[1:]
    for dt, beta in [(1.0, 0.3), (2.0, 0.8), (0.5, -0.4)]:
        z = np.linalg.eigvals(reduced_jacobian(psi, dt, beta))
        roots = np.concatenate([np.roots([1.0, -(1 + beta - dt * K_PSI * l), beta]) for l in lam])
        for r in roots:  # every stated root is an eigenvalue (double roots to FD accuracy)
            assert np.min(np.abs(z - r)) < 1e-4, (dt, beta, r)
        assert z.size == roots.size


@pytest.mark.parametrize("n", [5, 8])
def test_linearisation_is_stable_iff_the_stated_condition_holds(n):
    """ρ < 1 ⇔ |β| < 1 and Δt k_ψ λ_max(L_cycle Ω) < 2(1 + β) — tried 4 % on either side of the edge."""
    psi = balanced_smooth(n)
    lam_max = lap_omega_eigs(psi)[-1]
    cases = []
    for beta in (-0.96, -0.6, 0.0, 0.4, 0.9, 0.96):
        edge = 2 * (1 + beta) / (K_PSI * lam_max)  # the Δt where the fastest mode reaches z = −1
        cases += [(0.96 * edge, beta, True), (1.04 * edge, beta, False)]
    cases += [(0.3, 1.04, False), (0.3, -1.04, False)]  # |β| ≥ 1: some mode's roots multiply to β
    for dt, beta, stable in cases:
        rho = np.abs(np.linalg.eigvals(reduced_jacobian(psi, dt, beta))).max()
        condition = abs(beta) < 1 and dt * K_PSI * lam_max < 2 * (1 + beta)
        assert condition == stable
        assert (rho < 1) == stable, (dt, beta, rho)


@pytest.mark.parametrize("n", [6, 7])
def test_momentum_stable_is_exact_on_a_uniform_disk(n):
    """ω̂ ≡ ω: m_i = ω gap_i exactly, so the step is linear; 3 % inside momentum_stable the fastest
    mode decays, 3 % outside it grows (the same check as eq. 5's stable_step_bound)."""
    w, beta = 0.8, 0.5
    edge = 2 * (1 + beta) / (K_PSI * w * cycle_lambda_max(n))
    assert edge == pytest.approx(stable_step_bound(K_PSI, w, n) * (1 + beta))
    assert momentum_stable(K_PSI, 0.97 * edge, w, n, beta) and not momentum_stable(K_PSI, 1.03 * edge, w, n, beta)
    assert not momentum_stable(K_PSI, 0.1, w, n, 1.0) and not momentum_stable(K_PSI, 0.1, w, n, -1.0)
    base = TWO_PI * np.arange(n) / n
    mode = np.cos(TWO_PI * (n // 2) * np.arange(n) / n)

    def run(dt):
        psi = base + 1e-4 * mode
        prev = psi.copy()
        for _ in range(40):
            psi, prev = momentum_step(psi, prev, w * ring_gaps(psi), K_PSI, dt, beta, order_guard=False), psi
        d = unwrap_ring(psi) - base
        return np.abs(d - d.mean()).max()

    assert run(0.97 * edge) < 1e-4 * 0.8
    assert run(1.03 * edge) > 1e-4 * 1.5


def test_anchored_linearisation_is_stable_under_the_same_condition():
    """Alg. 2's anchor removes one row: a principal submatrix, eigenvalues in (0, λ_max] — stable."""
    n = 8
    psi = balanced_smooth(n)
    lam_max = lap_omega_eigs(psi)[-1]
    pt = unwrap_ring(psi)
    for dt, beta in [(0.96 * 2 * 1.4 / (K_PSI * lam_max), 0.4),
                     (1.0, momentum_beta(K_PSI, 1.0, linearised_lambda_min(omega(psi), anchored=2)))]:
        def F(x):
            cur, prev = pt + x[:n], pt + x[n:]
            new = momentum_step(cur, prev, smooth_workloads(cur), K_PSI, dt, beta, anchor=2, order_guard=False)
            return np.concatenate([np.mod(unwrap_ring(new) - pt + np.pi, TWO_PI) - np.pi, x[:n]])
        J = np.column_stack([(F(e) - F(-e)) / 2e-6 for e in 1e-6 * np.eye(2 * n)])
        keep = [k for k in range(2 * n) if k % n != 2]  # the anchor's coordinates are constant
        assert np.abs(np.linalg.eigvals(J[np.ix_(keep, keep)])).max() < 1


@pytest.mark.parametrize("n", [12, 24, 48])
def test_momentum_beta_gives_rate_one_minus_sqrt_mu_min_on_a_uniform_ring(n):
    lam_min = linearised_lambda_min(np.full(n, 0.8))
    assert lam_min == pytest.approx(0.8 * (2 - 2 * np.cos(TWO_PI / n)))
    beta = momentum_beta(K_PSI, DT, lam_min)
    mu_min = K_PSI * DT * lam_min
    assert np.sqrt(beta) == pytest.approx(1 - np.sqrt(mu_min))
    lam = 0.8 * (2 - 2 * np.cos(TWO_PI * np.arange(1, n) / n))
    rho = max(np.abs(np.roots([1.0, -(1 + beta - K_PSI * DT * l), beta])).max() for l in lam)
    assert rho == pytest.approx(1 - np.sqrt(mu_min), abs=1e-6)
    assert momentum_beta(K_PSI, DT, 0.0) == 0.0 and momentum_beta(10.0, DT, 1.0) == 0.0
    assert linearised_lambda_min(np.ones(1)) == 0.0


@pytest.mark.parametrize("anchored", [None, 3])
def test_momentum_beta_from_the_linearisation_gives_its_rate(anchored):
    """On a ring with varying ω̂ the implemented step's Jacobian has spectral radius
    √β = 1 − √(Δt k_ψ λ_min), λ_min = linearised_lambda_min at the balanced bars — free and
    anchored — against eq. 5's 1 − Δt k_ψ λ_min."""
    n = 10
    psi = balanced_smooth(n)
    lam_min = linearised_lambda_min(omega(psi), anchored=anchored)
    if anchored is None:
        assert lam_min == pytest.approx(lap_omega_eigs(psi)[1])
    beta = momentum_beta(K_PSI, DT, lam_min)
    pt = unwrap_ring(psi)

    def F(x):
        cur, prev = pt + x[:n], pt + x[n:]
        new = momentum_step(cur, prev, smooth_workloads(cur), K_PSI, DT, beta, anchor=anchored, order_guard=False)
        return np.concatenate([np.mod(unwrap_ring(new) - pt + np.pi, TWO_PI) - np.pi, x[:n]])

    J = np.column_stack([(F(e) - F(-e)) / 2e-6 for e in 1e-6 * np.eye(2 * n)])
    if anchored is None:
        q, _ = np.linalg.qr(np.column_stack([np.ones(n), np.eye(n)[:, : n - 1]]))
        Q = np.kron(np.eye(2), q[:, 1:])
        J = Q.T @ J @ Q
    else:
        keep = [k for k in range(2 * n) if k % n != anchored]
        J = J[np.ix_(keep, keep)]
    rho = np.abs(np.linalg.eigvals(J)).max()
    assert rho == pytest.approx(1 - np.sqrt(K_PSI * DT * lam_min), abs=2e-3)  # (a double root: FD √ε)


# -- no crossing --------------------------------------------------------------------------------
ring_phases = st.lists(st.floats(0.0, TWO_PI, exclude_max=True), min_size=2, max_size=12).map(
    lambda xs: np.sort(np.array(xs)))


@settings(max_examples=300, deadline=None)
@given(psi=ring_phases, seed=st.integers(0, 2 ** 32 - 1), scale=st.sampled_from([1e-3, 0.1, 10.0]),
       roll=st.integers(0, 11), beta=st.floats(0.0, 0.999), kick=st.sampled_from([0.0, 0.01, 1.0, 3.0]))
def test_momentum_step_keeps_order(psi, seed, scale, roll, beta, kick):
    """Any past (velocities up to ±π), any workloads: bars never pass each other, each moves at
    most half its gaps, and with the guard idle the move is the formula and Σ ψ̃ moves by β Σ v."""
    psi = np.roll(psi, roll % psi.size)
    rng = np.random.default_rng(seed)
    m = rng.uniform(0, scale, psi.size)
    v = np.clip(rng.normal(0, kick, psi.size), -3.1, 3.1)
    prev = np.mod(psi - v, TWO_PI)
    pt = unwrap_ring(psi)
    out = momentum_step(psi, prev, m, K_PSI, DT, beta)
    new = unwrap_ring(out)  # raises if the ring order broke
    assert np.all(ring_gaps(out) >= -1e-12)
    disp = np.mod(new - pt + np.pi, TWO_PI) - np.pi
    gaps = ring_gaps(psi)
    assert np.all(disp <= 0.5 * gaps + 1e-12) and np.all(disp >= -0.5 * np.roll(gaps, 1) - 1e-12)
    vel = np.mod(psi - prev + np.pi, TWO_PI) - np.pi
    step = K_PSI * DT * (m - np.roll(m, 1)) + beta * vel
    if np.all(np.abs(step) <= 0.5 * np.minimum(gaps, np.roll(gaps, 1))):  # guard idle
        np.testing.assert_allclose(disp, step, atol=1e-12)
        assert disp.sum() == pytest.approx(beta * vel.sum(), abs=1e-11)  # Σ (m_i − m_{i−1}) = 0


def test_momentum_trajectories_keep_order_with_random_workloads_and_anchors():
    """Many steps, the momentum carried from step to step, adversarial workloads each step
    (random, one sector heavy, or all mass in one sector), sometimes an anchor: order holds."""
    rng = np.random.default_rng(7)
    for trial in range(200):
        n = int(rng.integers(2, 40))
        psi = np.sort(rng.uniform(0, TWO_PI, n)) if trial % 3 else np.sort(rng.uniform(1.0, 1.2, n))
        prev = psi.copy()
        beta = float(rng.choice([0.5, 0.9, 0.99, rng.uniform(0, 1)]))
        anchor = int(rng.integers(n)) if trial % 4 == 0 else None
        for t in range(60):
            kind = rng.integers(3)
            m = (rng.uniform(0, 10, n) if kind == 0 else
                 np.where(np.arange(n) == rng.integers(n), 50.0, 1.0) if kind == 1 else
                 np.eye(n)[rng.integers(n)] * 100.0)
            a = anchor if t < 30 else None
            new = momentum_step(psi, prev, m, K_PSI, DT, beta, anchor=a)
            unwrap_ring(new)  # raises if the order broke
            assert np.all(ring_gaps(new) >= -1e-12), (trial, t)
            if a is not None:
                assert abs(np.mod(new[a] - psi[a] + np.pi, TWO_PI) - np.pi) < 1e-12  # (unwrap's rounding)
            psi, prev = new, psi


def test_momentum_keeps_order_on_a_domain_with_holes():
    """The real workloads (detours included) from bars bunched in one place, any momentum."""
    f = WorkloadField(MIX, paper_density, 12, 0.005)
    rng = np.random.default_rng(3)
    for beta in (0.5, momentum_beta(K_PSI, DT, linearised_lambda_min(f.marginal_density(TWO_PI * np.arange(12) / 12))), 0.99):
        psi = np.sort(rng.uniform(2.0, 2.3, 12))
        prev = np.mod(psi + rng.normal(0, 0.5, 12), TWO_PI)
        for _ in range(150):
            new = momentum_step(psi, prev, f.sector_workloads(psi), K_PSI, DT, beta)
            unwrap_ring(new)
            assert np.all(ring_gaps(new) >= -1e-12)
            psi, prev = new, psi


# -- O(N) instead of O(N²) ------------------------------------------------------------------------
def rounds_to(psi0, workloads, beta, tol=1.005, max_iter=5000):
    p, prev = psi0.copy(), psi0.copy()
    bad = -1
    for t in range(max_iter):
        m = workloads(p)
        if imbalance(m) > tol:
            bad = t
        elif t - bad > 50:
            return bad + 1
        p, prev = momentum_step(p, prev, m, K_PSI, DT, beta), p
    return None


def test_rebalancing_after_a_quarter_fails_takes_o_n_rounds():
    """A quarter of the ring (one block) fails at a balanced partition of a domain with holes:
    eq. 5 needs ~N² rounds, the momentum step ~N (here ≤ 4 N_A and ≥ 3× fewer than eq. 5 at N = 24)."""
    f = WorkloadField(MIX, paper_density, 24, 0.005)
    out = {}
    for n in (12, 24):
        run = balance_partition(f.sector_workloads, TWO_PI * np.arange(n) / n, K_PSI, DT, 1 + 1e-9, 5000)
        surv = remove_bars(run.psi, range(n - n // 4, n))
        na = surv.size
        bal = balance_partition(f.sector_workloads, TWO_PI * np.arange(na) / na, K_PSI, DT, 1.001, 5000).psi
        beta = momentum_beta(K_PSI, DT, linearised_lambda_min(f.marginal_density(bal)))  # what the map says
        out[n] = (rounds_to(surv, f.sector_workloads, 0.0), rounds_to(surv, f.sector_workloads, beta))
        print(f"N = {n} → {na}: eq. 5 {out[n][0]} rounds, momentum {out[n][1]} rounds")
        assert out[n][1] is not None and out[n][1] <= 4 * na
    assert 3 * out[24][1] <= out[24][0]
    assert out[24][0] / out[12][0] > 3.0 and out[24][1] / out[12][1] < 3.0  # N² against N
