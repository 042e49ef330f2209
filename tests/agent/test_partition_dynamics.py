"""Partition dynamics (eq. 5), its step bound, failures and re-linking, and the ISS / N_max
numbers (agent/partition_dynamics.py, agent/iss.py)."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.agent.iss import (
    NMaxExceededError,
    check_n_max,
    cycle_lambda2,
    geometric_constant,
    iss_numbers,
    iss_numbers_for_field,
    min_separation,
)
from poricov.agent.partition import TWO_PI, ring_gaps, unwrap_ring
from poricov.agent.partition_dynamics import (
    balance_partition,
    cycle_lambda_max,
    cycle_laplacian_eigenvalues,
    imbalance,
    partition_step,
    relink_ring,
    remove_bars,
    ring_neighbors,
    stable_step_bound,
    step_stability_number,
)
from poricov.agent.workload import WorkloadField
from poricov.mapper.circles import CircleDomain

FOUR_HOLES = CircleDomain([[0.45, 0.2], [-0.35, 0.4], [-0.3, -0.45], [0.25, -0.55]],
                          [0.12, 0.1, 0.13, 0.09])
# large and small holes, so that at equilibrium some bars go round a hole for N = 3, 6 and 12
MIX = CircleDomain([[0.4, 0.15], [-0.35, 0.4], [-0.3, -0.45], [0.3, -0.5]], [0.25, 0.12, 0.15, 0.1])
K_PSI, DT = 0.2, 1.0  # the paper's gain and iteration (Table I)


def paper_density(p: np.ndarray) -> np.ndarray:
    th = np.arctan2(p[:, 1], p[:, 0])
    return np.exp(np.sin(th) ** 2 + np.cos(th)) + 0.01 * np.hypot(p[:, 0], p[:, 1])


# -- eq. 5 ----------------------------------------------------------------------------------------
def test_partition_step_is_eq_5_with_the_ring_closed():
    psi = np.array([0.5, 2.0, 4.0])
    m = np.array([1.0, 2.0, 3.5])
    out = partition_step(psi, m, k_psi=0.1, dt=0.5)
    np.testing.assert_allclose(out, psi + 0.05 * np.array([1.0 - 3.5, 2.0 - 1.0, 3.5 - 2.0]))


def test_partition_step_wraps_mod_two_pi_and_keeps_the_ring_order():
    psi = np.array([0.01, 2.0, 4.0])
    out = partition_step(psi, np.array([0.0, 1.0, 1.0]), k_psi=0.1, dt=0.5)  # bar 0 moves back
    assert out[0] == pytest.approx(TWO_PI + 0.01 - 0.05)
    assert np.all((out >= 0) & (out < TWO_PI))
    np.testing.assert_allclose(ring_gaps(out).sum(), TWO_PI)


def test_anchor_phase_stays_fixed():
    psi = np.array([0.5, 2.0, 4.0, 5.0])
    out = partition_step(psi, np.array([3.0, 1.0, 2.0, 0.5]), 0.1, 1.0, anchor=2)
    assert out[2] == psi[2]
    assert not np.allclose(out[[0, 1, 3]], psi[[0, 1, 3]])


ring_phases = st.lists(st.floats(0.0, TWO_PI, exclude_max=True), min_size=2, max_size=12).map(
    lambda xs: np.sort(np.array(xs)))


@settings(max_examples=300, deadline=None)
@given(psi=ring_phases, seed=st.integers(0, 2 ** 32 - 1), scale=st.sampled_from([1e-3, 0.1, 10.0]),
       roll=st.integers(0, 11))
def test_partition_step_keeps_order_and_conserves_the_mean_phase(psi, seed, scale, roll):
    psi = np.roll(psi, roll % psi.size)
    m = np.random.default_rng(seed).uniform(0, scale, psi.size)
    pt = unwrap_ring(psi)
    out = partition_step(psi, m, K_PSI, DT)
    new = unwrap_ring(out)  # raises if the ring order broke
    # unwrapped displacement of each bar, taken near the old phase
    disp = np.mod(new - pt + np.pi, TWO_PI) - np.pi
    step = K_PSI * DT * (m - np.roll(m, 1))
    gaps = ring_gaps(psi)
    if np.all(np.abs(step) <= 0.5 * np.minimum(gaps, np.roll(gaps, 1))):  # guard inactive
        np.testing.assert_allclose(disp, step, atol=1e-12)
        assert abs(disp.sum()) < 1e-12  # Σ ψ̇_i = k_ψ Σ (m_i − m_{i−1}) = 0
    assert np.all(ring_gaps(out) >= -1e-12)


# -- step-size stability -------------------------------------------------------------------------
@pytest.mark.parametrize("n", [1, 2, 3, 6, 7, 12])
def test_cycle_spectrum(n):
    lap = 2 * np.eye(n) - np.roll(np.eye(n), 1, axis=1) - np.roll(np.eye(n), -1, axis=1)
    if n == 1:
        lap = np.zeros((1, 1))
    eig = np.sort(np.linalg.eigvalsh(lap))
    np.testing.assert_allclose(cycle_laplacian_eigenvalues(n) if n > 1 else [0.0], eig, atol=1e-12)
    assert cycle_lambda_max(n) == pytest.approx(eig[-1], abs=1e-12)
    if n > 1:
        assert cycle_lambda2(n) == pytest.approx(eig[1], abs=1e-12)


@pytest.mark.parametrize("n", [6, 7])
def test_stable_step_bound_separates_decay_from_growth(n):
    """Uniform disk without holes: m_i = ω gap_i exactly, so eq. 5 is linear; just below the
    bound the worst mode decays, just above it grows."""
    omega = 0.8
    bound = stable_step_bound(K_PSI, omega, n)
    assert step_stability_number(K_PSI, bound, omega, n) == pytest.approx(2.0)
    k = n // 2  # the fastest mode of the cycle
    base = TWO_PI * np.arange(n) / n
    mode = np.cos(TWO_PI * k * np.arange(n) / n)

    def run(dt):
        psi = base + 1e-4 * mode
        for _ in range(60):
            psi = partition_step(psi, omega * ring_gaps(psi), K_PSI, dt, order_guard=False)
        return np.abs(np.mod(unwrap_ring(psi) - base - (unwrap_ring(psi) - base).mean() + np.pi,
                             TWO_PI) - np.pi).max()

    assert run(0.97 * bound) < 1e-4 * 0.8
    assert run(1.03 * bound) > 1e-4 * 1.5


def test_the_papers_step_is_inside_the_bound():
    f = WorkloadField(FOUR_HOLES, paper_density, 6, 0.005)
    assert step_stability_number(K_PSI, DT, f.omega_max, 6) < 2
    assert DT < stable_step_bound(K_PSI, f.omega_max, 12)


# -- convergence with holes -------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fields():
    return {n: WorkloadField(MIX, paper_density, n, 0.005) for n in (3, 6, 12)}


# measured iterations to max m / min m ≤ 1.001 from equal gaps (k_ψ = 0.2, Δt = 1, β = 0.005):
# N = 3: 5, N = 6: 33, N = 12: 126 (on FOUR_HOLES: 4, 26, 96)
@pytest.mark.parametrize("n,max_iter", [(3, 10), (6, 50), (12, 180)])
def test_partition_dynamics_balance_a_domain_with_holes(fields, n, max_iter):
    f = fields[n]
    psi0 = TWO_PI * np.arange(n) / n
    run = balance_partition(f.sector_workloads, psi0, K_PSI, DT, imbalance_tol=1.001,
                            max_iter=max_iter)
    print(f"N = {n}: imbalance ≤ 1.001 after {run.iterations} iterations")
    assert run.converged, (n, run.imbalances[-5:])
    assert run.m.sum() == pytest.approx(f.total_mass, rel=1e-12)
    # detours are on the way: some bar goes round a hole at the balanced partition
    rank, detour, _ = f.geometry.detour_plan(unwrap_ring(run.psi))
    assert detour.any()
    # and it stays balanced (no chattering at a jump of the rule here)
    psi = run.psi
    for _ in range(200):
        psi = partition_step(psi, f.sector_workloads(psi), K_PSI, DT)
    assert imbalance(f.sector_workloads(psi)) < 1.001
    # the order guard never acted: the literal eq. 5 gives the same trajectory
    lit = psi0.copy()
    for _ in range(run.iterations):
        lit = partition_step(lit, f.sector_workloads(lit), K_PSI, DT, order_guard=False)
    np.testing.assert_allclose(lit, run.psi, atol=1e-12)


def test_agents_starting_on_one_phase_spread_out_and_balance(fields):
    f = fields[6]
    run = balance_partition(f.sector_workloads, np.full(6, 1.0), K_PSI, DT, 1.001, 300)
    assert run.converged
    assert np.all(ring_gaps(run.psi) > 0.1)


# -- failures --------------------------------------------------------------------------------------
def test_a_failed_bar_disappears_and_its_predecessor_takes_its_sector(fields):
    f = fields[6]
    g = f.geometry
    psi = TWO_PI * np.arange(6) / 6 + 0.05
    _, detour, delta = g.detour_plan(unwrap_ring(psi))
    # pick a bar that is no candidate of any hole, so removing it changes no rank
    far = np.all(np.abs(delta) > g.alpha[:, -1:] + 0.05, axis=0)
    j = int(np.nonzero(far)[0][0])
    m = f.sector_workloads(psi)
    out = remove_bars(psi, [j])
    np.testing.assert_array_equal(out, np.delete(psi, j))
    m2 = f.sector_workloads(out)
    pred = (j - 1) % 6
    np.testing.assert_allclose(m2[pred if pred < j else pred - 1], m[pred] + m[j], atol=1e-7)
    assert m2.sum() == pytest.approx(f.total_mass, rel=1e-12)


def test_survivors_rebalance_to_the_new_mean_after_three_failures(fields):
    f = fields[6]
    run = balance_partition(f.sector_workloads, TWO_PI * np.arange(6) / 6, K_PSI, DT, 1.001, 200)
    survivors = remove_bars(run.psi, [3, 4, 5])
    after = balance_partition(f.sector_workloads, survivors, K_PSI, DT, 1.001, 200)
    print(f"after failure of 3 agents: balanced in {after.iterations} iterations")
    assert after.converged
    np.testing.assert_allclose(after.m, f.total_mass / 3, rtol=1.5e-3)


def test_ring_relinking():
    alive, links = relink_ring(["a", "b", "c", "d", "e", "f"], ["d", "e", "f"])
    assert alive == ("a", "b", "c")
    assert links == {"a": ("c", "b"), "b": ("a", "c"), "c": ("b", "a")}
    assert ring_neighbors([1, 2, 3, 4])[1] == (4, 2)
    with pytest.raises(ValueError, match="not on the ring"):
        relink_ring(["a", "b"], ["z"])
    with pytest.raises(ValueError, match="leaves no one"):
        remove_bars(np.array([0.0, 1.0]), [0, 1])


# -- ISS numbers and N_max -------------------------------------------------------------------------
def test_iss_numbers_by_hand():
    dom = CircleDomain([[0.5, 0.0], [-0.4, 0.3]], [0.1, 0.2])
    nums = iss_numbers(dom, n_agents=6, beta=0.005, k_psi=0.2, omega_min=0.3, rho_inf=3.5,
                       eps_max=0.05)
    lam2 = 2 * (1 - np.cos(2 * np.pi / 6))  # = 1
    assert nums.lambda2 == pytest.approx(lam2) and lam2 == pytest.approx(1.0)
    assert nums.gamma == pytest.approx(0.2 * 0.3 * lam2)
    c_g = 2 * np.pi * (0.1 ** 2 + 0.2 ** 2)
    assert nums.c_g == pytest.approx(c_g) and geometric_constant(dom) == pytest.approx(c_g)
    assert nums.c_delta == pytest.approx(6 * c_g * 3.5)
    assert nums.ultimate_bound == pytest.approx(6 * c_g * 3.5 * 0.005 / (0.2 * 0.3))
    # d̂_min: holes 0.5 → 0.4 from the rim (1 − 0.5 − 0.1), hole 1 → 0.3; hole-hole √(0.81+0.09) − 0.3
    d_min = min(0.4, 0.3, np.hypot(0.9, 0.3) - 0.3)
    assert nums.d_min == pytest.approx(d_min) and min_separation(dom) == pytest.approx(d_min)
    assert nums.n_max_geometric == pytest.approx(0.5 * d_min / (0.2 * 0.005))
    assert nums.n_max_iss == pytest.approx(nums.gamma * 0.05 / (nums.c_delta * 0.005))
    assert nums.n_max == min(nums.n_max_geometric, nums.n_max_iss)


def test_check_n_max_names_the_binding_geometric_term():
    dom = CircleDomain([[0.5, 0.0], [-0.4, 0.3]], [0.1, 0.2])
    kw = dict(beta=0.25, k_psi=0.2, omega_min=0.3, rho_inf=3.5, eps_max=100.0)
    nums = check_n_max(3, dom, **kw)  # d̂_min = 0.3, r̂_max = 0.2: 0.5·0.3/(0.2·0.25) = 3
    assert nums.binding == "geometric" and nums.n_max_geometric == pytest.approx(3.0)
    with pytest.raises(NMaxExceededError) as err:
        check_n_max(4, dom, **kw)
    e = err.value
    assert isinstance(e, ValueError)
    assert (e.n_agents, e.binding) == (4, "geometric") and e.n_max == pytest.approx(3.0)
    msg = str(e)
    for part in ("N = 4", "N_max = 3", "geometric term", "fewer agents", "at most 3",
                 "smaller β", "β ≤ 0.1875"):
        assert part in msg, (part, msg)


def test_check_n_max_names_the_binding_iss_term():
    dom = CircleDomain([[0.5, 0.0], [-0.4, 0.3]], [0.1, 0.2])
    kw = dict(beta=0.005, k_psi=0.2, omega_min=0.3, rho_inf=3.5, eps_max=0.05)
    nums = iss_numbers(dom, n_agents=4, **kw)
    assert nums.binding == "iss" and not nums.admits
    with pytest.raises(NMaxExceededError) as err:
        check_n_max(4, dom, **kw)
    msg = str(err.value)
    assert err.value.binding == "iss"
    for part in ("N = 4", "ISS term", "ultimate workload error", "ε_max = 0.05", "fewer agents",
                 f"at most {nums.n_max_capacity}", "smaller β", "larger ε_max"):
        assert part in msg, (part, msg)
    # the capacity is consistent with the check, and the advised β admits the agents
    check_n_max(nums.n_max_capacity, dom, **kw)
    with pytest.raises(NMaxExceededError):
        check_n_max(nums.n_max_capacity + 1, dom, **kw)
    check_n_max(4, dom, **{**kw, "beta": nums.beta_max * 0.999})


def test_iss_numbers_for_the_papers_parameters(fields):
    f = fields[6]
    nums = iss_numbers_for_field(f, k_psi=K_PSI, eps_max=0.05)
    assert nums.omega_min == pytest.approx(f.omega_min) and nums.rho_inf == f.density_max
    assert nums.gamma == pytest.approx(K_PSI * f.omega_min * 1.0)
    # the bound C_δ β covers the mass the rule can move at once (first order in β)
    assert nums.c_delta * f.beta >= f.discontinuity_bound
    assert iss_numbers(FOUR_HOLES, n_agents=1, beta=0.005, k_psi=0.2, omega_min=0.2, rho_inf=3.5,
                       eps_max=0.05).n_max_iss == np.inf
