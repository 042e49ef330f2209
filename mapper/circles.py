"""Circles of the ball world Ξ: the circle-domain record, least-squares circle fits, and the
Möbius-invariant inversive distance used to compare circle domains independently of
normalisation."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CircleDomain:
    """Ξ = unit disk minus k round holes (paper eq. 1).

    centers : (k, 2) float64, hole centres ô_k.
    radii   : (k,) float64, hole radii r̂_k.
    The outer boundary is always the unit circle centred at the origin.
    """

    centers: np.ndarray
    radii: np.ndarray

    def __post_init__(self) -> None:
        c = np.asarray(self.centers, dtype=float).reshape(-1, 2)
        r = np.asarray(self.radii, dtype=float).reshape(-1)
        if c.shape[0] != r.shape[0]:
            raise ValueError(f"CircleDomain has {c.shape[0]} centres but {r.shape[0]} radii; give one radius per hole.")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(r > 0)):
            raise ValueError("CircleDomain needs finite centres and positive finite radii.")
        object.__setattr__(self, "centers", c)
        object.__setattr__(self, "radii", r)

    @property
    def n_holes(self) -> int:
        return int(self.radii.shape[0])

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(q,) bool: which of the (q, 2) points lie in Ξ (closed outer disk, open holes)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        inside = np.einsum("ij,ij->i", p, p) <= 1.0
        for c, r in zip(self.centers, self.radii):
            inside &= np.linalg.norm(p - c, axis=1) > r
        return inside

    def hole_clearance(self, points: np.ndarray) -> np.ndarray:
        """(q,) signed distance from each point to the nearest hole circle (negative inside a hole)."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if self.n_holes == 0:
            return np.full(p.shape[0], np.inf)
        d = np.linalg.norm(p[:, None, :] - self.centers[None, :, :], axis=2) - self.radii[None, :]
        return d.min(axis=1)


def fit_circle(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Algebraic (Kåsa) least-squares circle through (b, 2) points: (centre (2,), radius)."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    if p.shape[0] < 3:
        raise ValueError(f"fit_circle needs at least 3 points, got {p.shape[0]}.")
    a = np.column_stack([2 * p, np.ones(p.shape[0])])
    b = np.einsum("ij,ij->i", p, p)
    sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    c = sol[:2]
    r = float(np.sqrt(max(sol[2] + c @ c, 0.0)))
    return c, r


def circle_error(points: np.ndarray, center: np.ndarray, radius: float) -> float:
    """Largest relative deviation of the points from the circle: max | |p − c| − r | / r."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    return float(np.max(np.abs(np.linalg.norm(p - np.asarray(center, float), axis=1) - radius)) / radius)


def inversive_distances(centers: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Möbius-invariant inversive distances between all circles of a circle domain.

    The unit circle is included as circle 0, then the holes. I(a, b) =
    (|c_a − c_b|² − r_a² − r_b²) / (2 r_a r_b); returns the (k+1, k+1) symmetric matrix.
    """
    c = np.vstack([np.zeros((1, 2)), np.asarray(centers, float).reshape(-1, 2)])
    r = np.concatenate([[1.0], np.asarray(radii, float).reshape(-1)])
    d2 = np.sum((c[:, None, :] - c[None, :, :]) ** 2, axis=2)
    return (d2 - r[:, None] ** 2 - r[None, :] ** 2) / (2 * r[:, None] * r[None, :])
