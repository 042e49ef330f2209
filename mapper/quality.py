"""Quality of a map τ: S → Ξ given as mapped vertices W: corner-angle distortion, Beltrami
coefficients, flipped faces and circle errors — the numbers DESIGN.md §3 says to always report.
"""
from __future__ import annotations

import numpy as np

from poricov.mapper.circles import circle_error
from poricov.mapper.constants import FLIP_AREA_ABS
from poricov.mapper.mesh import SurfaceMesh

# The isometric frame of a face is the world xy frame carried by the minimal rotation that
# takes e_z to the face normal n. That rotation is singular at n = −e_z, so when 1 + n_z falls
# below this we use the half-turn about the x axis instead. Only arg μ depends on the frame.
_ANTIPODAL_NORMAL_TOL = 1e-9


def check_map_arrays(V, F, W=None, *, v_dims=(3,)):
    """Coerce and check (V, F[, W]); return float64 V, int64 F[, float64 W].

    V : (n, d) float with d in `v_dims`, finite.   F : (m, 3) int, entries in [0, n).
    W : (n, 2) float, finite (optional).  Raises ValueError with a sentence on any violation.
    """
    V = np.asanyarray(V, dtype=np.float64)
    if V.ndim != 2 or V.shape[1] not in v_dims:
        dims = " or ".join(f"(n, {d})" for d in v_dims)
        raise ValueError(f"Vertices must be an array of shape {dims}, got shape {V.shape}.")
    if not np.all(np.isfinite(V)):
        raise ValueError("Vertices must be finite; found NaN or infinite coordinates.")
    F = np.asanyarray(F)
    if F.ndim != 2 or F.shape[1] != 3:
        raise ValueError(f"Faces must be an array of shape (m, 3), got shape {F.shape}.")
    if F.size and not np.issubdtype(F.dtype, np.integer):
        raise ValueError(f"Faces must hold integer vertex indices, got dtype {F.dtype}.")
    F = F.astype(np.int64, copy=False)
    n = V.shape[0]
    if F.size and (F.min() < 0 or F.max() >= n):
        raise ValueError(f"Face indices must lie in [0, {n}) for {n} vertices; got range "
                         f"[{F.min()}, {F.max()}].")
    if W is None:
        return V, F
    W = np.asanyarray(W, dtype=np.float64)
    if W.shape != (n, 2):
        raise ValueError(f"Mapped vertices W must have shape ({n}, 2), one point of Ξ per "
                         f"vertex, got shape {W.shape}.")
    if not np.all(np.isfinite(W)):
        raise ValueError("Mapped vertices W must be finite; found NaN or infinite coordinates.")
    return V, F, W


def corner_angles(P, F) -> np.ndarray:
    """(m, 3) interior angles in radians of each face at its corners F[:, 0], F[:, 1], F[:, 2].

    P : (n, 2) or (n, 3) float vertices, F : (m, 3) int faces. atan2(|u×v|, u·v) stays
    accurate for angles near 0 and π, where arccos of the cosine does not.
    """
    P, F = check_map_arrays(P, F, v_dims=(2, 3))
    T = P[F]                                   # (m, 3, d)
    u = np.roll(T, -1, axis=1) - T              # corner i → next corner
    v = np.roll(T, -2, axis=1) - T              # corner i → previous corner
    dot = np.einsum("mkd,mkd->mk", u, v)
    if P.shape[1] == 2:
        cross = np.abs(u[..., 0] * v[..., 1] - u[..., 1] * v[..., 0])
    else:
        cross = np.linalg.norm(np.cross(u, v), axis=2)
    return np.arctan2(cross, dot)


def angle_distortion_deg(V, F, W) -> np.ndarray:
    """(m, 3) |mapped corner angle − surface corner angle| in degrees, for all 3·m corners.

    V : (n, 3) surface vertices, F : (m, 3) faces, W : (n, 2) mapped vertices in Ξ.
    """
    V, F, W = check_map_arrays(V, F, W)
    return np.degrees(np.abs(corner_angles(W, F) - corner_angles(V, F)))


def _face_frames(V, F) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal (e1, e2), each (m, 3), spanning each face plane with e1 × e2 = face normal.

    The frame is the world (e_x, e_y) rotated by the minimal rotation e_z → n, so a face lying
    in the xy plane with normal +e_z gets exactly the world frame.
    """
    T = V[F]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    norm = np.linalg.norm(n, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / norm
    # Rodrigues for the rotation R with R e_z = n: R = c I + [a]× + a aᵀ/(1 + c), a = e_z × n.
    c = n[:, 2]
    a = np.column_stack([-n[:, 1], n[:, 0], np.zeros_like(c)])
    antipodal = ~(1.0 + c > _ANTIPODAL_NORMAL_TOL)
    s = np.where(antipodal, 0.0, 1.0 / np.where(antipodal, 1.0, 1.0 + c))
    # Columns R e_x and R e_y, written out (a_z = 0).
    e1 = np.column_stack([c + a[:, 0] ** 2 * s, a[:, 0] * a[:, 1] * s, -a[:, 1]])
    e2 = np.column_stack([a[:, 0] * a[:, 1] * s, c + a[:, 1] ** 2 * s, a[:, 0]])
    # Near n = −e_z: the half-turn about e_x, (x, y, z) → (x, −y, −z).
    e1[antipodal] = (1.0, 0.0, 0.0)
    e2[antipodal] = (0.0, -1.0, 0.0)
    return e1, e2


def beltrami_coefficient(V, F, W) -> np.ndarray:
    """(m,) complex Beltrami coefficient μ = f_z̄ / f_z of the affine map of each face.

    V : (n, 3) surface vertices, F : (m, 3) faces, W : (n, 2) mapped vertices in Ξ.
    The source of each affine map is its 3D triangle in an isometric 2D frame of its own plane,
    oriented by the face normal (see `_face_frames`); |μ| does not depend on that frame, arg μ
    does (it turns by −2θ when the frame turns by θ). |μ| = 0 for a similarity, |μ| < 1 for an
    orientation-preserving face, > 1 for a flipped one; f(z) = z + k z̄ on a mesh in the xy
    plane gives μ = k. A face mapped to a point gives NaN, one mapped anti-conformally ∞.
    """
    V, F, W = check_map_arrays(V, F, W)
    e1, e2 = _face_frames(V, F)
    T = V[F]
    d1, d2 = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    z1 = np.einsum("md,md->m", d1, e1) + 1j * np.einsum("md,md->m", d1, e2)
    z2 = np.einsum("md,md->m", d2, e1) + 1j * np.einsum("md,md->m", d2, e2)
    Wc = W[:, 0] + 1j * W[:, 1]
    w1 = Wc[F[:, 1]] - Wc[F[:, 0]]
    w2 = Wc[F[:, 2]] - Wc[F[:, 0]]
    # f(z) = f_z z + f_z̄ z̄ + c through the three corners: a 2×2 complex linear solve.
    det = z1 * np.conj(z2) - z2 * np.conj(z1)
    with np.errstate(invalid="ignore", divide="ignore"):
        f_z = (w1 * np.conj(z2) - w2 * np.conj(z1)) / det
        f_zbar = (z1 * w2 - z2 * w1) / det
        return f_zbar / f_z


def signed_areas(W, F) -> np.ndarray:
    """(m,) signed areas of the mapped faces; positive when a face keeps its orientation.

    W : (n, 2) mapped vertices, F : (m, 3) faces.
    """
    W, F = check_map_arrays(W, F, v_dims=(2,))
    T = W[F]
    u, v = T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]
    return 0.5 * (u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0])


def flipped_faces(W, F) -> int:
    """Number of faces whose signed mapped area is ≤ poricov.mapper.constants.FLIP_AREA_ABS."""
    return int(np.count_nonzero(signed_areas(W, F) <= FLIP_AREA_ABS))


def map_quality(mesh: SurfaceMesh, W, centers, radii) -> dict:
    """The quality numbers of τ (DESIGN.md §3) as a JSON-ready dict of Python floats and ints.

    mesh : SurfaceMesh S, W : (n, 2) mapped vertices, centers : (k, 2) and radii : (k,) the
    hole circles of Ξ (k = mesh.n_holes). Loop 0 is compared with the unit circle at the
    origin, loop j+1 with (centers[j], radii[j]); circle errors are relative
    (poricov.mapper.circles.circle_error), hole_circle_error_max is 0.0 when there are no holes.
    """
    V, F, W = check_map_arrays(mesh.vertices, mesh.faces, W)
    centers = np.asanyarray(centers, dtype=np.float64).reshape(-1, 2)
    radii = np.asanyarray(radii, dtype=np.float64).reshape(-1)
    k = mesh.n_holes
    if centers.shape[0] != k or radii.shape[0] != k:
        raise ValueError(f"The mesh has {k} holes but {centers.shape[0]} centres and "
                         f"{radii.shape[0]} radii were given; give one circle per hole.")
    distortion = angle_distortion_deg(V, F, W)
    mu = np.abs(beltrami_coefficient(V, F, W))
    hole_errors = [circle_error(W[loop], c, r) for loop, c, r in zip(mesh.holes, centers, radii)]
    return {
        "angle_distortion_mean_deg": float(distortion.mean()),
        "angle_distortion_std_deg": float(distortion.std()),
        "angle_distortion_max_deg": float(distortion.max()),
        "mu_mean": float(mu.mean()),
        "mu_max": float(mu.max()),
        "flipped_faces": flipped_faces(W, F),
        "outer_circle_error": circle_error(W[mesh.outer], np.zeros(2), 1.0),
        "hole_circle_error_max": float(max(hole_errors, default=0.0)),
    }
