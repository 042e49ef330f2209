"""The paper's Fig. 9 comparison, side by side with the main run: Lloyd coverage with Euclidean
Voronoi cells on S (poricov.agent.baseline_voronoi), same surface, density and initial positions.

Both configurations are also scored with the main method's cost J (eq. cost, on d_l in Ξ), so the
costs compare like for like; the baseline's own Euclidean cost is reported too.
"""
from __future__ import annotations

import numpy as np

from poricov.agent.baseline_voronoi import EuclideanVoronoiBaseline, closest_points_on_mesh
from poricov.agent.density import density_on_surface
from poricov.agent.scenario import Scenario
from poricov.agent.world import World
from poricov.mapper.inverse import InverseMap
from poricov.mapper.laplacian import face_areas
from poricov.mapper.reference import ConformalMap


def surface_density_per_vertex(scenario: Scenario, cmap: ConformalMap, world: World) -> np.ndarray | object:
    """ρ on S: the scenario's own when given on S, else ρ̂ pulled back (ρ = ρ̂ · area_Ξ/area_S per vertex)."""
    V, F, W = cmap.mesh.vertices, cmap.mesh.faces, cmap.W
    if scenario.density.on == "s" and scenario.density.expr is not None:
        return density_on_surface(scenario.density.expr)
    a_xi, a_s = np.zeros(len(V)), np.zeros(len(V))
    np.add.at(a_xi, F.ravel(), np.repeat(face_areas(W, F), 3))
    np.add.at(a_s, F.ravel(), np.repeat(face_areas(V, F), 3))
    return world.rho_hat(W) * a_xi / a_s


def to_xi(cmap: ConformalMap, points_s: np.ndarray) -> np.ndarray:
    """τ of points on (or near) S: closest point's barycentric coordinates in its face, applied to W."""
    V, F, W = cmap.mesh.vertices, cmap.mesh.faces, cmap.W
    closest, _, face = closest_points_on_mesh(V, F, points_s)
    a, b, c = V[F[face, 0]], V[F[face, 1]], V[F[face, 2]]
    T = np.stack([b - a, c - a], axis=2)  # (q, 3, 2)
    uv = np.linalg.lstsq(T, (closest - a)[..., None], rcond=None)[0][..., 0] if len(face) == 1 else np.stack(
        [np.linalg.lstsq(T[i], closest[i] - a[i], rcond=None)[0] for i in range(len(face))]
    )
    bary = np.column_stack([1 - uv.sum(axis=1), uv])
    return _into_xi(cmap, np.einsum("qk,qkd->qd", bary, W[F[face]]))


def _into_xi(cmap: ConformalMap, xi: np.ndarray, margin: float = 1e-4) -> np.ndarray:
    """Points of the mapped mesh can sit between a boundary chord and its circle (just inside a
    hole of Ξ, or outside the unit circle); move those radially onto the circle plus a margin."""
    out = xi.copy()
    for c, r in zip(cmap.domain.centers, cmap.domain.radii):
        d = out - c
        n = np.linalg.norm(d, axis=1)
        inside = n < r + margin
        out[inside] = c + d[inside] / np.maximum(n[inside, None], 1e-300) * (r + margin)
    n = np.linalg.norm(out, axis=1)
    far = n > 1 - margin
    out[far] *= ((1 - margin) / n[far])[:, None]
    return out


def voronoi_report(scenario: Scenario, cmap: ConformalMap, world: World, trace) -> dict:
    V, F = cmap.mesh.vertices, cmap.mesh.faces
    inv = InverseMap(cmap.mesh, cmap.W)
    quad_face, _ = inv.locate(world.quad_points)
    start = inv.to_surface(trace.positions[0])

    def main_cost(labels: np.ndarray, generators: np.ndarray) -> float:
        q_labels = np.where(quad_face >= 0, labels[np.maximum(quad_face, 0)], -1)
        return world.cost.total_cost(to_xi(cmap, generators), q_labels)

    base = EuclideanVoronoiBaseline(V, F, cmap.mesh.holes, surface_density_per_vertex(scenario, cmap, world))
    res = base.run(start, max_iter=200, main_cost=main_cost)
    m = base.cell_masses(res.labels, len(start))
    m_bar = float(m.sum() / len(m))
    return dict(
        name="voronoi",
        agents=len(start),
        m_bar=m_bar,
        imbalance=float(m.max() / m.min()) if m.min() > 0 else None,
        rmse=float(np.sqrt(np.mean((m - m_bar) ** 2))),
        iterations=res.iterations,
        converged=res.converged,
        cost_euclidean=res.cost,
        cost_main_metric=res.main_cost,
        disconnected_cells=len(res.disconnected_cells),
        cells_with_hole=len(res.cells_with_hole),
        centroids_in_hole=len(res.centroids_in_hole),
        centroids_off_surface=len(res.centroids_off_surface),
        problem_cells=dict(
            disconnected=list(res.disconnected_cells), with_hole=list(res.cells_with_hole),
            centroid_in_hole=list(res.centroids_in_hole), centroid_off_surface=list(res.centroids_off_surface),
        ),
        labels=res.labels.tolist(),
        generators=res.generators.tolist(),
        centroids=res.centroids.tolist(),
    )
