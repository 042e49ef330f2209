"""What a viewer draws, as plain arrays: the surface S and the ball world Ξ coloured by density
with their rims (once per run), and one round of the swarm in both frames — every live agent as
a point of S = τ⁻¹(p̂) with its sector's Riemannian centroid, the failed ones at their last
position, and the partition bars of Alg. 1 sampled in Ξ and carried to S by τ⁻¹.

Pure: no clock, no files, no viewer. foxglove_log turns a scene into Foxglove messages, replay
into matplotlib artists, so the live view, the recording and the animation show the same thing.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from matplotlib import colormaps

from poricov.agent.partition import PartitionGeometry
from poricov.agent.scenario import Scenario
from poricov.mapper.inverse import InverseMap
from poricov.mapper.reference import ConformalMap

FRAMES = ("S", "Xi")
"""The two frames: the surface S (the mesh's own coordinates, REP-105's map frame) and the ball
world Ξ (the unit disk, z = 0)."""

# Bars are segments and buffer arcs in Ξ but curves on S: resampled this finely in Ξ (about the
# mesh spacing of the mapped 1,850-vertex surface), so τ⁻¹ bends them face by face.
BAR_STEP = 0.01
# Lines are lifted off the triangles they lie on by this fraction of the frame's size (along the
# face normal on S, along z in Ξ), so a viewer's depth test does not hide them in the surface.
LIFT = 0.004
RIM_POINTS = 128  # points per circle of Ξ's rims
FAILED_GREY = (0.55, 0.55, 0.55, 1.0)
DENSITY_COLORMAP = "viridis"


_TAB10 = [tuple(float(c) for c in colormaps["tab10"](k)) for k in range(10)]


def agent_color(agent_id: int) -> tuple[float, float, float, float]:
    """One RGBA colour per 1-based agent id (tab10, as poricov.runtime.sim.figures)."""
    return _TAB10[(int(agent_id) - 1) % 10]


@dataclass(frozen=True)
class Surface:
    """One frame's static part.

    frame     : "S" or "Xi".
    triangles : (m, 3, 3) float, the corners of each face in the frame's coordinates.
    colors    : (m, 4) float RGBA per face: the density (ρ on S, ρ̂ on Ξ).
    rims      : closed (k, 3) polylines: the outer boundary and the holes' rims.
    size      : the frame's extent (bounding-box diagonal), for marker sizes.
    density   : (m,) the density value coloured, per face.
    """

    frame: str
    triangles: np.ndarray
    colors: np.ndarray
    rims: tuple[np.ndarray, ...]
    size: float
    density: np.ndarray


@dataclass(frozen=True)
class Mark:
    """One agent in one frame: its position (3,) and its sector's centroid (3,), None if unknown."""

    agent: int
    position: np.ndarray
    target: np.ndarray | None = None


@dataclass(frozen=True)
class FrameScene:
    """One round in one frame: live agents in ring order, failed agents (grey, last position),
    and the bars as polylines (in Ξ one per bar; on S a bar may come in pieces where τ⁻¹ misses)."""

    frame: str
    agents: tuple[Mark, ...]
    failed: tuple[Mark, ...]
    bars: tuple[np.ndarray, ...]


@dataclass(frozen=True)
class Snapshot:
    """The swarm at the start of round t (t = T: after the last round).

    ids       : live agents' 1-based ids in ring order; psi (N,) ψ^t; p (N, 2) p̂^t in Ξ.
    centroids : (N, 2) Riemannian centroid of each agent's sector, NaN rows unknown; None: none.
    failed    : id → last p̂ (2,) of each agent that is no longer alive.
    """

    round: int
    ids: tuple[int, ...]
    psi: np.ndarray
    p: np.ndarray
    centroids: np.ndarray | None = None
    failed: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass(frozen=True)
class RoundScene:
    round: int
    ids: tuple[int, ...]
    S: FrameScene
    Xi: FrameScene


def resample(poly: np.ndarray, step: float) -> np.ndarray:
    """The (k, d) polyline with every segment split into pieces no longer than step."""
    poly = np.asarray(poly, float)
    seg = np.diff(poly, axis=0)
    k = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / step), 1).astype(np.int64)
    j = np.repeat(np.arange(k.size), k)
    frac = (np.arange(j.size) - (np.cumsum(k) - k)[j] + 1) / k[j]
    return np.vstack([poly[:1], poly[j] + seg[j] * frac[:, None]])


def finite_runs(P: np.ndarray) -> list[np.ndarray]:
    """Split an (n, d) polyline at its NaN rows into pieces of ≥ 2 points."""
    ok = np.all(np.isfinite(P), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    return [P[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= 2]


def _colors(values: np.ndarray) -> np.ndarray:
    lo, hi = np.percentile(values, [1, 99]) if values.size else (0.0, 1.0)
    t = np.clip((values - lo) / (hi - lo), 0.0, 1.0) if hi > lo else np.zeros_like(values)
    return np.asarray(colormaps[DENSITY_COLORMAP](t), float)


class SceneBuilder:
    """Scenes of one run: SceneBuilder(cmap, scenario, rho_hat) once, then surfaces() and
    scene(snapshot) per round.

    rho_hat : ρ̂ on Ξ (World.rho_hat); None: the scenario's density transported by
              poricov.agent.world.xi_density.
    centre  : the virtual centre c of the bars (the World's, (0, 0)).
    """

    def __init__(self, cmap: ConformalMap, scenario: Scenario, rho_hat=None, centre=(0.0, 0.0)):
        self.cmap, self.scenario = cmap, scenario
        self.V, self.F, self.W = cmap.mesh.vertices, cmap.mesh.faces, cmap.W
        self.inverse = InverseMap(cmap.mesh, cmap.W)
        self.centre = np.asarray(centre, float)
        if rho_hat is None:
            from poricov.agent.world import xi_density

            rho_hat = xi_density(scenario, cmap, _per_vertex(scenario, cmap))[0]
        self.rho_hat = rho_hat
        X = self.V[self.F]
        n = np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0])
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.normals = n if n[:, 2].sum() >= 0 else -n  # lift towards the side a viewer sees first
        lo, hi = self.V.min(axis=0), self.V.max(axis=0)
        self.size_s = float(np.linalg.norm(hi - lo))
        self.size_xi = 2.0 * np.sqrt(2.0)
        self._geometry: dict[int, PartitionGeometry] = {}
        self._surfaces: tuple[Surface, Surface] | None = None

    # -- the static part ---------------------------------------------------------------------
    def surfaces(self) -> tuple[Surface, Surface]:
        """(S, Ξ): S coloured by ρ = ρ̂ · area_Ξ / area_S per face (ρ̂ dA_Ξ = ρ dA_S), Ξ by ρ̂ at
        the faces' centroids, as Fig. 1 (poricov.runtime.sim.figures.fig1_density)."""
        if self._surfaces is None:
            V, F, W = self.V, self.F, self.W
            X, Xi = V[F], W[F]
            rho_hat = np.asarray(self.rho_hat(Xi.mean(axis=1)), float)
            area_s = 0.5 * np.linalg.norm(np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]), axis=1)
            e1, e2 = Xi[:, 1] - Xi[:, 0], Xi[:, 2] - Xi[:, 0]
            area_xi = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
            rho = rho_hat * area_xi / area_s
            rims_s = tuple(V[np.append(loop, loop[0])] for loop in self.cmap.mesh.loops)
            a = np.linspace(0.0, 2 * np.pi, RIM_POINTS + 1)
            ring = np.column_stack([np.cos(a), np.sin(a), np.full_like(a, LIFT * self.size_xi)])
            d = self.cmap.domain
            rims_xi = (ring,) + tuple(np.column_stack([c + r * ring[:, :2], ring[:, 2]])
                                      for c, r in zip(d.centers, d.radii))
            flat = np.concatenate([Xi, np.zeros(Xi.shape[:2] + (1,))], axis=2)
            self._surfaces = (Surface("S", X, _colors(rho), rims_s, self.size_s, rho),
                              Surface("Xi", flat, _colors(rho_hat), rims_xi, self.size_xi, rho_hat))
        return self._surfaces

    # -- one round ---------------------------------------------------------------------------
    def geometry(self, n: int) -> PartitionGeometry:
        """Alg. 1's geometry for n bars (the scenario's N, or more once agents joined)."""
        n_bars = max(int(n), self.scenario.agents)
        if n_bars not in self._geometry:
            self._geometry[n_bars] = PartitionGeometry(self.cmap.domain, self.scenario.gains.beta, n_bars, self.centre)
        return self._geometry[n_bars]

    def to_s(self, points: np.ndarray) -> np.ndarray:
        """(q, 3) τ⁻¹ of (q, 2) points of Ξ; NaN rows where τ⁻¹ misses."""
        return self.inverse.to_surface(np.asarray(points, float).reshape(-1, 2))

    def on_s(self, points: np.ndarray, lift: np.ndarray | None = None) -> np.ndarray:
        """(q, 3) τ⁻¹ of (q, 2) points of Ξ (NaN rows where τ⁻¹ misses) in one look-up; the points
        where `lift` (q,) bool is true are lifted off their face along its normal (lines on S)."""
        faces, bary = self.inverse.locate(np.asarray(points, float).reshape(-1, 2))
        out = np.full((faces.shape[0], 3), np.nan)
        ok = faces >= 0
        out[ok] = np.einsum("qk,qkd->qd", bary[ok], self.V[self.F[faces[ok]]])
        if lift is not None:
            up = ok & lift
            out[up] += LIFT * self.size_s * self.normals[faces[up]]
        return out

    def scene(self, snap: Snapshot) -> RoundScene:
        """Both frames of one round (module docstring)."""
        ids = tuple(int(i) for i in snap.ids)
        n = len(ids)
        p = np.asarray(snap.p, float).reshape(-1, 2)
        if n != p.shape[0]:
            raise ValueError(f"a snapshot needs one position per agent: {n} ids, {p.shape[0]} positions.")
        c = np.full((0, 2), np.nan) if snap.centroids is None else np.asarray(snap.centroids, float).reshape(-1, 2)
        fid = sorted(snap.failed)
        fp = np.array([snap.failed[a] for a in fid], float).reshape(-1, 2)
        bars = self.geometry(n).polylines(np.asarray(snap.psi, float).reshape(-1)) if n else []
        gap = np.full((1, 2), np.nan)  # the bars are split again at the gaps
        joined = np.vstack([x for b in bars for x in (resample(b, BAR_STEP), gap)]) if bars else np.zeros((0, 2))
        # one τ⁻¹ look-up for agents, targets, failed agents and bars
        marks_end = n + len(c) + len(fp)
        lift = np.arange(marks_end + len(joined)) >= marks_end
        on_s = self.on_s(np.vstack([p, c, fp, joined]), lift)
        ps, cs, fs = on_s[:n], on_s[n:n + len(c)], on_s[n + len(c):marks_end]
        z = np.zeros((n, 1))
        pxi, cxi = np.hstack([p, z]), (np.hstack([c, z]) if len(c) else None)
        cs = cs if len(c) else None

        def marks(P, C):
            return tuple(Mark(a, P[k], None if C is None or not np.all(np.isfinite(C[k])) else C[k])
                         for k, a in enumerate(ids))

        failed_s = tuple(Mark(a, fs[k]) for k, a in enumerate(fid) if np.all(np.isfinite(fs[k])))
        failed_xi = tuple(Mark(a, np.append(fp[k], 0.0)) for k, a in enumerate(fid))
        lift_xi = LIFT * self.size_xi
        bars_xi = tuple(np.column_stack([b, np.full(len(b), lift_xi)]) for b in bars)
        bars_s = tuple(finite_runs(on_s[marks_end:]))
        return RoundScene(snap.round, ids, FrameScene("S", marks(ps, cs), failed_s, bars_s),
                          FrameScene("Xi", marks(pxi, cxi), failed_xi, bars_xi))


def _per_vertex(scenario: Scenario, cmap: ConformalMap):
    if scenario.density.per_vertex is None:
        return None
    from poricov.runtime.setup.scenario_file import load_per_vertex_density

    return load_per_vertex_density(scenario.density.per_vertex, cmap.mesh.n_vertices)
