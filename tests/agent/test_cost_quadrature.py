"""The cost quadrature of the World (agent/world.py cost_quadrature): the lattice cell centres of
Ξ with a quarter step of clearance, each once, weight ρ̂ · step², ordered by angle about the
origin (so that a sector is a few runs of consecutive table columns)."""
from __future__ import annotations

import numpy as np

from poricov.agent.world import cost_quadrature
from poricov.mapper.circles import CircleDomain

DOMAIN = CircleDomain(np.array([[0.45, 0.1], [-0.35, 0.4], [-0.3, -0.45]]), np.array([0.15, 0.12, 0.14]))


def test_quadrature_is_the_clear_cell_centres_ordered_by_angle():
    step = 0.05
    rho = lambda p: 1.0 + p[:, 0] ** 2  # noqa: E731
    pts, w = cost_quadrature(DOMAIN, rho, step)
    g = np.arange(-1 + step / 2, 1, step)
    cells = np.array([(x, y) for x in g for y in g])
    clear = (np.linalg.norm(cells, axis=1) < 1 - step / 4) & (DOMAIN.hole_clearance(cells) > step / 4)
    expect = cells[clear]
    assert pts.shape == expect.shape
    np.testing.assert_array_equal(np.unique(pts, axis=0), np.unique(expect, axis=0))
    assert np.all(np.diff(np.arctan2(pts[:, 1], pts[:, 0])) >= 0)
    np.testing.assert_allclose(w, rho(pts) * step * step, rtol=1e-15)
