"""Density expressions, quadrature and the S ↔ Ξ density transport."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.density import (
    PAPER_DENSITY,
    DensityError,
    density_on_surface,
    density_on_xi,
    face_masses_from_surface,
    face_masses_from_xi,
    parse_expression,
    triangle_rule,
    xi_density_from_surface,
)
from poricov.mapper.circles import CircleDomain
from poricov.mapper.laplacian import face_areas
from tests.agent.grids import grid

# --------------------------------------------------------------------------------------------
# The expression language


@pytest.mark.parametrize(
    "expr, token",
    [
        ("__import__('os')", "__import__"),
        ("__import__('os').system('true')", "__import__('os').system"),
        ("np.exp(r)", "np.exp"),
        ("r.__class__", "r.__class__"),
        ("(lambda: 1)()", "lambda: 1"),
        ("lambda r: r", "lambda r: r"),
        ("eval('1')", "eval"),
        ("open('f')", "open"),
        ("exec", "exec"),
        ("x + r", "x"),
        ("r if r else 0", "r if r else 0"),
        ("r < 1", "r < 1"),
        ("[r]", "[r]"),
        ("r[0]", "r[0]"),
        ("'abc'", "'abc'"),
        ("True", "True"),
        ("r % 2", "r % 2"),
        ("r // 2", "r // 2"),
        ("r @ r", "r @ r"),
        ("~r", "~r"),
        ("not r", "not r"),
        ("exp(x=r)", "exp(x=r)"),
        ("exp(*r)", "exp(*r)"),
        ("exp(r, r)", "exp(r, r)"),
        ("arctan2(r)", "arctan2(r)"),
        ("1j * r", "1j"),
        ("(r := 1)", "r := 1"),
    ],
)
def test_expression_rejects_everything_outside_the_whitelist_naming_the_token(expr, token):
    with pytest.raises(DensityError) as err:
        parse_expression(expr, ("r", "theta"))
    assert token in str(err.value)


def test_expression_syntax_error_is_a_density_error():
    with pytest.raises(DensityError, match="not valid syntax"):
        parse_expression("exp(r", ("r",))
    with pytest.raises(DensityError, match="non-empty"):
        parse_expression("   ", ("r",))


def test_every_whitelisted_function_matches_numpy():
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0.1, 2.0, 50), rng.uniform(-2.0, 2.0, 50)
    cases = {
        "exp(x)": np.exp(x), "log(x)": np.log(x), "sqrt(x)": np.sqrt(x), "sin(y)": np.sin(y),
        "cos(y)": np.cos(y), "tan(y)": np.tan(y), "arctan2(y, x)": np.arctan2(y, x),
        "atan2(y, x)": np.arctan2(y, x), "abs(y)": np.abs(y), "minimum(x, y)": np.minimum(x, y),
        "maximum(x, y)": np.maximum(x, y), "pi * x": np.pi * x, "e ** y": np.e ** y,
        "-x + y*2 - x/3 ** 2": -x + y * 2 - x / 3 ** 2, "+x": x, "2**-1": np.full(50, 0.5),
    }
    for expr, want in cases.items():
        got = np.broadcast_to(parse_expression(expr, ("x", "y"))(x=x, y=y), want.shape)
        np.testing.assert_allclose(got, want, rtol=1e-15, err_msg=expr)


def test_paper_density_at_hand_computed_points():
    rho = density_on_xi(PAPER_DENSITY)
    pts = np.array([[1.0, 0.0], [0.0, 0.5], [-0.3, 0.0], [0.0, -1.0]])
    want = [np.e + 0.01, np.exp(1.0) + 0.005, np.exp(-1.0) + 0.003, np.exp(1.0) + 0.01]
    np.testing.assert_allclose(rho(pts), want, rtol=1e-14)


def test_theta_runs_over_zero_to_two_pi():
    theta = density_on_xi("theta")
    np.testing.assert_allclose(theta(np.array([[0.0, -1.0], [1.0, -1e-12], [-1.0, 0.0]])),
                               [1.5 * np.pi, 2 * np.pi, np.pi], rtol=1e-12)
    assert np.all(theta(np.random.default_rng(0).uniform(-1, 1, (500, 2))) < 2 * np.pi)


def test_constant_expression_broadcasts_to_one_value_per_point():
    assert density_on_xi("2")(np.zeros((4, 2))).tolist() == [2.0] * 4
    assert density_on_surface("1 + 0*x")(np.zeros((3, 3))).shape == (3,)


def test_negative_or_non_finite_density_raises():
    with pytest.raises(DensityError, match="negative"):
        density_on_xi("r - 0.5")(np.array([[0.1, 0.0], [0.9, 0.0]]))
    with pytest.raises(DensityError, match="not finite"):
        density_on_xi("log(r)")(np.array([[0.0, 0.0]]))
    with pytest.raises(DensityError, match="not finite"):
        density_on_surface("1/x")(np.array([[0.0, 1.0, 1.0]]))
    with pytest.raises(DensityError, match="unknown name 'theta'"):
        density_on_surface(PAPER_DENSITY)


def test_domain_makes_the_density_zero_in_holes_and_outside_the_disk():
    dom = CircleDomain(centers=np.array([[0.5, 0.0]]), radii=np.array([0.2]))
    rho = density_on_xi("1 + r", domain=dom)
    got = rho(np.array([[0.5, 0.0], [0.0, 0.0], [1.2, 0.0], [-0.5, 0.0]]))
    np.testing.assert_allclose(got, [0.0, 1.0, 0.0, 1.5])


def test_paper_density_integrates_to_6633_over_the_unit_disk():
    # Gauss–Legendre in r (integrand × r), the periodic trapezoid rule in θ (spectral)
    xr, wr = np.polynomial.legendre.leggauss(40)
    r, wr = 0.5 * (xr + 1.0), 0.5 * wr
    nt = 256
    t = 2 * np.pi * np.arange(nt) / nt
    R, T = np.meshgrid(r, t, indexing="ij")
    pts = np.column_stack([(R * np.cos(T)).ravel(), (R * np.sin(T)).ravel()])
    vals = density_on_xi(PAPER_DENSITY)(pts).reshape(R.shape)
    total = float(np.sum(wr[:, None] * r[:, None] * vals) * 2 * np.pi / nt)
    assert abs(total - 6.633) < 1e-3
    # the closed form: ½ ∫ exp(sin²θ + cos θ) dθ + 0.01 · 2π/3
    fine = np.linspace(0, 2 * np.pi, 20001)[:-1]
    closed = 0.5 * np.mean(np.exp(np.sin(fine) ** 2 + np.cos(fine))) * 2 * np.pi + 0.01 * 2 * np.pi / 3
    assert abs(total - closed) < 1e-10


# --------------------------------------------------------------------------------------------
# Quadrature


def test_rules_integrate_monomials_exactly_on_the_unit_triangle():
    # ∫_T x^a y^b dA = a! b! / (a + b + 2)! on T = conv{(0,0), (1,0), (0,1)}
    from math import factorial

    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    F = np.array([[0, 1, 2]])
    for rule, degree in ((3, 2), (6, 4)):
        for a in range(degree + 1):
            for b in range(degree + 1 - a):
                got = face_masses_from_surface(V, F, lambda p, a=a, b=b: p[:, 0] ** a * p[:, 1] ** b, rule=rule)[0]
                want = factorial(a) * factorial(b) / factorial(a + b + 2)
                assert abs(got - want) < 1e-13, (rule, a, b)
    bary, w = triangle_rule(6)
    np.testing.assert_allclose(bary.sum(axis=1), 1.0, atol=1e-14)
    assert abs(w.sum() - 1.0) < 1e-12
    with pytest.raises(ValueError):
        triangle_rule(4)


def test_per_vertex_density_is_linear_on_each_face():
    V = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 1.0, 1.0]])
    F = np.array([[0, 1, 2]])
    area = face_areas(V, F)[0]
    assert abs(area - 0.5 * np.linalg.norm(np.cross([2, 0, 0], [0, 1, 1]))) < 1e-15
    got = face_masses_from_surface(V, F, np.array([1.0, 2.0, 6.0]))
    assert abs(got[0] - area * 3.0) < 1e-14
    with pytest.raises(DensityError, match="shape"):
        face_masses_from_surface(V, F, np.array([1.0, 2.0]))
    with pytest.raises(DensityError, match="negative"):
        face_masses_from_surface(V, F, np.array([1.0, -2.0, 1.0]))


# --------------------------------------------------------------------------------------------
# Transport S → Ξ


def _grid_with_hole(n: int = 16):
    """Planar grid on [0, 1]² without the cells of a central square hole: (P (n, 2), F)."""
    hole = np.zeros((n, n), dtype=bool)
    hole[n // 2 - 2:n // 2 + 2, n // 2 - 2:n // 2 + 2] = True
    return grid(n, n, removed=hole)


def _lift(P):
    """S: the grid lifted onto a bump in R³."""
    return np.column_stack([P, 0.4 * np.exp(-((P[:, 0] - 0.3) ** 2 + (P[:, 1] - 0.6) ** 2) / 0.1)])


def _smooth_map(P):
    """An injective smooth map of [0, 1]² into the unit disk (a shear and a twist, then scaled)."""
    x, y = P[:, 0] - 0.5, P[:, 1] - 0.5
    u = x + 0.15 * np.sin(np.pi * y)
    v = y + 0.1 * x ** 2
    ang = 0.5 * (x ** 2 + y ** 2)
    return 1.2 * np.column_stack([u * np.cos(ang) - v * np.sin(ang), u * np.sin(ang) + v * np.cos(ang)])


def test_hand_worked_single_triangle():
    V = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 2.0, 0.0]])  # area 2
    W = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]])  # area 1/8
    F = np.array([[0, 1, 2]])
    rho_hat = xi_density_from_surface(V, F, W, np.array([3.0, 3.0, 3.0]))
    np.testing.assert_allclose(rho_hat(np.array([[0.1, 0.1], [0.4, 0.4], [-0.1, 0.1]])), [3.0 * 16, 0.0, 0.0])
    # a linear ρ comes back at the pre-image: ρ = x at τ⁻¹(0.25, 0.1) = (1.0, 0.4)
    lin = xi_density_from_surface(V, F, W, lambda p: p[:, 0])
    assert abs(lin(np.array([[0.25, 0.1]]))[0] - 1.0 * 16) < 1e-12
    pre, face = lin.preimage(np.array([[0.25, 0.1], [2.0, 2.0]]))
    np.testing.assert_allclose(pre[0], [1.0, 0.4, 0.0], atol=1e-14)
    assert face.tolist() == [0, -1] and np.isnan(pre[1]).all()


def test_folded_map_is_refused():
    V = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 0.0]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    W = np.array([[0.0, 0.0], [0.5, 0.0], [0.5, 0.5], [0.6, 0.1]])  # second face flipped
    with pytest.raises(DensityError, match="folds"):
        xi_density_from_surface(V, F, W, np.ones(4))


def test_transport_conserves_mass_through_a_nontrivial_map():
    P, F = _grid_with_hole(16)
    V, W = _lift(P), _smooth_map(P)
    rho = lambda q: 1.0 + q[:, 0] ** 2 + np.exp(q[:, 2]) * (1.5 + np.sin(3 * q[:, 1]))  # noqa: E731
    mass_s = face_masses_from_surface(V, F, rho).sum()
    rho_hat = xi_density_from_surface(V, F, W, rho)

    # 1) per face: a Ξ quadrature of ρ̂ equals the S quadrature of ρ (same barycentric points)
    np.testing.assert_allclose(face_masses_from_xi(W, F, rho_hat), face_masses_from_surface(V, F, rho), rtol=1e-11)

    # 2) an independent midpoint-grid integral over a box around Ξ (zero outside and in the hole)
    n = 1400
    lo, hi = W.min(axis=0) - 0.01, W.max(axis=0) + 0.01
    gx = lo[0] + (np.arange(n) + 0.5) * (hi[0] - lo[0]) / n
    gy = lo[1] + (np.arange(n) + 0.5) * (hi[1] - lo[1]) / n
    G = np.column_stack([np.repeat(gx, n), np.tile(gy, n)])
    total = rho_hat(G).sum() * (hi[0] - lo[0]) * (hi[1] - lo[1]) / n ** 2
    assert abs(total - mass_s) / mass_s < 5e-4  # measured 8e-5

    # the hole has no density
    hole_centre = _smooth_map(np.array([[0.5, 0.5]]))
    assert rho_hat(hole_centre)[0] == 0.0


def test_transport_with_per_vertex_density_matches_callable_on_linear_data():
    P, F = _grid_with_hole(10)
    V, W = _lift(P), _smooth_map(P)
    lin = lambda q: 2.0 + q[:, 0] - 0.5 * q[:, 1] + q[:, 2]  # noqa: E731
    a = xi_density_from_surface(V, F, W, lin(V))
    b = xi_density_from_surface(V, F, W, lin)
    pts = np.random.default_rng(3).uniform(-0.7, 0.7, (2000, 2))
    np.testing.assert_allclose(a(pts), b(pts), rtol=1e-12, atol=1e-12)
    assert (a(pts) > 0).any() and (a(pts) == 0).any()


def test_xi_face_masses_of_the_paper_density_on_a_disk_mesh():
    # polar disk mesh, no holes: Σ face masses → 6.633 as the mesh refines
    nr, nt = 40, 160
    r = np.linspace(0, 1, nr + 1)[1:]
    t = 2 * np.pi * np.arange(nt) / nt
    P = np.vstack([[0.0, 0.0], np.column_stack([np.outer(r, np.cos(t)).ravel(), np.outer(r, np.sin(t)).ravel()])])
    idx = lambda i, j: 1 + i * nt + (j % nt)  # noqa: E731
    F = [[0, idx(0, j), idx(0, j + 1)] for j in range(nt)]
    for i in range(nr - 1):
        for j in range(nt):
            F += [[idx(i, j), idx(i + 1, j), idx(i + 1, j + 1)], [idx(i, j), idx(i + 1, j + 1), idx(i, j + 1)]]
    total = face_masses_from_xi(P, np.array(F), density_on_xi(PAPER_DENSITY)).sum()
    # the inscribed polygon misses area ≈ π (2π/nt)² / 6 ≈ 8e-4 of the disk
    assert abs(total - 6.6332) < 1e-2
