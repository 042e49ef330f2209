"""The inverse map τ⁻¹: Ξ → S of a piecewise-linear τ: locate points of Ξ in the mapped
triangulation, lift them to S, and push Ξ velocities forward to tangent vectors of S.
"""
from __future__ import annotations

import numpy as np

from poricov.mapper.constants import FLIP_AREA_ABS
from poricov.mapper.mesh import SurfaceMesh
from poricov.mapper.quality import check_map_arrays, signed_areas


def face_jacobians(V, F, W) -> np.ndarray:
    """(m, 3, 2) per face, dX/dξ of the affine map from the Ξ triangle to the S triangle.

    V : (n, 3) surface vertices, F : (m, 3) faces, W : (n, 2) mapped vertices in Ξ.
    J · δξ is the displacement on S of a displacement δξ inside the face's image, so J turns a
    velocity in Ξ into a tangent vector of S. Faces of zero mapped area get NaN.
    """
    V, F, W = check_map_arrays(V, F, W)
    return _face_jacobians(V, F, W)


def _face_jacobians(V, F, W) -> np.ndarray:
    X, Xi = V[F], W[F]
    E_S = np.stack([X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]], axis=2)       # (m, 3, 2)
    a, c = Xi[:, 1, 0] - Xi[:, 0, 0], Xi[:, 1, 1] - Xi[:, 0, 1]          # E_Ξ = [[a, b], [c, d]]
    b, d = Xi[:, 2, 0] - Xi[:, 0, 0], Xi[:, 2, 1] - Xi[:, 0, 1]
    det = a * d - b * c
    with np.errstate(invalid="ignore", divide="ignore"):
        inv = np.stack([np.stack([d, -b], axis=1), np.stack([-c, a], axis=1)], axis=1) / det[:, None, None]
    inv[det == 0] = np.nan
    return np.einsum("mij,mjk->mik", E_S, inv)                           # J = E_S E_Ξ⁻¹


def face_conformal_factor(V, F, W) -> np.ndarray:
    """(m,) λ = sqrt(area_Ξ / area_S) per face: τ scales lengths on that face by about λ.

    V : (n, 3) surface vertices, F : (m, 3) faces, W : (n, 2) mapped vertices in Ξ.
    Areas are unsigned, so a flipped face still gets a positive λ.
    """
    V, F, W = check_map_arrays(V, F, W)
    X = V[F]
    area_s = 0.5 * np.linalg.norm(np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]), axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt(np.abs(signed_areas(W, F)) / area_s)


class InverseMap:
    """τ⁻¹ for a piecewise-linear τ, with its point locator built once.

    InverseMap(mesh, W) or InverseMap(V, F, W): mesh a SurfaceMesh, V (n, 3) surface vertices,
    F (m, 3) faces, W (n, 2) mapped vertices in Ξ. Needs an injective W: no flipped faces
    (signed area ≤ FLIP_AREA_ABS), no coincident vertices, no overlapping faces; otherwise
    raises ValueError. Points are located with matplotlib's trapezoid map (O(log m) a query).
    """

    def __init__(self, surface, F_or_W, W=None):
        if isinstance(surface, SurfaceMesh):
            if W is not None:
                raise ValueError("Call InverseMap(mesh, W) or InverseMap(V, F, W), not "
                                 "InverseMap(mesh, F, W).")
            V, F, W = surface.vertices, surface.faces, F_or_W
        else:
            if W is None:
                raise ValueError("InverseMap(V, F, W) needs the mapped vertices W; with a "
                                 "SurfaceMesh call InverseMap(mesh, W).")
            V, F = surface, F_or_W
        V, F, W = check_map_arrays(V, F, W)
        if F.shape[0] == 0:
            raise ValueError("InverseMap needs at least one face.")
        area = signed_areas(W, F)
        n_flipped = int(np.count_nonzero(area <= FLIP_AREA_ABS))
        if n_flipped:
            raise ValueError(f"InverseMap needs an injective map, but {n_flipped} of {F.shape[0]} "
                             f"mapped faces are flipped (signed area ≤ {FLIP_AREA_ABS}).")
        from matplotlib.tri import Triangulation, TrapezoidMapTriFinder

        try:
            tri = Triangulation(W[:, 0], W[:, 1], F)
            self._finder = TrapezoidMapTriFinder(tri)
        except (RuntimeError, ValueError) as exc:
            raise ValueError(f"InverseMap could not build a point locator on W ({exc}); the "
                             "mapped triangulation has coincident vertices or overlapping "
                             "faces, so τ is not injective.") from exc
        self.vertices, self.faces, self.mapped = V, F, W
        self._jacobians = _face_jacobians(V, F, W)
        T = W[F]
        a, c = T[:, 1, 0] - T[:, 0, 0], T[:, 1, 1] - T[:, 0, 1]
        b, d = T[:, 2, 0] - T[:, 0, 0], T[:, 2, 1] - T[:, 0, 1]
        det = 2.0 * area
        # Barycentric (β1, β2) = E_Ξ⁻¹ (ξ − ξ0), stored per face for the queries.
        self._origin = T[:, 0]
        self._bary_inv = np.stack([np.stack([d, -b], axis=1), np.stack([-c, a], axis=1)],
                                  axis=1) / det[:, None, None]

    @staticmethod
    def _points(points, name="points") -> np.ndarray:
        p = np.asanyarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ValueError(f"{name} must be an array of shape (q, 2) of points of Ξ, got shape {p.shape}.")
        return p

    def locate(self, points) -> tuple[np.ndarray, np.ndarray]:
        """Face of each (q, 2) point and its barycentric coordinates.

        Returns face_ids (q,) int64, −1 for points outside the mesh image (or non-finite), and
        barycentric (q, 3) weights of the face's corners F[f, 0..2], NaN rows outside.
        """
        p = self._points(points)
        q = p.shape[0]
        face = np.full(q, -1, dtype=np.int64)
        ok = np.all(np.isfinite(p), axis=1)
        face[ok] = self._finder(p[ok, 0], p[ok, 1])
        bary = np.full((q, 3), np.nan)
        inside = face >= 0
        f = face[inside]
        b12 = np.einsum("qij,qj->qi", self._bary_inv[f], p[inside] - self._origin[f])
        bary[inside, 1:] = b12
        bary[inside, 0] = 1.0 - b12.sum(axis=1)
        return face, bary

    def to_surface(self, points) -> np.ndarray:
        """(q, 3) τ⁻¹ of the (q, 2) points of Ξ; NaN rows for points outside the mesh image."""
        face, bary = self.locate(points)
        out = np.full((face.shape[0], 3), np.nan)
        inside = face >= 0
        out[inside] = np.einsum("qk,qkd->qd", bary[inside], self.vertices[self.faces[face[inside]]])
        return out

    def jacobian(self, points) -> np.ndarray:
        """(q, 3, 2) dX/dξ of τ⁻¹ at the (q, 2) points (the containing face's); NaN outside."""
        face, _ = self.locate(points)
        out = np.full((face.shape[0], 3, 2), np.nan)
        inside = face >= 0
        out[inside] = self._jacobians[face[inside]]
        return out

    def velocity_to_surface(self, points, vel_xi) -> np.ndarray:
        """(q, 3) tangent vectors of S: the (q, 2) velocities vel_xi at the (q, 2) points of Ξ
        pushed forward by dτ⁻¹; NaN rows for points outside the mesh image."""
        p = self._points(points)
        v = self._points(vel_xi, "vel_xi")
        if v.shape != p.shape:
            raise ValueError(f"vel_xi must have one velocity per point, shape {p.shape}, got {v.shape}.")
        return np.einsum("qij,qj->qi", self.jacobian(p), v)
