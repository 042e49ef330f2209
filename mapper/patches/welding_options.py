"""What steps 2–5 of Algorithm 3 weld and rectify (the settings SMALL and LARGE that
poricov.mapper.patches.algorithm3 picks by mesh size), and the polygon area centroid they use."""
from __future__ import annotations

import numpy as np

# What steps 2–5 weld and rectify. "paper" choices as the paper writes them; the others ours,
# measured on peaks_7, alex_3, lion_5 and the default surface, where the paper's choices leave
# 8–21° mean distortion and, at M = 6–12, hole circles that overlap (the correction then cannot
# start from them); ours give 4–10° and valid circles on all of those but lion_5 at M = 6.
# Below LARGE_MESH_VERTICES (module constant SMALL) / from it on (LARGE):
#   free_disk   "conformal": a disk patch of no hole is welded with its free-boundary conformal
#               map (local_maps.conformal_map); "disk": with its disk map h (D, arc length).
#   hole_piece  "conformal": an annulus patch is welded with its free-boundary conformal map (its
#               round annulus map and modulus still computed and reported); "annulus": with the
#               round annulus map (paper).
#   ring        "split": the L disks of a non-star-shaped hole weld as separate pieces with their
#               conformal maps (the ring's annulus map ϑ_k → f_k still computed, patch by patch,
#               for its modulus); "ring": as one piece with f_k (paper).
#   rectify     "area": each hole's circle the one of equal area at the loop's area centroid, the
#               outer loop scaled to area π about its centroid (a non-convex hole's least-squares
#               circle overlaps its neighbours); "fit": least-squares circles (eq. tbm as written).
#   schwarz     sweeps of multiplicative Schwarz on E_C after the welding (local_maps.
#               SchwarzSmoother; each patch solves for its own vertices, its one-ring held), which
#               smooth the seams the similarities leave.
# At 200k vertices the reference's largest solve is the Laplacian (one unknown per vertex), so a
# conformal map (two per vertex) would be twice 1/M of it: there the paper's maps are kept (the
# correction starts from them there).
SMALL = dict(free_disk="conformal", hole_piece="conformal", ring="split", rectify="area", schwarz=20)
LARGE = dict(free_disk="disk", hole_piece="annulus", ring="ring", rectify="area", schwarz=0)


def area_centroid(p: np.ndarray) -> tuple[float, complex]:
    """Signed area and area centroid of the closed polygon p (complex vertices)."""
    q = np.roll(p, -1)
    cr = (p.conj() * q).imag
    a = 0.5 * cr.sum()
    return float(a), complex(((p + q) * cr).sum() / (6 * a))
