"""The world every agent shares once τ is known: Ξ, the workload field, the cost model and the
length metric, built once per map (DESIGN.md §2: the static d_l is computed once and reused).

Pure: built from a ConformalMap and the scenario's numbers; no clock, no files.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from poricov.agent.cost import CostModel
from poricov.agent.density import density_on_surface, density_on_xi, face_masses_from_surface, xi_density_from_surface
from poricov.agent.geodesic import GRID_STEP_DEFAULT, LATTICE_STEP_DEFAULT, DistanceTable
from poricov.agent.length_metric import LengthMetric
from poricov.agent.scenario import Scenario
from poricov.agent.segments import Runner
from poricov.agent.workload import WorkloadField
from poricov.mapper.circles import CircleDomain
from poricov.mapper.reference import ConformalMap

Progress = Callable[[str, float], None]

# Spacing in Ξ of the cost quadrature (a square lattice clipped to Ξ): ~ π / 0.02² ≈ 7,800 points.
COST_QUADRATURE_STEP = 0.02


@dataclass(frozen=True)
class Resolution:
    """Resolution of the cost model: quadrature spacing, geodesic grid step, agent-lattice step
    (poricov.agent.geodesic). The default is the accurate one (≤ 1 % distance error); COARSE builds ~10×
    faster for tests and quick looks."""

    quad_step: float = COST_QUADRATURE_STEP
    grid_step: float = GRID_STEP_DEFAULT
    lattice_step: float = LATTICE_STEP_DEFAULT


COARSE = Resolution(quad_step=0.04, grid_step=0.04, lattice_step=0.08)


@dataclass(frozen=True)
class World:
    """What the swarm knows of its workspace.

    domain      : Ξ (hole centres and radii).
    workload    : m_i of the sectors as smooth functions of the phases (Alg. 1, eq. mi).
    metric      : the length metric σ_0 / σ_ij (eq. dl).
    cost        : Ĵ_i(p) and ∇Ĵ_i(p) on the static d_l (eq. cost, f(x) = x²).
    quad_points : (Q, 2) cost quadrature points; quad sector labels come from workload.sector_of.
    rho_hat     : ρ̂ on Ξ (mass density w.r.t. dA_Ξ), zero in holes.
    """

    domain: CircleDomain
    workload: WorkloadField
    metric: LengthMetric
    cost: CostModel
    quad_points: np.ndarray
    rho_hat: Callable[[np.ndarray], np.ndarray]

    @property
    def total_mass(self) -> float:
        return float(self.workload.total_mass)


def xi_density(scenario: Scenario, cmap: ConformalMap, per_vertex: np.ndarray | None = None):
    """ρ̂ on Ξ for the scenario's density, transported exactly when it is given on S."""
    d = scenario.density
    if d.on == "xi":
        return density_on_xi(d.expr, cmap.domain), None
    V, F = cmap.mesh.vertices, cmap.mesh.faces
    rho = per_vertex if d.per_vertex is not None else density_on_surface(d.expr)
    if d.per_vertex is not None and per_vertex is None:
        raise ValueError("density.per_vertex is set: pass the loaded per-vertex values (poricov.runtime.setup.scenario_file).")
    return xi_density_from_surface(V, F, cmap.W, rho), face_masses_from_surface(V, F, rho)


def cost_quadrature(domain: CircleDomain, rho_hat, step: float = COST_QUADRATURE_STEP) -> tuple[np.ndarray, np.ndarray]:
    """(points (Q,2), weights (Q,)) = lattice cell centres inside Ξ, weight ρ̂ · step².

    The points are ordered by angle about the origin: a sector (nearly a wedge about the
    virtual centre) is then a few runs of consecutive columns of the distance table, whose
    per-round gathers read memory in order."""
    g = np.arange(-1 + step / 2, 1, step)
    X, Y = np.meshgrid(g, g, indexing="ij")
    P = np.column_stack([X.ravel(), Y.ravel()])
    # keep points with a little clearance so every cost sample lies in the grid's interior
    P = P[domain.contains(P) & (np.linalg.norm(P, axis=1) < 1 - step / 4)]
    if domain.n_holes:
        P = P[domain.hole_clearance(P) > step / 4]
    P = P[np.argsort(np.arctan2(P[:, 1], P[:, 0]), kind="stable")]
    return P, rho_hat(P) * step * step


def world_parts(scenario: Scenario, cmap: ConformalMap, per_vertex: np.ndarray | None = None,
                check: Callable[[CircleDomain, WorkloadField, Callable], None] | None = None,
                resolution: Resolution = Resolution(), workload_state: dict | None = None,
                runner: Runner | None = None):
    """Everything of the World but the distance table: (domain, workload, metric, quad points,
    quad weights, ρ̂). check(domain, workload, rho_hat) runs before the metric and quadrature, so
    a scenario that must be refused (e.g. N above N_max) fails fast. workload_state: a saved
    WorkloadField.state() restored instead of integrating ρ̂ again (the costly part). runner:
    where the workload's ray chunks are integrated (the same field whatever runs them)."""
    domain = cmap.domain
    rho_hat, face_mass = xi_density(scenario, cmap, per_vertex)
    n, beta = scenario.agents, scenario.gains.beta
    if workload_state is not None:
        workload = WorkloadField.from_state(domain, n, beta, workload_state)
    elif face_mass is None:
        # The field integrates along exact ray chords outside the holes, where the masked ρ̂
        # equals the bare expression: skip the mask (a point-in-hole test per sample).
        workload = WorkloadField(domain, density_on_xi(scenario.density.expr), n, beta, runner=runner)
    else:
        centroids = cmap.W[cmap.mesh.faces].mean(axis=1)
        workload = WorkloadField.from_weighted_points(domain, centroids, face_mass, rho_hat, n, beta, runner=runner)
    if check is not None:
        check(domain, workload, rho_hat)
    metric = LengthMetric(domain, mu=scenario.metric.mu, outer_term=scenario.metric.outer_term)
    quad, weights = cost_quadrature(domain, rho_hat, resolution.quad_step)
    return domain, workload, metric, quad, weights, rho_hat


def build_world(scenario: Scenario, cmap: ConformalMap, per_vertex: np.ndarray | None = None,
                progress: Progress | None = None,
                check: Callable[[CircleDomain, WorkloadField, Callable], None] | None = None,
                resolution: Resolution = Resolution(),
                grid_factory: Callable[[LengthMetric], object] | None = None,
                runner: Runner | None = None, lazy: bool = False) -> World:
    """The World of a scenario on a map (the expensive part is the distance table).

    check        : see world_parts.
    grid_factory : grid_factory(metric) → the geodesic grid the table's Dijkstras run on
                   (default poricov.agent.geodesic's own); poricov.runtime.setup.prepare passes one
                   whose rows the agents of a swarm share.
    runner       : where the default grid's edges and the table's rows are computed
                   (poricov.agent.segments.Runner; poricov.runtime.setup.parallel forks workers);
                   the World is the same bit for bit whatever runs it.
    lazy         : the distance table computes a row the first time a read needs it
                   (DistanceTable.build), the full table's bits; for one process, e.g. simulate.
    """
    domain, workload, metric, quad, weights, rho_hat = world_parts(scenario, cmap, per_vertex, check, resolution,
                                                                   runner=runner)
    if progress:
        progress("workload field", 1.0)
    grid = grid_factory(metric) if grid_factory is not None else None
    table = DistanceTable.build(metric, quad, grid_step=resolution.grid_step, lattice_step=resolution.lattice_step,
                                grid=grid, runner=runner, lazy=lazy)
    if progress:
        progress("distance table", 1.0)
    return World(domain, workload, metric, CostModel(table, weights), quad, rho_hat)
