"""Tests of poricov.mapper.quality (and the map plot): hand-worked triangles, identities, a planar annulus."""
import numpy as np
import pytest
from scipy.spatial import Delaunay

from poricov.mapper.mesh import SurfaceMesh
from poricov.mapper.quality import (
    angle_distortion_deg,
    beltrami_coefficient,
    corner_angles,
    flipped_faces,
    map_quality,
    signed_areas,
)

ONE_FACE = np.array([[0, 1, 2]])


def cross2(u, v):
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]


def planar_mesh(n=80, seed=0):
    """Delaunay mesh of random points in the unit square: V (n, 3) with z = 0, F (m, 3) CCW."""
    rng = np.random.default_rng(seed)
    xy = np.vstack([[[0, 0], [1, 0], [1, 1], [0, 1]], rng.random((n - 4, 2))])
    F = Delaunay(xy).simplices.astype(np.int64)
    T = xy[F]
    cw = cross2(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]) < 0
    F[cw] = F[cw][:, ::-1]
    return np.column_stack([xy, np.zeros(n)]), F


def rotation(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def as_points(w):
    return np.column_stack([w.real, w.imag])


def annulus_mesh(center=(0.15, -0.1), r=0.4, k=16):
    """Planar annulus: outer ring on the unit circle, inner ring on the circle (center, r)."""
    t = 2 * np.pi * np.arange(k) / k
    outer = np.column_stack([np.cos(t), np.sin(t)])
    inner = np.asarray(center) + r * outer
    V = np.column_stack([np.vstack([outer, inner]), np.zeros(2 * k)])
    o, h = np.arange(k), k + np.arange(k)
    o1, h1 = np.roll(o, -1), np.roll(h, -1)
    F = np.vstack([np.column_stack([o, o1, h]), np.column_stack([h, o1, h1])]).astype(np.int64)
    loops = (o.astype(np.int64), h[::-1].astype(np.int64))
    return SurfaceMesh(V, F, loops)


# --- corner angles -------------------------------------------------------------------------

def test_right_isosceles_angles():
    P = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(corner_angles(P, ONE_FACE), [[np.pi / 2, np.pi / 4, np.pi / 4]])


def test_30_60_90_angles_sit_at_their_corners_in_3d():
    P = np.array([[0.0, 0.0, 0.0], [np.sqrt(3.0), 0.0, 0.0], [0.0, 1.0, 0.0]]) @ rotation([1, 2, 3], 0.7).T
    np.testing.assert_allclose(corner_angles(P, ONE_FACE), [np.radians([90.0, 30.0, 60.0])])


def test_angles_of_every_face_sum_to_pi():
    V, F = planar_mesh()
    V = V.copy()
    V[:, 2] = np.sin(3 * V[:, 0]) * V[:, 1]
    np.testing.assert_allclose(corner_angles(V, F).sum(axis=1), np.pi, atol=1e-12)


# --- angle distortion ---------------------------------------------------------------------

def test_distortion_zero_for_a_similarity_of_a_planar_mesh():
    V, F = planar_mesh()
    z = V[:, 0] + 1j * V[:, 1]
    W = as_points((0.3 - 0.8j) * z + (0.1 + 0.2j))
    assert np.max(angle_distortion_deg(V, F, W)) < 1e-10


def test_distortion_of_a_vertical_stretch_by_hand():
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    W = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])      # angles 90°, atan 2, atan ½
    d = np.degrees(np.arctan(2.0)) - 45.0
    np.testing.assert_allclose(angle_distortion_deg(V, ONE_FACE, W), [[0.0, d, d]], atol=1e-12)


# --- Beltrami coefficient -----------------------------------------------------------------

def test_mu_zero_for_rotation_and_scaling():
    V, F = planar_mesh()
    z = V[:, 0] + 1j * V[:, 1]
    W = as_points(2.5 * np.exp(1.1j) * z - 0.3)
    assert np.max(np.abs(beltrami_coefficient(V, F, W))) < 1e-12


def test_mu_zero_for_an_isometric_copy_in_3d():
    """The face frame must be isometric: a rigidly moved planar mesh mapped by a similarity."""
    V, F = planar_mesh()
    V3 = V @ rotation([0.3, -1.0, 0.4], 2.0).T + [1.0, 2.0, 3.0]
    z = V[:, 0] + 1j * V[:, 1]
    W = as_points(0.7j * z)
    assert np.max(np.abs(beltrami_coefficient(V3, F, W))) < 1e-12


@pytest.mark.parametrize("k", [0.3, -0.5, 0.2j, 0.4 - 0.3j, -0.1 + 0.6j])
def test_mu_equals_k_for_z_plus_k_zbar(k):
    V, F = planar_mesh()
    z = V[:, 0] + 1j * V[:, 1]
    W = as_points(z + k * np.conj(z))
    np.testing.assert_allclose(beltrami_coefficient(V, F, W), k, atol=1e-12)


@pytest.mark.parametrize("k", [0.3, 0.4 - 0.3j])
def test_abs_mu_is_frame_independent_on_a_tilted_copy(k):
    V, F = planar_mesh()
    V3 = V @ rotation([1.0, 1.0, 0.2], 1.3).T
    z = V[:, 0] + 1j * V[:, 1]
    W = as_points(z + k * np.conj(z))
    np.testing.assert_allclose(np.abs(beltrami_coefficient(V3, F, W)), abs(k), atol=1e-12)


def test_mu_of_a_vertical_stretch_by_hand():
    # x + 2iy = (3/2) z − (1/2) z̄, so μ = −1/3.
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    W = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    np.testing.assert_allclose(beltrami_coefficient(V, ONE_FACE, W), [-1.0 / 3.0], atol=1e-14)


def test_mu_equals_k_on_a_face_whose_normal_is_minus_z():
    # Reversed face in the xy plane: its frame is the half-turn (x, y) → (x, −y), so the map
    # z̄ + k z seen from that frame is ζ ↦ ζ + k ζ̄.
    V = np.array([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]])
    z = V[:, 0] + 1j * V[:, 1]
    k = 0.25 + 0.1j
    W = as_points(np.conj(z) + k * z)
    np.testing.assert_allclose(beltrami_coefficient(V, ONE_FACE, W), [k], atol=1e-14)


# --- signed areas and flips ---------------------------------------------------------------

def test_signed_area_by_hand():
    W = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 3.0]])
    np.testing.assert_allclose(signed_areas(W, ONE_FACE), [3.0])
    np.testing.assert_allclose(signed_areas(W, ONE_FACE[:, ::-1]), [-3.0])


def test_orientation_reversing_map_flips_every_face():
    V, F = planar_mesh()
    z = V[:, 0] + 1j * V[:, 1]
    W = as_points(np.conj(z) + 0.5 * z)
    assert flipped_faces(W, F) == F.shape[0]
    assert np.all(np.abs(beltrami_coefficient(V, F, W)) > 1.0)
    assert flipped_faces(V[:, :2], F) == 0


def test_degenerate_mapped_face_counts_as_flipped():
    W = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    F = np.array([[0, 1, 2], [0, 1, 3]])
    assert flipped_faces(W, F) == 1


# --- map_quality --------------------------------------------------------------------------

def test_map_quality_of_the_identity_on_a_planar_annulus():
    mesh = annulus_mesh()
    W = mesh.vertices[:, :2]
    q = map_quality(mesh, W, [[0.15, -0.1]], [0.4])
    assert q["outer_circle_error"] < 1e-14
    assert q["hole_circle_error_max"] < 1e-14
    assert q["flipped_faces"] == 0
    assert q["angle_distortion_max_deg"] < 1e-10 and q["mu_max"] < 1e-12
    assert set(q) == {"angle_distortion_mean_deg", "angle_distortion_std_deg",
                      "angle_distortion_max_deg", "mu_mean", "mu_max", "flipped_faces",
                      "outer_circle_error", "hole_circle_error_max"}
    assert all(type(v) in (float, int) for v in q.values())
    assert type(q["flipped_faces"]) is int


def test_map_quality_compares_loop_0_with_the_unit_circle_and_holes_with_their_circles():
    mesh = annulus_mesh()
    W = 1.1 * mesh.vertices[:, :2]
    q = map_quality(mesh, W, [[0.165, -0.11]], [0.44])
    assert q["outer_circle_error"] == pytest.approx(0.1, abs=1e-12)
    assert q["hole_circle_error_max"] < 1e-12
    q = map_quality(mesh, W, [[0.15, -0.1]], [0.4])       # the unscaled hole circle
    assert q["hole_circle_error_max"] > 0.05


def test_map_quality_statistics_of_a_stretch():
    mesh = annulus_mesh()
    W = mesh.vertices[:, :2] * [1.0, 1.5]                 # x + 1.5iy: μ = −0.2 everywhere
    q = map_quality(mesh, W, [[0.15, -0.15]], [0.4])
    d = angle_distortion_deg(mesh.vertices, mesh.faces, W)
    assert q["angle_distortion_mean_deg"] == pytest.approx(d.mean())
    assert q["angle_distortion_std_deg"] == pytest.approx(d.std())
    assert q["angle_distortion_max_deg"] == pytest.approx(d.max())
    assert q["mu_mean"] == pytest.approx(0.2) and q["mu_max"] == pytest.approx(0.2)


def test_map_quality_needs_one_circle_per_hole():
    mesh = annulus_mesh()
    with pytest.raises(ValueError, match="1 holes"):
        map_quality(mesh, mesh.vertices[:, :2], np.zeros((2, 2)), [0.1, 0.1])


# --- preconditions ------------------------------------------------------------------------

@pytest.mark.parametrize("V, F, W, match", [
    (np.zeros((3, 2)), ONE_FACE, np.zeros((3, 2)), "shape"),
    (np.zeros((3, 3)), np.array([[0, 1, 3]]), np.zeros((3, 2)), r"\[0, 3\)"),
    (np.zeros((3, 3)), np.array([[0.0, 1.0, 2.0]]), np.zeros((3, 2)), "integer"),
    (np.zeros((3, 3)), ONE_FACE, np.zeros((4, 2)), "W must have shape"),
    (np.full((3, 3), np.nan), ONE_FACE, np.zeros((3, 2)), "finite"),
])
def test_bad_inputs_raise_value_error(V, F, W, match):
    with pytest.raises(ValueError, match=match):
        angle_distortion_deg(V, F, W)
    with pytest.raises(ValueError):
        beltrami_coefficient(V, F, W)


# --- the map plot -------------------------------------------------------------------------

def test_plot_map_writes_a_png(tmp_path):
    from poricov.mapper.plot import plot_map

    mesh = annulus_mesh()
    V = mesh.vertices.copy()
    V[:, 2] = 0.3 * V[:, 0] ** 2
    mesh = SurfaceMesh(V, mesh.faces, mesh.loops)
    path = plot_map(mesh, V[:, :2] * [1.0, 0.9], [[0.15, -0.09]], [0.4], tmp_path / "map.png",
                    title="annulus")
    data = (tmp_path / "map.png").read_bytes()
    assert str(path) == str(tmp_path / "map.png")
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 1000
