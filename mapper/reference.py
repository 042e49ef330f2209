"""The reference mapper end to end: circle-domain map, untangling, optional refinement,
normalisation, and the map record (`ConformalMap`) with its .npz file format.

Steps and whose they are: the harmonic interior and the Möbius area balancing are the paper's
(eqs. thm, tfm); choosing the boundary data by conformal-energy minimisation, the boundary-order
barrier, untangling, the corner-angle correction and the distortion refinement are ours
(DESIGN.md §3).
"""
from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .circles import CircleDomain
from .conformal import LARGE_MESH_VERTICES, CircleMap, boundary_problem, circle_domain_map
from .inverse import face_conformal_factor, face_jacobians
from .mesh import SurfaceMesh
from .normalize import Normalisation, area_balancing_parameter, circle_image, disk_automorphism, normalise_rotation
from .quality import flipped_faces, map_quality
from .angle_correction import correct_map
from .refine import refine_conformal
from .untangle import untangled_map
from .errors import EmbeddingError

Progress = Callable[[str, float], None]

# Untangling bands tried in the area-balanced gauge before it is given up for the initial one.
BALANCED_RINGS = (3, 8)


@dataclass(frozen=True)
class ConformalMap:
    """τ: S → Ξ on the vertices of a mesh.

    mesh          : the validated surface mesh S.
    W             : (n, 2) vertex positions in Ξ.
    domain        : hole centres and radii of Ξ (outer circle = unit circle).
    normalisation : the disk automorphism that was applied (eq. tfm plus the fixed rotation).
    seconds       : wall time of the computation.
    """

    mesh: SurfaceMesh
    W: np.ndarray
    domain: CircleDomain
    normalisation: Normalisation
    seconds: float

    def quality(self) -> dict:
        q = map_quality(self.mesh, self.W, self.domain.centers, self.domain.radii)
        return dict(
            vertices=self.mesh.n_vertices,
            faces=self.mesh.n_faces,
            holes=self.mesh.n_holes,
            seconds=self.seconds,
            **q,
            centers=self.domain.centers.tolist(),
            radii=self.domain.radii.tolist(),
        )


def moved_by(cmap: CircleMap, s: complex) -> CircleMap:
    """cmap moved by the disk automorphism z ↦ (z − s) / (1 − s̄ z) (circles mapped exactly)."""
    z = disk_automorphism(cmap.W[:, 0] + 1j * cmap.W[:, 1], s)
    circles = [circle_image(c, r, s) for c, r in zip(cmap.domain.centers, cmap.domain.radii)]
    domain = CircleDomain(np.array([c for c, _ in circles]).reshape(-1, 2), np.array([r for _, r in circles]))
    return CircleMap(np.column_stack([z.real, z.imag]), domain, cmap.energy, cmap.iterations)


def reference_map(
    mesh: SurfaceMesh,
    refine_iterations: int = 0,
    balance_area: bool = True,
    correct_angles: bool | None = None,
    progress: Progress | None = None,
) -> ConformalMap:
    """Compute the reference map of a validated mesh.

    balance_area : normalise by the paper's area-balancing automorphism (eq. tfm), then re-solve
                   the boundary in that gauge; False keeps the gauge of the initial guess.
    The fixed rotation (poricov.mapper.normalize.normalise_rotation) is applied in both cases.
    correct_angles : minimise the corner-angle errors directly (poricov.mapper.angle_correction) after
                     untangling; the biggest single gain in mean angle distortion. Default: on
                     below LARGE_MESH_VERTICES (20k) vertices; above, its factorisations would
                     take minutes and most of the 4 GiB budget at 200k (measured: 202 s, 3.7 GB).
    refine_iterations : projected-Newton iterations of poricov.mapper.refine (0 = off). Refinement lowers
                        the worst distortion next to jagged holes at some cost in time.
    Raises poricov.mapper.errors.EmbeddingError (a ValueError) if no bijective map is found.
    """
    t0 = time.perf_counter()
    prob = boundary_problem(mesh, progress=progress)
    first = circle_domain_map(mesh, progress=progress, problem=prob)
    s, cmap = 0j, None
    if balance_area:
        # Area balancing (eq. tfm) moves the map by a disk automorphism; the boundary solve then
        # continues in that gauge (a few Newton steps), since E_C is only nearly invariant.
        s = area_balancing_parameter(first.W, mesh.vertices, mesh.faces)
        cmap = circle_domain_map(mesh, start=moved_by(first, s), progress=progress, problem=prob)
        try:
            cmap = untangled_map(mesh, cmap, rings=BALANCED_RINGS)
        except EmbeddingError:
            # A gauge that crowds a loop into a sliver of its circle (seen on a 3-D annulus: one
            # hole shrunk to radius 0.05 with all its vertices within 19°) is given up for the
            # initial one: eq. tfm is a normalisation, the map must stay bijective.
            s, cmap = 0j, None
    del prob
    if cmap is None:
        cmap = untangled_map(mesh, first)
    if correct_angles is None:
        correct_angles = mesh.n_vertices < LARGE_MESH_VERTICES
    if correct_angles:
        cmap = correct_map(mesh, cmap)
        if progress:
            progress("angle correction", 1.0)
    if refine_iterations > 0:
        cmap = refine_conformal(mesh, cmap, max_iter=refine_iterations)
        if progress:
            progress("refine", 1.0)
    W, domain, rot = normalise_rotation(cmap.W, cmap.domain, int(mesh.outer[0]))
    norm = Normalisation(s, rot)
    if flipped_faces(W, mesh.faces):
        raise RuntimeError("normalisation flipped a face; this is a bug, please report the mesh.")
    return ConformalMap(mesh, W, domain, norm, time.perf_counter() - t0)


def save_map(path: str | Path, cmap: ConformalMap) -> Path:
    """Write the map as .npz: vertices, faces, xi, centers, radii, loops (+ offsets), parents
    (of the vertices validation inserted; xi[:n − len(parents)] is τ at the input's vertices),
    face_jacobian (m,3,2) dX/dξ, conformal_factor (m,), varsigma, phi."""
    path = Path(path)
    m = cmap.mesh
    np.savez_compressed(
        path,
        vertices=m.vertices,
        faces=m.faces,
        xi=cmap.W,
        centers=cmap.domain.centers,
        radii=cmap.domain.radii,
        loops=np.concatenate(m.loops),
        loop_offsets=np.cumsum([0] + [len(l) for l in m.loops]),
        parents=m.parents,
        face_jacobian=face_jacobians(m.vertices, m.faces, cmap.W),
        conformal_factor=face_conformal_factor(m.vertices, m.faces, cmap.W),
        varsigma=np.array([cmap.normalisation.varsigma.real, cmap.normalisation.varsigma.imag]),
        phi=np.array(cmap.normalisation.phi),
        seconds=np.array(cmap.seconds),
    )
    return path


def load_map(path: str | Path) -> ConformalMap:
    """Read a map written by save_map."""
    d = np.load(Path(path))
    off = d["loop_offsets"]
    loops = tuple(d["loops"][off[i] : off[i + 1]] for i in range(len(off) - 1))
    parents = d["parents"] if "parents" in d.files else np.zeros((0, 2), np.int64)
    mesh = SurfaceMesh(d["vertices"], d["faces"], loops, parents)
    vs = d["varsigma"]
    return ConformalMap(
        mesh, d["xi"], CircleDomain(d["centers"], d["radii"]), Normalisation(complex(vs[0], vs[1]), float(d["phi"])), float(d["seconds"])
    )
