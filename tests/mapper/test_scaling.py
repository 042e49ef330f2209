"""The large-mesh path of the circle-domain map (poricov.mapper.dirichlet_to_neumann + poricov.mapper.boundary_newton), forced on
moderate meshes: no flipped faces, boundary circles exact, same minimum as the small-mesh path.
No wall-clock assertions (timings are in DESIGN.md §3 / the commit message)."""
from pathlib import Path

import numpy as np
import pytest

from poricov.mapper import conformal
from poricov.mapper.conformal import _BoundaryProblem, circle_domain_map
from poricov.mapper.dirichlet_to_neumann import schur_complement
from poricov.mapper.laplacian import cotangent_laplacian
from poricov.mapper.quality import flipped_faces, map_quality
from poricov.mapper.reference import reference_map
from poricov.mapper.validate import load_mesh, validate_mesh

LION = Path(__file__).resolve().parents[2].parent / "shared" / "meshes" / "lion_5.ply"


def _circle_errors(mesh, cmap):
    q = map_quality(mesh, cmap.W, cmap.domain.centers, cmap.domain.radii)
    return q["outer_circle_error"], q["hole_circle_error_max"]


@pytest.fixture(scope="module")
def generated():
    surface = pytest.importorskip("poricov.mapper.surface")
    V, F = surface.generate_surface(holes=5, vertices=20000)
    return validate_mesh(V, F)


@pytest.mark.skipif(not LION.exists(), reason="shared meshes not present")
def test_partial_factorisation_schur_matches_batched_solves():
    rng = np.random.default_rng(1)
    mesh = load_mesh(LION)
    small = _BoundaryProblem(mesh)
    L = cotangent_laplacian(mesh.vertices, mesh.faces)
    S, solver = schur_complement(L, small.I, small.B)
    assert np.max(np.abs(S - small.Hxx)) <= 1e-10 * np.max(np.abs(small.Hxx))
    rhs = rng.standard_normal((small.I.size, 2))
    assert np.allclose(solver.solve(rhs), small.solver.solve(rhs), rtol=1e-10, atol=1e-12)


@pytest.mark.skipif(not LION.exists(), reason="shared meshes not present")
def test_large_path_on_lion_reaches_the_small_path_minimum():
    mesh = load_mesh(LION)
    big = circle_domain_map(mesh, large=True)
    conformal.clear_cache()
    ref = circle_domain_map(mesh, large=False)
    assert flipped_faces(big.W, mesh.faces) == 0
    outer, holes = _circle_errors(mesh, big)
    assert outer <= 1e-9 and holes <= 1e-9
    assert abs(big.energy - ref.energy) <= 1e-6 * ref.energy


def test_large_path_on_a_generated_surface(generated, monkeypatch):
    mesh = generated
    assert mesh.n_vertices > 15000 and mesh.n_holes == 5
    monkeypatch.setattr(conformal, "LARGE_MESH_VERTICES", 1000)  # force it inside reference_map too
    stages = []
    cmap = circle_domain_map(mesh, progress=lambda s, f: stages.append(s))
    assert "dirichlet-to-neumann" in stages and "boundary-newton" in stages
    assert flipped_faces(cmap.W, mesh.faces) == 0
    outer, holes = _circle_errors(mesh, cmap)
    assert outer <= 1e-9 and holes <= 1e-9
    full = reference_map(mesh)  # second solve reuses the kept boundary problem
    conformal.clear_cache()
    q = full.quality()
    assert q["flipped_faces"] == 0
    assert q["outer_circle_error"] <= 1e-9 and q["hole_circle_error_max"] <= 1e-9
