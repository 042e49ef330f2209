"""`poricov run`'s default map phase: the patch pipeline between the agents, except on a surface
without holes (Algorithm 3 decomposes S around its holes) and with --ros2-robots."""
from __future__ import annotations

import numpy as np

from poricov.agent.scenario import scenario_from_dict
from poricov.mapper.mesh_io import write_mesh
from poricov.runtime.commands.run import default_map_source


def _disk(path):
    """A triangulated square (a disk: one boundary loop, no hole)."""
    n = 5
    x, y = np.meshgrid(np.arange(n, dtype=float), np.arange(n, dtype=float), indexing="xy")
    V = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    F = [(j * n + i, j * n + i + 1, (j + 1) * n + i + 1) for j in range(n - 1) for i in range(n - 1)]
    F += [(j * n + i, (j + 1) * n + i + 1, (j + 1) * n + i) for j in range(n - 1) for i in range(n - 1)]
    write_mesh(path, V, np.array(F))
    return path


def test_a_disk_is_mapped_by_the_reference_mapper(tmp_path):
    disk = scenario_from_dict(dict(agents=3, surface=dict(mesh=str(_disk(tmp_path / "disk.obj"))), faults=[]))
    assert default_map_source(disk) == "reference"


def test_a_surface_with_holes_is_mapped_between_the_agents():
    holes = scenario_from_dict(dict(agents=3, surface=dict(generator=dict(holes=2, vertices=1000, seed=0)), faults=[]))
    assert default_map_source(holes) == "patches"
    assert default_map_source(holes, ros2=True) == "reference"
