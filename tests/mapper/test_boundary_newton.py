"""The boundary problem's energy, gradient and Hessian (poricov.mapper.conformal), which the Newton
of poricov.mapper.boundary_newton builds from S and P's loop pattern without the dense form
H = [[S, −P], [P, S]]: checked against that dense form and against finite differences."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.mapper.boundary_newton import gauge
from poricov.mapper.conformal import _BoundaryProblem, _initial_theta
from poricov.mapper.family import family_surface
from poricov.mapper.initial_guess import filled_disk_start
from poricov.mapper.validate import validate_mesh


@pytest.fixture(scope="module")
def problem():
    """Family seed 7: 4 holes, two of them 0.02 apart, ears at sharp corners (~1k vertices)."""
    V, F, _ = family_surface(7)
    prob = _BoundaryProblem(validate_mesh(V, F), barrier=1e-6)
    theta = _initial_theta(prob, filled_disk_start(prob))
    return prob, theta


def _dense_energy(prob, theta):
    u = prob.positions(theta)
    return 0.5 * float(u @ (prob.H @ u)) - prob.barrier * float(np.sum(np.log(prob._gaps(theta))))


def test_energy_matches_the_dense_form(problem):
    prob, theta = problem
    assert prob.energy(theta) == pytest.approx(_dense_energy(prob, theta), rel=1e-12)


def test_gradient_and_hessian_match_finite_differences(problem):
    prob, theta = problem
    g, H = prob.gradient_hessian(theta)
    assert np.allclose(H, H.T, atol=1e-12 * np.abs(H).max())
    assert np.array_equal(prob.gradient(theta), g)
    rng = np.random.default_rng(3)
    d = rng.standard_normal(theta.size) * 1e-3
    h = 1e-4
    # central differences along d: first derivative (gradient) and of the gradient (Hessian)
    fd_g = (prob.energy(theta + h * d) - prob.energy(theta - h * d)) / (2 * h)
    assert fd_g == pytest.approx(g @ d, rel=1e-6)
    fd_H = (prob.gradient(theta + h * d) - prob.gradient(theta - h * d)) / (2 * h)
    assert np.max(np.abs(fd_H - H @ d)) <= 1e-6 * np.max(np.abs(H @ d))


def test_restricted_hessian_is_the_free_block(problem):
    prob, theta = problem
    free = np.setdiff1d(np.arange(theta.size), gauge(prob))
    g, H = prob.gradient_hessian(theta)
    gf, Hf = prob.gradient_hessian(theta, free)
    assert np.array_equal(gf, g[free])
    assert np.array_equal(Hf, H[np.ix_(free, free)])


def test_automorphisms_act_on_theta_exactly(problem):
    from poricov.mapper.gauge_projection import act
    from poricov.mapper.normalize import disk_automorphism

    prob, theta = problem
    assert np.allclose(act(prob, theta, 0j, 0.0), theta, atol=1e-14)
    s, psi = 0.05 - 0.03j, 0.02
    moved = act(prob, theta, s, psi)
    u, v = prob.positions(theta), prob.positions(moved)
    w = disk_automorphism(u[: prob.nB] + 1j * u[prob.nB :], s, psi)
    assert np.max(np.abs(v[: prob.nB] + 1j * v[prob.nB :] - w)) <= 1e-12
    assert np.all(prob._gaps(moved) > 0)


def test_projection_restores_the_pins(problem):
    from poricov.mapper.gauge_projection import project

    prob, theta = problem
    pinned = np.asarray(gauge(prob))
    x = theta + 1e-2 * np.random.default_rng(5).standard_normal(theta.size) * (np.arange(theta.size) >= prob.nB)
    y = project(prob, x, pinned, theta[pinned])
    assert y is not None and np.array_equal(y[pinned], theta[pinned])
    assert np.all(prob._gaps(y) > 0)


def test_orbit_steps_reach_the_straight_steps_minimiser(problem, monkeypatch):
    import poricov.mapper.boundary_newton as bn

    prob, theta = problem
    curved, E_curved, it_curved = bn.newton_line_search(prob, theta.copy())
    step = bn._newton_step
    monkeypatch.setattr(bn, "_newton_step", lambda prob, th, E, free, pinned, lam: step(prob, th, E, free, None, lam))
    straight, E_straight, it_straight = bn.newton_line_search(prob, theta.copy())
    assert E_curved == pytest.approx(E_straight, rel=1e-10)
    assert np.max(np.abs(curved - straight)) <= 1e-6
    assert it_curved <= it_straight


def test_generators_are_the_derivatives_of_the_action(problem):
    from poricov.mapper.gauge_projection import act, generators
    from poricov.mapper.normalize import circle_image

    prob, theta = problem
    G = generators(prob, theta)
    h = 1e-6
    for i, (s, psi) in enumerate(((h, 0.0), (1j * h, 0.0), (0.0, h))):
        fd = (act(prob, theta, s, psi) - act(prob, theta, -s, -psi)) / (2 * h)
        assert np.max(np.abs(fd - G[:, i])) <= 1e-6 * np.max(np.abs(G[:, i]))
    holes = theta[prob.nB :].reshape(prob.k, 3)
    moved = act(prob, theta, 0.1 + 0.05j, 0.3)[prob.nB :].reshape(prob.k, 3)
    for (cx, cy, r), (mx, my, mr) in zip(holes, moved):
        c, rr = circle_image(np.array([cx, cy]), r, 0.1 + 0.05j, 0.3)
        assert np.allclose([mx, my, mr], [c[0], c[1], rr], atol=1e-14)
