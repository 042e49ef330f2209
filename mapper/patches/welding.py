"""Steps 3 and 4: local partial welding (paper eq. lwe) and global partial welding (eq. eg).

fit_disk_automorphism : Θ*_uv = argmin_{Θ ∈ Aut(D)} Σ_p w_p |h_u(p) − Θ(h_v(p))|² over the
                        interface γ_uv (nonlinear least squares in φ and a, the paper's eq. lwe).
compose_ring          : Θ*_{1→l} = Θ*_{1,2} ∘ … ∘ Θ*_{l−1,l} and U(p) around a hole (eq. unim).
normal_equations      : one piece's share of the normal equations of E_g (eq. eg), built from its
                        own interface values and the ones its neighbours sent.
solve_similarities    : the linear least squares for T_k(z) = α_k z + γ_k, T_0 = id, solved
                        directly (everything gathered) — the check for …
distributed_similarities : … the same system solved by block-Jacobi-preconditioned conjugate
                        gradients in which a piece only ever receives its neighbours' current
                        (α_j, γ_j) (one round per matrix product) plus two scalar sums per
                        iteration (consensus reductions); ours, the paper says "solved efficiently".
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import least_squares

from poricov.mapper.normalize import disk_automorphism

from .messages import Ledger, NormalEquations, PartialSums, SimilarityEstimate, sorted_by_sender


def compose_automorphisms(first: tuple[float, complex], second: tuple[float, complex]) -> tuple[float, complex]:
    """(φ, a) of first ∘ second, each (φ, a) the automorphism Θ(z) = e^{iφ} (z − a) / (1 − ā z)
    (poricov.mapper.normalize.disk_automorphism(z, a, φ)), by composing their 2×2 matrices."""
    def mat(t):
        phi, a = t
        e = np.exp(1j * phi / 2)
        return np.array([[e, -e * a], [-np.conj(a) / e, 1 / e]])

    m = mat(first) @ mat(second)
    # normalise to the form e^{iφ/2}[[1, −a], [−ā e^{-iφ}..]]: a = −m01/m00, e^{iφ} = m00/m11
    a = -m[0, 1] / m[0, 0]
    phi = float(np.angle(m[0, 0] / m[1, 1]))
    return phi, complex(a)


def fit_disk_automorphism(target: np.ndarray, source: np.ndarray, weights: np.ndarray | None = None) -> tuple[float, complex, float]:
    """(φ, a, residual): the Θ ∈ Aut(D) minimising Σ w |target − Θ(source)|² (paper eq. lwe).

    target, source : (q,) complex, h_u(p) and h_v(p) at the interface vertices p.
    weights        : (q,) arc-length weights ds(p) (default 1).
    residual       : the minimised Σ w |·|².
    """
    target, source = np.asarray(target, complex), np.asarray(source, complex)
    w = np.ones(target.size) if weights is None else np.asarray(weights, float)
    sw = np.sqrt(w)
    # start: the best rotation (a = 0)
    phi0 = float(np.angle(np.sum(w * target * np.conj(source))))

    def squash(p):  # a = q / √(1 + |q|²) keeps |a| < 1 for every q ∈ C
        q = complex(p[1], p[2])
        return q / np.sqrt(1 + abs(q) ** 2)

    def res(p):
        a = squash(p)
        d = sw * (target - disk_automorphism(source, a, p[0]))
        return np.concatenate([d.real, d.imag])

    sol = least_squares(res, x0=[phi0, 0.0, 0.0], method="lm", xtol=1e-15, ftol=1e-15, gtol=1e-15, max_nfev=2000)
    phi, a = float(np.angle(np.exp(1j * sol.x[0]))), squash(sol.x)
    return phi, a, float(np.sum(res(sol.x) ** 2))


def compose_ring(thetas: list[tuple[float, complex]]) -> list[tuple[float, complex]]:
    """Θ*_{1→l} for l = 1..L given Θ*_{l,l+1} (l = 1..L−1): identity first (eq. unim)."""
    out = [(0.0, 0j)]
    for t in thetas:
        out.append(compose_automorphisms(out[-1], t))
    return out


# --- eq. eg ---------------------------------------------------------------------------------

def normal_equations(piece: int, pairs: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]) -> NormalEquations:
    """Piece i's rows of the normal equations of E_g.

    pairs : for each neighbour j: (j, f_i(p), f_j(p), w(p)) over the shared interface, complex
            values and arc-length weights. E_g = Σ_{(i,j)} Σ_p w |α_i a + γ_i − α_j b − γ_j|²
            with a = f_i(p), b = f_j(p); d/d conj(x_i) gives the rows of piece i:
            N_ii = Σ w φ̄ φᵀ, N_ij = −Σ w φ̄ ψᵀ, φ = (a, 1), ψ = (b, 1).
    """
    blocks, values = [], []
    Nii = np.zeros((2, 2), complex)
    for j, a, b, w in sorted(pairs, key=lambda t: t[0]):
        phi = np.stack([a, np.ones_like(a)])
        psi = np.stack([b, np.ones_like(b)])
        Nii += (phi.conj() * w) @ phi.T
        Nij = -(phi.conj() * w) @ psi.T
        blocks.append((piece, j))
        values.append(Nij)
    blocks.insert(0, (piece, piece))
    values.insert(0, Nii)
    vals = np.array([[v.ravel().real, v.ravel().imag] for v in values]).transpose(0, 2, 1).reshape(len(values), 8)
    return NormalEquations(piece, np.array(blocks, dtype=np.int64), vals, np.zeros(4))


def _block(v: np.ndarray) -> np.ndarray:
    return (v[0::2] + 1j * v[1::2]).reshape(2, 2)


def _assemble(msgs, n_pieces):
    N = np.zeros((2 * n_pieces, 2 * n_pieces), complex)
    for m in sorted_by_sender(msgs):
        for (i, j), v in zip(m.blocks, m.values):
            N[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] += _block(v)
    return N


def solve_similarities(msgs, n_pieces: int) -> np.ndarray:
    """(n_pieces, 2) complex (α_k, γ_k) minimising E_g with T_0 = id, from all pieces' rows."""
    N = _assemble(msgs, n_pieces)
    x = np.zeros(2 * n_pieces, complex)
    x[0] = 1.0
    free = np.arange(2, 2 * n_pieces)
    x[free] = np.linalg.solve(N[np.ix_(free, free)], -N[free, :2] @ x[:2])
    return x.reshape(n_pieces, 2)


def distributed_similarities(msgs, n_pieces: int, ledger: Ledger | None = None, tol: float = 1e-14,
                             max_iter: int = 500) -> tuple[np.ndarray, int]:
    """((n_pieces, 2) complex (α_k, γ_k), iterations): E_g's normal equations by preconditioned CG
    where piece i holds only its own rows (N_ii, N_ij for neighbours j) and its own x_i.

    Per iteration: one neighbour round (each piece sends its search direction block to its
    neighbours, SimilarityEstimate) and one reduction round of two scalars (PartialSums).
    """
    rows = {m.sender: m for m in msgs}
    blocks = {i: [(int(j), _block(v)) for (_, j), v in zip(rows[i].blocks, rows[i].values)] for i in rows}
    pieces = list(range(1, n_pieces))  # piece 0 is the fixed frame T_0 = id

    def neighbour_round(vec: dict) -> dict:
        """y_i = Σ_j N_ij v_j for the free pieces (v_0 = 0): pieces send v_j to neighbours."""
        sent = [SimilarityEstimate(i, np.array([vec[i][0].real, vec[i][0].imag, vec[i][1].real, vec[i][1].imag]))
                for i in pieces]
        if ledger is not None:
            sent = ledger.exchange("global welding (eq. eg): CG neighbour values", sent)
        got = {m.sender: np.array([m.value[0] + 1j * m.value[1], m.value[2] + 1j * m.value[3]]) for m in sent}
        got[0] = np.zeros(2, complex)
        return {i: sum((Nij @ got[j] for j, Nij in blocks[i]), np.zeros(2, complex)) for i in pieces}

    def reduce(values: dict) -> complex:
        sent = [PartialSums(i, np.array([values[i].real, values[i].imag])) for i in pieces]
        if ledger is not None:
            sent = ledger.exchange("global welding (eq. eg): CG sums", sent)
        tot = 0j
        for m in sorted_by_sender(sent):
            tot += m.values[0] + 1j * m.values[1]
        return tot

    x0 = np.array([1.0, 0.0], complex)
    if not pieces:  # one piece (one hole's annulus): its frame is the fixed one, nothing to solve
        return x0[None, :].copy(), 0
    # b_i = −N_i0 x_0 (known to neighbours of piece 0 only)
    b = {i: -sum((Nij @ x0 for j, Nij in blocks[i] if j == 0), np.zeros(2, complex)) for i in pieces}
    Minv = {i: np.linalg.inv(dict(blocks[i])[i]) for i in pieces}
    x = {i: np.zeros(2, complex) for i in pieces}
    r = dict(b)
    z = {i: Minv[i] @ r[i] for i in pieces}
    p = dict(z)
    rz = reduce({i: np.vdot(r[i], z[i]) for i in pieces})
    bnorm = np.sqrt(abs(reduce({i: np.vdot(b[i], b[i]) for i in pieces})))
    it = 0
    for it in range(1, max_iter + 1):
        Ap = neighbour_round(p)
        alpha = rz / reduce({i: np.vdot(p[i], Ap[i]) for i in pieces})
        for i in pieces:
            x[i] = x[i] + alpha * p[i]
            r[i] = r[i] - alpha * Ap[i]
        rnorm = np.sqrt(abs(reduce({i: np.vdot(r[i], r[i]) for i in pieces})))
        if rnorm <= tol * max(bnorm, 1e-300):
            break
        for i in pieces:
            z[i] = Minv[i] @ r[i]
        rz_new = reduce({i: np.vdot(r[i], z[i]) for i in pieces})
        beta = rz_new / rz
        rz = rz_new
        for i in pieces:
            p[i] = z[i] + beta * p[i]
    out = np.zeros((n_pieces, 2), complex)
    out[0] = x0
    for i in pieces:
        out[i] = x[i]
    return out, it
