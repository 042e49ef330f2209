"""Known-answer meshes: circle-domain mesh, disk automorphisms, stereographic lift."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poricov.mapper.circles import CircleDomain, fit_circle, inversive_distances
from tests.mapper.known_meshes import (DEFAULT_CENTERS, DEFAULT_RADII, KnownAnswer, circle_domain_mesh,
                                 known_mobius, known_planar, known_sphere, mobius_circle,
                                 mobius_pushforward, stereographic_lift)
from tests.meshtools import boundary_loops
from tests.meshtools import corner_angles_deg as corner_angles

CENTERS = DEFAULT_CENTERS
RADII = DEFAULT_RADII


def circle_of_loop(points: np.ndarray, centers: np.ndarray, radii: np.ndarray) -> tuple[int, float]:
    """Index (−1 = unit circle) and max |‖p − c‖ − r| of the circle the loop lies on best."""
    cs = np.vstack([np.zeros((1, 2)), centers])
    rs = np.concatenate([[1.0], radii])
    err = [np.abs(np.linalg.norm(points - c, axis=1) - r).max() for c, r in zip(cs, rs)]
    k = int(np.argmin(err))
    return k - 1, float(err[k])


@pytest.fixture(scope="module")
def planar():
    return circle_domain_mesh(CENTERS, RADII, vertices=2000)


# --- circle_domain_mesh -------------------------------------------------------------------


def test_defaults_are_three_well_separated_holes():
    assert len(RADII) == 3 and RADII.min() >= 0.12 and RADII.max() <= 0.22
    d = np.linalg.norm(CENTERS[:, None] - CENTERS[None, :], axis=2)
    gaps = [d[i, j] - RADII[i] - RADII[j] for i in range(3) for j in range(i + 1, 3)]
    gaps += list(1 - np.linalg.norm(CENTERS, axis=1) - RADII)
    assert min(gaps) >= 0.3


def test_circle_domain_boundary_vertices_on_their_circles(planar):
    v, f = planar
    assert np.all(v[:, 2] == 0.0)
    loops = boundary_loops(f)
    assert len(loops) == len(RADII) + 1
    on = [circle_of_loop(v[lp, :2], CENTERS, RADII) for lp in loops]
    assert sorted(k for k, _ in on) == [-1, 0, 1, 2]  # one loop per circle
    assert max(err for _, err in on) < 1e-12


def test_circle_domain_mesh_topology_orientation_quality(planar):
    v, f = planar
    assert abs(v.shape[0] - 2000) <= 0.1 * 2000
    e = np.unique(np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1), axis=0)
    assert v.shape[0] - len(e) + len(f) == 1 - len(RADII)
    a, b = v[f[:, 1], :2] - v[f[:, 0], :2], v[f[:, 2], :2] - v[f[:, 0], :2]
    assert np.all(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0] > 0)  # ccw
    assert corner_angles(v, f).min() > 25.0
    # every vertex in the closed domain; the mesh covers it (area = π − Σ π r²)
    dom = CircleDomain(CENTERS, RADII)
    assert np.all(dom.hole_clearance(v[:, :2]) > -1e-12) and np.all(np.hypot(v[:, 0], v[:, 1]) < 1 + 1e-12)
    area = 0.5 * np.sum(a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])
    exact = np.pi * (1 - np.sum(RADII ** 2))
    assert abs(area - exact) < 0.01 * exact  # inscribed polygons lose O(h²)


@pytest.mark.parametrize("centers,radii", [
    ([[0.0, 0.0]], [1.0]),  # touches the unit circle
    ([[0.0, 0.0], [0.3, 0.0]], [0.2, 0.2]),  # overlapping
    ([[0.0, 0.0]], [-0.1]),
    ([[0.0, 0.0], [0.5, 0.0]], [0.1]),
])
def test_circle_domain_mesh_rejects_bad_domains(centers, radii):
    with pytest.raises(ValueError):
        circle_domain_mesh(np.array(centers), np.array(radii))


# --- Möbius maps --------------------------------------------------------------------------


def test_mobius_circle_hand_worked():
    # z ↦ (z − ½)/(1 − z/2) sends the circle |z − ½| = 0.1, symmetric about the real axis, to
    # the circle through the images of its real points: 0.6 ↦ 1/7 and 0.4 ↦ −1/8.
    c, r = mobius_circle(np.array([0.5, 0.0]), 0.1, 0.5, 0.0)
    np.testing.assert_allclose(c, [(1 / 7 - 1 / 8) / 2, 0.0], atol=1e-15)
    assert r == pytest.approx((1 / 7 + 1 / 8) / 2, abs=1e-15)
    # a = 0 is a rotation
    c, r = mobius_circle(np.array([0.3, 0.1]), 0.2, 0.0, np.pi / 2)
    np.testing.assert_allclose(c, [-0.1, 0.3], atol=1e-15)
    assert r == pytest.approx(0.2)
    # the unit circle is fixed
    c, r = mobius_circle(np.zeros(2), 1.0, 0.4 - 0.3j, 1.1)
    np.testing.assert_allclose(c, 0.0, atol=1e-15)
    assert r == pytest.approx(1.0, abs=1e-15)


def test_mobius_pushforward_sends_a_to_zero_and_keeps_unit_circle():
    a, phi = 0.3 + 0.2j, 0.7
    t = np.linspace(0, 2 * np.pi, 50)
    pts = np.column_stack([[a.real, *np.cos(t)], [a.imag, *np.sin(t)], np.zeros(51)])
    w = mobius_pushforward(pts, a, phi)
    np.testing.assert_allclose(w[0, :2], 0.0, atol=1e-15)
    np.testing.assert_allclose(np.hypot(w[1:, 0], w[1:, 1]), 1.0, atol=1e-14)
    np.testing.assert_array_equal(w[:, 2], 0.0)
    assert mobius_pushforward(pts[:, :2], a, phi).shape == (51, 2)


def test_mobius_inverse_round_trip(planar):
    v, _ = planar
    a, phi = 0.45 - 0.3j, -2.0
    back = mobius_pushforward(mobius_pushforward(v, a, phi), -np.exp(1j * phi) * a, -phi)
    np.testing.assert_allclose(back, v, atol=1e-12)


def test_mobius_image_circles_match_mapped_boundary_vertices(planar):
    v, f = planar
    a, phi = 0.3 + 0.2j, 0.7
    w = mobius_pushforward(v, a, phi)
    images = [mobius_circle(c, r, a, phi) for c, r in zip(CENTERS, RADII)]
    ic, ir = np.array([c for c, _ in images]), np.array([r for _, r in images])
    loops = boundary_loops(f)
    on = [circle_of_loop(w[lp, :2], ic, ir) for lp in loops]
    assert sorted(k for k, _ in on) == [-1, 0, 1, 2]
    assert max(err for _, err in on) < 1e-12
    # and an independent fit agrees
    for lp in loops:
        k, _ = circle_of_loop(w[lp, :2], ic, ir)
        if k >= 0:
            c, r = fit_circle(w[lp, :2])
            np.testing.assert_allclose(c, ic[k], atol=1e-10)
            assert r == pytest.approx(ir[k], abs=1e-10)


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 0.85), st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi))
def test_mobius_circle_preserves_inversive_distances(ra, ta, phi):
    a = ra * np.exp(1j * ta)
    images = [mobius_circle(c, r, a, phi) for c, r in zip(CENTERS, RADII)]
    ic, ir = np.array([c for c, _ in images]), np.array([r for _, r in images])
    np.testing.assert_allclose(inversive_distances(ic, ir), inversive_distances(CENTERS, RADII),
                               rtol=1e-9, atol=1e-9)
    # the image circle passes through the images of three points of the circle
    t = np.array([0.1, 2.0, 4.0])
    for (c, r), (c2, r2) in zip(zip(CENTERS, RADII), images):
        z = np.column_stack([c[0] + r * np.cos(t), c[1] + r * np.sin(t)])
        wz = mobius_pushforward(z, a, phi)
        np.testing.assert_allclose(np.linalg.norm(wz - c2, axis=1), r2, rtol=1e-10)


def test_inversive_distances_detect_a_wrong_circle():
    # guard for the test above: inversive distances do change when a circle is not the image
    c2, r2 = CENTERS.copy(), RADII.copy()
    r2[0] *= 1.01
    assert np.abs(inversive_distances(c2, r2) - inversive_distances(CENTERS, RADII)).max() > 1e-3


def test_mobius_rejects_a_outside_the_disk():
    with pytest.raises(ValueError):
        mobius_pushforward(np.zeros((1, 3)), 1.2, 0.0)
    with pytest.raises(ValueError):
        mobius_circle(np.zeros(2), 0.1, 1.0, 0.0)


# --- stereographic lift -------------------------------------------------------------------


@pytest.mark.parametrize("scale", [0.5, 1.0, 2.0])
def test_stereographic_lift_on_sphere_and_invertible(planar, scale):
    v, _ = planar
    s = stereographic_lift(v, scale)
    np.testing.assert_allclose(np.linalg.norm(s, axis=1), 1.0, atol=1e-14)
    back = scale * s[:, :2] / (1 - s[:, 2:3])  # projection from the north pole
    np.testing.assert_allclose(back, v[:, :2], atol=1e-12)


def test_stereographic_lift_hand_worked():
    s = stereographic_lift(np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 2.0]]), scale=2.0)
    np.testing.assert_allclose(s, [[0, 0, -1], [0.8, 0, -0.6], [0, 1, 0]], atol=1e-15)


def test_stereographic_lift_maps_circles_to_plane_sections(planar):
    v, f = planar
    s = stereographic_lift(v, 1.0)
    for lp in boundary_loops(f):
        x = s[lp] - s[lp].mean(axis=0)
        assert np.linalg.svd(x, compute_uv=False)[2] < 1e-12 * len(lp)  # coplanar: a circle


def test_stereographic_lift_is_conformal():
    # the Jacobian's two singular values agree (equal stretch in every direction)
    rng = np.random.default_rng(0)
    for p in rng.uniform(-0.7, 0.7, size=(20, 2)):
        e = 1e-6
        jx = (stereographic_lift((p + [e, 0])[None]) - stereographic_lift((p - [e, 0])[None]))[0] / (2 * e)
        jy = (stereographic_lift((p + [0, e])[None]) - stereographic_lift((p - [0, e])[None]))[0] / (2 * e)
        sv = np.linalg.svd(np.column_stack([jx, jy]), compute_uv=False)
        assert sv[0] / sv[1] == pytest.approx(1.0, abs=1e-8)
        assert sv[0] == pytest.approx(2 / (1 + p @ p), rel=1e-8)


# --- KnownAnswer --------------------------------------------------------------------------


def _answers():
    return [known_planar(), known_mobius(), known_sphere(), known_sphere(scale=2.0)]


def test_known_answers_are_consistent():
    for ka in _answers():
        assert isinstance(ka, KnownAnswer)
        n = ka.vertices.shape[0]
        assert ka.vertices.shape == (n, 3) and ka.uv.shape == (n, 2) and ka.faces.shape[1] == 3
        assert ka.domain.n_holes == 3
        # uv puts each boundary loop on its circle of the expected domain
        on = [circle_of_loop(ka.uv[lp], ka.centers, ka.radii) for lp in boundary_loops(ka.faces)]
        assert sorted(k for k, _ in on) == [-1, 0, 1, 2]
        assert max(err for _, err in on) < 1e-12
        # every expected domain is the same up to Möbius
        np.testing.assert_allclose(inversive_distances(ka.centers, ka.radii),
                                   inversive_distances(CENTERS, RADII), rtol=1e-10, atol=1e-10)


def test_known_mobius_is_its_own_circle_domain_and_the_planar_image():
    base, mob = known_planar(), known_mobius(a=0.3 + 0.2j, phi=0.7)
    np.testing.assert_array_equal(mob.faces, base.faces)
    np.testing.assert_allclose(mob.vertices, mobius_pushforward(base.vertices, 0.3 + 0.2j, 0.7))
    np.testing.assert_array_equal(mob.uv, mob.vertices[:, :2])
    assert not np.allclose(mob.centers, base.centers)


def test_known_sphere_lies_on_sphere_with_planar_answer():
    base, sph = known_planar(), known_sphere(scale=1.0)
    np.testing.assert_allclose(np.linalg.norm(sph.vertices, axis=1), 1.0, atol=1e-14)
    np.testing.assert_array_equal(sph.uv, base.uv)
    np.testing.assert_array_equal(sph.centers, base.centers)
    assert np.ptp(sph.vertices[:, 2]) > 0.5  # really curved: the southern hemisphere


def test_known_answer_is_frozen():
    ka = known_planar(vertices=1000)
    with pytest.raises(dataclasses.FrozenInstanceError):
        ka.name = "x"  # type: ignore[misc]
