"""Algorithm 3 run patch by patch through message-shaped interface data, and its benchmark.

Paper's steps: 1 decomposition (§3.A), 2 local disk/annulus maps (§3.C), 3 local partial welding
(eq. lwe), 4 global partial welding (eq. eg), 5 rectification (eqs. tbm, tfm, thm).
Ours: 6 correction (poricov.mapper.patches.correction) — the steps 1–5 map is the start and the source
of boundary data; the end result is the reference map, computed without any whole-mesh solve.
Every step is a function of one patch (or piece) and the messages its neighbours send; this
module plays all patches in one process and counts rounds and bytes in a Ledger.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from poricov.mapper.conformal import LARGE_MESH_VERTICES
from poricov.mapper.mesh import SurfaceMesh

from .algorithm3 import LocalExchange, decomposition, map_surface
from .messages import Ledger

Progress = Callable[[str, float], None]

# Steps 2–6 themselves live in poricov.mapper.patches.algorithm3 (paper_map, map_surface): one script whose
# per-patch work is done by the patch's owner and whose exchanges go through an Exchange — the
# agents run it between them (poricov.agent.patch_map_phase), run_pipeline below plays every patch.


def run_pipeline(mesh: SurfaceMesh, n_patches: int | None = None, progress: Progress | None = None,
                 n_agents: int | None = None, compare: bool = True, start: str = "paper",
                 correct_angles: bool | None = None):
    """Algorithm 3 patch by patch, then the correction; returns (ConformalMap, report fields).

    mesh      : validated SurfaceMesh.  n_patches : M (default: fewest admissible).
    n_agents  : N for the agent assignment (default M).
    compare   : also compute poricov.mapper.reference.reference_map and report distance_to_reference.
    correct_angles : the decomposed angle correction; default as poricov.mapper.reference.reference_map
                (on below LARGE_MESH_VERTICES vertices), and the reference is computed alike.
    start     : "paper" (the correction starts from the steps 1–5 map, unless its circles do not
                form a circle domain or the boundary Newton from it ends above the energy the
                guess starts at: report paper_start_stalled) or "guess" (the reference's
                initial guess, poricov.mapper.initial_guess).
    Report: patches, pipeline_rounds, interface_bytes, distance_to_reference, largest patch and
    interface unknowns, per-stage rounds/bytes, the paper map's own flips and distortion, and the
    local maps' largest solve: local_largest_solve_unknowns (interface included),
    local_largest_private_unknowns with its local_interface_unknowns (interface taken off),
    local_ratio / local_ratio_without_interface (× M / reference_largest_solve_unknowns).
    """
    from poricov.mapper.reference import ConformalMap

    t0 = time.perf_counter()
    say = progress or (lambda stage, frac: None)
    ledger = Ledger()
    if correct_angles is None:
        correct_angles = mesh.n_vertices < LARGE_MESH_VERTICES
    # the cells even out the unknowns of the largest per-patch solve (algorithm3.decomposition)
    dec = decomposition(mesh, n_patches, n_agents, correct_angles)
    say("decomposition", 1.0)
    W, dom, norm, cmap, report, system = map_surface(mesh, dec, LocalExchange(ledger), start, correct_angles, say)
    stats = dict(lm_largest_patch_unknowns=report["lm_largest_patch_unknowns"],
                 lm_interface_unknowns=report["lm_interface_unknowns"])
    result = ConformalMap(mesh, W, dom, norm, time.perf_counter() - t0)
    report.update(
        patches=dec.n_patches,
        patch_types=[int(p.kind) for p in dec.patches],
        pipeline_rounds=ledger.rounds,
        interface_bytes=ledger.nbytes,
        stages={k: dict(rounds=r, bytes=b) for k, (r, b) in ledger.by_stage.items()},
        largest_patch_unknowns=max(system.largest_patch_unknowns, stats["lm_largest_patch_unknowns"]),
        laplacian_largest_patch_unknowns=system.largest_patch_unknowns,
        laplacian_interface_unknowns=system.interface_unknowns,
        lm_largest_patch_unknowns=stats["lm_largest_patch_unknowns"],
        lm_interface_unknowns=stats["lm_interface_unknowns"],
        # reference_largest_solve_unknowns: set by map_surface (algorithm3.reference_largest_solve)
        angle_correction=bool(correct_angles),
        newton_iterations=int(cmap.iterations),
    )
    # steps 2–5's local solves against 1/M of the reference's largest solve: with the solve's
    # interface unknowns (local_ratio) and without them (the goal's "plus interface")
    ref_m = report["reference_largest_solve_unknowns"] / dec.n_patches
    report["local_ratio"] = report["local_largest_solve_unknowns"] / ref_m
    report["local_ratio_without_interface"] = report["local_largest_private_unknowns"] / ref_m
    if compare:
        from poricov.mapper.reference import reference_map

        ref = reference_map(mesh, correct_angles=correct_angles)
        report["distance_to_reference"] = float(np.max(np.linalg.norm(result.W - ref.W, axis=1)))
    return result, report
