"""The Dirichlet-to-Neumann (Schur complement) matrix of a mesh Laplacian by one partial factorisation.

Ours (DESIGN.md §3). For the cotangent Laplacian L split into interior I and boundary B,

    S = L_BB − L_BI L_II⁻¹ L_IB                                              (dense n_B × n_B)

is the trailing block that Gaussian elimination of the interior leaves behind. Forming it by
solving L_II X = L_IB for all n_B columns costs n_B dense right-hand sides of length n_I
(minutes at 200k vertices with SuperLU's solve). Here the interior is ordered by the fill-reducing
permutation of the interior factorisation (which the harmonic extension needs anyway), the
boundary is put last, and the whole matrix M = L + [0 ⊕ I_B] is factorised once with that order
kept (no pivoting, symmetric mode): M = ℒ 𝒰 with the trailing blocks giving exactly
ℒ_BB 𝒰_BB = S + I_B. The shift makes the last pivots positive (L itself is singular) and is
subtracted afterwards. At 200k vertices / 2.5k boundary vertices this takes ~10–20 s and ~1.2 GB
instead of ~3 min; the result agrees with the batched solve to rounding (~1e-15 relative).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

Progress = Callable[[str, float], None]


class FactoredInterior:
    """L_II factorised with the options measured in DESIGN.md §3; `solve(rhs)` = L_II⁻¹ rhs.

    Same factorisation as poricov.mapper.laplacian.InteriorSolver, kept here so its column
    permutation (`order`) can be reused for the Schur complement.
    """

    def __init__(self, L: sp.csr_matrix, interior: np.ndarray):
        self.interior = np.asarray(interior)
        L_II = L[self.interior][:, self.interior].tocsc()
        self._lu = spla.splu(L_II, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))

    @property
    def order(self) -> np.ndarray:
        """Positions (into `interior`) in elimination order."""
        return np.argsort(self._lu.perm_c)

    def solve(self, rhs: np.ndarray) -> np.ndarray:
        return self._lu.solve(np.asarray(rhs, dtype=float))


def schur_complement(
    L: sp.csr_matrix, interior: np.ndarray, boundary: np.ndarray, progress: Progress | None = None,
    solver: FactoredInterior | None = None,
) -> tuple[np.ndarray, FactoredInterior]:
    """(S, interior solver): S = L_BB − L_BI L_II⁻¹ L_IB (symmetrised), rows/columns in `boundary` order."""
    interior, boundary = np.asarray(interior), np.asarray(boundary)
    nI, nB = interior.size, boundary.size
    if solver is None:
        solver = FactoredInterior(L, interior)
    if progress:
        progress("dirichlet-to-neumann", 0.3)
    order = np.concatenate([interior[solver.order], boundary])
    shift = np.concatenate([np.zeros(nI), np.ones(nB)])
    M = (L[order][:, order] + sp.diags(shift)).tocsc()
    # NATURAL keeps our order; SuperLU only post-orders the elimination tree, which keeps the
    # boundary last because the interior is connected (checked below).
    lu = spla.splu(M, permc_spec="NATURAL", diag_pivot_thresh=0.0, options=dict(SymmetricMode=True))
    del M
    tail = np.arange(nI, nI + nB)
    if not (np.array_equal(lu.perm_c[tail], tail) and np.array_equal(lu.perm_r[tail], tail)):
        raise RuntimeError("the boundary did not stay last in the partial factorisation")
    if progress:
        progress("dirichlet-to-neumann", 0.8)
    L_bb = lu.L[nI:, nI:].toarray()
    U_bb = lu.U[nI:, nI:].toarray()
    del lu
    S = sla.blas.dtrmm(1.0, L_bb, U_bb, side=0, lower=1, diag=1)  # unit lower × upper
    del L_bb, U_bb
    S[np.diag_indices(nB)] -= 1.0
    S = 0.5 * (S + S.T)
    if progress:
        progress("dirichlet-to-neumann", 1.0)
    return S, solver
