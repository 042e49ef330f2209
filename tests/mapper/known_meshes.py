"""Meshes whose conformal map onto a circle domain Ξ is known in closed form: a disk minus round
disks (identity), its image under a disk automorphism, and its lift to the sphere."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from poricov.mapper.circles import CircleDomain
from poricov.mapper.surface import mesh_planar_domain

# Three holes of radii 0.12–0.22, their gaps to each other and to the unit circle ≥ 0.3.
DEFAULT_CENTERS = np.array([[-0.38, 0.28], [0.42, 0.22], [0.02, -0.45]])
DEFAULT_RADII = np.array([0.22, 0.16, 0.12])
DEFAULT_MOBIUS_A = 0.3 + 0.2j
DEFAULT_MOBIUS_PHI = 0.7


def _circle(center: np.ndarray, radius: float):
    cx, cy, r = float(center[0]), float(center[1]), float(radius)

    def curve(t: np.ndarray) -> np.ndarray:
        a = 2.0 * np.pi * np.asarray(t, dtype=float)
        return np.column_stack([cx + r * np.cos(a), cy + r * np.sin(a)])

    return curve


def _check_circle_domain(centers: np.ndarray, radii: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = np.asarray(centers, dtype=float).reshape(-1, 2)
    r = np.asarray(radii, dtype=float).reshape(-1)
    if c.shape[0] != r.shape[0] or c.shape[0] == 0:
        raise ValueError(f"give one radius per centre and at least one hole, got {c.shape[0]} centres "
                         f"and {r.shape[0]} radii.")
    if not (np.all(np.isfinite(c)) and np.all(np.isfinite(r)) and np.all(r > 0)):
        raise ValueError("hole centres must be finite and radii positive.")
    if np.any(np.hypot(c[:, 0], c[:, 1]) + r >= 1.0):
        raise ValueError("every hole must lie strictly inside the unit disk.")
    d = np.linalg.norm(c[:, None] - c[None, :], axis=2)
    iu = np.triu_indices(c.shape[0], 1)
    if np.any(d[iu] <= (r[:, None] + r[None, :])[iu]):
        raise ValueError("the holes must be disjoint.")
    return c, r


def circle_domain_mesh(centers: np.ndarray, radii: np.ndarray, vertices: int = 2000,
                       seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Near-uniform triangulation of the unit disk minus the disjoint disks |x − c_k| < r_k.

    centers : (k, 2) float, radii : (k,) float, holes strictly inside the unit disk, disjoint.
    vertices: target vertex count (within a few per cent); seed shifts the lattice.
    Returns V (n, 3) float64 with z = 0 and F (m, 3) int64, counter-clockwise. Every boundary
    vertex is c + r (cos t, sin t) for its circle, so the mesh is its own circle domain.
    """
    c, r = _check_circle_domain(centers, radii)
    p, f, _ = mesh_planar_domain(_circle(np.zeros(2), 1.0), [_circle(ci, ri) for ci, ri in zip(c, r)],
                                 int(vertices), seed=seed)
    return np.column_stack([p, np.zeros(p.shape[0])]), f


def _as_complex(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, dtype=float)
    if v.ndim != 2 or v.shape[1] not in (2, 3):
        raise ValueError(f"expected (n, 2) or (n, 3) vertices, got shape {v.shape}.")
    return v[:, 0] + 1j * v[:, 1]


def _check_a(a: complex) -> complex:
    a = complex(a)
    if not abs(a) < 1.0:
        raise ValueError(f"a disk automorphism needs |a| < 1, got |a| = {abs(a)}.")
    return a


def mobius_pushforward(V: np.ndarray, a: complex, phi: float) -> np.ndarray:
    """Apply the disk automorphism z ↦ e^{iφ}(z − a)/(1 − ā z) to the (x, y) of V.

    V : (n, 2) or (n, 3) float; further columns (z = 0) are kept. Returns the same shape.
    The inverse is the automorphism with a' = −e^{iφ} a, φ' = −φ.
    """
    a = _check_a(a)
    z = _as_complex(V)
    w = np.exp(1j * phi) * (z - a) / (1.0 - np.conj(a) * z)
    out = np.array(V, dtype=float, copy=True)
    out[:, 0], out[:, 1] = w.real, w.imag
    return out


def mobius_circle(center: np.ndarray, radius: float, a: complex, phi: float) -> tuple[np.ndarray, float]:
    """Exact image (centre (2,), radius) of the circle |z − c| = r under the disk automorphism
    z ↦ e^{iφ}(z − a)/(1 − ā z).

    For a Möbius map (αz + β)/(γz + δ) the image of |z − c| = r is the circle with centre
    ((αc + β)·conj(γc + δ) − α γ̄ r²) / D and radius r |αδ − βγ| / |D|, where
    D = |γc + δ|² − |γ|² r² (D = 0 iff the pole 1/ā lies on the circle: the image is a line).
    """
    a = _check_a(a)
    c = complex(center[0], center[1])
    r = float(radius)
    den = abs(1.0 - np.conj(a) * c) ** 2 - abs(a) ** 2 * r ** 2
    if abs(den) <= 1e-14 * max(1.0, r * r):
        raise ValueError("the circle passes through the pole 1/ā; its image is a line.")
    w0 = np.exp(1j * phi) * ((c - a) * (1.0 - a * np.conj(c)) + a * r ** 2) / den
    return np.array([w0.real, w0.imag]), float(r * (1.0 - abs(a) ** 2) / abs(den))


def stereographic_lift(V: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """Inverse stereographic projection (from the north pole) of the planar points (x, y)/scale.

    V : (n, 2) or (n, 3) float (z ignored). Returns (n, 3) points on the unit sphere,
    (2u, 2v, u² + v² − 1) / (u² + v² + 1) with (u, v) = (x, y)/scale: conformal and circle-
    preserving, so a circle domain lifts to a surface whose conformal map is known. The unit
    disk (scale 1) becomes the southern hemisphere; ccw planar faces get normals facing the
    sphere's centre.
    """
    if not scale > 0:
        raise ValueError(f"stereographic_lift needs scale > 0, got {scale}.")
    z = _as_complex(V) / scale
    q = np.abs(z) ** 2
    return np.column_stack([2 * z.real, 2 * z.imag, q - 1.0]) / (q + 1.0)[:, None]


@dataclass(frozen=True)
class KnownAnswer:
    """A mesh with its exact conformal map onto a circle domain (unique up to a disk automorphism).

    name     : what the mesh is.
    vertices : (n, 3) float64, faces : (m, 3) int64 — the input to the mapper.
    centers  : (k, 2) float64, radii : (k,) float64 — the expected circle domain Ξ (outer
               boundary the unit circle).
    uv       : (n, 2) float64, the exact image of every vertex in that Ξ.
    Compare a mapper's answer by Möbius-invariant quantities (inversive distances) or after
    normalising it onto this one.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    centers: np.ndarray
    radii: np.ndarray
    uv: np.ndarray

    @property
    def domain(self) -> CircleDomain:
        return CircleDomain(self.centers, self.radii)


def known_planar(centers: np.ndarray = DEFAULT_CENTERS, radii: np.ndarray = DEFAULT_RADII,
                 vertices: int = 2000, seed: int = 0) -> KnownAnswer:
    """The unit disk minus round disks, meshed: its conformal map is the identity."""
    c, r = _check_circle_domain(centers, radii)
    v, f = circle_domain_mesh(c, r, vertices, seed)
    return KnownAnswer("planar circle domain", v, f, c.copy(), r.copy(), v[:, :2].copy())


def known_mobius(a: complex = DEFAULT_MOBIUS_A, phi: float = DEFAULT_MOBIUS_PHI,
                 centers: np.ndarray = DEFAULT_CENTERS, radii: np.ndarray = DEFAULT_RADII,
                 vertices: int = 2000, seed: int = 0) -> KnownAnswer:
    """The planar circle-domain mesh pushed forward by a disk automorphism: again a circle
    domain (the image circles), now meshed non-uniformly; its conformal map is the identity."""
    base = known_planar(centers, radii, vertices, seed)
    v = mobius_pushforward(base.vertices, a, phi)
    images = [mobius_circle(c, r, a, phi) for c, r in zip(base.centers, base.radii)]
    return KnownAnswer(f"Möbius image (a={complex(a)}, φ={phi})", v, base.faces,
                       np.array([c for c, _ in images]), np.array([r for _, r in images]),
                       v[:, :2].copy())


def known_sphere(scale: float = 1.0, centers: np.ndarray = DEFAULT_CENTERS,
                 radii: np.ndarray = DEFAULT_RADII, vertices: int = 2000, seed: int = 0) -> KnownAnswer:
    """The planar circle-domain mesh lifted onto the unit sphere by inverse stereographic
    projection of (x, y)/scale; its conformal map back is the projection, so Ξ and uv are the
    planar ones."""
    base = known_planar(centers, radii, vertices, seed)
    return KnownAnswer(f"stereographic lift (scale={scale})", stereographic_lift(base.vertices, scale),
                       base.faces, base.centers, base.radii, base.uv)
