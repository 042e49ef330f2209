"""Virtual-centre consensus (Prop. 3.1): leaders pinned, geometric (not finite-time) convergence."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.agent.consensus import (
    consensus_residual,
    consensus_step,
    convergence_rate,
    iteration_matrix,
    run_consensus,
    unreachable_followers,
)

C_STAR = np.array([0.1, -0.2])


def path_graph(n: int) -> np.ndarray:
    a = np.zeros((n, n))
    i = np.arange(n - 1)
    a[i, i + 1] = a[i + 1, i] = 1
    return a


def ring_graph(n: int) -> np.ndarray:
    a = path_graph(n)
    a[0, n - 1] = a[n - 1, 0] = 1
    return a


def test_one_step_by_hand():
    # path 0 - 1 - 2, leader 0 knows c* = (1, 1), followers start at the origin
    c = np.array([1.0, 1.0])
    out = consensus_step(np.zeros((3, 2)), path_graph(3), [0], c)
    np.testing.assert_allclose(out, [[1.0, 1.0], [1 / 3, 1 / 3], [0.0, 0.0]])
    out2 = consensus_step(out, path_graph(3), [0], c)
    np.testing.assert_allclose(out2, [[1.0, 1.0], [(1 + 1 / 3 + 0) / 3] * 2, [(0 + 1 / 3) / 2] * 2])


def test_a_leader_holding_a_wrong_value_is_treated_as_c_star():
    vals = np.array([[5.0, 5.0], [0.0, 0.0]])
    out = consensus_step(vals, path_graph(2), [0], np.zeros(2))
    np.testing.assert_allclose(out, np.zeros((2, 2)))


def test_adjacency_forms_agree():
    rng = np.random.default_rng(0)
    vals = rng.normal(size=(5, 2))
    dense = ring_graph(5)
    lists = [np.flatnonzero(row).tolist() for row in dense]
    a = consensus_step(vals, dense, [2], C_STAR)
    np.testing.assert_array_equal(a, consensus_step(vals, sp.csr_matrix(dense), [2], C_STAR))
    np.testing.assert_array_equal(a, consensus_step(vals, lists, [2], C_STAR))
    mask = np.zeros(5, bool)
    mask[2] = True
    np.testing.assert_array_equal(a, consensus_step(vals, dense, mask, C_STAR))
    # a self-loop or a weight is not an extra neighbour
    weighted = 3.0 * dense + np.eye(5)
    np.testing.assert_array_equal(a, consensus_step(vals, weighted, [2], C_STAR))


@pytest.mark.parametrize("graph, leaders", [(path_graph(8), [0]), (ring_graph(9), [0, 4]), (path_graph(12), [5])])
def test_residual_decays_geometrically_at_the_spectral_rate_and_leaders_never_move(graph, leaders):
    n = graph.shape[0]
    rng = np.random.default_rng(1)
    x = rng.uniform(-1, 1, (n, 2))
    x[leaders] = C_STAR
    res = [consensus_residual(x, C_STAR)]
    for _ in range(400):
        x = consensus_step(x, graph, leaders, C_STAR)
        assert np.array_equal(x[leaders], np.tile(C_STAR, (len(leaders), 1)))  # pinned, bit for bit
        res.append(consensus_residual(x, C_STAR))
    res = np.array(res)
    rate = convergence_rate(graph, leaders, n)
    assert 0.0 < rate < 1.0
    assert np.all(np.diff(res) <= 1e-15)  # a convex combination never increases the max error
    # geometric: late ratios settle at the spectral radius of the followers' error map
    k = int(np.flatnonzero(res > 1e-11)[-1])  # above round-off; then the slowest mode dominates
    assert k > 60
    ratios = res[k - 20:k + 1] / res[k - 21:k]
    np.testing.assert_allclose(ratios, rate, rtol=2e-3)
    assert res[k] <= res[0] * rate ** k * 50  # C ρ^k with a modest constant


def test_not_finite_time_the_residual_is_not_zero_after_diameter_rounds():
    # the paper claims exact agreement after D_G rounds; on a path it is far from it
    n = 10  # leader 0, diameter 9
    x = np.zeros((n, 2))
    _, rounds, hist = run_consensus(x, path_graph(n), [0], C_STAR, tol=0.0, max_rounds=n - 1)
    assert rounds == n - 1
    assert hist[n - 1] > 0.5 * hist[0]
    _, rounds, hist = run_consensus(x, path_graph(n), [0], C_STAR, tol=1e-10)
    assert hist[-1] <= 1e-10 < hist[-2]
    assert rounds > 20 * n  # many more rounds than D_G


def test_run_consensus_reports_rounds_and_history():
    x0 = np.random.default_rng(2).normal(size=(6, 2))
    vals, rounds, hist = run_consensus(x0, ring_graph(6), [0], C_STAR, tol=1e-8)
    assert hist.shape == (rounds + 1,)
    assert hist[-1] == consensus_residual(vals, C_STAR) <= 1e-8 < hist[-2]
    np.testing.assert_allclose(vals, np.tile(C_STAR, (6, 1)), atol=1e-8)
    # stopped by max_rounds, not by tol
    _, r, h = run_consensus(x0, ring_graph(6), [0], C_STAR, tol=1e-30, max_rounds=7)
    assert r == 7 and h.size == 8 and h[-1] > 1e-30
    # all leaders: done before the first round
    v, r, h = run_consensus(x0, ring_graph(6), np.arange(6), C_STAR)
    assert r == 0 and h.tolist() == [0.0] and np.all(v == C_STAR)


def test_c_star_is_a_fixed_point():
    x = np.tile(C_STAR, (7, 1))
    np.testing.assert_array_equal(consensus_step(x, ring_graph(7), [3], C_STAR), x)


def test_unreachable_followers_are_refused():
    a = path_graph(4)
    a[1, 2] = a[2, 1] = 0  # {0, 1} | {2, 3}
    assert unreachable_followers(a, [0], 4).tolist() == [2, 3]
    with pytest.raises(ValueError, match=r"agents \[2, 3\] have no path to a leader"):
        run_consensus(np.zeros((4, 2)), a, [0], C_STAR)
    with pytest.raises(ValueError, match="no path to a leader"):
        run_consensus(np.zeros((4, 2)), path_graph(4), [], C_STAR)
    assert convergence_rate(a, [0], 4) == pytest.approx(1.0)


def test_directed_reachability_follows_who_listens_to_whom():
    # A[l, j] = 1: l listens to j. 1 listens to leader 0, 2 listens to 1; 0 listens to nobody
    a = np.zeros((3, 3))
    a[1, 0] = a[2, 1] = 1
    assert unreachable_followers(a, [0], 3).size == 0
    assert unreachable_followers(a.T, [0], 3).tolist() == [1, 2]


def test_iteration_matrix_by_hand():
    m = iteration_matrix(path_graph(3), [0], 3)
    np.testing.assert_allclose(m, [[1 / 3, 1 / 3], [1 / 2, 1 / 2]])


def test_bad_inputs():
    with pytest.raises(ValueError, match="c_star"):
        consensus_step(np.zeros((3, 2)), path_graph(3), [0], np.zeros(3))
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        consensus_step(np.zeros((4, 2)), path_graph(3), [0], np.zeros(2))
    with pytest.raises(ValueError, match="leader indices"):
        consensus_step(np.zeros((3, 2)), path_graph(3), [3], np.zeros(2))
    with pytest.raises(ValueError, match="tol"):
        run_consensus(np.zeros((3, 2)), path_graph(3), [0], np.zeros(2), tol=-1)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 12),
    extra=st.lists(st.tuples(st.integers(0, 11), st.integers(0, 11)), max_size=20),
    n_leaders=st.integers(1, 3),
    seed=st.integers(0, 10**6),
)
def test_property_connected_graphs_converge_with_leaders_fixed(n, extra, n_leaders, seed):
    rng = np.random.default_rng(seed)
    a = np.zeros((n, n))
    perm = rng.permutation(n)  # a random spanning path keeps the graph connected
    for i in range(n - 1):
        a[perm[i], perm[i + 1]] = a[perm[i + 1], perm[i]] = 1
    for i, j in extra:
        if i < n and j < n and i != j:
            a[i, j] = a[j, i] = 1
    leaders = rng.choice(n, size=min(n_leaders, n), replace=False)
    x0 = rng.normal(size=(n, 2))
    vals, rounds, hist = run_consensus(x0, a, leaders, C_STAR, tol=1e-9, max_rounds=200_000)
    assert hist[-1] <= 1e-9
    assert np.all(np.diff(hist) <= 1e-15)
    assert np.array_equal(vals[leaders], np.tile(C_STAR, (leaders.size, 1)))
    assert convergence_rate(a, leaders, n) < 1.0
