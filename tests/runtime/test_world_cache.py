"""poricov.runtime.setup.prepare.world_cache: the World of an agreed τ built once per swarm — by at most
`builders` processes sharing the distance table's rows, the others waiting and memory-mapping
the saved table; a builder slot whose holder died is taken over."""
from __future__ import annotations

import multiprocessing as mp
import subprocess
import sys

import numpy as np
import pytest

from poricov.runtime.setup.scenario_file import load_scenario
from poricov.agent.world import COARSE
from poricov.runtime.setup.prepare import map_digest, scenario_map, world_cache

SMALL = ["agents=3", "iterations=10", "surface.generator.vertices=1000", "faults=[]"]


@pytest.fixture(scope="module")
def small():
    sc = load_scenario(None, SMALL)
    return sc, scenario_map(sc, "patches")


def _one(args):
    cache, index, workers, builders = args  # BLAS: one thread, from the parent's environment (tests/conftest.py)
    sc = load_scenario(None, SMALL)
    world, info = world_cache(sc, scenario_map(sc, "patches"), cache, COARSE, share=(index, workers), builders=builders)
    return info["how"], info["rows"], np.asarray(world.cost.table.table).copy()


def test_at_most_builders_processes_build_the_rest_load(small, tmp_path):
    sc, cmap = small
    with mp.get_context("spawn").Pool(4) as pool:
        got = pool.map(_one, [(str(tmp_path), i, 4, 2) for i in range(4)])
    hows = [h for h, _, _ in got]
    assert sum(h.startswith("shared") for h in hows) <= 2 and hows.count("loaded") >= 2, hows
    assert sum(r for _, r, _ in got) > 0
    alone, _ = world_cache(sc, cmap, tmp_path / "alone", COARSE)  # one process, no sharing
    for _, _, table in got:
        assert np.array_equal(table, np.asarray(alone.cost.table.table))  # bit-identical


def test_a_dead_builders_slot_is_taken_over(small, tmp_path):
    sc, cmap = small
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    pid = int(dead.stdout)  # exited: its pid is gone
    parts = tmp_path / f"parts-{map_digest(sc, cmap, COARSE)}"
    parts.mkdir(parents=True)
    for j in range(2):
        (parts / f"builder-{j}").write_text(str(pid))
    world, info = world_cache(sc, cmap, tmp_path, COARSE, share=(5, 6), builders=2, wait_timeout=120)
    assert info["how"] == "shared+saved" and info["rows"] > 0
    assert (parts / "builder-0").read_text() != str(pid)


def test_a_loaded_world_has_the_built_workload_bit_for_bit(small, tmp_path):
    """load_world restores the WorkloadField from world.npz instead of integrating ρ̂ again:
    the same tables, the same sector workloads."""
    from poricov.runtime.setup.prepare import WORLD_FILE, load_world

    sc, cmap = small
    built, info = world_cache(sc, cmap, tmp_path, COARSE)
    assert info["how"] == "built"
    loaded = load_world(tmp_path / f"world-{info['digest']}" / WORLD_FILE, sc, cmap)
    a, b = built.workload.state(), loaded.workload.state()
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    psi = np.sort(np.random.default_rng(0).uniform(0, 2 * np.pi, sc.agents))
    assert np.array_equal(built.workload.sector_workloads(psi), loaded.workload.sector_workloads(psi))
    assert np.array_equal(built.workload.detour_masses(psi), loaded.workload.detour_masses(psi))
