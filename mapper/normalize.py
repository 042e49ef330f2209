"""Normalisation of a circle-domain map, so results are comparable between runs and meshes.

A conformal map onto a circle domain is unique only up to the disk automorphisms
z ↦ e^{iφ} (z − ς) / (1 − ς̄ z). We fix them as the paper does (eq. tfm), ς* evening out the
area distortion det J of M∘τ (see area_balancing_parameter for our reading), then a fixed
rotation puts the centre of the largest hole on the positive real axis (or, when that centre is
within 1e-9 of the origin, the first outer-boundary vertex at angle 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from .circles import CircleDomain
from .laplacian import face_areas


@dataclass(frozen=True)
class Normalisation:
    """The automorphism applied: z ↦ e^{iφ} (z − ς) / (1 − ς̄ z)."""

    varsigma: complex
    phi: float


def disk_automorphism(z: np.ndarray, varsigma: complex, phi: float = 0.0) -> np.ndarray:
    """z ↦ e^{iφ} (z − ς) / (1 − ς̄ z) for complex z (the welding's Θ of eq. lwe is the same map)."""
    return np.exp(1j * phi) * (z - varsigma) / (1 - np.conj(varsigma) * z)


def circle_image(center: np.ndarray, radius: float, varsigma: complex, phi: float = 0.0) -> tuple[np.ndarray, float]:
    """Exact image (centre, radius) of a circle inside the disk under the automorphism."""
    c = complex(center[0], center[1])
    pts = disk_automorphism(c + radius * np.exp(1j * np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3])), varsigma, phi)
    a, b, d = pts
    # circumcentre of three points
    ax, ay, bx, by, dx, dy = a.real, a.imag, b.real, b.imag, d.real, d.imag
    den = 2 * (ax * (by - dy) + bx * (dy - ay) + dx * (ay - by))
    ux = ((ax**2 + ay**2) * (by - dy) + (bx**2 + by**2) * (dy - ay) + (dx**2 + dy**2) * (ay - by)) / den
    uy = ((ax**2 + ay**2) * (dx - bx) + (bx**2 + by**2) * (ax - dx) + (dx**2 + dy**2) * (bx - ax)) / den
    u = complex(ux, uy)
    return np.array([ux, uy]), float(np.mean(np.abs(pts - u)))


def area_balancing_parameter(W: np.ndarray, V: np.ndarray, F: np.ndarray) -> complex:
    """ς* of eq. tfm, read as: minimise the S-area-weighted variance of log det J_{M∘τ} over ς.

    The paper minimises the variance of det J itself over Ξ; the logarithm makes shrinking and
    inflating count alike and the result independent of the overall scale (measured on the
    shared meshes it gives the lowest angle distortion of the gauges we tried).
    """
    zc = (W[:, 0] + 1j * W[:, 1])[F].mean(axis=1)
    log_ratio = np.log(face_areas(W, F) / face_areas(V, F))
    w = face_areas(V, F)
    w = w / w.sum()

    def objective(p):
        s = complex(p[0], p[1])
        if abs(s) >= 0.98:
            return 1e6 * (1 + abs(s))
        l = log_ratio + 2 * np.log((1 - abs(s) ** 2) / np.abs(1 - np.conj(s) * zc) ** 2)  # + log |M'|²
        return float(np.sum(w * (l - np.sum(w * l)) ** 2))

    best = minimize(objective, x0=[0.0, 0.0], method="Nelder-Mead", options=dict(xatol=1e-9, fatol=1e-14, maxiter=2000))
    return complex(best.x[0], best.x[1])


def normalise_rotation(W: np.ndarray, domain: CircleDomain, outer_first: int) -> tuple[np.ndarray, CircleDomain, float]:
    """The fixed rotation: largest hole's centre on the positive real axis (or, if that centre is
    within 1e-9 of the origin, the first outer vertex at angle 0). Returns (W', Ξ', φ)."""
    if domain.n_holes and np.hypot(*domain.centers[np.argmax(domain.radii)]) > 1e-9:
        c = domain.centers[np.argmax(domain.radii)]
        phi = -float(np.arctan2(c[1], c[0]))
    else:
        phi = -float(np.arctan2(W[outer_first, 1], W[outer_first, 0]))
    rot = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
    return W @ rot.T, CircleDomain(domain.centers @ rot.T, domain.radii.copy()), phi
