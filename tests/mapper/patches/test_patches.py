"""The patch pipeline (poricov.mapper.patches): each step on its own, then end to end."""
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse.linalg as spla

from poricov.mapper.circles import inversive_distances
from tests.mapper.known_meshes import known_planar
from poricov.mapper.laplacian import cotangent_laplacian
from poricov.mapper.patches.decomposition import TYPE_ANNULUS, TYPE_DISK, decompose, patch_topology
from poricov.mapper.patches.local_maps import annulus_map
from poricov.mapper.patches.messages import Ledger
from poricov.mapper.patches.pipeline import run_pipeline
from poricov.mapper.patches.schur import DecomposedSystem, decomposed_dirichlet, laplacian_pieces
from poricov.mapper.normalize import disk_automorphism
from poricov.mapper.patches.welding import (compose_automorphisms, distributed_similarities,
                                    fit_disk_automorphism, normal_equations, solve_similarities)
from poricov.mapper.surface import generate_surface
from poricov.mapper.validate import load_mesh, validate_mesh

MESHES = Path(__file__).resolve().parents[4] / "shared" / "meshes"


@pytest.fixture(scope="module")
def surface():
    return validate_mesh(*generate_surface())


def _check_admissible(mesh, dec):
    seen = np.zeros(mesh.n_faces, int)
    for p in dec.patches:
        seen[p.faces] += 1
        assert np.all(dec.face_patch[p.faces] == p.id)
        chi, nloops, ok = patch_topology(p.F)
        assert ok
        if p.kind == TYPE_ANNULUS:
            assert (chi, nloops) == (0, 2)
            assert set(p.vertices[p.loops[0]].tolist()) == set(mesh.holes[p.hole].tolist())
            others = [h for j, h in enumerate(mesh.holes) if j != p.hole]
            assert not any(set(h.tolist()) <= set(p.vertices.tolist()) for h in others)
        else:
            assert p.kind == TYPE_DISK and (chi, nloops) == (1, 1)
    assert np.all(seen == 1)  # every face in exactly one patch
    for itf in dec.interfaces:
        assert np.array_equal(dec.patches[itf.u].vertices[itf.local_u], itf.vertices)
        assert np.array_equal(dec.patches[itf.v].vertices[itf.local_v], itf.vertices)


@pytest.mark.parametrize("M", [None, 9, 16])
def test_decomposition_admissible(surface, M):
    dec = decompose(surface, M, n_agents=4)
    _check_admissible(surface, dec)
    # the generated surface's largest hole is C-shaped: it must be cut into L ≥ 2 disk patches
    assert not dec.star_shaped.all()
    for j in np.flatnonzero(~dec.star_shaped):
        ring = [p for p in dec.patches if p.hole == j]
        assert len(ring) >= 2 and all(p.kind == TYPE_DISK for p in ring)
    for j in np.flatnonzero(dec.star_shaped):
        assert sum(p.kind == TYPE_ANNULUS and p.hole == j for p in dec.patches) == 1
    assert dec.n_patches == (M or dec.n_patches)
    # agents: every patch computed by exactly one agent, every agent serves one
    served = np.split(dec.agent_order, dec.agent_patches[1:-1])
    assert len(served) == 4 and all(len(s) for s in served)
    assert sorted(dec.agent_order.tolist()) == list(range(dec.n_patches))


def test_more_agents_than_patches(surface):
    dec = decompose(surface, None, n_agents=11)
    served = np.split(dec.agent_order, dec.agent_patches[1:-1])
    assert len(served) == 11 and set(dec.agent_order.tolist()) == set(range(dec.n_patches))
    assert np.all(dec.patch_agent >= 0)


def test_too_few_patches_refused(surface):
    with pytest.raises(ValueError, match="at least"):
        decompose(surface, 2)


@pytest.mark.skipif(not MESHES.exists(), reason="shared meshes absent")
@pytest.mark.parametrize("name", ["peaks_7", "lion_5"])
def test_decomposition_admissible_shared(name):
    mesh = load_mesh(MESHES / f"{name}.ply")
    _check_admissible(mesh, decompose(mesh, 12))


def test_disk_automorphism_recovered():
    t = np.linspace(0.2, 2.5, 60)
    source = np.concatenate([np.exp(1j * t), 0.8 * np.exp(1j * t[::3])])
    phi, a = -0.9, 0.35 + 0.25j
    target = disk_automorphism(source, a, phi)
    phi_f, a_f, res = fit_disk_automorphism(target, source, np.linspace(0.5, 1.5, source.size))
    assert abs(np.exp(1j * phi_f) - np.exp(1j * phi)) < 1e-9 and abs(a_f - a) < 1e-9 and res < 1e-20


def test_compose_automorphisms():
    z = np.array([0.1, -0.3 + 0.2j, 0.5j])
    f, g = (0.4, 0.2 - 0.1j), (-1.3, 0.3 + 0.3j)
    c = compose_automorphisms(f, g)
    assert np.allclose(disk_automorphism(disk_automorphism(z, g[1], g[0]), f[1], f[0]), disk_automorphism(z, c[1], c[0]), atol=1e-14)


def _similarity_problem(rng, T, edges, q=7):
    pairs = {i: [] for i in range(len(T))}
    for i, j in edges:
        p = rng.normal(size=q) + 1j * rng.normal(size=q)
        w = rng.uniform(0.5, 1.5, q)
        a, b = (p - T[i, 1]) / T[i, 0], (p - T[j, 1]) / T[j, 0]  # T_i(a) = T_j(b) = p
        pairs[i].append((j, a, b, w))
        pairs[j].append((i, b, a, w))
    return [normal_equations(i, pairs[i]) for i in range(len(T))]


def test_similarities_recovered_and_distributed_solve_matches():
    rng = np.random.default_rng(3)
    T = np.array([[1, 0], [0.8 + 0.3j, 0.2 - 0.1j], [1.2 - 0.5j, -0.3], [0.9 + 0.5j, 0.4 + 0.4j], [0.5, 1j]])
    rows = _similarity_problem(rng, T, [(0, 1), (1, 2), (2, 3), (3, 4), (4, 0), (1, 3)])
    direct = solve_similarities(rows, len(T))
    assert np.abs(direct - T).max() < 1e-12
    ledger = Ledger()
    dist, iters = distributed_similarities(rows[::-1], len(T), ledger)
    assert np.abs(dist - direct).max() < 1e-10
    assert ledger.rounds > 0 and iters <= 2 * len(T)


def test_annulus_modulus_of_round_annulus():
    from tests.mapper.known_meshes import circle_domain_mesh
    from poricov.mapper.patches.decomposition import boundary_loops

    V, F = circle_domain_mesh(np.array([[0.0, 0.0]]), np.array([0.4]), 2500, 0)
    loops, _ = boundary_loops(F)
    inner, outer = sorted(loops, key=lambda l: np.abs(V[l, 0]).max())
    z, r = annulus_map(V, F, inner, outer)
    assert abs(r - 0.4) < 2e-3
    assert np.abs(np.abs(z) - np.hypot(V[:, 0], V[:, 1])).max() < 2e-3
    rot = z / (V[:, 0] + 1j * V[:, 1])
    assert np.abs(rot / rot[0] - 1).max() < 1e-2  # a rotation of the identity


def test_decomposed_dirichlet_equals_global_solve(surface):
    dec = decompose(surface, 10)
    B = surface.boundary_vertices
    vals = np.random.default_rng(0).normal(size=(B.size, 2))
    x = decomposed_dirichlet(surface.vertices, surface.faces, dec, B, vals)
    L = cotangent_laplacian(surface.vertices, surface.faces)
    I = np.setdiff1d(np.arange(surface.n_vertices), B)
    ref = np.zeros_like(x)
    ref[B] = vals
    ref[I] = spla.spsolve(L[I][:, I].tocsc(), -(L[I][:, B] @ vals))
    assert np.abs(x - ref).max() < 1e-9
    # the interface Schur complement onto the boundary is the global Dirichlet-to-Neumann matrix
    dofs, mats = laplacian_pieces(surface.vertices, surface.faces, dec)
    system = DecomposedSystem(surface.n_vertices, dofs, mats, kept=B)
    S = system.schur_onto(B)
    S_ref = L[B][:, B].toarray() - L[B][:, I] @ spla.spsolve(L[I][:, I].tocsc(), L[I][:, B].toarray())
    assert np.abs(S - S_ref).max() < 1e-9
    assert system.largest_patch_unknowns < I.size / 4


def test_decomposed_solve_independent_of_arrival_order(surface):
    dec = decompose(surface, 10)
    B = surface.boundary_vertices
    vals = np.random.default_rng(1).normal(size=(B.size, 2))
    first = decomposed_dirichlet(surface.vertices, surface.faces, dec, B, vals)
    for seed in range(3):
        order = list(np.random.default_rng(seed).permutation(dec.n_patches))
        again = decomposed_dirichlet(surface.vertices, surface.faces, dec, B, vals, order=order)
        assert np.array_equal(first, again)  # to the last bit


def test_pipeline_returns_known_circle_domain():
    known = known_planar(vertices=1500)
    mesh = validate_mesh(known.vertices, known.faces)
    cmap, report = run_pipeline(mesh, n_patches=6, compare=False)
    got = inversive_distances(cmap.domain.centers, cmap.domain.radii)
    # holes come in mesh.loops order; match them to the known circles by centre
    order = [int(np.argmin(np.linalg.norm(known.centers - mesh.vertices[h, :2].mean(axis=0), axis=1))) for h in mesh.holes]
    want = inversive_distances(known.centers[order], known.radii[order])
    assert np.abs(got - want).max() < 1e-3
    assert cmap.quality()["flipped_faces"] == 0
    assert report["patches"] == 6 and report["pipeline_rounds"] > 0 and report["interface_bytes"] > 0


def test_pipeline_matches_reference_on_default_surface(surface):
    cmap, report = run_pipeline(surface)
    q = cmap.quality()
    assert q["flipped_faces"] == 0 and q["angle_distortion_mean_deg"] <= 2.6
    assert report["distance_to_reference"] <= 1e-3
    assert report["correction_start"] == "paper"
    cmap2, _ = run_pipeline(surface, compare=False)
    assert np.array_equal(cmap.W, cmap2.W)


@pytest.mark.skipif(not MESHES.exists(), reason="shared meshes absent")
def test_pipeline_matches_reference_on_peaks():
    mesh = load_mesh(MESHES / "peaks_7.ply")
    cmap, report = run_pipeline(mesh)
    q = cmap.quality()
    assert q["flipped_faces"] == 0 and q["angle_distortion_mean_deg"] <= 2.6
    assert report["distance_to_reference"] <= 1e-3
    _check_largest_solves(report)


def _check_largest_solves(report):
    """Every per-patch solve at most 1/M of the reference's largest solve: the Schur private
    blocks outright, the local maps' solves once their interface unknowns are taken off."""
    ref_m = report["reference_largest_solve_unknowns"] / report["patches"]
    assert report["largest_patch_unknowns"] <= ref_m
    assert report["local_largest_private_unknowns"] <= ref_m, (report["local_largest_private_unknowns"], ref_m)
    assert report["local_ratio_without_interface"] <= 1.0
    assert report["local_largest_solve_unknowns"] == report["local_largest_private_unknowns"] or \
        report["local_interface_unknowns"] > 0


@pytest.mark.skipif(not MESHES.exists(), reason="shared meshes absent")
@pytest.mark.parametrize("name, M", [("peaks_7", 12), ("alex_3", 3)])
def test_local_map_solves_at_most_one_mth_of_the_reference(name, M):
    """alex_3 at M = 3: its 3 patches' private vertices are more than half the reference's
    unknowns (2 (n − |Γ|) = 27440 > 27308), so a free-boundary solve over a whole patch cannot
    stay within 1/M; the pipeline solves those in halves (local_bound_fallbacks)."""
    mesh = load_mesh(MESHES / f"{name}.ply")
    cmap, report = run_pipeline(mesh, M, compare=False)
    assert cmap.quality()["flipped_faces"] == 0
    _check_largest_solves(report)
    if name == "alex_3":
        assert report["local_bound_fallbacks"]["schwarz"] and report["local_bound_fallbacks"]["pieces"]
        assert report["correction_start"] == "paper"


def test_conformal_map_by_halves_equals_the_whole_solve():
    from poricov.mapper.patches.local_maps import _halves, conformal_map

    known = known_planar(vertices=800)
    V, F = known.vertices, known.faces
    whole, parts = {}, {}
    z = conformal_map(V, F, stats=whole)
    halves = _halves(V, F, np.arange(F.shape[0]))
    z2 = conformal_map(V, F, stats=parts, parts=halves)
    assert np.abs(z - z2).max() < 1e-9 * np.abs(z).max()
    assert whole["largest_solve_unknowns"] == 2 * V.shape[0] - 4
    assert parts["largest_solve_unknowns"] < 0.6 * whole["largest_solve_unknowns"]


def test_annulus_map_by_halves_equals_the_whole_solve():
    """A hole's annulus patch above the bound (at 200k: its angle solve counts the hole loop)
    is solved in two halves through their Schur complement: the same map to rounding, each
    half's private block about half the whole solve."""
    from tests.mapper.known_meshes import circle_domain_mesh
    from poricov.mapper.patches.decomposition import boundary_loops
    from poricov.mapper.patches.local_maps import _halves, annulus_solve_sizes

    V, F = circle_domain_mesh(np.array([[0.1, 0.05]]), np.array([0.35]), 2500, 0)
    loops, _ = boundary_loops(F)
    inner, outer = sorted(loops, key=lambda l: np.abs(V[l, 0]).max())
    shared = np.zeros(V.shape[0], bool)
    shared[outer] = True  # as where a hole's patch meets its neighbours
    whole, parts = {}, {}
    z, r = annulus_map(V, F, inner, outer, stats=whole, shared=shared)
    halves = _halves(V, F, np.arange(F.shape[0]))
    for kw in (dict(angle_parts=halves), dict(angle_parts=halves, measure_parts=halves)):
        parts = {}
        z2, r2 = annulus_map(V, F, inner, outer, stats=parts, shared=shared, **kw)
        assert abs(r - r2) < 1e-12
        assert np.abs(z - z2).max() < 1e-9
        if "measure_parts" in kw:  # both solves in halves
            assert parts["largest_private_unknowns"] < 0.6 * whole["largest_private_unknowns"]
        else:  # the angle in halves: the largest left is the whole harmonic measure's solve
            assert parts["largest_private_unknowns"] == V.shape[0] - inner.size - outer.size
    sizes = annulus_solve_sizes(V.shape[0], inner, outer, shared)
    assert sizes["angle"] == (V.shape[0] - 1, outer.size - (1 if shared[0] else 0))
    assert whole["largest_private_unknowns"] == sizes["angle"][0] - sizes["angle"][1]


@pytest.mark.skipif(not MESHES.exists(), reason="shared meshes absent")
def test_one_star_shaped_hole_is_one_annulus_patch():
    """amoeba2: one star-shaped hole, so the fewest admissible patches is one annulus — no free
    piece to weld (eq. eg has no unknowns) and no circle domain from steps 1–5 to match: the
    correction starts from the filled-disk guess and ends at the reference map."""
    mesh = load_mesh(MESHES / "amoeba2.ply")
    cmap, report = run_pipeline(mesh)
    assert report["patches"] == 1 and report["correction_start"] == "filled-disk"
    q = cmap.quality()
    assert q["flipped_faces"] == 0 and q["outer_circle_error"] <= 1e-9 and q["hole_circle_error_max"] <= 1e-9
    assert report["distance_to_reference"] <= 1e-6


def test_one_piece_is_the_fixed_frame():
    T, iters = distributed_similarities([], 1)
    assert iters == 0 and T.shape == (1, 2) and T[0, 0] == 1 and T[0, 1] == 0
