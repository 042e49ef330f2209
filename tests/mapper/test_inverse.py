"""Tests of poricov.mapper.inverse: τ⁻¹∘τ = id, Jacobians against displacements, tangency, outside points."""
import numpy as np
import pytest
from scipy.spatial import Delaunay

from poricov.mapper.inverse import InverseMap, face_conformal_factor, face_jacobians
from poricov.mapper.mesh import SurfaceMesh


def cross2(u, v):
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]


def planar_mesh(k=16, seed=1):
    """Delaunay mesh of a jittered k×k grid on the unit square: xy (n, 2), F (m, 3) CCW.

    The jitter is tangential on the sides and zero at the corners, so no hull sliver exists for
    a smooth map to flip."""
    rng = np.random.default_rng(seed)
    g = np.linspace(0.0, 1.0, k)
    xy = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)
    jitter = rng.uniform(-0.3, 0.3, xy.shape) / (k - 1)
    jitter[(xy == 0) | (xy == 1)] = 0.0
    xy = xy + jitter
    F = Delaunay(xy).simplices.astype(np.int64)
    T = xy[F]
    cw = cross2(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]) < 0
    F[cw] = F[cw][:, ::-1]
    return xy, F


def height_field(xy):
    return np.column_stack([xy, 0.3 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1])])


def smooth_injective(xy):
    """A perturbation of a similarity with Jacobian determinant > 0: injective on the square."""
    x, y = xy[:, 0], xy[:, 1]
    u = np.column_stack([x + 0.1 * np.sin(2 * y), y + 0.1 * np.sin(2 * x)])
    return 0.8 * (u - 0.6)


def similarity(xy, s=0.7, theta=0.9, t=(-0.2, 0.1)):
    z = (xy[:, 0] + 1j * xy[:, 1]) * s * np.exp(1j * theta) + complex(*t)
    return np.column_stack([z.real, z.imag])


def random_face_points(F, q, seed=2, margin=0.05):
    """q random (face, barycentric) pairs, each weight ≥ margin so the face is unambiguous."""
    rng = np.random.default_rng(seed)
    faces = rng.integers(0, F.shape[0], q)
    b = rng.dirichlet(np.ones(3), q)
    b = margin + (1 - 3 * margin) * b
    return faces, b


def normals(V, F):
    T = V[F]
    n = np.cross(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


# --- face Jacobians and conformal factors -------------------------------------------------

def test_face_jacobian_by_hand():
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    W = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, 1.0]])
    J = face_jacobians(V, np.array([[0, 1, 2]]), W)
    np.testing.assert_allclose(J, [[[0.5, 0.0], [0.0, 1.0], [0.0, 1.0]]])


def test_face_jacobians_map_xi_edges_to_surface_edges():
    xy, F = planar_mesh()
    V, W = height_field(xy), smooth_injective(xy)
    J = face_jacobians(V, F, W)
    for i, j in [(0, 1), (0, 2), (1, 2)]:
        dxi = W[F[:, j]] - W[F[:, i]]
        dX = V[F[:, j]] - V[F[:, i]]
        np.testing.assert_allclose(np.einsum("mij,mj->mi", J, dxi), dX, atol=1e-12)


def test_conformal_factor_of_a_similarity_is_its_scale():
    xy, F = planar_mesh()
    V = np.column_stack([xy, np.zeros(len(xy))])
    np.testing.assert_allclose(face_conformal_factor(V, F, similarity(xy, s=0.7)), 0.7)


def test_conformal_factor_squares_to_the_area_ratio():
    xy, F = planar_mesh()
    V, W = height_field(xy), smooth_injective(xy)
    lam = face_conformal_factor(V, F, W)
    T, X = W[F], V[F]
    a_xi = 0.5 * np.abs(cross2(T[:, 1] - T[:, 0], T[:, 2] - T[:, 0]))
    a_s = 0.5 * np.linalg.norm(np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]), axis=1)
    np.testing.assert_allclose(lam ** 2 * a_s, a_xi, rtol=1e-12)


# --- InverseMap ---------------------------------------------------------------------------

def test_inverse_of_a_similarity_on_a_planar_mesh_is_exact():
    xy, F = planar_mesh()
    V = np.column_stack([xy, np.zeros(len(xy))])
    W = similarity(xy)
    inv = InverseMap(V, F, W)
    rng = np.random.default_rng(3)
    p = rng.uniform(0.02, 0.98, (2000, 2))               # interior of the (convex) square
    X = inv.to_surface(similarity(p))
    np.testing.assert_allclose(X[:, :2], p, atol=1e-12)
    np.testing.assert_allclose(X[:, 2], 0.0, atol=1e-15)


def test_inverse_after_forward_is_identity_on_a_curved_surface():
    xy, F = planar_mesh()
    V, W = height_field(xy), smooth_injective(xy)
    inv = InverseMap(V, F, W)
    faces, b = random_face_points(F, 5000)
    xi = np.einsum("qk,qkd->qd", b, W[F[faces]])           # τ of the surface points
    X = np.einsum("qk,qkd->qd", b, V[F[faces]])
    found, bary = inv.locate(xi)
    np.testing.assert_array_equal(found, faces)
    np.testing.assert_allclose(bary, b, atol=1e-12)
    np.testing.assert_allclose(inv.to_surface(xi), X, atol=1e-12)


def test_inverse_from_a_surface_mesh_matches_the_array_form():
    xy, F = planar_mesh(k=7)
    V, W = height_field(xy), smooth_injective(xy)
    hull = np.array([0, 6, 48, 42], dtype=np.int64)       # loops are not used by InverseMap
    mesh = SurfaceMesh(V, F, (hull, hull))
    p = smooth_injective(np.random.default_rng(4).uniform(0.05, 0.95, (100, 2)))
    np.testing.assert_array_equal(InverseMap(mesh, W).to_surface(p), InverseMap(V, F, W).to_surface(p))


def test_points_outside_the_mesh_image_give_minus_one_and_nan():
    xy, F = planar_mesh()
    V, W = height_field(xy), smooth_injective(xy)
    inv = InverseMap(V, F, W)
    p = np.array([[5.0, 5.0], [-3.0, 0.0], [np.nan, 0.0], [0.0, 0.0]])
    p[3] = np.einsum("k,kd->d", [0.2, 0.3, 0.5], W[F[7]])  # one inside point among them
    face, bary = inv.locate(p)
    np.testing.assert_array_equal(face, [-1, -1, -1, 7])
    assert np.all(np.isnan(bary[:3])) and np.all(np.isfinite(bary[3]))
    X = inv.to_surface(p)
    assert np.all(np.isnan(X[:3])) and np.all(np.isfinite(X[3]))
    assert np.all(np.isnan(inv.jacobian(p)[:3]))
    v = inv.velocity_to_surface(p, np.ones((4, 2)))
    assert np.all(np.isnan(v[:3])) and np.all(np.isfinite(v[3]))


def test_jacobian_at_points_is_the_containing_faces():
    xy, F = planar_mesh()
    V, W = height_field(xy), smooth_injective(xy)
    inv = InverseMap(V, F, W)
    faces, b = random_face_points(F, 500)
    xi = np.einsum("qk,qkd->qd", b, W[F[faces]])
    np.testing.assert_allclose(inv.jacobian(xi), face_jacobians(V, F, W)[faces], atol=0)


def test_velocity_to_surface_is_tangent_and_matches_a_finite_difference():
    xy, F = planar_mesh()
    V, W = height_field(xy), smooth_injective(xy)
    inv = InverseMap(V, F, W)
    faces, b = random_face_points(F, 1000, margin=0.2)
    xi = np.einsum("qk,qkd->qd", b, W[F[faces]])
    rng = np.random.default_rng(5)
    vel = rng.normal(size=(1000, 2))
    t = inv.velocity_to_surface(xi, vel)
    assert np.max(np.abs(np.einsum("qd,qd->q", t, normals(V, F)[faces]))) < 1e-12
    assert np.min(np.linalg.norm(t, axis=1)) > 0
    h = 1e-7 * np.min(np.linalg.norm(W[F[:, 1]] - W[F[:, 0]], axis=1))
    fd = (inv.to_surface(xi + h * vel) - inv.to_surface(xi)) / h  # stays inside the face
    np.testing.assert_allclose(t, fd, rtol=1e-5, atol=1e-6)


def test_inverse_map_rejects_flipped_faces():
    xy, F = planar_mesh(k=7)
    V = height_field(xy)
    W = xy * [1.0, -1.0]                                   # a reflection flips every face
    with pytest.raises(ValueError, match=f"{F.shape[0]} of {F.shape[0]} mapped faces are flipped"):
        InverseMap(V, F, W)


def test_inverse_map_rejects_coincident_vertices():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]])
    W = np.array([[0.0, 0], [1, 0], [0, 1], [0, 0]])      # vertex 3 lands on vertex 0
    F = np.array([[0, 1, 2], [3, 1, 2]])
    W_bad = W.copy()
    W_bad[3] = [1.0, 1.0]
    InverseMap(V, np.array([[0, 1, 2], [1, 3, 2]]), W_bad)  # the honest square builds
    with pytest.raises(ValueError):
        InverseMap(V, F, W)


def test_inverse_map_checks_its_inputs():
    xy, F = planar_mesh(k=7)
    V, W = height_field(xy), smooth_injective(xy)
    with pytest.raises(ValueError, match="W must have shape"):
        InverseMap(V, F, W[:-1])
    with pytest.raises(ValueError, match="needs the mapped vertices"):
        InverseMap(V, F)
    inv = InverseMap(V, F, W)
    with pytest.raises(ValueError, match=r"\(q, 2\)"):
        inv.locate(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="one velocity per point"):
        inv.velocity_to_surface(np.zeros((3, 2)), np.zeros((2, 2)))
