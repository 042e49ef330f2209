"""Newton on the boundary problem of poricov.mapper.conformal (one angle per boundary vertex,
centre and radius per hole).

Ours (DESIGN.md §3). Plain Levenberg–Marquardt damping controls the step badly here: a trial
step that reorders two boundary vertices makes the barrier energy infinite and is answered by
×10 damping, and with hundreds of boundary vertices some vertex nearly always would cross a
neighbour, so the damping saturates and Newton crawls (measured: on an elongated 2k-vertex sheet
of the generated family, 60 iterations end at E_C 2.0 with 197 folded faces; at 200k vertices
E_C 0.122 → 0.069 in 60). Here the step is instead cut back along its direction (interior-point
fraction-to-boundary rule: no angular gap or radius shrinks by more than FRACTION_TO_BOUNDARY
of itself), followed by an Armijo backtracking line search on the true energy; the damping λ
only serves to make the Hessian positive definite (raised ×10 while Cholesky fails, lowered ÷10
after every accepted step). Measured: the elongated sheet above reaches E_C 0.019 in 32
iterations; the 200k-vertex, 5-hole generated surface (2,479 boundary vertices) 0.0120531 in 12.

With the gauge pinning three entries (the automorphisms fixed), the trial points are not
θ + α d but the curve of poricov.mapper.gauge_projection: the automorphism part of d is taken
along its orbit, which the pins fix only weakly when the first hole lies near the outer circle.
Measured on poricov.mapper.family seed 28 (918 boundary vertices, 10 holes): 27 + 21 → 13 + 6
iterations for the two solves of poricov.mapper.reference, same E_C to 1e-12 relative.

Why the iteration terminates: d = −(H + λ D)⁻¹ g is a descent direction (the damped Hessian is
positive definite whenever it is used), and every trial curve c has c(0) = θ, c′(0) = d, so
E(c(α)) = E + α gᵀd + o(α) and backtracking reaches the Armijo condition unless α drops below
1e-6, which raises λ (30 raises at most, then the solve stops). So every accepted step lowers E
by at least ARMIJO · α · |gᵀd| > 0, E (E_C ≥ 0 minus a barrier on gaps ≤ 2π) is bounded below,
and the loop ends by the relative-decrease or step test of poricov.mapper.constants or at
max_iter. The curves stay in the pinned set, so the minimiser is the same as with straight steps.
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import scipy.linalg as sla

from . import constants
from .gauge_projection import OrbitStep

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


def _cholesky(A: np.ndarray):
    """cho_factor-style (factor, lower) of the symmetric matrix A, or None if A is not positive
    definite. A is left intact (LAPACK works on a copy), so a failed try can be re-damped."""
    c, info = sla.lapack.dpotrf(A, lower=False, clean=False, overwrite_a=False)
    return (c, False) if info == 0 else None


def gauge(prob, pin_first_hole: bool = True) -> list[int]:
    """The θ entries held fixed: the first outer angle (rotation) and, with pin_first_hole, the
    first hole's centre — or, on a disk (k = 0), the outer angles a third and two thirds along
    the loop (three boundary points fix a Möbius map of the disk)."""
    if not pin_first_hole:
        return [0]
    if prob.k:
        return [0, prob.nB, prob.nB + 1]
    return [0, prob.nB // 3, (2 * prob.nB) // 3]


def newton_line_search(prob, theta: np.ndarray, progress: Progress | None = None, pin_first_hole: bool = True,
                       max_iter: int = MAX_ITER):
    """Minimise prob.energy from θ; returns (θ, E, iterations). The gauge entries stay fixed;
    stops when an iteration lowers E by less than NEWTON_RTOL relative or moves θ by less than
    NEWTON_STEP_TOL (poricov.mapper.constants), or after max_iter iterations."""
    pinned = np.asarray(gauge(prob, pin_first_hole))
    free = np.setdiff1d(np.arange(theta.size), pinned)
    # With three pins the gauge fixes the automorphisms and trial steps follow their orbits;
    # with only the rotation pinned, steps stay straight.
    curved = pinned.size == 3
    E = prob.energy(theta)
    lam = 1e-8
    it = 0
    for it in range(1, max_iter + 1):
        step, lam = _newton_step(prob, theta, E, free, pinned if curved else None, lam)
        if step is None:
            break
        trial, E_new, moved = step
        dE = E - E_new
        theta, E = trial, E_new
        lam = max(lam / 10, 1e-12)  # after any accepted step: the cap, not λ, limits steps
        if progress and it % 2 == 0:
            progress("boundary-newton", min(1.0, it / constants.NEWTON_MAX_ITER))
        if dE <= constants.NEWTON_RTOL * max(E, 1e-300) or moved < constants.NEWTON_STEP_TOL:
            break
    return theta, E, it


def _newton_step(prob, theta: np.ndarray, E: float, free: np.ndarray, pinned: np.ndarray | None, lam: float):
    """One damped Newton iteration at θ: ((θ', E', max |θ' − θ|) or None, λ). λ is raised ×10
    while the damped Hessian is not positive definite or no Armijo step is found; the Hessian is
    built once, only its diagonal changes between tries. With `pinned`, trial points lie on the
    automorphism-orbit curve of poricov.mapper.gauge_projection (tangent: the Newton step)."""
    gf, Hf = prob.gradient_hessian(theta, free)
    scale = np.maximum(np.abs(np.diag(Hf)), 1e-12)
    diag = np.diag_indices_from(Hf)
    base = Hf[diag].copy()
    for _ in range(30):
        Hf[diag] = base + lam * scale
        cf = _cholesky(Hf)
        if cf is None:
            lam = max(lam * 10, 1e-8)
            continue
        step = -sla.cho_solve(cf, gf, check_finite=False)
        d = np.zeros_like(theta)
        d[free] = step
        slope = float(gf @ step)
        curve = OrbitStep(prob, theta, d, pinned) if pinned is not None else None
        alpha = _max_step(prob, theta, curve.direction if curve else d)
        while alpha > 1e-6:
            trial = curve.point(alpha) if curve else theta + alpha * d
            E_new = prob.energy(trial) if trial is not None else np.inf
            if E_new <= E + ARMIJO * alpha * slope:
                return (trial, E_new, float(np.max(np.abs(trial - theta)))), lam
            alpha *= BACKTRACK
        lam = max(lam * 10, 1e-8)
    return None, lam
