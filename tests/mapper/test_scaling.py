"""The Dirichlet-to-Neumann matrix by one partial factorisation (poricov.mapper.dirichlet_to_neumann)
against batched solves, and a 20k-vertex generated surface end to end: no flipped faces, boundary
circles exact. No wall-clock assertions (timings are in the mapper's report)."""
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from poricov.mapper.conformal import _BoundaryProblem
from poricov.mapper.laplacian import cotangent_laplacian
from poricov.mapper.reference import reference_map
from poricov.mapper.validate import load_mesh, validate_mesh

LION = Path(__file__).resolve().parents[2].parent / "shared" / "meshes" / "lion_5.ply"


@pytest.mark.skipif(not LION.exists(), reason="shared meshes not present")
def test_partial_factorisation_schur_matches_batched_solves():
    rng = np.random.default_rng(1)
    mesh = load_mesh(LION)
    prob = _BoundaryProblem(mesh)
    L = cotangent_laplacian(mesh.vertices, mesh.faces)
    I, B = prob.I, prob.B
    lu = spla.splu(L[I][:, I].tocsc())
    L_IB = L[I][:, B].toarray()
    S = L[B][:, B].toarray() - L_IB.T @ lu.solve(L_IB)
    S = 0.5 * (S + S.T)
    assert np.max(np.abs(S - prob.Hxx)) <= 1e-10 * np.max(np.abs(S))
    rhs = rng.standard_normal((I.size, 2))
    assert np.allclose(prob.solver.solve(rhs), lu.solve(rhs), rtol=1e-9, atol=1e-12)


def test_a_20k_generated_surface_maps_bijectively():
    surface = pytest.importorskip("poricov.mapper.surface")
    mesh = validate_mesh(*surface.generate_surface(holes=5, vertices=20000))
    assert mesh.n_vertices > 15000 and mesh.n_holes == 5
    stages = []
    q = reference_map(mesh, progress=lambda s, f: stages.append(s)).quality()
    assert "dirichlet-to-neumann" in stages and "boundary-newton" in stages
    assert q["flipped_faces"] == 0
    assert q["outer_circle_error"] <= 1e-9 and q["hole_circle_error_max"] <= 1e-9
