"""The patch pipeline on sheets of the generated hard family (poricov.mapper.family): the disk,
one hole, holes 0.02 apart and 0.02 from the edge, each mapped through the patches to the
reference map within 1e-6, without flips."""
import numpy as np
import pytest

from poricov.mapper.family import family_surface
from poricov.mapper.patches.algorithm3 import LocalExchange, map_surface
from poricov.mapper.patches.decomposition import TYPE_DISK, decompose
from poricov.mapper.patches.messages import Ledger
from poricov.mapper.patches.pipeline import run_pipeline
from poricov.mapper.quality import flipped_faces
from poricov.mapper.reference import reference_map
from poricov.mapper.validate import validate_mesh

from .test_patches import _check_admissible

TOLERANCE = 1e-6
# f000 the disk, f001 one hole, f007 / f011 / f031 holes 0.02 apart and from the edge (1k
# vertices), f083 ten holes (the area balancing's sums taken about their mean keep it within 1e-6)
SEEDS = [0, 1, 7, 11, 31, 83]
# sheets whose plain Voronoi cells (faces by the majority label of their vertices) are no
# annuli between the near-touching holes
TOUCHING = [7, 11, 31]


def _sheet(seed):
    V, F, _ = family_surface(seed)
    return validate_mesh(V, F)


@pytest.mark.parametrize("seed", SEEDS)
def test_family_sheet_maps_to_the_reference(seed):
    mesh = _sheet(seed)
    cmap, report = run_pipeline(mesh)
    assert cmap.quality()["flipped_faces"] == 0
    assert report["distance_to_reference"] <= TOLERANCE, (seed, report["distance_to_reference"])


def test_disk_is_one_type_i_patch_and_splits_into_more():
    """k = 0: nothing to cut around, so the fewest admissible is one Type I patch; more are
    farthest-point disks. Three patches still end at the reference map."""
    mesh = _sheet(0)
    assert mesh.n_holes == 0
    one = decompose(mesh)
    assert one.n_patches == 1 and one.patches[0].kind == TYPE_DISK
    three = decompose(mesh, 3)
    _check_admissible(mesh, three)
    assert three.n_patches == 3 and all(p.kind == TYPE_DISK for p in three.patches)
    cmap, report = run_pipeline(mesh, 3)
    assert cmap.quality()["flipped_faces"] == 0 and report["distance_to_reference"] <= TOLERANCE


@pytest.mark.parametrize("seed", TOUCHING)
def test_unbalanced_cells_stay_annuli_between_near_holes(seed):
    """The cells decompose falls back on when the balanced growth is stuck: grown under the
    topology rule, each hole's cell is an annulus around exactly that hole, and the pipeline on
    them ends at the reference map."""
    mesh = _sheet(seed)
    dec = decompose(mesh, balance=False)
    assert not dec.balanced
    _check_admissible(mesh, dec)
    W, _, _, _, report, _ = map_surface(mesh, dec, LocalExchange(Ledger()))
    ref = reference_map(mesh, correct_angles=report["angle_correction"])
    assert flipped_faces(W, mesh.faces) == 0
    assert np.max(np.linalg.norm(W - ref.W, axis=1)) <= TOLERANCE
