"""Benchmark of the patch pipeline on a large generated surface: per-patch solve time, total
time, rounds and interface bytes for several patch counts M."""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from poricov.mapper.validate import validate_mesh

from .decomposition import DEFAULT_SPLIT, hole_is_star_shaped
from .pipeline import run_pipeline


def minimal_patches(mesh, split: int = DEFAULT_SPLIT) -> int:
    """The fewest patches of an admissible partition (one per star-shaped hole, `split` per other)."""
    return sum(1 if hole_is_star_shaped(mesh.vertices, h) else split for h in mesh.holes)


def benchmark(vertices: int = 200_000, holes: int = 5, patch_counts=(3, 6, 12), seed: int = 0,
              compare: bool = False, out: Callable[[str], None] = print, meshes=()) -> list[dict]:
    """Run the pipeline for each M on generate_surface(holes, vertices, seed) (skipped when
    vertices is 0) and on every mesh file in `meshes`; print and return one row per run. An M
    below the admissible minimum is raised to it (and says so).

    Row fields: mesh, requested, patches, total_seconds, patch_factor_seconds (per patch, the
    Laplacian private-block factorisation + Schur complement), largest_patch_unknowns,
    reference_largest_solve_unknowns, largest_ratio (largest patch solve × M / the reference's
    largest solve: ≤ 1 means the work divides by M), interface_unknowns (of that solve),
    local_largest_solve_unknowns / local_ratio (the largest solve of steps 2–5's local maps and
    Schwarz sweeps, which include the patch's interface vertices), local_interface_unknowns /
    local_ratio_without_interface (the largest of those solves once its interface unknowns are
    taken off, the goal's "(plus interface)", and the interface unknowns it has),
    pipeline_rounds, interface_bytes, flipped_faces, angle_distortion_mean_deg,
    correction_start (+ distance_to_reference when compare).
    """
    from poricov.mapper.surface import generate_surface
    from poricov.mapper.validate import load_mesh

    todo = []
    if vertices:
        mesh = validate_mesh(*generate_surface(holes=holes, vertices=vertices, seed=seed))
        todo.append((f"generated {mesh.n_vertices} ({holes} holes)", mesh))
    for path in meshes:
        todo.append((str(path), load_mesh(path)))
    rows = []
    for name, mesh in todo:
        m_min = minimal_patches(mesh)
        out(f"{name}: {mesh.n_vertices} vertices, {mesh.n_faces} faces, {mesh.n_holes} holes; admissible M ≥ {m_min}")
        for M in patch_counts:
            rows.append(_run(name, mesh, int(M), m_min, compare, out))
    return rows


def _run(name, mesh, M, m_min, compare, out) -> dict:
    used = max(M, m_min)
    t0 = time.perf_counter()
    cmap, rep = run_pipeline(mesh, used, compare=compare)
    total = time.perf_counter() - t0
    q = cmap.quality()
    ref = rep["reference_largest_solve_unknowns"]
    big = rep["largest_patch_unknowns"]
    iface = rep["lm_interface_unknowns"] if rep["angle_correction"] else rep["laplacian_interface_unknowns"]
    row = dict(mesh=name, requested=M, patches=rep["patches"], total_seconds=total,
               patch_factor_seconds=rep["patch_factor_seconds"],
               largest_patch_unknowns=big, reference_largest_solve_unknowns=ref,
               largest_ratio=big * rep["patches"] / ref, interface_unknowns=iface,
               local_largest_solve_unknowns=rep["local_largest_solve_unknowns"],
               local_ratio=rep["local_ratio"],
               local_private_unknowns=rep["local_largest_private_unknowns"],
               local_interface_unknowns=rep["local_interface_unknowns"],
               local_ratio_without_interface=rep["local_ratio_without_interface"],
               pipeline_rounds=rep["pipeline_rounds"], interface_bytes=rep["interface_bytes"],
               flipped_faces=q["flipped_faces"], angle_distortion_mean_deg=q["angle_distortion_mean_deg"],
               correction_start=rep["correction_start"])
    if compare:
        row["distance_to_reference"] = rep["distance_to_reference"]
    note = "" if used == M else f" (M={M} is below the admissible minimum; ran M={used})"
    pf = np.array(row["patch_factor_seconds"])
    out(f"  M={used}{note}: total {total:.1f} s; per-patch solve {pf.min():.2f}–{pf.max():.2f} s "
        f"(mean {pf.mean():.2f}); largest patch solve {big} unknowns (reference {ref}, 1/M = {ref / used:.0f}, "
        f"ratio {row['largest_ratio']:.3f}; interface {iface}); largest local-map solve "
        f"{row['local_largest_solve_unknowns']} (ratio {row['local_ratio']:.3f}, interface included; "
        f"{row['local_private_unknowns']} + interface {row['local_interface_unknowns']}, "
        f"ratio {row['local_ratio_without_interface']:.4f} without it); "
        f"rounds {row['pipeline_rounds']}; interface bytes {row['interface_bytes']:,}; "
        f"flips {row['flipped_faces']}; mean angle distortion {row['angle_distortion_mean_deg']:.3f}°; "
        f"start {row['correction_start']}"
        + (f"; distance to reference {row['distance_to_reference']:.2e}" if compare else ""))
    return row


if __name__ == "__main__":
    import sys

    benchmark(vertices=int(sys.argv[1]) if len(sys.argv) > 1 else 200_000)
