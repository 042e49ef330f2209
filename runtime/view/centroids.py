"""The agents' targets for the view: each sector's Riemannian centroid (poricov.agent.cost.centroid),
round after round.

A centroid depends on the sector alone (the cost quadrature's points it owns), not on where the
agent stands: while no quadrature point changes sector between rounds — most of a converged
run — the last centroids stand as they are, and a changed sector's search starts from its last
centroid, a few Newton steps away. ~40 ms a round from cold on the default World; this makes a
400-round recording's targets cost a few seconds instead of fifteen.
"""
from __future__ import annotations

import numpy as np

from poricov.agent.cost import centroid
from poricov.agent.world import World


class CentroidTracker:
    """centroids(ids, psi, p) → (N, 2) Riemannian centroid of each agent's sector, NaN rows for
    a sector with no mass or a failed search."""

    def __init__(self, world: World):
        self.world = world
        self._labels: np.ndarray | None = None
        self._ids: tuple[int, ...] = ()
        self._last: dict[int, np.ndarray] = {}  # id → its sector's centroid when last computed
        self.searches = 0

    def __call__(self, ids, psi: np.ndarray, p: np.ndarray) -> np.ndarray:
        ids = tuple(int(i) for i in ids)
        p = np.asarray(p, float).reshape(-1, 2)
        labels = self.world.workload.sector_of(self.world.quad_points, np.asarray(psi, float))
        if ids == self._ids and self._labels is not None and np.array_equal(labels, self._labels):
            return np.array([self._last.get(a, (np.nan, np.nan)) for a in ids], float).reshape(-1, 2)
        out = np.full((len(ids), 2), np.nan)
        for i, a in enumerate(ids):
            member = labels == i
            if not member.any():
                continue
            starts = [s for s in (self._last.get(a), p[i]) if s is not None and np.all(np.isfinite(s))] + [None]
            for start in starts:
                try:
                    out[i] = centroid(self.world.cost, member, start=start)[0]
                    self.searches += 1
                    break
                except ValueError:  # a start outside the table's support, or an empty sector
                    continue
        self._labels, self._ids = labels, ids
        self._last.update({a: out[i] for i, a in enumerate(ids) if np.all(np.isfinite(out[i]))})
        return out
