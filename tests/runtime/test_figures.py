"""The paper's figures from one small simulated run, end to end (runtime/sim/figures.py)."""
from __future__ import annotations

import hashlib
import time

import numpy as np
import pytest
from PIL import Image

from poricov.agent.scenario import scenario_from_dict
from poricov.agent.world import COARSE, World, build_world
from poricov.mapper.reference import reference_map
from poricov.runtime.sim.figures import _finite_runs, _resample, _Run, write_figures
from poricov.runtime.setup.prepare import scenario_mesh
from poricov.runtime.sim.simulate import simulate

SMALL = dict(agents=3, iterations=60, faults=[dict(at_iteration=40, kind="kill", agents=[3])],
             gains=dict(K_star=2, T_eps=5), surface=dict(generator=dict(vertices=1000)))
NOMINAL = ["fig1_density.png", "fig3_evolution_xi.png", "fig4_evolution_s.png", "fig5_metrics.png"]
FAILURE = ["fig6_failure_xi.png", "fig7_failure_s.png", "fig8_failure_metrics.png"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def coarse_world(scenario, cmap) -> World:
    """build_world with the coarse table: the default one costs ~40 s, figures don't care."""
    return build_world(scenario, cmap, resolution=COARSE)


@pytest.fixture(scope="module")
def small():
    scenario = scenario_from_dict(SMALL)
    cmap = reference_map(scenario_mesh(scenario))
    world = coarse_world(scenario, cmap)
    report, trace = simulate(scenario, cmap, world)
    return scenario, cmap, world, report, trace


@pytest.fixture(scope="module")
def written(small, tmp_path_factory):
    out = tmp_path_factory.mktemp("figures")
    t0 = time.perf_counter()
    paths = write_figures(out, *small)
    print(f"write_figures: {len(paths)} figures in {time.perf_counter() - t0:.2f} s")
    return out, paths


def _check_png(path) -> np.ndarray:
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE, path.name
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        pixels = np.asarray(im.convert("RGB"), dtype=float)
    assert min(pixels.shape[:2]) >= 300, path.name
    assert pixels.std() > 10, f"{path.name} is (nearly) blank"
    return pixels


def test_every_paper_figure_is_a_distinct_png(written):
    out, paths = written
    assert [p.name for p in paths] == NOMINAL + FAILURE      # no baseline in the report: no Fig. 9
    assert all(p.parent == out and p.is_file() for p in paths)
    for p in paths:
        _check_png(p)
    digests = {hashlib.sha256(p.read_bytes()).hexdigest() for p in paths}
    assert len(digests) == len(paths)


def test_no_fault_no_failure_figures(small, tmp_path):
    scenario0, cmap, world, _, _ = small
    scenario = scenario_from_dict({**SMALL, "iterations": 30, "faults": []})
    report, trace = simulate(scenario, cmap, world)
    paths = write_figures(tmp_path, scenario, cmap, world, report, trace)
    assert [p.name for p in paths] == NOMINAL
    assert not any((tmp_path / name).exists() for name in FAILURE)


def test_baseline_figure_only_with_its_keys(small, tmp_path):
    scenario, cmap, world, report, trace = small
    V, F = cmap.mesh.vertices, cmap.mesh.faces
    labels = (V[F].mean(axis=1)[:, 0] > 0).astype(int)       # two half-surface "cells"
    gens = np.array([V[F[labels == k]].reshape(-1, 3).mean(axis=0) for k in (0, 1)])
    good = dict(report, baseline=dict(labels=labels.tolist(), generators=gens.tolist(), centroids=gens.tolist(),
                                      disconnected_cells=[1], cells_with_hole=[0, 1], centroids_in_hole=[],
                                      centroids_off_surface=[0]))
    paths = write_figures(tmp_path / "with", scenario, cmap, world, good, trace)
    assert paths[-1].name == "fig9_voronoi_baseline.png"
    pixels = _check_png(paths[-1])
    # a cell listed as a problem is drawn in full colour, so the figure is not all pastel
    assert (pixels.max(axis=2) - pixels.min(axis=2)).max() > 120
    partial = dict(report, baseline=dict(cost_main_metric=1.0, disconnected_cells=2))
    paths = write_figures(tmp_path / "without", scenario, cmap, world, partial, trace)
    assert "fig9_voronoi_baseline.png" not in [p.name for p in paths]


def test_failed_agents_marked_at_their_last_recorded_position(small):
    scenario, cmap, world, report, trace = small
    run = _Run(scenario, cmap, world, report, trace)
    assert run.faults == [40] and run.anchored_until == 5
    assert run.failed_before(39) == {}
    failed = run.failed_before(40)
    assert list(failed) == [3]
    np.testing.assert_array_equal(failed[3], trace.positions[39][trace.ids[39].index(3)])
    # metric histories are per id: agent 3 has values up to round 39 and none after
    assert np.isfinite(run.m[:40, 2]).all() and np.isnan(run.m[40:, 2]).all()
    assert np.isfinite(run.m[:, :2]).all()


def test_snapshot_centroids_lie_in_xi(small):
    scenario, cmap, world, report, trace = small
    run = _Run(scenario, cmap, world, report, trace)
    snap = run.snapshot(39, "")
    assert np.isfinite(snap.centroids).all()
    assert world.domain.contains(snap.centroids).all()
    # centroids after convergence sit near the agents that chase them (eq. u drives p_i → c_i*)
    assert np.linalg.norm(snap.centroids - snap.p, axis=1).max() < 0.1


def test_polyline_helpers():
    line = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.5]])
    fine = _resample(line, 0.1)
    assert len(fine) == 1 + 10 + 5
    assert np.all(np.linalg.norm(np.diff(fine, axis=0), axis=1) <= 0.1 + 1e-12)
    np.testing.assert_array_equal(fine[[0, 10, -1]], line)
    P = np.array([[0, 0, 0], [1, 1, 1], [np.nan] * 3, [2, 2, 2], [np.nan] * 3, [3, 3, 3], [4, 4, 4], [5, 5, 5]], float)
    runs = _finite_runs(P)
    assert [len(r) for r in runs] == [2, 3]                  # the lone point between NaNs is dropped
    np.testing.assert_array_equal(runs[1], P[5:])
