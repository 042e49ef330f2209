"""Balanced admissible decomposition (poricov.mapper.patches.balance): admissibility as a property over
meshes and patch counts, the 1/M bound on the largest per-patch solve, the topology rule of the
face moves, determinism."""
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from poricov.mapper.patches.balance import _can_move, _Regions, face_neighbours, vertex_weights
from poricov.mapper.patches.decomposition import TYPE_ANNULUS, TYPE_DISK, boundary_loops, decompose, patch_topology
from poricov.mapper.surface import generate_surface
from poricov.mapper.validate import load_mesh, validate_mesh

MESHES = Path(__file__).resolve().parents[4] / "shared" / "meshes"


def check_admissible(mesh, dec):
    """Every patch a disk or an annulus around exactly its hole, the L disks of a non-star-shaped
    hole welding into one annulus around it, every face in exactly one patch."""
    seen = np.zeros(mesh.n_faces, int)
    hole_sets = [set(h.tolist()) for h in mesh.holes]
    for p in dec.patches:
        seen[p.faces] += 1
        assert np.all(dec.face_patch[p.faces] == p.id)
        chi, nloops, ok = patch_topology(p.F)
        assert ok, f"patch {p.id} not manifold/connected"
        inside = set(p.vertices.tolist())
        if p.kind == TYPE_ANNULUS:
            assert (chi, nloops) == (0, 2), f"patch {p.id}: χ={chi}, {nloops} loops"
            assert set(p.vertices[p.loops[0]].tolist()) == hole_sets[p.hole]
            assert dec.star_shaped[p.hole]
        else:
            assert p.kind == TYPE_DISK and (chi, nloops) == (1, 1), f"patch {p.id}: χ={chi}, {nloops} loops"
        # no patch holds a whole other hole loop (it would go around it)
        for j, h in enumerate(hole_sets):
            if j != p.hole:
                assert not h <= inside
    assert np.all(seen == 1)
    for j in np.flatnonzero(~dec.star_shaped):
        ring = sorted([p for p in dec.patches if p.hole == j], key=lambda p: p.order)
        assert len(ring) >= 2 and all(p.kind == TYPE_DISK for p in ring)
        faces = mesh.faces[np.concatenate([p.faces for p in ring])]
        verts = np.unique(faces)
        Fl = np.searchsorted(verts, faces)
        chi, nloops, ok = patch_topology(Fl)
        loops, _ = boundary_loops(Fl)
        assert ok and (chi, nloops) == (0, 2)
        assert any(set(verts[l].tolist()) == hole_sets[j] for l in loops)
        # consecutive disks around the hole share an interface (step 3 welds them in order)
        pairs = {(i.u, i.v) for i in dec.interfaces}
        for a, b in zip(ring[:-1], ring[1:]):
            assert (min(a.id, b.id), max(a.id, b.id)) in pairs
    for j in np.flatnonzero(dec.star_shaped):
        assert sum(p.kind == TYPE_ANNULUS and p.hole == j for p in dec.patches) == 1


def private_unknowns(mesh, dec, weight):
    """Per patch, the weighted count of the vertices only it has (its private Schur block)."""
    cnt = np.zeros(mesh.n_vertices, int)
    for p in dec.patches:
        cnt[p.vertices] += 1
    shared = cnt > 1
    return np.array([weight[p.vertices][~shared[p.vertices]].sum() for p in dec.patches])


def check_balanced(mesh, dec, weight):
    """The largest per-patch solve is at most 1/M of the whole (weighted) solve."""
    priv = private_unknowns(mesh, dec, weight)
    assert priv.max() <= weight.sum() / dec.n_patches, (priv.max(), weight.sum() / dec.n_patches)


@pytest.fixture(scope="module")
def surface():
    return validate_mesh(*generate_surface())


@pytest.mark.parametrize("M", [None, 6, 9, 16, 24])
def test_default_surface_admissible_and_balanced(surface, M):
    dec = decompose(surface, M)
    assert dec.balanced
    check_admissible(surface, dec)
    check_balanced(surface, dec, np.ones(surface.n_vertices))


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 50), holes=st.integers(1, 6), extra=st.integers(0, 14))
def test_generated_surfaces_admissible_and_balanced(seed, holes, extra):
    mesh = validate_mesh(*generate_surface(holes=holes, vertices=2000, seed=seed))
    base = decompose(mesh).n_patches
    dec = decompose(mesh, base + extra)
    assert dec.balanced and dec.n_patches == base + extra
    check_admissible(mesh, dec)
    check_balanced(mesh, dec, np.ones(mesh.n_vertices))


def test_laplacian_weights_balance_the_inner_unknowns():
    mesh = validate_mesh(*generate_surface(holes=5, vertices=6000, seed=1))
    w = (vertex_weights(mesh.n_vertices, mesh.boundary_vertices) > 1.5).astype(float)
    for M in (6, 12):
        dec = decompose(mesh, M, vertex_weight=w)
        check_admissible(mesh, dec)
        check_balanced(mesh, dec, w)


@pytest.mark.skipif(not MESHES.exists(), reason="shared meshes absent")
@pytest.mark.parametrize("name", ["peaks_7", "alex_3", "lion_5", "amoeba2"])
def test_shared_meshes_admissible_and_balanced(name):
    """Admissible and balanced: with the default (vertex-count) weights and with the angle
    correction's (2 unknowns per inner vertex, 1 per boundary one) — the run_pipeline ones —
    the private block is at most 1/M of the whole."""
    mesh = load_mesh(MESHES / f"{name}.ply")
    lm = vertex_weights(mesh.n_vertices, mesh.boundary_vertices)
    base = decompose(mesh).n_patches
    for M in sorted({base, 6, 12}):
        if M < base:
            continue
        for w in (None, lm):
            dec = decompose(mesh, M, vertex_weight=w)
            assert dec.balanced
            check_admissible(mesh, dec)
            check_balanced(mesh, dec, np.ones(mesh.n_vertices) if w is None else lm)


def test_deterministic(surface):
    a, b = decompose(surface, 11), decompose(surface, 11)
    assert np.array_equal(a.face_patch, b.face_patch)


def test_face_moves_keep_every_cell_topology(surface):
    """Any sequence of moves the topology rule accepts keeps every cell a disk or annulus and the
    hole loops whole (random border moves, the locked hole rings left alone)."""
    dec = decompose(surface, 9)
    F = surface.faces
    nb = face_neighbours(F)
    group = []
    gid = {}
    for p in dec.patches:
        key = ("h", p.hole) if p.hole >= 0 else ("p", p.id)
        gid.setdefault(key, len(gid))
        group.append(gid[key])
    R = _Regions(F, nb, dec.face_patch.copy(), group, surface.n_vertices, surface.boundary_vertices)
    on_hole = np.isin(F, np.concatenate(surface.holes)).any(axis=1)
    rng = np.random.default_rng(0)
    accepted = 0
    for _ in range(4000):
        f = int(rng.integers(F.shape[0]))
        if on_hole[f]:
            continue
        others = [R.lab[h] for h in R.nb[f] if h >= 0 and R.lab[h] != R.lab[f]]
        if not others:
            continue
        q = others[int(rng.integers(len(others)))]
        if sum(1 for g in R.lab if g == R.lab[f]) > 1 and _can_move(R, f, q):
            R.set(f, q)
            accepted += 1
    assert accepted > 100
    lab = np.asarray(R.lab)
    for p in dec.patches:
        faces = np.flatnonzero(lab == p.id)
        verts = np.unique(F[faces])
        chi, nloops, ok = patch_topology(np.searchsorted(verts, F[faces]))
        assert ok and (chi, nloops) == ((0, 2) if p.kind == TYPE_ANNULUS else (1, 1))
