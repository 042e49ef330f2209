"""From a scenario to what the swarm needs: the surface mesh, τ, and the World (agent.world).

Shared by `poricov simulate` and `poricov run` so both start from identical inputs.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from agent.iss import NMaxExceededError, iss_numbers
from agent.scenario import Scenario
from agent.world import Resolution, World, build_world
from mapper.mesh import SurfaceMesh
from mapper.reference import ConformalMap, reference_map
from mapper.surface import generate_surface
from mapper.validate import load_mesh, validate_mesh
from runtime.scenario_file import load_per_vertex_density


def scenario_mesh(scenario: Scenario) -> SurfaceMesh:
    s = scenario.surface
    if s.mesh is not None:
        return load_mesh(s.mesh, outer_loop=s.outer_loop)
    g = s.generator
    V, F = generate_surface(holes=g.holes, vertices=g.vertices, seed=g.seed)
    return validate_mesh(V, F)


def prepare(scenario: Scenario, progress=None, resolution: Resolution = Resolution()) -> tuple[ConformalMap, World]:
    """Map the scenario's surface, check N_max (eq. Nlimit), build the World."""
    mesh = scenario_mesh(scenario)
    cmap = reference_map(mesh, progress=progress)
    per_vertex = None
    if scenario.density.per_vertex is not None:
        per_vertex = load_per_vertex_density(scenario.density.per_vertex, mesh.n_vertices)
    world = build_world(scenario, cmap, per_vertex, progress=progress,
                        check=lambda domain, workload, rho_hat: check_n_max_bound(scenario, domain, workload, rho_hat),
                        resolution=resolution)
    return cmap, world


def check_n_max_bound(scenario: Scenario, domain, workload, rho_hat):
    """Refuse a scenario whose N breaks the geometric term of eq. Nlimit (buffer rings overlap).

    The ISS term is reported, not enforced: as the paper states it, it bounds a disturbance rate
    by a mass (units off by a time) and refuses every N on ordinary surfaces (agent/iss.py).
    """
    eps_max = (scenario.convergence.imbalance - 1) * workload.total_mass / scenario.agents
    rho_inf = float(np.max(rho_hat(np.column_stack([np.linspace(-1, 1, 201)[:, None].repeat(201, 1).ravel(),
                                                    np.linspace(-1, 1, 201)[None, :].repeat(201, 0).ravel()]))))
    nums = iss_numbers(
        domain, n_agents=scenario.agents, beta=scenario.gains.beta, k_psi=scenario.gains.k_psi,
        omega_min=workload.omega_min, rho_inf=max(rho_inf, 1e-12), eps_max=eps_max,
    )
    if scenario.agents > nums.n_max_geometric:
        raise NMaxExceededError(
            f"N = {scenario.agents} agents exceeds N_max = {nums.n_max_geometric:.4g} (eq. Nlimit, geometric term "
            f"0.5·d̂_min/(r̂_max β) = 0.5·{nums.d_min:.4g}/({nums.r_max:.4g}·{scenario.gains.beta:g})): the buffer rings "
            f"r̂_k(1 + Nβ) would overlap each other or the outer circle. Use at most {int(nums.n_max_geometric)} agents "
            f"or a smaller gains.beta (β ≤ {0.5 * nums.d_min / (nums.r_max * scenario.agents):.4g} admits {scenario.agents}).",
            n_agents=scenario.agents, n_max=nums.n_max_geometric, binding="geometric",
        )
    return nums
