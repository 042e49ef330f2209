"""poricov.runtime.setup.parallel: the World's build over forked workers gives the World of one
process, bit for bit, whatever the worker count; a worker's failure is an error here."""
from __future__ import annotations

import os

import numpy as np
import pytest

from poricov.agent.world import COARSE, build_world
from poricov.runtime.setup.parallel import fork_map, fork_runner
from poricov.runtime.setup.prepare import prepare, scenario_map
from poricov.runtime.setup.scenario_file import load_scenario

SMALL = ["agents=3", "surface.generator.vertices=1000", "surface.generator.holes=3", "faults=[]"]


def test_fork_map_keeps_job_order_for_any_worker_count():
    jobs = list(range(11))
    for workers in (1, 2, 3, 5, 20):
        assert fork_map(lambda j: (j, j * j), jobs, workers) == [(j, j * j) for j in jobs]
    assert fork_map(lambda j: j, [], 3) == []
    assert list(fork_runner(1)(lambda j: -j, jobs)) == [-j for j in jobs]


def test_a_failing_worker_raises_here_and_leaves_no_child():
    def job(j):
        if j == 9:
            raise ValueError("job nine")
        return os.getpid()

    before = _children()
    with pytest.raises(RuntimeError, match="job nine"):
        fork_map(job, list(range(10)), 2)
    assert _children() <= before  # every worker was reaped (a zombie is still a child)


def _children() -> set[int]:
    """This process's children (zombies included), from /proc."""
    pids: set[int] = set()
    for task in os.listdir("/proc/self/task"):
        with open(f"/proc/self/task/{task}/children") as f:
            pids |= {int(x) for x in f.read().split()}
    return pids


def test_world_is_the_same_for_every_worker_count():
    sc = load_scenario(None, SMALL)
    cmap = scenario_map(sc)
    one = build_world(sc, cmap, resolution=COARSE)
    for workers in (2, 3):
        _, other = prepare(sc, resolution=COARSE, workers=workers)
        assert np.array_equal(other.cost.table.table, one.cost.table.table)
        assert np.array_equal(other.quad_points, one.quad_points)
        assert np.array_equal(other.cost.weights, one.cost.weights)
        a, b = one.workload.state(), other.workload.state()
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
