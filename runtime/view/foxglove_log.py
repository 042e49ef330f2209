"""The Foxglove side of a view: the channels of one foxglove.Context and how a scene
(poricov.runtime.view.scene) and a round's numbers become their messages. The same log calls
feed a live WebSocket server (poricov.runtime.view.live) and an MCAP file
(poricov.runtime.view.recording); Foxglove and Lichtblick open both.

Topics (docs/viewing.md):
  /tf            foxglove.FrameTransforms: world → S (identity), world → Xi (Ξ beside S)
  /S/surface     foxglove.SceneUpdate: S coloured by ρ, its rims (once; again for a new viewer)
  /Xi/surface    the same in Ξ, coloured by ρ̂, the unit circle and the holes' circles
  /S/swarm       foxglove.SceneUpdate per round: entity agent-<id> per live agent (sphere at
                 τ⁻¹(p̂), its target centroid as a cube and a line to it, its id), failed-<id>
                 (grey, last position), bars (one line strip per piece of each bar Γ_i)
  /Xi/swarm      the same in Ξ (one line strip per bar)
  /swarm         JSON per round: round, alive ids, agents, J, imbalance, max_u, m_bar
  /agent/<id>    JSON per round: round, alive, workload m_i, u = |u_i|, J = Ĵ_i, psi, x, y
  /log           foxglove.Log: failures and joins as they happen
"""
from __future__ import annotations

import numpy as np
from foxglove import Channel, Context
from foxglove.channels import FrameTransformsChannel, LogChannel, SceneUpdateChannel
from foxglove.messages import (Color, CubePrimitive, FrameTransform, FrameTransforms, KeyValuePair, LinePrimitive,
                               LinePrimitiveLineType, Log, LogLevel, Point3, Pose, Quaternion, SceneEntity,
                               SceneEntityDeletion, SceneEntityDeletionType, SceneUpdate, SpherePrimitive,
                               TextPrimitive, Timestamp, TriangleListPrimitive, Vector3)

from poricov.runtime.view.scene import FAILED_GREY, FRAMES, FrameScene, RoundScene, Surface, agent_color

WORLD_FRAME = "world"
AGENT_SIZE = 0.035  # sphere diameter, fraction of the frame's size
TARGET_SIZE = 0.45  # target cube edge, fraction of the sphere's diameter
LINE_PX = 2.0  # bars and rims, screen pixels (scale invariant)
XI_GAP = 0.15  # gap between S and Ξ in the world frame, fraction of S's size
BLACK = Color(r=0.05, g=0.05, b=0.05, a=1.0)
UPRIGHT = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

SWARM_SCHEMA = {"type": "object", "properties": {
    "round": {"type": "integer"}, "alive": {"type": "array", "items": {"type": "integer"}},
    "agents": {"type": "integer"}, "J": {"type": "number"}, "imbalance": {"type": "number"},
    "max_u": {"type": "number"}, "m_bar": {"type": "number"}}}
AGENT_SCHEMA = {"type": "object", "properties": {
    "round": {"type": "integer"}, "alive": {"type": "boolean"}, "workload": {"type": "number"},
    "u": {"type": "number"}, "J": {"type": ["number", "null"]}, "psi": {"type": "number"},
    "x": {"type": "number"}, "y": {"type": "number"}}}


def stamp(log_time_ns: int) -> Timestamp:
    return Timestamp(sec=int(log_time_ns // 1_000_000_000), nsec=int(log_time_ns % 1_000_000_000))


def _color(rgba) -> Color:
    r, g, b, a = (float(x) for x in rgba)
    return Color(r=r, g=g, b=b, a=a)


def _points(P: np.ndarray) -> list[Point3]:
    return [Point3(x=x, y=y, z=z) for x, y, z in np.asarray(P, float).tolist()]


def _pose(p) -> Pose:
    x, y, z = (float(v) for v in p)
    return Pose(position=Vector3(x=x, y=y, z=z), orientation=UPRIGHT)


def _line(P: np.ndarray, color: Color = BLACK, thickness: float = LINE_PX) -> LinePrimitive:
    return LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_pose((0, 0, 0)), thickness=thickness,
                         scale_invariant=True, points=_points(P), color=color)


def xi_offset(surface_s: Surface) -> tuple[float, float, float]:
    """Where Ξ's origin sits in the world frame: right of S, level with its lowest point."""
    P = surface_s.triangles.reshape(-1, 3)
    lo, hi = P.min(axis=0), P.max(axis=0)
    return float(hi[0] + XI_GAP * surface_s.size + 1.0), float(0.5 * (lo[1] + hi[1])), float(lo[2])


class ViewChannels:
    """Every channel of a view in `context` (module docstring); log_* write one message each."""

    def __init__(self, context: Context):
        self.context = context
        self.tf = FrameTransformsChannel("/tf", context=context)
        self.surface = {f: SceneUpdateChannel(f"/{f}/surface", context=context) for f in FRAMES}
        self.swarm = {f: SceneUpdateChannel(f"/{f}/swarm", context=context) for f in FRAMES}
        self.series = Channel("/swarm", schema=SWARM_SCHEMA, context=context)
        self.agents: dict[int, Channel] = {}
        self.log = LogChannel("/log", context=context)
        self.sizes: dict[str, float] = {}

    def agent_channel(self, agent: int) -> Channel:
        if agent not in self.agents:
            self.agents[agent] = Channel(f"/agent/{int(agent)}", schema=AGENT_SCHEMA, context=self.context)
        return self.agents[agent]

    # -- static ------------------------------------------------------------------------------
    def log_static(self, surfaces: tuple[Surface, Surface], log_time_ns: int) -> None:
        """The frame transforms and both surfaces (entities without a lifetime: they stay)."""
        s, xi = surfaces
        ts = stamp(log_time_ns)
        ox, oy, oz = xi_offset(s)
        self.tf.log(FrameTransforms(transforms=[
            FrameTransform(timestamp=ts, parent_frame_id=WORLD_FRAME, child_frame_id="S",
                           translation=Vector3(x=0.0, y=0.0, z=0.0), rotation=UPRIGHT),
            FrameTransform(timestamp=ts, parent_frame_id=WORLD_FRAME, child_frame_id="Xi",
                           translation=Vector3(x=ox, y=oy, z=oz), rotation=UPRIGHT)]), log_time=log_time_ns)
        for surf in surfaces:
            self.sizes[surf.frame] = surf.size
            colors = [_color(c) for c in np.repeat(surf.colors, 3, axis=0).tolist()]
            tri = TriangleListPrimitive(pose=_pose((0, 0, 0)), points=_points(surf.triangles.reshape(-1, 3)),
                                        colors=colors)
            entity = SceneEntity(timestamp=ts, frame_id=surf.frame, id="surface", triangles=[tri],
                                 lines=[_line(r) for r in surf.rims],
                                 metadata=[KeyValuePair(key="coloured by", value="rho" if surf.frame == "S" else "rho_hat")])
            self.surface[surf.frame].log(SceneUpdate(entities=[entity]), log_time=log_time_ns)

    # -- per round ---------------------------------------------------------------------------
    def _frame_entities(self, fs: FrameScene, ts: Timestamp) -> list[SceneEntity]:
        d = AGENT_SIZE * self.sizes.get(fs.frame, 1.0)
        ball, cube = Vector3(x=d, y=d, z=d), Vector3(x=TARGET_SIZE * d, y=TARGET_SIZE * d, z=TARGET_SIZE * d)
        out = []
        for m in fs.agents:
            col = _color(agent_color(m.agent))
            cubes, lines = [], []
            if m.target is not None:
                cubes = [CubePrimitive(pose=_pose(m.target), size=cube, color=col)]
                lines = [_line(np.vstack([m.position, m.target]), col, 1.0)]
            text = TextPrimitive(pose=_pose(np.asarray(m.position) + (0.0, 0.0, 0.8 * d)), billboard=True,
                                 font_size=14.0, scale_invariant=True, color=BLACK, text=str(m.agent))
            out.append(SceneEntity(timestamp=ts, frame_id=fs.frame, id=f"agent-{m.agent}",
                                   spheres=[SpherePrimitive(pose=_pose(m.position), size=ball, color=col)],
                                   cubes=cubes, lines=lines, texts=[text],
                                   metadata=[KeyValuePair(key="agent", value=str(m.agent))]))
        grey = _color(FAILED_GREY)
        for m in fs.failed:
            out.append(SceneEntity(timestamp=ts, frame_id=fs.frame, id=f"failed-{m.agent}",
                                   spheres=[SpherePrimitive(pose=_pose(m.position), size=ball, color=grey)],
                                   metadata=[KeyValuePair(key="agent", value=str(m.agent)),
                                             KeyValuePair(key="state", value="failed")]))
        out.append(SceneEntity(timestamp=ts, frame_id=fs.frame, id="bars", lines=[_line(b) for b in fs.bars]))
        return out

    def log_scene(self, scene: RoundScene, log_time_ns: int) -> None:
        """One SceneUpdate per frame: everything of the last round deleted, this round's entities."""
        ts = stamp(log_time_ns)
        for fs in (scene.S, scene.Xi):
            update = SceneUpdate(deletions=[SceneEntityDeletion(timestamp=ts, type=SceneEntityDeletionType.All)],
                                 entities=self._frame_entities(fs, ts))
            self.swarm[fs.frame].log(update, log_time=log_time_ns)

    def log_numbers(self, t: int, ids, m, u, psi, p, J: float, agent_cost, m_bar: float, log_time_ns: int,
                    gone=()) -> None:
        """Round t's time series: /swarm and /agent/<id> of every live agent (agent_cost(id) → Ĵ_i
        or None); the agents in `gone` get one last message with alive false."""
        m, u = np.asarray(m, float), np.asarray(u, float)
        self.series.log(dict(round=int(t), alive=[int(a) for a in ids], agents=len(ids), J=float(J),
                             imbalance=float(m.max() / m.min()) if len(m) else None,
                             max_u=float(u.max()) if len(u) else None, m_bar=float(m_bar)), log_time=log_time_ns)
        for k, a in enumerate(ids):
            self.agent_channel(a).log(dict(round=int(t), alive=True, workload=float(m[k]), u=float(u[k]),
                                           J=agent_cost(a), psi=float(psi[k]), x=float(p[k][0]), y=float(p[k][1])),
                                      log_time=log_time_ns)
        for a in gone:
            self.agent_channel(a).log(dict(round=int(t), alive=False), log_time=log_time_ns)

    def log_text(self, text: str, log_time_ns: int, level: LogLevel = LogLevel.Info) -> None:
        self.log.log(Log(timestamp=stamp(log_time_ns), level=level, message=text, name="poricov"), log_time=log_time_ns)
