"""Leader-following consensus on the virtual centre c* of Ξ (Prop. 3.1, claim 1).

Leaders — agents whose region touches the outer circle — know c*; every other agent repeats
ĉ_j ← (deg_j + 1)⁻¹ (ĉ_j + Σ_{l∈N_j} ĉ_l) with the leaders pinned at c*.

The paper says c* "propagates across the connected graph within finite steps D_G". It does not:
the followers' error obeys e ← M e with M = (D_F + I)⁻¹ (I + A_FF), a nonnegative matrix whose
spectral radius is < 1 when every follower has a path to a leader, and > 0 whenever there is a
follower. So the error decays geometrically, at rate `convergence_rate(...)`, and is not zero
after D_G rounds (on a path of n followers behind one leader the rate is close to 1 − c/n²).
Report the residual; run until it is below a tolerance.
"""
from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order

Adjacency = np.ndarray | sp.spmatrix | sp.sparray | Sequence[Iterable[int]]
"""(n, n) 0/1 matrix (dense or sparse; the diagonal is ignored) or, per agent, its neighbours' indices."""


def _adjacency(adjacency: Adjacency, n: int) -> sp.csr_array:
    if sp.issparse(adjacency):
        a = sp.csr_array(adjacency, dtype=float)
    elif isinstance(adjacency, np.ndarray) and adjacency.ndim == 2:
        a = sp.csr_array(adjacency.astype(float))
    else:
        rows, cols = [], []
        lists = list(adjacency)
        if len(lists) != n:
            raise ValueError(f"adjacency lists give {len(lists)} agents but values has {n}.")
        for j, nbrs in enumerate(lists):
            for l in nbrs:
                rows.append(j)
                cols.append(int(l))
        if cols and (min(cols) < 0 or max(cols) >= n):
            raise ValueError(f"adjacency lists name agents outside 0..{n - 1}.")
        a = sp.csr_array((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    if a.shape != (n, n):
        raise ValueError(f"adjacency must be ({n}, {n}) for {n} agents, got {a.shape}.")
    a = a.tolil()
    a.setdiag(0)
    a = sp.csr_array(a)
    a.eliminate_zeros()
    a.data[:] = 1.0  # an edge is an edge, whatever weight was stored
    return a


def _leader_mask(leaders: Sequence[int] | np.ndarray, n: int) -> np.ndarray:
    arr = np.asarray(leaders)
    if arr.dtype == bool:
        if arr.shape != (n,):
            raise ValueError(f"a boolean leader mask must have shape ({n},), got {arr.shape}.")
        return arr.copy()
    idx = arr.astype(np.int64).reshape(-1)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"leader indices must be in 0..{n - 1}, got {idx.tolist()}.")
    mask = np.zeros(n, dtype=bool)
    mask[idx] = True
    return mask


def _inputs(values, adjacency, leaders, c_star):
    x = np.array(values, dtype=float)
    if x.ndim != 2:
        raise ValueError(f"values must be (n, d) estimates of the centre, got shape {x.shape}.")
    c = np.asarray(c_star, dtype=float).reshape(-1)
    if c.shape != (x.shape[1],):
        raise ValueError(f"c_star must have shape ({x.shape[1]},), got {c.shape}.")
    return x, _adjacency(adjacency, x.shape[0]), _leader_mask(leaders, x.shape[0]), c


def consensus_step(values: np.ndarray, adjacency: Adjacency, leaders: Sequence[int] | np.ndarray,
                   c_star: np.ndarray) -> np.ndarray:
    """One synchronous round: followers average themselves with their neighbours, leaders hold c*.

    values : (n, d) current estimates ĉ_j (d = 2 in Ξ); adjacency : see `Adjacency`;
    leaders : indices or an (n,) boolean mask; c_star : (d,). Returns the new (n, d) estimates.
    A leader's entry is c* both as input to its neighbours and as output, whatever `values` held.
    """
    x, a, lead, c = _inputs(values, adjacency, leaders, c_star)
    return _step(x, a, lead, c, 1.0 / (np.asarray(a.sum(axis=1)).reshape(-1) + 1.0))


def _step(x: np.ndarray, a: sp.csr_array, lead: np.ndarray, c: np.ndarray, inv_deg1: np.ndarray) -> np.ndarray:
    x = x.copy()
    x[lead] = c
    new = inv_deg1[:, None] * (x + a @ x)  # ĉ_j ← (deg_j + 1)⁻¹ (ĉ_j + Σ_l ĉ_l)
    new[lead] = c
    return new


def consensus_residual(values: np.ndarray, c_star: np.ndarray) -> float:
    """max_j |ĉ_j − c*| (Euclidean norm per agent)."""
    x = np.asarray(values, dtype=float)
    return float(np.max(np.linalg.norm(x - np.asarray(c_star, dtype=float).reshape(1, -1), axis=1), initial=0.0))


def unreachable_followers(adjacency: Adjacency, leaders: Sequence[int] | np.ndarray, n: int) -> np.ndarray:
    """Indices of followers with no path from any leader (they never learn c*).

    Information flows along edges j → l meaning "l listens to j" (A[l, j] ≠ 0), so for a
    symmetric adjacency this is just "not in a component with a leader".
    """
    a = _adjacency(adjacency, n)
    lead = _leader_mask(leaders, n)
    if not lead.any():
        return np.arange(n)
    # super-source n → every leader; flow follows A^T (l listens to j: edge j → l)
    g = sp.bmat([[a.T, sp.csr_array((n, 1))], [sp.csr_array(lead[None, :].astype(float)), sp.csr_array((1, 1))]],
                format="csr")
    reached = breadth_first_order(g, n, directed=True, return_predecessors=False)
    seen = np.zeros(n + 1, dtype=bool)
    seen[reached] = True
    return np.flatnonzero(~seen[:n])


def iteration_matrix(adjacency: Adjacency, leaders: Sequence[int] | np.ndarray, n: int) -> np.ndarray:
    """M = (D_F + I)⁻¹ (I + A_FF): the followers' error map e ← M e (dense, followers × followers)."""
    a = _adjacency(adjacency, n).toarray()
    lead = _leader_mask(leaders, n)
    f = ~lead
    deg = a.sum(axis=1)
    return (np.eye(int(f.sum())) + a[np.ix_(f, f)]) / (deg[f] + 1.0)[:, None]


def convergence_rate(adjacency: Adjacency, leaders: Sequence[int] | np.ndarray, n: int) -> float:
    """Spectral radius of the followers' error map: the asymptotic per-round residual ratio.

    < 1 iff every follower is reachable from a leader; 0 only when there are no followers.
    """
    m = iteration_matrix(adjacency, leaders, n)
    if m.size == 0:
        return 0.0
    return float(np.max(np.abs(np.linalg.eigvals(m))))


def run_consensus(values: np.ndarray, adjacency: Adjacency, leaders: Sequence[int] | np.ndarray,
                  c_star: np.ndarray, tol: float = 1e-9, max_rounds: int = 10_000
                  ) -> tuple[np.ndarray, int, np.ndarray]:
    """Iterate `consensus_step` until the residual is ≤ tol or max_rounds rounds have run.

    Returns (values (n, d), rounds run, residual history (rounds + 1,)): history[0] is the
    residual of the input with the leaders already set to c*, history[k] after k rounds.
    Convergence is geometric, not finite (see the module docstring); the caller checks the last
    residual against tol. Raises ValueError if some follower cannot reach a leader, since then the
    iteration would never converge.
    """
    if not (tol >= 0 and np.isfinite(tol)):
        raise ValueError(f"tol must be a finite number >= 0, got {tol!r}.")
    if int(max_rounds) != max_rounds or max_rounds < 0:
        raise ValueError(f"max_rounds must be an integer >= 0, got {max_rounds!r}.")
    x, a, lead, c = _inputs(values, adjacency, leaders, c_star)
    stuck = unreachable_followers(a, lead, x.shape[0])
    if stuck.size:
        raise ValueError(
            f"agents {stuck.tolist()} have no path to a leader (leaders: {np.flatnonzero(lead).tolist()}); "
            "the virtual-centre consensus cannot converge."
        )
    inv_deg1 = 1.0 / (np.asarray(a.sum(axis=1)).reshape(-1) + 1.0)
    x[lead] = c
    history = [consensus_residual(x, c)]
    rounds = 0
    while history[-1] > tol and rounds < max_rounds:
        x = _step(x, a, lead, c, inv_deg1)
        rounds += 1
        history.append(consensus_residual(x, c))
    return x, rounds, np.asarray(history)
