"""Small mesh oracles shared by the tests, written independently of poricov.mapper.validate so they can
check it: boundary loops by walking unpaired half-edges, corner angles in degrees."""
from __future__ import annotations

import numpy as np

from poricov.mapper.quality import corner_angles as _corner_angles_rad


def boundary_loops(F: np.ndarray) -> list[np.ndarray]:
    """Boundary loops of faces F (m, 3), each following the unpaired half-edges a → b."""
    he = np.asarray(F)[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    rev = {(int(b), int(a)) for a, b in he}
    nxt = {int(a): int(b) for a, b in he if (int(a), int(b)) not in rev}
    loops, seen = [], set()
    for start in nxt:
        if start in seen:
            continue
        loop, v = [], start
        while v not in seen:
            seen.add(v)
            loop.append(v)
            v = nxt[v]
        loops.append(np.array(loop))
    return loops


def corner_angles_deg(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m, 3) interior angles in degrees of every triangle corner."""
    return np.degrees(_corner_angles_rad(V, F))
