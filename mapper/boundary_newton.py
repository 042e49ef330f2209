"""Newton on the boundary problem of poricov.mapper.conformal for large boundaries (thousands of unknowns).

Ours (DESIGN.md §3). The small-mesh solver (poricov.mapper.conformal._newton) controls its step only
by Levenberg–Marquardt damping: a trial step that reorders two boundary vertices makes the
barrier energy infinite and is answered by ×10 damping. With ~2.5k boundary vertices some vertex
nearly always would cross a neighbour, so the damping saturates at λ ≈ 1 and Newton crawls
(measured: 60 iterations at 200k vertices, E_C 0.122 → 0.069, far from converged, 2.4k flipped
faces). Here the step is instead cut back along its direction (interior-point fraction-to-
boundary rule: no angular gap or radius shrinks by more than FRACTION_TO_BOUNDARY of itself),
followed by an Armijo backtracking line search on the true energy; the damping λ only serves to
make the Hessian positive definite (raised ×10 while Cholesky fails, lowered ÷10 after every
accepted step). Measured on the 200k-vertex, 5-hole generated surface (2,479 boundary vertices):
12 iterations to the same minimum the capped search reaches after 73, E_C = 0.0120531, no flips.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.linalg as sla

from . import constants

Progress = Callable[[str, float], None]

# A step may shrink any angular gap or hole radius to no less than (1 − this) of its value.
FRACTION_TO_BOUNDARY = 0.9
# Armijo sufficient-decrease constant and the backtracking factor.
ARMIJO = 1e-4
BACKTRACK = 0.5
# Iteration cap (the stopping tolerances are the ones of poricov.mapper.constants).
MAX_ITER = 200


def _max_step(prob, theta: np.ndarray, d: np.ndarray) -> float:
    """Largest α ≤ 1 that keeps the gaps and radii above (1 − FRACTION_TO_BOUNDARY) of themselves."""
    nB = prob.nB
    gaps = prob._gaps(theta)
    dphi = d[:nB]
    dgap = prob.sign * (dphi[prob.next] - dphi)
    R, dR = theta[nB + 2 :: 3], d[nB + 2 :: 3]
    vals = np.concatenate([gaps, R])
    dv = np.concatenate([dgap, dR])
    neg = dv < 0
    if not np.any(neg):
        return 1.0
    return float(min(1.0, np.min(-FRACTION_TO_BOUNDARY * vals[neg] / dv[neg])))


def newton_line_search(prob, theta: np.ndarray, progress: Progress | None = None, pin_first_hole: bool = True,
                       max_iter: int = MAX_ITER):
    """Minimise prob.energy from θ; returns (θ, E, iterations). Same gauge and stopping rules as
    poricov.mapper.conformal._newton."""
    fixed = [0] + ([prob.nB, prob.nB + 1] if pin_first_hole and prob.k else [])
    free = np.setdiff1d(np.arange(theta.size), fixed)
    E = prob.energy(theta)
    lam = 1e-8
    it = 0
    for it in range(1, max_iter + 1):
        g, Hm = prob.gradient_hessian(theta)
        gf = g[free]
        Hf = Hm[np.ix_(free, free)]
        del Hm
        scale = np.maximum(np.abs(np.diag(Hf)), 1e-12)
        diag = np.diag_indices_from(Hf)
        base = Hf[diag].copy()
        moved = False
        for _ in range(30):
            Hf[diag] = base + lam * scale
            try:
                cf = sla.cho_factor(Hf, check_finite=False, overwrite_a=False)
            except np.linalg.LinAlgError:
                lam = max(lam * 10, 1e-8)
                continue
            step = -sla.cho_solve(cf, gf, check_finite=False)
            d = np.zeros_like(theta)
            d[free] = step
            slope = float(gf @ step)
            alpha = _max_step(prob, theta, d)
            while alpha > 1e-6:
                trial = theta + alpha * d
                E_new = prob.energy(trial)
                if E_new <= E + ARMIJO * alpha * slope:
                    moved = True
                    break
                alpha *= BACKTRACK
            if moved:
                break
            lam = max(lam * 10, 1e-8)
        if not moved:
            break
        dE = E - E_new
        theta, E = trial, E_new
        lam = max(lam / 10, 1e-12)  # after any accepted step: the cap, not λ, limits steps
        if progress and it % 2 == 0:
            progress("boundary-newton", min(1.0, it / constants.NEWTON_MAX_ITER))
        if dE <= constants.NEWTON_RTOL * max(E, 1e-300) or np.max(np.abs(alpha * step)) < constants.NEWTON_STEP_TOL:
            break
    return theta, E, it
