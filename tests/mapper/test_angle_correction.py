"""Tests of poricov.mapper.angle_correction: the angle Jacobian by finite differences, a circle domain
left alone, and on a bumpy square with a square hole — no flips, loops on circles, lower
distortion, deterministic."""
import numpy as np
import pytest

from poricov.mapper.angle_correction import _MappedAngles, conformal_energy, correct_map
from poricov.mapper.circles import CircleDomain, circle_error
from poricov.mapper.conformal import CircleMap, circle_domain_map
from poricov.mapper.quality import angle_distortion_deg, corner_angles, flipped_faces
from poricov.mapper.untangle import untangle
from poricov.mapper.validate import validate_mesh


def bumpy_square_with_hole(n=17, hole=(6, 10), jitter=0.25, seed=0):
    """A jittered n×n grid on [−1, 1]² minus the cells [hole[0], hole[1])², lifted to a bump.

    The square corners of both loops and the bump make the circle-domain map visibly
    non-conformal next to the boundaries, which is what the correction is for.
    """
    rng = np.random.default_rng(seed)
    t = np.linspace(-1.0, 1.0, n)
    X, Y = np.meshgrid(t, t, indexing="ij")
    P = np.column_stack([X.ravel(), Y.ravel()])
    h = t[1] - t[0]
    on_edge = (np.abs(P) > 1 - 1e-9).any(axis=1)
    P[~on_edge] += jitter * h * rng.uniform(-1, 1, (int((~on_edge).sum()), 2))
    idx = np.arange(n * n).reshape(n, n)
    faces = []
    for i in range(n - 1):
        for j in range(n - 1):
            if hole[0] <= i < hole[1] and hole[0] <= j < hole[1]:
                continue
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            faces += [[a, b, c], [a, c, d]] if (i + j) % 2 else [[a, b, d], [b, c, d]]
    F = np.array(faces)
    used = np.unique(F)
    remap = np.full(n * n, -1)
    remap[used] = np.arange(used.size)
    P = P[used]
    z = 0.6 * np.exp(-((P[:, 0] - 0.45) ** 2 + (P[:, 1] + 0.3) ** 2) / 0.15)
    return validate_mesh(np.column_stack([P, z]), remap[F])


def planar_annulus(rings=6, per_ring=40, inner=0.35):
    """A planar annulus between the unit circle and the circle of radius `inner` at the origin:
    a circle domain already, so its identity map is the answer."""
    r = np.geomspace(inner, 1.0, rings)
    V, F = [], []
    for i, ri in enumerate(r):
        a = 2 * np.pi * (np.arange(per_ring) + 0.5 * i) / per_ring
        V.append(np.column_stack([ri * np.cos(a), ri * np.sin(a), np.zeros(per_ring)]))
    V = np.vstack(V)
    for i in range(rings - 1):
        lo, hi = i * per_ring + np.arange(per_ring), (i + 1) * per_ring + np.arange(per_ring)
        lo1, hi1 = np.roll(lo, -1), np.roll(hi, -1)
        F += [np.column_stack([lo, hi, lo1]), np.column_stack([lo1, hi, hi1])]
    return validate_mesh(V, np.vstack(F))


@pytest.fixture(scope="module")
def bumpy():
    mesh = bumpy_square_with_hole()
    cmap = circle_domain_map(mesh)
    W, left = untangle(mesh, cmap.W, cmap.domain)
    assert left == 0
    start = CircleMap(W, cmap.domain, cmap.energy, cmap.iterations)
    return mesh, start, correct_map(mesh, start)


def loop_errors(mesh, W, domain):
    outer = circle_error(W[mesh.outer], np.zeros(2), 1.0)
    holes = [circle_error(W[l], c, r) for l, c, r in zip(mesh.holes, domain.centers, domain.radii)]
    return outer, max(holes)


# --- the angles and their Jacobian ---------------------------------------------------------

def test_mapped_angles_match_corner_angles_and_sum_to_pi():
    mesh = bumpy_square_with_hole()
    W = mesh.vertices[:, :2]
    alpha = _MappedAngles(mesh.faces, mesh.n_vertices).angles(W)
    np.testing.assert_allclose(alpha, corner_angles(W, mesh.faces).ravel(), atol=1e-13)
    np.testing.assert_allclose(alpha.reshape(-1, 3).sum(axis=1), np.pi, atol=1e-13)


def test_mapped_angles_are_negative_on_a_flipped_face():
    W = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    one = _MappedAngles(np.array([[0, 1, 2]]), 3)
    np.testing.assert_allclose(one.angles(W), [np.pi / 2, np.pi / 4, np.pi / 4])
    assert np.all(one.angles(W[[0, 2, 1]]) < 0)


def test_angle_jacobian_matches_finite_differences():
    mesh = bumpy_square_with_hole(n=6, hole=(2, 4))
    rng = np.random.default_rng(1)
    W = mesh.vertices[:, :2] + 0.01 * rng.standard_normal((mesh.n_vertices, 2))
    ma = _MappedAngles(mesh.faces, mesh.n_vertices)
    J = ma.jacobian(W).toarray()
    h = 1e-6
    for col in rng.choice(2 * mesh.n_vertices, 12, replace=False):
        i, d = col % mesh.n_vertices, col // mesh.n_vertices
        Wp, Wm = W.copy(), W.copy()
        Wp[i, d] += h
        Wm[i, d] -= h
        np.testing.assert_allclose(J[:, col], (ma.angles(Wp) - ma.angles(Wm)) / (2 * h), atol=1e-6)


# --- known answer ----------------------------------------------------------------------------

def test_a_circle_domain_is_left_where_it_is():
    mesh = planar_annulus()
    W = mesh.vertices[:, :2].copy()
    start = CircleMap(W, CircleDomain(np.zeros((1, 2)), np.array([0.35])), 0.0, 0)
    out = correct_map(mesh, start)
    np.testing.assert_allclose(out.W, W, atol=1e-12)
    assert angle_distortion_deg(mesh.vertices, mesh.faces, out.W).max() < 1e-9


# --- the bumpy square ------------------------------------------------------------------------

def test_correction_never_flips_a_face(bumpy):
    mesh, _, out = bumpy
    assert flipped_faces(out.W, mesh.faces) == 0


def test_boundary_stays_on_its_circles(bumpy):
    mesh, _, out = bumpy
    outer, holes = loop_errors(mesh, out.W, out.domain)
    assert outer <= 1e-9 and holes <= 1e-9
    c, r = out.domain.centers[0], out.domain.radii[0]
    assert np.hypot(*c) + r < 1  # the hole circle inside the unit disk


def test_correction_lowers_mean_and_hole_ring_distortion(bumpy):
    mesh, start, out = bumpy
    before = angle_distortion_deg(mesh.vertices, mesh.faces, start.W)
    after = angle_distortion_deg(mesh.vertices, mesh.faces, out.W)
    assert after.mean() < 0.9 * before.mean()
    ring = np.isin(mesh.faces, mesh.holes[0]).any(axis=1)
    assert after[ring].mean() < before[ring].mean()


def test_gauge_is_kept(bumpy):
    mesh, start, out = bumpy
    first = mesh.outer[0]
    assert np.arctan2(*out.W[first, ::-1]) == pytest.approx(np.arctan2(*start.W[first, ::-1]), abs=1e-12)
    np.testing.assert_allclose(out.domain.centers[0], start.domain.centers[0], atol=1e-15)


def test_record_carries_the_conformal_energy_and_iterations(bumpy):
    mesh, start, out = bumpy
    assert out.energy == pytest.approx(conformal_energy(mesh, out.W))
    assert out.iterations > start.iterations


def test_correction_is_deterministic(bumpy):
    mesh, start, out = bumpy
    again = correct_map(mesh, start)
    assert np.array_equal(again.W, out.W)
    assert np.array_equal(again.domain.radii, out.domain.radii)


def test_zero_iterations_return_the_input(bumpy):
    mesh, start, _ = bumpy
    out = correct_map(mesh, start, iterations=0)
    np.testing.assert_allclose(out.W, start.W, atol=1e-14)


def test_a_flipped_input_is_refused(bumpy):
    mesh, start, _ = bumpy
    W = start.W.copy()
    interior = np.setdiff1d(np.arange(mesh.n_vertices), mesh.boundary_vertices)
    v = interior[0]
    W[v] = -W[v] * 3  # far outside its one-ring: flips the faces around it
    with pytest.raises(ValueError, match="flip-free"):
        correct_map(mesh, CircleMap(W, start.domain, 0.0, 0))


def test_bad_iterations_are_refused(bumpy):
    mesh, start, _ = bumpy
    with pytest.raises(ValueError, match="iterations"):
        correct_map(mesh, start, iterations=-1)
