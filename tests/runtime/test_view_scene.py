"""The scene of a round (poricov.runtime.view.scene) and its Foxglove messages
(poricov.runtime.view.foxglove_log), on a disk minus round disks mapped by the identity — so τ⁻¹
is known (S = Ξ × {0}) and every position can be checked exactly."""
from __future__ import annotations

import foxglove
import numpy as np
import pytest
from foxglove import Context

from poricov.agent.scenario import default_scenario, scenario_from_dict
from poricov.mapper.circles import CircleDomain
from poricov.mapper.normalize import Normalisation
from poricov.mapper.reference import ConformalMap
from poricov.mapper.surface import mesh_planar_domain
from poricov.mapper.validate import validate_mesh
from poricov.runtime.view.foxglove_log import ViewChannels
from poricov.runtime.view.mcap_read import read_messages
from poricov.runtime.view.scene import SceneBuilder, Snapshot, resample

CENTERS = np.array([[-0.38, 0.28], [0.42, 0.22], [0.02, -0.45]])
RADII = np.array([0.22, 0.16, 0.12])


def _circle(c, r):
    return lambda t: np.column_stack([c[0] + r * np.cos(2 * np.pi * t), c[1] + r * np.sin(2 * np.pi * t)])


@pytest.fixture(scope="module")
def identity():
    """(ConformalMap, Scenario): S is the planar circle domain itself, τ = identity."""
    P, F, _ = mesh_planar_domain(_circle((0.0, 0.0), 1.0), [_circle(c, r) for c, r in zip(CENTERS, RADII)], 700)
    mesh = validate_mesh(np.column_stack([P, np.zeros(len(P))]), F)
    cmap = ConformalMap(mesh, mesh.vertices[:, :2].copy(), CircleDomain(CENTERS, RADII), Normalisation(0j, 0.0), 0.0)
    d = default_scenario().to_dict()
    d.update(agents=4, faults=[])
    return cmap, scenario_from_dict(d)


PSI = np.array([0.3, 1.9, 3.4, 5.0])
P = np.array([[0.6, 0.1], [-0.1, 0.6], [-0.6, -0.3], [0.5, -0.5]])


def test_agents_sit_at_tau_inverse_of_their_positions_in_both_frames(identity):
    cmap, scenario = identity
    b = SceneBuilder(cmap, scenario)
    scene = b.scene(Snapshot(7, (1, 2, 3, 4), PSI, P, centroids=P + 0.01))
    assert scene.round == 7 and scene.ids == (1, 2, 3, 4)
    assert [m.agent for m in scene.S.agents] == [m.agent for m in scene.Xi.agents] == [1, 2, 3, 4]
    for k, (ms, mx) in enumerate(zip(scene.S.agents, scene.Xi.agents)):
        assert np.allclose(ms.position, [P[k, 0], P[k, 1], 0.0], atol=1e-12)  # τ⁻¹ = identity on this mesh
        assert np.array_equal(mx.position, [P[k, 0], P[k, 1], 0.0])
        assert np.allclose(ms.target, [P[k, 0] + 0.01, P[k, 1] + 0.01, 0.0], atol=1e-12)
    assert scene.S.failed == scene.Xi.failed == ()


def test_the_bars_leave_the_centre_reach_the_rim_and_stay_out_of_the_holes(identity):
    cmap, scenario = identity
    b = SceneBuilder(cmap, scenario)
    scene = b.scene(Snapshot(0, (1, 2, 3, 4), PSI, P))
    assert len(scene.Xi.bars) == 4  # one polyline per bar Γ_i in Ξ
    assert len(scene.S.bars) >= 4  # on S a bar may come in pieces where τ⁻¹ misses
    detoured = 0
    for bar, psi in zip(scene.Xi.bars, PSI):
        xy = bar[:, :2]
        assert np.linalg.norm(xy[0]) < 1e-12 and abs(np.linalg.norm(xy[-1]) - 1.0) < 1e-9
        assert abs(np.arctan2(xy[-1, 1], xy[-1, 0]) % (2 * np.pi) - psi) < 1e-9
        dense = resample(xy, 0.002)
        clearance = np.linalg.norm(dense[:, None] - CENTERS[None], axis=2) - RADII[None]
        assert clearance.min() > 0, "a bar enters a hole"
        detoured += len(xy) > 2
    assert detoured >= 1  # ψ = 5.0 points into the hole at (0.02, −0.45): that bar goes around it
    pts = np.vstack(scene.S.bars)
    assert np.all(pts[:, 2] > 0)  # lifted off the sheet towards the viewer


def test_a_failed_agent_turns_grey_at_its_last_position_and_leaves_the_ring(identity):
    cmap, scenario = identity
    b = SceneBuilder(cmap, scenario)
    alive = (1, 2, 4)
    scene = b.scene(Snapshot(40, alive, PSI[[0, 1, 3]], P[[0, 1, 3]], failed={3: P[2]}))
    assert [m.agent for m in scene.S.agents] == [1, 2, 4]
    assert [m.agent for m in scene.S.failed] == [m.agent for m in scene.Xi.failed] == [3]
    assert np.allclose(scene.S.failed[0].position, [*P[2], 0.0], atol=1e-12)
    assert len(scene.Xi.bars) == 3  # its bar disappeared: the predecessor's sector extends


def test_a_snapshot_needs_one_position_per_agent(identity):
    cmap, scenario = identity
    with pytest.raises(ValueError, match="one position per agent"):
        SceneBuilder(cmap, scenario).scene(Snapshot(0, (1, 2, 3), PSI[:3], P))


def test_the_surfaces_are_coloured_by_the_density(identity):
    cmap, scenario = identity
    s, xi = SceneBuilder(cmap, scenario).surfaces()
    m = cmap.mesh.n_faces
    assert s.triangles.shape == xi.triangles.shape == (m, 3, 3) and s.colors.shape == xi.colors.shape == (m, 4)
    assert len(s.rims) == 1 + len(RADII) and len(xi.rims) == 1 + len(RADII)
    # identity map: ρ on S = ρ̂ (area ratio 1), the paper's ρ̂ = exp(sin²θ + cos θ) + 0.01 r
    c = xi.triangles[:, :, :2].mean(axis=1)
    th, r = np.arctan2(c[:, 1], c[:, 0]), np.linalg.norm(c, axis=1)
    assert np.allclose(xi.density, np.exp(np.sin(th) ** 2 + np.cos(th)) + 0.01 * r)
    assert np.allclose(s.density, xi.density)
    hi, lo = np.argmax(xi.density), np.argmin(xi.density)
    assert not np.allclose(xi.colors[hi], xi.colors[lo])


def test_the_foxglove_messages_carry_the_scene(tmp_path, identity):
    cmap, scenario = identity
    b = SceneBuilder(cmap, scenario)
    ctx = Context()
    with foxglove.open_mcap(tmp_path / "t.mcap", context=ctx):
        ch = ViewChannels(ctx)
        ch.log_static(b.surfaces(), 1_000)
        ch.log_scene(b.scene(Snapshot(0, (1, 2, 3, 4), PSI, P, centroids=P * 0.9)), 2_000)
        ch.log_scene(b.scene(Snapshot(1, (1, 2, 4), PSI[[0, 1, 3]], P[[0, 1, 3]], failed={3: P[2]})), 3_000)
    msgs = list(read_messages(tmp_path / "t.mcap"))
    topics = [m[0] for m in msgs]
    assert topics.count("/S/swarm") == topics.count("/Xi/swarm") == 2
    surface = next(m for t, _, m in msgs if t == "/S/surface")["entities"][0]
    assert len(surface["triangles"][0]["points"]) == 3 * cmap.mesh.n_faces
    xi = [m for t, _, m in msgs if t == "/Xi/swarm"]
    ids0 = [e["id"] for e in xi[0]["entities"]]
    assert ids0 == ["agent-1", "agent-2", "agent-3", "agent-4", "bars"]
    assert xi[0]["deletions"][0]["type"] == 1  # all of the last round's entities go first
    for e, p in zip(xi[0]["entities"][:4], P):
        pos = e["spheres"][0]["pose"]["position"]
        assert (pos["x"], pos["y"]) == (p[0], p[1])
        assert len(e["cubes"]) == 1  # the target centroid
    assert len(xi[0]["entities"][-1]["lines"]) == 4
    ids1 = [e["id"] for e in xi[1]["entities"]]
    assert ids1 == ["agent-1", "agent-2", "agent-4", "failed-3", "bars"]
    grey = xi[1]["entities"][3]["spheres"][0]["color"]
    assert grey["r"] == grey["g"] == grey["b"]
