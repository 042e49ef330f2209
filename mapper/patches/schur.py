"""Domain-decomposed solves of a sparse SPD system A = Σ_p A_p assembled from patch matrices,
by the interface Schur complement (ours: the exchange the paper's per-patch solves need).

Each patch p owns the unknowns that occur in no other patch (its private unknowns P_p) and
shares the rest (interface unknowns Γ, plus any unknowns the caller keeps, e.g. the surface
boundary). A patch factorises its private block once and sends its Schur complement
S_p = A_SS − A_SP A_PP⁻¹ A_PS onto its interface unknowns; because the global Schur complement
onto Γ is Σ_p S_p (each private block couples only to its own patch), the interface system is
exact, and back-substitution in each patch gives the global solution to rounding. The largest
factorisation is one patch's private block, not the whole mesh. Sums over patches are taken in
ascending patch id (poricov.mapper.patches.messages.sorted_by_sender), so the result is bitwise the same
whatever the order contributions arrive in.
"""
from __future__ import annotations

import time

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from poricov.mapper.dirichlet_to_neumann import schur_complement

from .messages import InterfaceSolution, Ledger, SchurContribution, sorted_by_sender

# Columns of A_PS solved per batch when forming a patch's Schur complement.
_BATCH = 512
# From this many private unknowns a patch's Schur complement comes from one partial factorisation.
_PARTIAL_FACTOR_FROM = 2000


class _PatchFactor:
    """One patch's private-block factorisation and its Schur complement onto its shared unknowns."""

    def __init__(self, pid: int, dofs: np.ndarray, A: sp.spmatrix, shared_mask: np.ndarray, with_matrix: bool = True):
        self.id = pid
        self.dofs = dofs
        self.S_idx = np.flatnonzero(shared_mask)
        self.P_idx = np.flatnonzero(~shared_mask)
        A = A.tocsr()
        self.A_PS = A[self.P_idx][:, self.S_idx].tocsc()
        self.A_SP = A[self.S_idx][:, self.P_idx].tocsr()
        self.A_SS = A[self.S_idx][:, self.S_idx]
        t0 = time.perf_counter()
        self._lu, self.S = None, None
        if with_matrix and self.P_idx.size >= _PARTIAL_FACTOR_FROM and self.S_idx.size:
            # one partial factorisation with the shared unknowns last (poricov.mapper.dirichlet_to_neumann) instead of
            # |S| dense solves: measured ~10× faster on 8k–70k-unknown patches
            try:
                S, solver = schur_complement(A, self.P_idx, self.S_idx)
                self._lu, self.S = solver, S
            except RuntimeError:  # private block not connected: the batched route below
                pass
        if self._lu is None and self.P_idx.size:
            self._lu = spla.splu(A[self.P_idx][:, self.P_idx].tocsc(), permc_spec="MMD_AT_PLUS_A",
                                 diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
        if with_matrix and self.S is None:
            self.S = self._schur()
        self.seconds = time.perf_counter() - t0

    @property
    def unknowns(self) -> int:
        """Unknowns of the largest solve this patch does (its private block)."""
        return int(self.P_idx.size)

    def solve_private(self, rhs: np.ndarray) -> np.ndarray:
        if self._lu is None:
            return np.zeros((0,) + rhs.shape[1:])
        return self._lu.solve(np.ascontiguousarray(rhs, dtype=float))

    def _schur(self) -> np.ndarray:
        S = self.A_SS.toarray()
        if self._lu is None:
            return S
        nz = np.flatnonzero(np.diff(self.A_PS.indptr) > 0)
        for start in range(0, nz.size, _BATCH):
            cols = nz[start : start + _BATCH]
            X = self.solve_private(self.A_PS[:, cols].toarray())
            S[:, cols] -= self.A_SP @ X
        return 0.5 * (S + S.T)


def solve_inputs(b, fixed, fixed_values, gamma_pos: np.ndarray):
    """A solve's right-hand side as (n, c) columns (and whether it was one vector), the fixed
    unknowns' interface positions and their values (zero if not given)."""
    b = np.asarray(b, dtype=float)
    vec = b.ndim == 1
    B = b[:, None] if vec else b
    c = B.shape[1]
    fixed = np.zeros(0, np.int64) if fixed is None else np.asarray(fixed, dtype=np.int64)
    fpos = gamma_pos[fixed]
    if np.any(fpos < 0):
        raise ValueError("solve: fixed unknowns must be interface unknowns (pass them as `kept`).")
    xf = np.zeros((fixed.size, c)) if fixed_values is None else np.asarray(fixed_values, float).reshape(fixed.size, c)
    return B, vec, c, fpos, xf


class DecomposedSystem:
    """A = Σ_p A_p (+ diag(interface_shift) on interface unknowns), solved patch by patch.

    n          : number of global unknowns.
    patch_dofs : per patch, (n_p,) int64 ascending global unknown ids of its local matrix.
    patch_mats : per patch, (n_p, n_p) sparse symmetric local matrix (rows/cols in patch_dofs order).
    kept       : global unknown ids that must be interface unknowns even if only one patch has
                 them (e.g. the surface boundary, to take a Schur complement onto it).
    ledger     : where the exchanged messages are counted (optional).
    shift      : (n,) diagonal added once to the global matrix (e.g. Levenberg–Marquardt damping):
                 into the private blocks by their patch, onto the interface matrix after assembly.
    """

    def __init__(self, n: int, patch_dofs, patch_mats, kept: np.ndarray | None = None, ledger: Ledger | None = None,
                 stage: str = "schur", shift: np.ndarray | None = None):
        shared = self._layout(n, patch_dofs, kept)
        self.ledger = ledger
        self.stage = stage
        if shift is not None:
            shift = np.asarray(shift, dtype=float)
            patch_mats = [A + sp.diags(np.where(shared[d], 0.0, shift[d])) for d, A in zip(self.patch_dofs, patch_mats)]
        self.factors = [_PatchFactor(p, d, A, shared[d]) for p, (d, A) in enumerate(zip(self.patch_dofs, patch_mats))]
        msgs = [SchurContribution(f.id, f.dofs[f.S_idx], f.S, np.zeros((f.S_idx.size, 0))) for f in self.factors]
        if ledger is not None:
            msgs = ledger.exchange(stage + ": Schur complements", msgs)
        self.sigma = self._assemble_matrix(sorted_by_sender(msgs))
        if shift is not None:
            self.sigma[np.diag_indices_from(self.sigma)] += shift[self.gamma]
        self._chol = {}

    def _layout(self, n: int, patch_dofs, kept) -> np.ndarray:
        """Set n, patch_dofs, gamma (interface unknowns, ascending), gamma_pos and owner (the
        lowest patch id holding an unknown carries its right-hand side); returns the shared mask."""
        self.n = n
        self.patch_dofs = [np.asarray(d, dtype=np.int64) for d in patch_dofs]
        count = np.zeros(n, np.int64)
        for d in self.patch_dofs:
            count[d] += 1
        if np.any(count == 0):
            raise ValueError("every unknown must belong to at least one patch.")
        shared = count > 1
        if kept is not None:
            shared[np.asarray(kept, dtype=np.int64)] = True
        self.gamma = np.flatnonzero(shared)
        self.gamma_pos = np.full(n, -1, np.int64)
        self.gamma_pos[self.gamma] = np.arange(self.gamma.size)
        self.owner = np.full(n, -1, np.int64)
        for p in range(len(self.patch_dofs) - 1, -1, -1):
            self.owner[self.patch_dofs[p]] = p
        return shared

    def _assemble_matrix(self, msgs) -> np.ndarray:
        g = self.gamma.size
        sigma = np.zeros((g, g))
        for m in msgs:  # ascending sender
            pos = self.gamma_pos[m.dofs]
            sigma[np.ix_(pos, pos)] += m.matrix
        return sigma

    @property
    def largest_patch_unknowns(self) -> int:
        return max(f.unknowns for f in self.factors)

    @property
    def interface_unknowns(self) -> int:
        return int(self.gamma.size)

    def add_interface_diagonal(self, shift: np.ndarray) -> None:
        """Add diag(shift) (shift: (|Γ|,)) to the interface matrix, e.g. damping of shared unknowns."""
        self.sigma[np.diag_indices_from(self.sigma)] += shift
        self._chol.clear()

    def schur_onto(self, keep: np.ndarray) -> np.ndarray:
        """Dense Schur complement of A onto the global unknowns `keep` (⊂ Γ), rows in `keep` order."""
        kp = self.gamma_pos[np.asarray(keep)]
        if np.any(kp < 0):
            raise ValueError("schur_onto: kept unknowns must be interface unknowns (pass them as `kept`).")
        rest = np.setdiff1d(np.arange(self.gamma.size), kp)
        S = self.sigma[np.ix_(kp, kp)]
        if rest.size:
            cf = sla.cho_factor(self.sigma[np.ix_(rest, rest)], check_finite=False)
            S = S - self.sigma[np.ix_(kp, rest)] @ sla.cho_solve(cf, self.sigma[np.ix_(rest, kp)], check_finite=False)
        return 0.5 * (S + S.T)

    def solve(self, b: np.ndarray, fixed: np.ndarray | None = None, fixed_values: np.ndarray | None = None,
              order: list[int] | None = None) -> np.ndarray:
        """x with (A x)_i = b_i for every unknown i not in `fixed`, x_fixed = fixed_values.

        b : (n,) or (n, c) assembled right-hand side.  fixed : global ids ⊂ Γ (Dirichlet values).
        order : the order patches are processed in (results do not depend on it).
        """
        B, vec, c, fpos, xf = solve_inputs(b, fixed, fixed_values, self.gamma_pos)
        msgs, y = [], {}
        for p in (range(len(self.factors)) if order is None else order):
            f = self.factors[p]
            local = B[f.dofs] * (self.owner[f.dofs] == p)[:, None]
            y[p] = f.solve_private(local[f.P_idx])
            g = local[f.S_idx] - (f.A_SP @ y[p] if f.P_idx.size else 0.0)
            msgs.append(SchurContribution(p, f.dofs[f.S_idx], np.zeros((0, 0)), np.asarray(g)))
        if self.ledger is not None:
            msgs = self.ledger.exchange(self.stage + ": reduced right-hand sides", msgs)
        G = np.zeros((self.gamma.size, c))
        for m in sorted_by_sender(msgs):
            G[self.gamma_pos[m.dofs]] += m.rhs
        free = np.setdiff1d(np.arange(self.gamma.size), fpos)
        key = fpos.tobytes()
        if key not in self._chol:
            self._chol[key] = sla.cho_factor(self.sigma[np.ix_(free, free)], check_finite=False)
        xg = np.zeros((self.gamma.size, c))
        xg[fpos] = xf
        xg[free] = sla.cho_solve(self._chol[key], G[free] - self.sigma[np.ix_(free, fpos)] @ xf, check_finite=False)
        back = [InterfaceSolution(f.id, f.dofs[f.S_idx], xg[self.gamma_pos[f.dofs[f.S_idx]]]) for f in self.factors]
        if self.ledger is not None:
            back = self.ledger.exchange(self.stage + ": interface solution", back)
        x = np.zeros((self.n, c))
        x[self.gamma] = xg
        for m in sorted(back, key=lambda m: m.receiver):
            f = self.factors[m.receiver]
            if f.P_idx.size:
                rhs = B[f.dofs[f.P_idx]] - f.A_PS @ m.values
                x[f.dofs[f.P_idx]] = f.solve_private(rhs)
        return x[:, 0] if vec else x


def laplacian_pieces(V: np.ndarray, F: np.ndarray, decomposition) -> tuple[list, list]:
    """Per-patch (global vertex ids, local cotangent Laplacian) with L = Σ_p E_p L_p E_pᵀ exactly."""
    from poricov.mapper.laplacian import cotangent_laplacian

    dofs, mats = [], []
    for p in decomposition.patches:
        dofs.append(p.vertices)
        mats.append(cotangent_laplacian(V[p.vertices], p.F))
    return dofs, mats


def decomposed_dirichlet(V, F, decomposition, boundary: np.ndarray, values: np.ndarray, ledger: Ledger | None = None,
                         order: list[int] | None = None) -> np.ndarray:
    """Paper eq. thm per patch: Δτ = 0 inside, τ = values on `boundary`; returns (n, c) τ."""
    dofs, mats = laplacian_pieces(V, F, decomposition)
    system = DecomposedSystem(V.shape[0], dofs, mats, kept=boundary, ledger=ledger, stage="dirichlet (eq. thm)")
    return system.solve(np.zeros((V.shape[0],) + np.shape(values)[1:]), boundary, values, order=order)
