"""Step 6 (ours, not the paper's): close the gap between the paper's welded-and-rectified map and
a conformal, bijective one, by running the reference method's own problems domain-decomposed.

1. Boundary problem (poricov.mapper.conformal): E_C reduced to the boundary through the Dirichlet-to-
   Neumann matrix S = L_BB − L_BI L_II⁻¹ L_IB. Here S is assembled from per-patch Schur
   complements onto each patch's boundary + interface unknowns (their sum is the global Schur
   complement onto B ∪ Γ), then Γ is eliminated (poricov.mapper.patches.schur). Newton then updates the
   circle centres, radii and boundary correspondence — Koebe-style updates of the boundary data
   that every patch needs — from boundary data only, starting from the paper's map (steps 1–5).
   Harmonic extensions (eq. thm) are per-patch back-substitutions.
2. Area balancing (eq. tfm) with per-patch partial sums, then the boundary problem again in that
   gauge, as poricov.mapper.reference does.
3. Untangling (poricov.mapper.untangle, the reference's own: local to bands around the folds,
   run by every participant on the full map it holds).
4. Corner-angle correction (poricov.mapper.angle_correction's objective and Levenberg–Marquardt loop):
   the objective, gradient and Gauss–Newton matrix are sums over face corners, so every patch
   builds its own share H_p; each linear solve is the interface Schur complement of Σ_p H_p.
The result equals poricov.mapper.reference.reference_map to rounding and Newton/LM tolerances.
This module holds the boundary-problem pieces; steps 2 and 4 run over an Exchange in
poricov.mapper.patches.algorithm3 (area_balancing, the decomposed angle correction).
"""
from __future__ import annotations

import numpy as np

from poricov.mapper.boundary_newton import newton_line_search
from poricov.mapper.circles import CircleDomain
from poricov.mapper.conformal import _BoundaryProblem, _theta_from_map
from poricov.mapper.mesh import SurfaceMesh

from .schur import DecomposedSystem


class DecomposedBoundaryProblem(_BoundaryProblem):
    """poricov.mapper.conformal's boundary problem with S and the harmonic extension from a
    DecomposedSystem of the cotangent Laplacian (kept = all boundary vertices)."""

    def __init__(self, mesh: SurfaceMesh, system: DecomposedSystem, barrier: float):
        self._set_topology(mesh)
        self.system = system
        self._set_energy(system.schur_onto(self.B), barrier)

    def interior_load(self, f_I: np.ndarray) -> np.ndarray:
        """(n_B,) L_BI L_II⁻¹ f_I, by one decomposed solve (u_B = 0) and the rows of L at B."""
        from poricov.mapper.laplacian import cotangent_laplacian

        b = np.zeros(self.mesh.n_vertices)
        b[self.I] = f_I
        x = self.system.solve(b, self.B, np.zeros(self.nB))
        L = cotangent_laplacian(self.mesh.vertices, self.mesh.faces)
        return L[self.B] @ x

    def interior(self, u_B: np.ndarray) -> np.ndarray:
        vals = np.column_stack([u_B[: self.nB], u_B[self.nB :]])
        x = self.system.solve(np.zeros((self.mesh.n_vertices, 2)), self.B, vals)
        return x[self.I]


def theta_from_boundary(prob: _BoundaryProblem, W: np.ndarray, domain: CircleDomain) -> np.ndarray:
    """θ (angles per boundary vertex, hole circles) of a map whose boundary lies on `domain`'s
    circles, with every loop's angles made strictly monotone (a gap that runs backwards — the
    paper's harmonic map can fold at the boundary — is replaced by a share of the loop's
    arc-length gaps), so the boundary barrier is finite."""
    theta = _theta_from_map(prob, W, domain)
    off = 0
    for j, loop in enumerate(prob.mesh.loops):
        b = len(loop)
        sl = slice(off, off + b)
        sgn = 1.0 if j == 0 else -1.0
        phi = theta[sl]
        gaps = np.mod(sgn * np.diff(np.concatenate([phi, phi[:1]])), 2 * np.pi)
        P = prob.mesh.vertices[loop]
        seg = np.linalg.norm(np.roll(P, -1, axis=0) - P, axis=1)
        arc = 2 * np.pi * seg / seg.sum()
        total = gaps.sum()
        if not np.isclose(total, 2 * np.pi) or np.any(gaps < 0.05 * arc):
            gaps = np.maximum(gaps if np.isclose(total, 2 * np.pi) else arc, 0.05 * arc)
            gaps *= 2 * np.pi / gaps.sum()
        theta[sl] = phi[0] + sgn * np.concatenate([[0.0], np.cumsum(gaps[:-1])])
        off += b
    return theta


def match_gauge(W: np.ndarray, domain: CircleDomain, theta_guess: np.ndarray, prob: _BoundaryProblem):
    """Move a circle-domain map by the disk automorphism that puts its first hole's centre and its
    first outer vertex where the reference's initial guess has them (the gauge the boundary
    Newton pins). E_C is only nearly Möbius-invariant on a mesh, so the minimiser depends on this
    gauge; matching it makes the Newton end where the reference's does. On a disk (k = 0) the
    pinned gauge is three outer angles instead (_match_three_points)."""
    from scipy.optimize import brentq

    from poricov.mapper.normalize import circle_image, disk_automorphism as mob

    if prob.k == 0:
        return _match_three_points(W, domain, theta_guess, prob), domain
    t = complex(*theta_guess[prob.nB : prob.nB + 2])
    c, r = complex(*domain.centers[0]), float(domain.radii[0])
    # 1. M_a centres the first hole at 0: a = its hyperbolic centre, on the diameter through c
    d = c / abs(c) if abs(c) > 0 else 1.0
    x1, x2 = abs(c) - r, abs(c) + r
    h = brentq(lambda x: (x1 - x) / (1 - x * x1) + (x2 - x) / (1 - x * x2), x1, x2, xtol=1e-15)
    a = h * d
    rho = abs(mob(c + r * d, a))
    # 2. M_{−b} moves a circle of radius ρ at 0 to Euclidean centre t: |b|(1−ρ²)/(1−ρ²|b|²) = |t|
    if abs(t) > 0:
        x = brentq(lambda x: x * (1 - rho**2) / (1 - rho**2 * x * x) - abs(t), 0.0, 1.0 - 1e-15, xtol=1e-16)
        b = x * t / abs(t)
    else:
        b = 0j
    # 3. the rotation ψ between them puts the first outer vertex at angle θ_0
    z0 = mob(W[:, 0] + 1j * W[:, 1], a)
    u = mob(np.exp(1j * theta_guess[0]), b)
    psi = float(np.angle(u / z0[prob.B[0]]))
    s2 = -b * np.exp(-1j * psi)  # M_{−b}(e^{iψ} z) = e^{iψ} (z − s2) / (1 − s̄2 z)
    z = mob(z0, s2, psi)
    circ = [circle_image(*circle_image(cc, rr, a), s2, psi) for cc, rr in zip(domain.centers, domain.radii)]
    dom = CircleDomain(np.array([cc for cc, _ in circ]).reshape(-1, 2), np.array([rr for _, rr in circ]))
    return np.column_stack([z.real, z.imag]), dom


def _match_three_points(W: np.ndarray, domain: CircleDomain, theta_guess: np.ndarray, prob: _BoundaryProblem):
    """On a disk (k = 0) the boundary Newton pins three outer angles (boundary_newton.gauge):
    the Möbius map of the disk that puts the map's three pinned outer vertices at the guess's
    angles there (cross ratios; both triples on the unit circle in the same order)."""
    from poricov.mapper.boundary_newton import gauge

    pins = gauge(prob)
    z = W[prob.B[pins], 0] + 1j * W[prob.B[pins], 1]
    z = z / np.abs(z)
    w = np.exp(1j * theta_guess[pins])

    def to_0_1_inf(p):  # the Möbius matrix sending p[0], p[1], p[2] to 0, 1, ∞
        return np.array([[p[1] - p[2], -p[0] * (p[1] - p[2])], [p[1] - p[0], -p[2] * (p[1] - p[0])]])

    T = np.linalg.solve(to_0_1_inf(w), to_0_1_inf(z))
    u = W[:, 0] + 1j * W[:, 1]
    v = (T[0, 0] * u + T[0, 1]) / (T[1, 0] * u + T[1, 1])
    return np.column_stack([v.real, v.imag])


def valid_circles(domain: CircleDomain) -> bool:
    """Every hole circle inside the unit disk and apart from the others."""
    c, r = domain.centers, domain.radii
    if np.any(r <= 0) or np.any(np.hypot(c[:, 0], c[:, 1]) + r >= 1):
        return False
    d = np.linalg.norm(c[:, None] - c[None, :], axis=2) - r[:, None] - r[None, :]
    return bool(np.all(d[np.triu_indices(len(r), 1)] > 0))


def boundary_solve(prob: DecomposedBoundaryProblem, theta: np.ndarray):
    """Newton on the boundary problem: the reference's own solver (poricov.mapper.boundary_newton),
    so from the same start in the same gauge both end at the same minimiser."""
    return newton_line_search(prob, theta, None, pin_first_hole=True)
