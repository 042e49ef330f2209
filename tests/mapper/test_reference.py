"""The reference mapper on meshes whose answer is known, and on the shared benchmark meshes."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from poricov.mapper.circles import inversive_distances
from poricov.mapper.inverse import InverseMap
from tests.mapper.known_meshes import known_mobius, known_planar, known_sphere
from poricov.mapper.reference import load_map, reference_map, save_map
from poricov.mapper.validate import validate_mesh

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"


def _map_known(answer):
    mesh = validate_mesh(answer.vertices, answer.faces)
    return mesh, reference_map(mesh)


def _circles_match(cmap, answer, tol=1e-3):
    """Inversive distances are Möbius-invariant; holes may come out in another order."""
    got = inversive_distances(cmap.domain.centers, cmap.domain.radii)
    want = inversive_distances(answer.centers, answer.radii)
    # match holes by their inversive distance to the outer circle (row 0)
    order_got = np.argsort(got[0, 1:]) + 1
    order_want = np.argsort(want[0, 1:]) + 1
    idx_g = np.concatenate([[0], order_got])
    idx_w = np.concatenate([[0], order_want])
    g, w = got[np.ix_(idx_g, idx_g)], want[np.ix_(idx_w, idx_w)]
    off = ~np.eye(len(g), dtype=bool)
    return np.max(np.abs(g[off] - w[off]) / np.abs(w[off]))


def _sphere_cap():
    """Inverse stereographic lift of the known domain at scale 2: a spherical cap of ~53° radius."""
    return known_sphere(scale=2.0)


@pytest.mark.parametrize("make", [known_planar, known_mobius, _sphere_cap], ids=["planar", "mobius", "sphere-cap"])
def test_known_circle_domain_is_recovered(make):
    answer = make()
    mesh, cmap = _map_known(answer)
    q = cmap.quality()
    assert q["flipped_faces"] == 0
    assert q["outer_circle_error"] < 1e-9 and q["hole_circle_error_max"] < 1e-9
    assert _circles_match(cmap, answer) < 1e-3
    assert q["angle_distortion_mean_deg"] < 0.3


def test_whole_hemisphere_is_recovered_up_to_discretisation():
    """The lift at scale 1 covers the whole southern hemisphere: 2,000 flat triangles on it are
    visibly non-planar, so the discrete map's angle error sits at the discretisation level
    (0.66° measured; it falls as h² — 0.38° at 6,000 vertices), while the circles stay right."""
    answer = known_sphere()
    mesh, cmap = _map_known(answer)
    assert cmap.quality()["flipped_faces"] == 0
    assert _circles_match(cmap, answer) < 1e-3
    assert cmap.quality()["angle_distortion_mean_deg"] < 1.0


def test_planar_circle_domain_maps_by_a_disk_automorphism():
    """The identity is an exact minimiser of E_C, so τ must be z ↦ e^{iφ}(z − a)/(1 − āz) of
    the known vertex positions; fit (a, φ) and check every vertex."""
    from scipy.optimize import least_squares

    from poricov.mapper.normalize import disk_automorphism

    answer = known_planar()
    mesh, cmap = _map_known(answer)
    z = cmap.W[:, 0] + 1j * cmap.W[:, 1]
    zt = answer.uv[:, 0] + 1j * answer.uv[:, 1]

    def resid(x):
        d = disk_automorphism(zt, complex(x[0], x[1]), x[2]) - z
        return np.concatenate([d.real, d.imag])

    fits = [least_squares(resid, [0.0, 0.0, phi]) for phi in np.linspace(-np.pi, np.pi, 8, endpoint=False)]
    best = min(fits, key=lambda f: f.cost)
    assert np.max(np.abs(resid(best.x))) < 1e-4


def test_inverse_of_forward_is_identity_on_random_points():
    answer = known_sphere()
    mesh, cmap = _map_known(answer)
    inv = InverseMap(mesh, cmap.W)
    rng = np.random.default_rng(0)
    f = rng.integers(0, mesh.n_faces, 500)
    b = rng.dirichlet([1, 1, 1], 500)
    xi = np.einsum("qk,qkd->qd", b, cmap.W[mesh.faces[f]])
    s = np.einsum("qk,qkd->qd", b, mesh.vertices[mesh.faces[f]])
    assert np.max(np.linalg.norm(inv.to_surface(xi) - s, axis=1)) < 1e-9


def test_save_and_load_round_trip(tmp_path):
    mesh, cmap = _map_known(known_planar(vertices=800))
    path = save_map(tmp_path / "m.npz", cmap)
    back = load_map(path)
    assert np.array_equal(back.W, cmap.W) and np.array_equal(back.mesh.faces, mesh.faces)
    assert np.array_equal(back.domain.radii, cmap.domain.radii)
    d = np.load(path)
    assert d["face_jacobian"].shape == (mesh.n_faces, 3, 2)


def test_deterministic():
    a = known_mobius()
    _, c1 = _map_known(a)
    _, c2 = _map_known(a)
    assert np.array_equal(c1.W, c2.W)


# PACM's mean angle distortion (measured once in GNU Octave); the goal is at most half of it.
GOALS = {"peaks_7.ply": 2.6, "alex_3.ply": 0.64, "lion_5.ply": 3.4}


@pytest.mark.skipif(not SHARED.is_dir(), reason="../shared/meshes is absent")
@pytest.mark.parametrize("name", sorted(GOALS))
def test_shared_meshes_meet_the_quality_bar(name):
    out = subprocess.run([sys.executable, "-m", "poricov.runtime.cli", "map", str(SHARED / name), "--json"],
                         capture_output=True, text=True, timeout=300, check=True)
    q = json.loads(out.stdout)
    assert q["flipped_faces"] == 0
    assert q["outer_circle_error"] < 1e-9 and q["hole_circle_error_max"] < 1e-9
    assert q["angle_distortion_mean_deg"] <= GOALS[name]


def test_cli_rejects_a_malformed_mesh(tmp_path):
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\nf 1 2 3 4\n")
    out = subprocess.run([sys.executable, "-m", "poricov.runtime.cli", "map", str(bad)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2
    assert out.stderr.startswith("error:") and "face" in out.stderr
