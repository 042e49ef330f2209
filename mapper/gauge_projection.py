"""Disk automorphisms acting on the boundary data θ of poricov.mapper.conformal, and the exact
projection back onto the pinned gauge along their orbits.

Ours (DESIGN.md §3). The boundary Newton (poricov.mapper.boundary_newton) holds a few entries of
θ fixed — the gauge: the first outer angle and the first hole's centre — because E_C is only
nearly invariant under the automorphisms z ↦ e^{iψ} (z − s) / (1 − s̄ z) of the disk. When the
first hole sits near the outer circle the pins fix one automorphism direction only weakly
(measured on poricov.mapper.family seed 28: the pins' 3 × 3 block of the generators has singular
values 2.8, 0.51, 0.024), so the pinned problem has one very soft direction (Hessian eigenvalue
8.7e-6 against 5.5e-4 for the next) along which θ moves like an automorphism orbit — a curved
path. Straight Newton steps along its tangent leave the orbit and the search crawls (27
iterations there, 20 of them at full step with E falling by ~3e-5 each).

`orbit_step` bends the step along the orbits instead: the Newton direction d (tangent to the
pinned set) is split into its automorphism part and the rest q = d − G η (G: the generators' θ
velocities, η: least squares), and the trial point for step length α is Π(θ + α q), where Π
applies the one automorphism near the identity that restores the pins. The curve has tangent d
at α = 0 and lies in the pinned set, so the problem and its minimiser are unchanged and the
Armijo search along it is valid; the automorphism part is taken exactly rather than to first
order (seed 28: 27 → 12 iterations to the same E_C).
"""
from __future__ import annotations

import cmath

import numpy as np

from .normalize import disk_automorphism

# Newton iterations (finite-difference Jacobian, step PIN_FD_STEP) for the re-pinning
# automorphism, and the pin residual that ends them.
PIN_ITER = 8
PIN_FD_STEP = 1e-7
PIN_TOL = 1e-14


def _circle_images(holes: np.ndarray, s: complex, psi: float) -> np.ndarray:
    """(k, 3) exact images (cx, cy, R) of the circles `holes` (k, 3) under the automorphism: the
    circumcircle of three mapped points (poricov.mapper.normalize.circle_image, for all k at once)."""
    c = holes[:, 0] + 1j * holes[:, 1]
    pts = disk_automorphism(c[:, None] + holes[:, 2, None] * _THIRDS[None, :], s, psi)
    a, b, d = pts[:, 0], pts[:, 1], pts[:, 2]
    den = 2 * (a.real * (b.imag - d.imag) + b.real * (d.imag - a.imag) + d.real * (a.imag - b.imag))
    na, nb, nd = np.abs(a) ** 2, np.abs(b) ** 2, np.abs(d) ** 2
    ux = (na * (b.imag - d.imag) + nb * (d.imag - a.imag) + nd * (a.imag - b.imag)) / den
    uy = (na * (d.real - b.real) + nb * (a.real - d.real) + nd * (b.real - a.real)) / den
    r = np.mean(np.abs(pts - (ux + 1j * uy)[:, None]), axis=1)
    return np.column_stack([ux, uy, r])


_THIRDS = np.exp(2j * np.pi * np.arange(3) / 3)


def act(prob, theta: np.ndarray, s: complex, psi: float) -> np.ndarray:
    """θ of the boundary data moved by z ↦ e^{iψ} (z − s) / (1 − s̄ z): positions mapped, each hole
    circle replaced by its exact image, angles measured from the new centres and kept within π of
    the old ones (a move near the identity turns no vertex by more)."""
    nB, k = prob.nB, prob.k
    u = prob.positions(theta)
    w = disk_automorphism(u[:nB] + 1j * u[nB:], s, psi)
    out = theta.copy()
    holes = _circle_images(theta[nB:].reshape(k, 3), s, psi)
    out[nB:] = holes.ravel()
    centre = np.concatenate([[0j], holes[:, 0] + 1j * holes[:, 1]])[prob.loop_of]
    phi = theta[:nB]
    out[:nB] = phi + np.angle(np.exp(1j * (np.angle(w - centre) - phi)))
    return out


def generators(prob, theta: np.ndarray) -> np.ndarray:
    """(len θ, 3) θ velocities at θ of the automorphisms moving s along 1 and i, and ψ.

    Near the identity z ↦ e^{iψ} (z − s)/(1 − s̄ z) moves z with v(z) = a − ā z² + iψ z, a = −s.
    A circle (c, r) then moves with dc = v(c) − a r², dr = r Re v′(c) (the Fourier modes of v's
    normal component on it), and a vertex at z on it turns by Im(conj(z − c) (v(z) − dc)) / r²."""
    nB, k = prob.nB, prob.k
    u = prob.positions(theta)
    z = u[:nB] + 1j * u[nB:]
    holes = theta[nB:].reshape(k, 3)
    c, r = holes[:, 0] + 1j * holes[:, 1], holes[:, 2]
    cen = np.concatenate([[0j], c])[prob.loop_of]
    R = np.concatenate([[1.0], r])[prob.loop_of]
    G = np.empty((theta.size, 3))
    for i, (a, om) in enumerate(((-1.0 + 0j, 0.0), (-1j, 0.0), (0j, 1.0))):
        v = a - np.conj(a) * z**2 + 1j * om * z
        dc = a - np.conj(a) * c**2 + 1j * om * c - a * r**2
        dr = r * (-2 * np.conj(a) * c + 1j * om).real
        G[:nB, i] = (np.conj(z - cen) * (v - np.concatenate([[0j], dc])[prob.loop_of])).imag / R**2
        G[nB:, i] = np.column_stack([dc.real, dc.imag, dr]).ravel()
    return G


def _pins_after(prob, theta: np.ndarray, pinned: np.ndarray, p: np.ndarray) -> np.ndarray:
    """θ[pinned] after the automorphism p = (Re s, Im s, ψ), from the pinned entries alone:
    outer angles (pinned < n_B: vertices of loop 0) and the first hole's centre. Scalar complex
    arithmetic: it is called a few dozen times per trial point on three numbers."""
    nB = prob.nB
    s, rot = complex(p[0], p[1]), cmath.exp(1j * p[2])
    out = np.empty(pinned.size)
    centre = None
    for n, i in enumerate(pinned):
        if i < nB:
            z = cmath.exp(1j * theta[i])
            w = rot * (z - s) / (1 - s.conjugate() * z)
            out[n] = theta[i] + cmath.phase(w / z)
        else:
            if centre is None:
                centre = _centre_image(complex(theta[nB], theta[nB + 1]), float(theta[nB + 2]), s, rot)
            out[n] = centre.real if i == nB else centre.imag
    return out


def _centre_image(c: complex, r: float, s: complex, rot: complex) -> complex:
    """The centre of one circle's image, as _circle_images computes it, in scalar arithmetic."""
    a, b, d = (rot * (q - s) / (1 - s.conjugate() * q) for q in (c + r * t for t in _THIRDS))
    den = 2 * (a.real * (b.imag - d.imag) + b.real * (d.imag - a.imag) + d.real * (a.imag - b.imag))
    na, nb, nd = abs(a) ** 2, abs(b) ** 2, abs(d) ** 2
    ux = (na * (b.imag - d.imag) + nb * (d.imag - a.imag) + nd * (a.imag - b.imag)) / den
    uy = (na * (d.real - b.real) + nb * (a.real - d.real) + nd * (b.real - a.real)) / den
    return complex(ux, uy)


def project(prob, x: np.ndarray, pinned: np.ndarray, target: np.ndarray) -> np.ndarray | None:
    """x moved by the automorphism near the identity that puts x[pinned] at target, or None when
    Newton on its three parameters does not get there (the trial is then rejected)."""
    p = np.zeros(3)
    for _ in range(PIN_ITER):
        f = _pins_after(prob, x, pinned, p) - target
        if np.max(np.abs(f)) < PIN_TOL:
            break
        J = np.empty((3, 3))
        for i in range(3):
            e = np.zeros(3)
            e[i] = PIN_FD_STEP
            J[:, i] = (_pins_after(prob, x, pinned, p + e) - _pins_after(prob, x, pinned, p - e)) / (2 * PIN_FD_STEP)
        try:
            p = p - np.linalg.solve(J, f)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(p)) or abs(complex(p[0], p[1])) >= 1.0:
            return None
    else:
        if np.max(np.abs(_pins_after(prob, x, pinned, p) - target)) > 1e3 * PIN_TOL:
            return None
    y = act(prob, x, complex(p[0], p[1]), float(p[2]))
    y[pinned] = target  # the rounding residue of the solve
    return y


class OrbitStep:
    """The curved trial points of one Newton direction: `direction` is the straight part q (for
    the fraction-to-boundary cap), `point(α)` = Π(θ + α q) or None."""

    def __init__(self, prob, theta: np.ndarray, d: np.ndarray, pinned: np.ndarray):
        G = generators(prob, theta)
        eta, *_ = np.linalg.lstsq(G, d, rcond=None)
        self.prob, self.theta, self.pinned = prob, theta, np.asarray(pinned)
        self.direction = d - G @ eta
        self.target = theta[self.pinned].copy()

    def point(self, alpha: float) -> np.ndarray | None:
        return project(self.prob, self.theta + alpha * self.direction, self.pinned, self.target)
