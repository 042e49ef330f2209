"""Frames between a robot and the swarm: the robot's map frame registered to the mesh's frame
(REP-105: the mesh's frame is the map frame once registered), and the chart τ: S → Ξ of a
measured position (projected onto S first: a robot's estimate is never exactly on the mesh).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Registration:
    """mesh = scale · R(yaw about z) · map + offset: where the robot's map frame sits in the mesh's.

    Measure it once: drive (or carry) the robot to two or more marked points whose mesh
    coordinates you know, read their map coordinates from the robot's pose, and fit with
    Registration.fit (a least-squares similarity); or write it down when the mesh was built from
    the same map (then it is the identity)."""

    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    scale: float = 1.0

    @property
    def rotation(self) -> np.ndarray:
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])

    def to_mesh(self, point) -> np.ndarray:
        return self.scale * self.rotation @ np.asarray(point, dtype=float) + np.asarray(self.offset)

    def direction_to_mesh(self, vec) -> np.ndarray:
        return self.rotation @ np.asarray(vec, dtype=float)

    def direction_to_map(self, vec) -> np.ndarray:
        return self.rotation.T @ np.asarray(vec, dtype=float)

    @classmethod
    def fit(cls, map_points, mesh_points) -> "Registration":
        """The similarity (yaw about z, scale, offset) that best takes map_points (k, 3) onto
        mesh_points (k, 3), k ≥ 2 (2-D Umeyama on x, y; z offset the mean difference)."""
        a, b = np.asarray(map_points, float).reshape(-1, 3), np.asarray(mesh_points, float).reshape(-1, 3)
        if a.shape[0] < 2:
            raise ValueError("a registration needs at least two point pairs")
        ma, mb = a[:, :2].mean(0), b[:, :2].mean(0)
        A, B = a[:, :2] - ma, b[:, :2] - mb
        yaw = math.atan2(float(np.sum(A[:, 0] * B[:, 1] - A[:, 1] * B[:, 0])), float(np.sum(A * B)))
        var = float(np.sum(A * A))
        if var == 0:
            raise ValueError("the map points of a registration must not all coincide")
        c, s = math.cos(yaw), math.sin(yaw)
        RA = A @ np.array([[c, s], [-s, c]])
        scale = float(np.sum(RA * B)) / var
        off = mb - scale * np.array([c * ma[0] - s * ma[1], s * ma[0] + c * ma[1]])
        return cls((float(off[0]), float(off[1]), float(np.mean(b[:, 2] - scale * a[:, 2]))), yaw, scale)


class SurfaceChart:
    """τ of a piecewise-linear map (mesh V, F and its image W in Ξ): a point of R³ is projected
    to the nearest point of S, then carried to Ξ by its barycentric coordinates."""

    def __init__(self, vertices, faces, mapped, candidates: int = 12):
        from scipy.spatial import cKDTree

        self.V = np.asarray(vertices, dtype=float)
        self.F = np.asarray(faces, dtype=np.int64)
        self.W = np.asarray(mapped, dtype=float)
        self._tree = cKDTree(self.V[self.F].mean(axis=1))
        self._k = min(int(candidates), len(self.F))

    @classmethod
    def of_map(cls, cmap) -> "SurfaceChart":
        """The chart of a poricov.mapper.reference.ConformalMap."""
        return cls(cmap.mesh.vertices, cmap.mesh.faces, cmap.W)

    def project(self, point) -> tuple[int, np.ndarray, float]:
        """(face, barycentric (3,), distance) of the point of S nearest `point` (3,)."""
        q = np.asarray(point, dtype=float).reshape(3)
        _, idx = self._tree.query(q, k=self._k)
        best = (-1, None, np.inf)
        for f in np.atleast_1d(idx):
            b = _closest_barycentric(q, *self.V[self.F[f]])
            d = float(np.linalg.norm(b @ self.V[self.F[f]] - q))
            if d < best[2]:
                best = (int(f), b, d)
        return best

    def to_xi(self, point) -> np.ndarray:
        """τ(π_S(point)): the position in Ξ (2,) of a measured position on (or near) S."""
        f, b, _ = self.project(point)
        return b @ self.W[self.F[f]]

    def tangent_to_xi(self, point, vec) -> np.ndarray:
        """A tangent vector of S at the projection of `point`, carried to Ξ by dτ (2,)."""
        f, _, _ = self.project(point)
        X, Xi = self.V[self.F[f]], self.W[self.F[f]]
        E_S = np.column_stack([X[1] - X[0], X[2] - X[0]])
        E_X = np.column_stack([Xi[1] - Xi[0], Xi[2] - Xi[0]])
        return E_X @ np.linalg.lstsq(E_S, np.asarray(vec, dtype=float), rcond=None)[0]


def _closest_barycentric(p, a, b, c) -> np.ndarray:
    """Barycentric coordinates of the point of triangle abc nearest p (Ericson, Real-Time
    Collision Detection §5.1.5)."""
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return np.array([1.0, 0.0, 0.0])
    bp = p - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return np.array([0.0, 1.0, 0.0])
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        v = d1 / (d1 - d3)
        return np.array([1 - v, v, 0.0])
    cp = p - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return np.array([0.0, 0.0, 1.0])
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        w = d2 / (d2 - d6)
        return np.array([1 - w, 0.0, w])
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return np.array([0.0, 1 - w, w])
    denom = 1.0 / (va + vb + vc)
    v, w = vb * denom, vc * denom
    return np.array([1 - v - w, v, w])
