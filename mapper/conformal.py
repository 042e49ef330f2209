"""The reference mapper: a circle-domain conformal map τ: S → Ξ by conformal-energy minimisation.

Ours, not the paper's (DESIGN.md §3). The paper's Alg. 3 ends with a harmonic solve whose
boundary data (circle centres, radii, boundary correspondence) decides conformality; here that
boundary data is *optimised*: we minimise the discrete conformal energy

    E_C(u) = E_D(u) − A(u) = ½ (xᵀ L x + yᵀ L y) − Σ_faces signed area,     (≥ 0, = 0 iff conformal)

over maps u = (x, y) whose outer loop lies on the unit circle and whose hole loops lie on
circles with free centres and radii. A depends on boundary values only, so for fixed boundary
values the minimiser is the harmonic extension (paper eq. thm) and E_C reduces to a quadratic
form in the boundary values through the Dirichlet-to-Neumann (Schur complement) matrix
S = L_BB − L_BI L_II⁻¹ L_IB. The boundary problem — one angle per boundary vertex plus centre
and radius per hole — is solved by damped Newton. A mesh that already is a circle domain is an
exact minimiser (E_C = 0), which is what the known-answer tests check.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sla

from .boundary_newton import newton_line_search
from .circles import CircleDomain
from .dirichlet_to_neumann import schur_complement
from .initial_guess import filled_disk_start
from .laplacian import cotangent_laplacian
from .mesh import SurfaceMesh

Progress = Callable[[str, float], None]

# Weight of the log-barrier that keeps each loop's boundary angles in order.
BOUNDARY_BARRIER = 1e-6
# From this many vertices on, the reference mapper skips its angle correction (whose sparse
# factorisations would take minutes and most of the memory at 200k vertices) and the patch
# pipeline switches to its large-mesh settings.
LARGE_MESH_VERTICES = 20_000


@dataclass(frozen=True)
class CircleMap:
    """τ as vertex positions in Ξ.

    W          : (n, 2) mapped vertices.
    domain     : the circle domain Ξ (hole centres and radii, outer = unit circle).
    energy     : final conformal energy E_C (0 for an exactly conformal discrete map).
    iterations : Newton iterations of the boundary solve.
    """

    W: np.ndarray
    domain: CircleDomain
    energy: float
    iterations: int


class _BoundaryProblem:
    """E_C as a function of the boundary loops' angles, hole centres and radii.

    The interior is eliminated exactly: with S = L_BB − L_BI L_II⁻¹ L_IB (dense n_B square) and
    P the boundary area form (A = x_Bᵀ P y_B), E_C(u_B) = ½ u_Bᵀ H u_B, H = [[S, −P], [P, S]],
    for the harmonic interior u_I = −L_II⁻¹ L_IB u_B (paper eq. thm).
    """

    def __init__(self, mesh: SurfaceMesh, progress: Progress | None = None, barrier: float = 0.0):
        self._set_topology(mesh)
        L = cotangent_laplacian(mesh.vertices, mesh.faces)
        self.L_IB = L[self.I][:, self.B].tocsc()
        S, self.solver = schur_complement(L, self.I, self.B, progress)
        self._set_energy(S, barrier)

    def _set_topology(self, mesh: SurfaceMesh) -> None:
        """Boundary/interior split and, per boundary vertex, its loop."""
        self.mesh = mesh
        n = mesh.n_vertices
        self.B = np.concatenate(mesh.loops)
        self.nB = self.B.size
        mask = np.zeros(n, bool)
        mask[self.B] = True
        self.I = np.flatnonzero(~mask)
        self.loop_of = np.concatenate([np.full(len(l), j) for j, l in enumerate(mesh.loops)])
        self.k = mesh.n_holes

    def _set_energy(self, S: np.ndarray, barrier: float) -> None:
        """S and the boundary order: next and previous vertex on the loop, the 2π wrap at the
        loop's end, the loop's turning sense (+1 outer, counter-clockwise; −1 holes), each hole
        loop's slice of B, and the log-barrier weight that keeps the boundary angles in order
        (E_C alone folds the boundary next to jagged corners). The area form P is kept as these
        neighbour lists: it only couples consecutive loop vertices."""
        self.next = np.empty(self.nB, int)
        self.prev = np.empty(self.nB, int)
        self.wrap = np.zeros(self.nB)
        self.sign = np.where(self.loop_of == 0, 1.0, -1.0)
        self.hole_slices = []
        off = 0
        for j, loop in enumerate(self.mesh.loops):
            idx = off + np.arange(len(loop))
            self.next[idx] = np.roll(idx, -1)
            self.prev[idx] = np.roll(idx, 1)
            self.wrap[idx[-1]] = self.sign[idx[-1]] * 2 * np.pi
            if j:
                self.hole_slices.append(slice(off, off + len(loop)))
            off += len(loop)
        self.barrier = barrier
        self.Hxx = S

    @property
    def H(self) -> np.ndarray:
        """The dense (2 n_B)² form [[S, −P], [P, S]] (built on demand; the Newton never needs it)."""
        P = self._area_form()
        return np.block([[self.Hxx, -P], [P, self.Hxx]])

    def _area_form(self) -> np.ndarray:
        """P with A(u) = x_Bᵀ P y_B: ½ (x_a y_b − x_b y_a) over boundary half-edges a → b."""
        P = np.zeros((self.nB, self.nB))
        a = np.arange(self.nB)
        P[a, self.next] += 0.5
        P[self.next, a] -= 0.5
        return P

    def area_apply(self, v: np.ndarray) -> np.ndarray:
        """P v for v of shape (n_B,) or (n_B, m): (P v)_a = ½ (v_next(a) − v_prev(a))."""
        return 0.5 * (v[self.next] - v[self.prev])

    def _apply(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """H u for u = (x, y): (S x − P y, P x + S y), with one pass over S."""
        Sxy = self.Hxx @ np.column_stack([x, y])
        return Sxy[:, 0] - self.area_apply(y), self.area_apply(x) + Sxy[:, 1]

    def interior(self, u_B: np.ndarray) -> np.ndarray:
        """(n_I, 2) harmonic interior positions for boundary values u_B (2 n_B,)."""
        rhs = -(self.L_IB @ np.column_stack([u_B[: self.nB], u_B[self.nB :]]))
        return self.solver.solve(rhs)

    def interior_load(self, f_I: np.ndarray) -> np.ndarray:
        """(n_B,) L_BI L_II⁻¹ f_I: what an interior load f_I adds to (L u)_B of the harmonic u."""
        return self.L_IB.T @ self.solver.solve(f_I)

    def energy_u(self, u: np.ndarray) -> float:
        """½ uᵀ H u = ½ (xᵀS x + yᵀS y) − xᵀP y."""
        x, y = u[: self.nB], u[self.nB :]
        Sxy = self.Hxx @ np.column_stack([x, y])
        return 0.5 * float(x @ Sxy[:, 0] + y @ Sxy[:, 1]) - float(x @ self.area_apply(y))

    def free_boundary(self) -> np.ndarray:
        """Reduced least-squares conformal map (free boundary), two outer vertices pinned."""
        outer = len(self.mesh.loops[0])
        pins = np.array([0, outer // 2, self.nB, self.nB + outer // 2])
        vals = np.array([0.0, 1.0, 0.0, 0.0])
        free = np.setdiff1d(np.arange(2 * self.nB), pins)
        u = np.zeros(2 * self.nB)
        u[pins] = vals
        H = self.H
        rhs = -H[np.ix_(free, pins)] @ vals
        u[free] = sla.solve(H[np.ix_(free, free)], rhs, assume_a="sym")
        return u

    # -- parametrisation: θ = (φ per boundary vertex, (cx, cy, R) per hole) -------------------
    def circles(self, theta: np.ndarray):
        hp = theta[self.nB :].reshape(self.k, 3)
        cx = np.concatenate([[0.0], hp[:, 0]])[self.loop_of]
        cy = np.concatenate([[0.0], hp[:, 1]])[self.loop_of]
        R = np.concatenate([[1.0], hp[:, 2]])[self.loop_of]
        return cx, cy, R

    def positions(self, theta: np.ndarray) -> np.ndarray:
        phi = theta[: self.nB]
        cx, cy, R = self.circles(theta)
        return np.concatenate([cx + R * np.cos(phi), cy + R * np.sin(phi)])

    def _gaps(self, theta: np.ndarray) -> np.ndarray:
        """Oriented angular gap from each boundary vertex to the next one on its loop (> 0 if untangled)."""
        phi = theta[: self.nB]
        return self.sign * (phi[self.next] + self.wrap - phi)

    def energy(self, theta: np.ndarray) -> float:
        gaps = self._gaps(theta)
        if np.any(gaps <= 0):
            return np.inf
        return self.energy_u(self.positions(theta)) - self.barrier * float(np.sum(np.log(gaps)))

    def _hole_jacobian(self, c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Jx, Jy), each (n_B, 3k): d(x_B, y_B)/d(cx, cy, R) of every hole (zero off its loop)."""
        nB, k = self.nB, self.k
        Jx, Jy = np.zeros((nB, 3 * k)), np.zeros((nB, 3 * k))
        for h, on in enumerate(self.hole_slices):
            Jx[on, 3 * h] = 1.0
            Jy[on, 3 * h + 1] = 1.0
            Jx[on, 3 * h + 2] = c[on]
            Jy[on, 3 * h + 2] = s[on]
        return Jx, Jy

    def _apply_to_holes(self, Jx: np.ndarray, Jy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """H [Jx; Jy] as its (x, y) halves. Each column of J lives on one hole loop, so S J is
        taken loop by loop from S's column slices: O(n_B · hole vertices), not O(n_B² k)."""
        SJx, SJy = np.empty_like(Jx), np.empty_like(Jy)
        for h, on in enumerate(self.hole_slices):
            cols = slice(3 * h, 3 * h + 3)
            SJx[:, cols] = self.Hxx[:, on] @ Jx[on, cols]
            SJy[:, cols] = self.Hxx[:, on] @ Jy[on, cols]
        return SJx - self.area_apply(Jy), self.area_apply(Jx) + SJy

    def _gradient_parts(self, theta: np.ndarray):
        """(g, parts): the gradient of energy at θ and the pieces the Hessian reuses."""
        nB, k = self.nB, self.k
        phi = theta[:nB]
        _, _, R = self.circles(theta)
        c, s = np.cos(phi), np.sin(phi)
        u = self.positions(theta)
        gx, gy = self._apply(u[:nB], u[nB:])
        tx, ty = -R * s, R * c
        Jx, Jy = self._hole_jacobian(c, s)
        g = np.empty(nB + 3 * k)
        g[:nB] = gx * tx + gy * ty
        g[nB:] = Jx.T @ gx + Jy.T @ gy
        gaps = None
        if self.barrier > 0:
            gaps = self._gaps(theta)
            # −β Σ log(sign (φ_j − φ_i)), j = next(i) (a permutation: every index hit once)
            gb = self.barrier / gaps * self.sign
            g[self.next] -= gb
            g[np.arange(nB)] += gb
        return g, (R, c, s, gx, gy, tx, ty, Jx, Jy, gaps)

    def gradient(self, theta: np.ndarray, free: np.ndarray | None = None) -> np.ndarray:
        """The gradient of energy at θ (restricted to `free` if given): one pass over S."""
        g = self._gradient_parts(theta)[0]
        return g if free is None else g[free]

    def gradient_hessian(self, theta: np.ndarray, free: np.ndarray | None = None):
        """(g, Hessian) of energy at θ; with `free` (sorted indices), both restricted to it.

        With tangents t = (−R sin φ, R cos φ) the angle block of Jᵀ H J is
        S ∘ (tx txᵀ + ty tyᵀ) + P ∘ (ty txᵀ − tx tyᵀ): one rank-2 product times S, plus entries
        on consecutive loop vertices only (P's pattern)."""
        nB, k = self.nB, self.k
        g, (R, c, s, gx, gy, tx, ty, Jx, Jy, gaps) = self._gradient_parts(theta)
        n_p = nB + 3 * k
        Hm = np.empty((n_p, n_p))
        T = np.column_stack([tx, ty])
        bb = Hm[:nB, :nB]
        np.matmul(T, T.T, out=bb)
        bb *= self.Hxx
        i, j = np.arange(nB), self.next
        pij = 0.5 * (ty[i] * tx[j] - tx[i] * ty[j])
        bb[i, j] += pij
        bb[j, i] += pij
        HJx, HJy = self._apply_to_holes(Jx, Jy)
        cross = tx[:, None] * HJx + ty[:, None] * HJy
        Hm[:nB, nB:] = cross
        Hm[nB:, :nB] = cross.T
        Hm[nB:, nB:] = Jx.T @ HJx + Jy.T @ HJy
        # Second-derivative terms of the circle parametrisation.
        Hm[i, i] += -(gx * R * c + gy * R * s)
        for h, on in enumerate(self.hole_slices):
            col = nB + 3 * h + 2
            t = -gx[on] * s[on] + gy[on] * c[on]
            Hm[on, col] += t
            Hm[col, on] += t
        if gaps is not None:
            # the barrier's Hessian: β/gap² on each pair (i, next(i))
            h2 = self.barrier / gaps**2
            Hm[i, i] += h2
            Hm[j, j] += h2
            Hm[i, j] -= h2
            Hm[j, i] -= h2
        if free is None:
            return g, Hm
        return g[free], _submatrix(Hm, free)


def _submatrix(A: np.ndarray, keep: np.ndarray) -> np.ndarray:
    """A[keep][:, keep] for sorted `keep`, copied run by run (the gauge drops only a few entries,
    so this is a handful of block copies instead of a gather of every element)."""
    keep = np.asarray(keep)
    breaks = np.flatnonzero(np.diff(keep) != 1) + 1
    starts = np.concatenate([[0], breaks])
    stops = np.concatenate([breaks, [keep.size]])
    runs = [(int(a), int(b), int(keep[a])) for a, b in zip(starts, stops)]
    out = np.empty((keep.size, keep.size))
    for a, b, src in runs:
        for c, d, src2 in runs:
            out[a:b, c:d] = A[src : src + b - a, src2 : src2 + d - c]
    return out


def _initial_theta(prob: _BoundaryProblem, u0: np.ndarray) -> np.ndarray:
    """θ from boundary positions u0 (2 n_B,) (poricov.mapper.initial_guess): circles of equal
    area about each loop's area centroid, angles by arc length along each loop's image."""
    nB = prob.nB
    z = u0[:nB] + 1j * u0[nB:]
    loops, off = [], 0
    for loop in prob.mesh.loops:
        loops.append(np.arange(off, off + len(loop)))
        off += len(loop)

    def area_centroid(idx):
        p = z[idx]
        q = np.roll(p, -1)
        cr = (p.conj() * q).imag
        a = 0.5 * cr.sum()
        cen = ((p + q) * cr).sum() / (6 * a)
        return a, cen

    a0, c0 = area_centroid(loops[0])
    if a0 <= 0:
        # The free-boundary map drew loop 0 as an inner boundary (e.g. a 3-D annulus whose two
        # loops are about as long): w = 1/(z − c), c inside loop 0's image, is conformal and
        # makes loop 0 the outer one, counter-clockwise.
        z = 1.0 / (z - c0)
        a0, c0 = area_centroid(loops[0])
    scale = np.sqrt(np.pi / a0)
    z = (z - c0) * scale
    theta = np.empty(nB + 3 * prob.k)
    for j, idx in enumerate(loops):
        p = z[idx]
        if j == 0:
            cen, rad, sign = 0.0, 1.0, 1.0
        else:
            a, cen = area_centroid(idx)
            rad, sign = np.sqrt(abs(a) / np.pi), -1.0
            theta[nB + 3 * (j - 1) : nB + 3 * j] = [cen.real, cen.imag, rad]
        seg = np.abs(np.roll(p, -1) - p)
        s = np.concatenate([[0.0], np.cumsum(seg)[:-1]]) / seg.sum()
        ang = np.angle(p - cen)
        offset = np.angle(np.mean(np.exp(1j * (ang - sign * 2 * np.pi * s))))
        theta[idx] = offset + sign * 2 * np.pi * s
    return theta


def _theta_from_map(prob: _BoundaryProblem, W: np.ndarray, domain: CircleDomain) -> np.ndarray:
    """θ of a map whose boundary vertices lie on the circles of `domain` (angles unwrapped per loop)."""
    cx = np.concatenate([[0.0], domain.centers[:, 0]])[prob.loop_of]
    cy = np.concatenate([[0.0], domain.centers[:, 1]])[prob.loop_of]
    phi = np.arctan2(W[prob.B, 1] - cy, W[prob.B, 0] - cx)
    off = 0
    for loop in prob.mesh.loops:
        sl = slice(off, off + len(loop))
        phi[sl] = np.unwrap(phi[sl])
        off += len(loop)
    return np.concatenate([phi, np.column_stack([domain.centers, domain.radii]).ravel()])


def boundary_problem(mesh: SurfaceMesh, barrier: float = BOUNDARY_BARRIER, progress: Progress | None = None) -> _BoundaryProblem:
    """The boundary problem of a validated mesh (its Dirichlet-to-Neumann matrix and interior
    factorisation), to hand to circle_domain_map for more than one solve on the same mesh."""
    return _BoundaryProblem(mesh, progress, barrier)


def circle_domain_map(
    mesh: SurfaceMesh,
    start: CircleMap | None = None,
    progress: Progress | None = None,
    problem: _BoundaryProblem | None = None,
) -> CircleMap:
    """Conformal map of a validated mesh onto a circle domain (not yet normalised).

    mesh : SurfaceMesh with loops[0] the outer boundary.
    Returns a CircleMap whose outer loop lies on the unit circle and hole loops on their circles
    exactly (up to rounding), interior vertices the harmonic extension. It can have flipped
    faces next to jagged boundaries; poricov.mapper.untangle deals with those.

    start : a previous map (e.g. one moved by a disk automorphism) to continue from.
    The first hole's centre stays where the start (or the initial guess) puts it: that fixes the
    Möbius gauge. E_C is only nearly Möbius-invariant on a mesh, and leaving the gauge free lets
    Newton crawl along a nearly flat valley toward a gauge with *worse* angle distortion.
    problem : the mesh's boundary_problem, if already built (it is the costly part).
    """
    prob = problem if problem is not None else _BoundaryProblem(mesh, progress, BOUNDARY_BARRIER)
    if start is None:
        theta = _initial_theta(prob, filled_disk_start(prob))
    else:
        theta = _theta_from_map(prob, start.W, start.domain)
    theta, E, iters = newton_line_search(prob, theta, progress, pin_first_hole=True)
    return circle_map_from_theta(prob, theta, E, iters)


def circle_map_from_theta(prob: _BoundaryProblem, theta: np.ndarray, E: float, iters: int) -> CircleMap:
    """The CircleMap of boundary data θ: boundary on the circles, interior harmonic (eq. thm)."""
    u_B = prob.positions(theta)
    W = np.empty((prob.mesh.n_vertices, 2))
    W[prob.B, 0], W[prob.B, 1] = u_B[: prob.nB], u_B[prob.nB :]
    W[prob.I] = prob.interior(u_B)
    hp = theta[prob.nB :].reshape(prob.k, 3)
    return CircleMap(W=W, domain=CircleDomain(hp[:, :2].copy(), hp[:, 2].copy()), energy=float(E), iterations=iters)
