"""Cotangent Laplacian: a hand-computed triangle, identities, and the annulus modulus."""
import numpy as np
import pytest
from scipy.spatial import Delaunay

from poricov.mapper.laplacian import InteriorSolver, cotangent_laplacian, cotangent_weights, face_areas


def test_one_right_triangle_by_hand():
    V = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    F = np.array([[0, 1, 2]])
    # corner 0 is 90° (cot 0), corners 1 and 2 are 45° (cot 1): half-cotangents 0, ½, ½
    assert np.allclose(cotangent_weights(V, F), [[0.0, 0.5, 0.5]])
    L = cotangent_laplacian(V, F).toarray()
    expected = np.array([[1.0, -0.5, -0.5], [-0.5, 0.5, 0.0], [-0.5, 0.0, 0.5]])
    assert np.allclose(L, expected)
    assert face_areas(V, F)[0] == pytest.approx(0.5)


def _planar_mesh(n=15, seed=0):
    rng = np.random.default_rng(seed)
    g = np.linspace(0, 1, n)
    P = np.array([(x, y) for x in g for y in g])
    inner = (P[:, 0] > 0) & (P[:, 0] < 1) & (P[:, 1] > 0) & (P[:, 1] < 1)
    P[inner] += rng.uniform(-0.2, 0.2, (inner.sum(), 2)) / n
    F = Delaunay(P).simplices
    return np.column_stack([P, np.zeros(len(P))]), F


def test_constants_in_kernel_and_linear_functions_give_area():
    V, F = _planar_mesh()
    L = cotangent_laplacian(V, F)
    assert np.allclose(L @ np.ones(len(V)), 0, atol=1e-12)
    assert abs(L - L.T).max() < 1e-14
    # ½ xᵀ L x = ½ ∫ |∇x|² = ½ · area for x the first coordinate (|∇x| = 1)
    x = V[:, 0]
    assert 0.5 * x @ (L @ x) == pytest.approx(0.5 * face_areas(V, F).sum(), rel=1e-12)


def test_face_weights_scale_each_face():
    V, F = _planar_mesh(6)
    w = np.linspace(0.5, 2.0, len(F))
    x = V[:, 1] ** 2 + V[:, 0]
    Lw = cotangent_laplacian(V, F, w)
    per_face = [x @ (cotangent_laplacian(V, F[[f]]) @ x) for f in range(len(F))]
    assert x @ (Lw @ x) == pytest.approx(np.dot(w, per_face), rel=1e-12)


def _annulus(r, n_rad=24, n_ang=160):
    rho = np.geomspace(r, 1.0, n_rad)  # conformal spacing keeps triangles well shaped
    t = np.linspace(0, 2 * np.pi, n_ang, endpoint=False)
    P = np.array([(a * np.cos(b + 0.5 * (i % 2) * (t[1] - t[0])), a * np.sin(b + 0.5 * (i % 2) * (t[1] - t[0])))
                  for i, a in enumerate(rho) for b in t])
    F = []
    for i in range(n_rad - 1):
        for j in range(n_ang):
            a, b = i * n_ang + j, i * n_ang + (j + 1) % n_ang
            c, d = (i + 1) * n_ang + j, (i + 1) * n_ang + (j + 1) % n_ang
            F += [[a, b, d], [a, d, c]] if i % 2 == 0 else [[a, b, c], [b, d, c]]
    return np.column_stack([P, np.zeros(len(P))]), np.array(F), n_ang


@pytest.mark.parametrize("r", [0.2, 0.5])
def test_annulus_dirichlet_energy_is_2pi_over_log_modulus(r):
    V, F, n_ang = _annulus(r)
    L = cotangent_laplacian(V, F)
    n = len(V)
    inner, outer = np.arange(n_ang), np.arange(n - n_ang, n)
    interior = np.arange(n_ang, n - n_ang)
    u = np.zeros(n)
    u[outer] = 1.0
    solver = InteriorSolver(L, interior)
    L_IB = L[interior][:, np.concatenate([inner, outer])]
    u[interior] = solver.solve(-(L_IB @ u[np.concatenate([inner, outer])]))
    energy = u @ (L @ u)  # ∫ |∇u|²
    assert energy == pytest.approx(2 * np.pi / np.log(1 / r), rel=5e-3)
