"""The animation of a run: S (3-D) and Ξ side by side, one frame per cover round and one of the
end — agents, their trails and target centroids, the bars, failed agents in grey — over a strip
of every agent's workload with the current round marked. GIF (Pillow) or MP4 (ffmpeg, when it is
installed); or one frame as a PNG (the README's picture).

Fast by construction: the surfaces, rims and workload curves are drawn once; each frame restores
that background and draws only what moves (matplotlib's blitting on the Agg canvas), the S
panel's moving parts projected to pixels with the 3-D axes' own projection.
"""
from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure
from matplotlib.transforms import IdentityTransform
from mpl_toolkits.mplot3d import proj3d
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection
from PIL import Image, ImageDraw, ImageFont

from poricov.runtime.view.centroids import CentroidTracker
from poricov.runtime.view.history import RunHistory
from poricov.runtime.view.scene import FAILED_GREY, RoundScene, SceneBuilder, agent_color

FIGSIZE = (12.0, 6.8)  # inches at DPI: 1200 × 680 pixels
DPI = 100
FPS = 20
VIEW_3D = dict(elev=48.0, azim=-62.0)  # as poricov.runtime.sim.figures: the sheet seen from above
ZOOM_3D = 1.3
SHADE_FLOOR = 0.65
TRAIL = 60  # rounds of trail behind each agent
NOTICE_FRAMES = 40  # a failure or join stays written this many frames
HOLE_FILL = (0.82, 0.82, 0.82, 1.0)


def ffmpeg() -> str | None:
    return shutil.which("ffmpeg")


def _shade(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m,) brightness per face from a light over the viewer's shoulder (the relief of S)."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.array([-0.45, -0.35, 0.82])
    return SHADE_FLOOR + (1.0 - SHADE_FLOOR) * np.abs(n @ (light / np.linalg.norm(light)))


class Animation:
    """The frames of one run. Animation(history) builds the figure and its background;
    frame(t) → (H, W, 3) uint8 of round t (t = rounds: the end)."""

    def __init__(self, history: RunHistory, targets: bool = True):
        self.h = h = history
        self.builder = SceneBuilder(h.cmap, h.scenario, rho_hat=None if h.world is None else h.world.rho_hat)
        self.tracker = CentroidTracker(h.world) if targets and h.world is not None else None
        self.ids = h.all_ids()
        self.T = h.rounds
        col = {a: k for k, a in enumerate(self.ids)}
        self.traj = np.full((self.T + 1, len(self.ids), 2), np.nan)
        self.m = np.full((self.T, len(self.ids)), np.nan)
        for t in range(self.T + 1):
            ids, _, p = h.state(t)
            self.traj[t, [col[a] for a in ids]] = p
            if t < self.T:
                self.m[t, [col[a] for a in ids]] = h.trace.records[t].m
        self.traj_s = self.builder.to_s(self.traj.reshape(-1, 2)).reshape(self.T + 1, len(self.ids), 3)
        self.col = col
        self.notices = {}
        for t, kind, who in h.changes():
            self.notices[t] = f"agent{'s' if len(who) > 1 else ''} {', '.join(map(str, who))} {kind}"
        self._build_figure()

    # -- the background ----------------------------------------------------------------------
    def _build_figure(self) -> None:
        b = self.builder
        s, xi = b.surfaces()
        self.fig = fig = Figure(figsize=FIGSIZE, dpi=DPI, facecolor="white")
        self.canvas = FigureCanvasAgg(fig)
        ax_s = self.ax_s = fig.add_axes((0.0, 0.24, 0.54, 0.64), projection="3d")
        ax_s.computed_zorder = False
        col = np.array(s.colors, float)
        col[:, :3] *= _shade(b.V, b.F)[:, None]
        ax_s.add_collection3d(Poly3DCollection(s.triangles, facecolors=col, edgecolors="none", linewidths=0,
                                               antialiased=False))
        ax_s.add_collection3d(Line3DCollection(list(s.rims), colors="k", linewidths=0.9))
        lo, hi = b.V.min(axis=0), b.V.max(axis=0)
        span = np.maximum(hi - lo, 1e-3 * float((hi - lo).max()))
        mid = 0.5 * (lo + hi)
        ax_s.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
        ax_s.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
        ax_s.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
        ax_s.set_box_aspect(span, zoom=ZOOM_3D)
        ax_s.view_init(**VIEW_3D)
        ax_s.set_axis_off()
        ax_s.set_title("surface S (coloured by ρ)", fontsize=10)

        ax_x = self.ax_x = fig.add_axes((0.56, 0.26, 0.40, 0.60))
        ax_x.add_collection(PolyCollection(xi.triangles[:, :, :2], facecolors=xi.colors, edgecolors="none",
                                           antialiased=False))
        for r in xi.rims[1:]:
            ax_x.fill(r[:, 0], r[:, 1], color=HOLE_FILL, zorder=2)
        ax_x.add_collection(LineCollection([r[:, :2] for r in xi.rims], colors="k", linewidths=0.9, zorder=3))
        ax_x.set_xlim(-1.05, 1.05)
        ax_x.set_ylim(-1.05, 1.05)
        ax_x.set_aspect("equal")
        ax_x.set_axis_off()
        ax_x.set_title("ball world Ξ = τ(S) (coloured by ρ̂)", fontsize=10)

        ax_m = self.ax_m = fig.add_axes((0.06, 0.07, 0.90, 0.15))
        rounds = np.arange(self.T)
        for k, a in enumerate(self.ids):
            ax_m.plot(rounds, self.m[:, k], color=agent_color(a), lw=1.2)
        ax_m.set_xlim(0, max(self.T, 1))
        ax_m.set_ylabel("workload mᵢ", fontsize=9)
        ax_m.set_xlabel("round", fontsize=9)
        ax_m.tick_params(labelsize=8)
        for t in self.notices:
            ax_m.axvline(t, color="r", ls="--", lw=0.8)

        dyn = dict(animated=True)
        self.cursor = ax_m.axvline(0, color="k", lw=1.0, **dyn)
        pix = IdentityTransform()
        # S's moving parts are projected to pixels (_px) and drawn on a bare overlay
        ov = self.overlay = fig.add_axes((0.0, 0.0, 1.0, 1.0))
        ov.set_axis_off()
        ov.patch.set_alpha(0.0)
        self.s_trails = LineCollection([], linewidths=1.0, transform=pix, **dyn)
        self.s_bars = LineCollection([], colors="k", linewidths=1.4, transform=pix, **dyn)
        self.s_links = LineCollection([], linewidths=0.8, linestyles="dotted", transform=pix, **dyn)
        self.s_targets = ov.scatter([], [], s=70, marker="*", c="limegreen", edgecolors="darkgreen",
                                      linewidths=0.6, transform=pix, **dyn)
        self.s_failed = ov.scatter([], [], s=55, c=[FAILED_GREY], edgecolors="k", linewidths=0.8, transform=pix, **dyn)
        self.s_agents = ov.scatter([], [], s=60, edgecolors="k", linewidths=1.0, transform=pix, **dyn)
        self.x_trails = LineCollection([], linewidths=1.0, zorder=4, **dyn)
        self.x_bars = LineCollection([], colors="k", linewidths=1.4, zorder=5, **dyn)
        self.x_links = LineCollection([], linewidths=0.8, linestyles="dotted", zorder=5, **dyn)
        self.x_targets = ax_x.scatter([], [], s=90, marker="*", c="limegreen", edgecolors="darkgreen",
                                      linewidths=0.6, zorder=6, **dyn)
        self.x_failed = ax_x.scatter([], [], s=55, c=[FAILED_GREY], edgecolors="k", linewidths=0.8, zorder=6, **dyn)
        self.x_agents = ax_x.scatter([], [], s=60, edgecolors="k", linewidths=1.0, zorder=7, **dyn)
        for c in (self.s_trails, self.s_bars, self.s_links):
            ov.add_collection(c, autolim=False)
        for c in (self.x_trails, self.x_bars, self.x_links):
            ax_x.add_collection(c)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(fig.bbox)
        self.proj = ax_s.get_proj()
        self.to_pixels = ax_s.transData.transform
        self.moving = [self.s_trails, self.s_bars, self.s_links, self.s_targets, self.s_failed, self.s_agents,
                       self.x_trails, self.x_bars, self.x_links, self.x_targets, self.x_failed, self.x_agents,
                       self.cursor]
        # the frame's text is written with Pillow: matplotlib lays out and renders text ~10× slower
        font = Path(matplotlib.get_data_path()) / "fonts" / "ttf" / "DejaVuSans.ttf"
        self.fonts = (ImageFont.truetype(str(font), 17), ImageFont.truetype(str(font), 15))

    def _px(self, P: np.ndarray) -> np.ndarray:
        """(n, 2) pixel positions of (n, 3) points of S in the S panel (NaN rows stay NaN)."""
        P = np.asarray(P, float).reshape(-1, 3)
        if not len(P):
            return np.zeros((0, 2))
        xs, ys, _ = proj3d.proj_transform(P[:, 0], P[:, 1], P[:, 2], self.proj)
        return self.to_pixels(np.column_stack([xs, ys]))

    # -- one frame ---------------------------------------------------------------------------
    def scenes(self):
        """(snapshot, scene) of every round and of the end."""
        for snap in self.h.snapshots(self.tracker):
            yield snap, self.builder.scene(snap)

    def draw(self, snap, scene: RoundScene) -> np.ndarray:
        t = snap.round
        lo = max(0, t - TRAIL)
        cols = [agent_color(a) for a in scene.ids]
        idx = [self.col[a] for a in scene.ids]
        trails_x = [self.traj[lo:t + 1, k] for k in idx]
        trails_s = [self._px(self.traj_s[lo:t + 1, k]) for k in idx]
        self.x_trails.set_segments(trails_x)
        self.x_trails.set_colors(cols)
        self.s_trails.set_segments(trails_s)
        self.s_trails.set_colors(cols)
        self.x_bars.set_segments([b[:, :2] for b in scene.Xi.bars])
        self.s_bars.set_segments([self._px(b) for b in scene.S.bars])
        for frame, agents, targets, links, failed, px in (
                (scene.Xi, self.x_agents, self.x_targets, self.x_links, self.x_failed, lambda P: np.asarray(P)[:, :2]),
                (scene.S, self.s_agents, self.s_targets, self.s_links, self.s_failed, self._px)):
            P = px(np.array([m.position for m in frame.agents]).reshape(-1, 3))
            agents.set_offsets(P)
            agents.set_facecolors([agent_color(m.agent) for m in frame.agents])
            with_t = [m for m in frame.agents if m.target is not None]
            C = px(np.array([m.target for m in with_t]).reshape(-1, 3))
            targets.set_offsets(C)
            A = px(np.array([m.position for m in with_t]).reshape(-1, 3))
            links.set_segments([np.vstack([a, c]) for a, c in zip(A, C)])
            links.set_colors([agent_color(m.agent) for m in with_t])
            failed.set_offsets(px(np.array([m.position for m in frame.failed]).reshape(-1, 3)))
        self.cursor.set_xdata([min(t, self.T - 1)] * 2)
        line = f"round {t}/{self.T} · {len(scene.ids)} agents alive"
        if t < self.T:
            r = self.h.trace.records[t]
            line += f" · J {r.cost:.4f} · imbalance {r.m.max() / r.m.min():.4f} · max |u| {r.u.max():.2e}"
        else:
            line += " · final state"
        recent = [k for k in self.notices if k <= t < k + NOTICE_FRAMES]
        self.canvas.restore_region(self.background)
        for a in self.moving:
            a.axes.draw_artist(a)
        img = Image.fromarray(np.asarray(self.canvas.buffer_rgba())[:, :, :3])
        pen = ImageDraw.Draw(img)
        w = img.width
        pen.text((w / 2, 8), f"{self.h.scenario.name}: {line}", fill=(0, 0, 0), font=self.fonts[0], anchor="mt")
        if recent:
            pen.text((w / 2, 32), f"round {recent[-1]}: {self.notices[recent[-1]]}", fill=(178, 34, 34),
                     font=self.fonts[1], anchor="mt")
        return np.asarray(img)


def _palette(sample: np.ndarray) -> Image.Image:
    """A 256-colour palette from a frame plus every marker colour (a failed agent's grey and the
    later agents' colours may not be in the first frame)."""
    swatch = np.array([agent_color(a) for a in range(1, 11)] + [FAILED_GREY, (0.2, 0.8, 0.2, 1), (0, 0, 0, 1),
                                                                 (1, 1, 1, 1), (0.7, 0.13, 0.13, 1)])
    strip = np.repeat((swatch[:, :3] * 255).astype(np.uint8)[None], 8, axis=0).repeat(8, axis=1)
    pad = np.full((strip.shape[0], sample.shape[1], 3), 255, np.uint8)
    pad[:, :strip.shape[1]] = strip
    return Image.fromarray(np.vstack([sample, pad])).quantize(colors=256, method=Image.Quantize.MEDIANCUT)


def render(history: RunHistory, path: str | Path, fps: int = FPS, targets: bool = True, progress=None) -> dict:
    """Write the animation to path: .gif (Pillow) or .mp4 (ffmpeg, which must be installed).
    Returns path, frames, seconds."""
    path = Path(path)
    fmt = path.suffix.lower()
    if fmt not in (".gif", ".mp4"):
        raise ValueError(f"{path}: write .gif or .mp4.")
    if fmt == ".mp4" and ffmpeg() is None:
        raise ValueError("writing MP4 needs ffmpeg, which is not installed here: write a .gif instead.")
    t0 = time.monotonic()
    anim = Animation(history, targets=targets)
    path.parent.mkdir(parents=True, exist_ok=True)
    total = anim.T + 1
    frames = 0
    proc = None
    gif: list[Image.Image] = []
    palette = None
    try:
        for snap, scene in anim.scenes():
            rgb = anim.draw(snap, scene)
            if fmt == ".mp4":
                if proc is None:
                    h, w = rgb.shape[:2]
                    proc = subprocess.Popen([ffmpeg(), "-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24",
                                             "-s", f"{w}x{h}", "-r", str(fps), "-i", "-", "-pix_fmt", "yuv420p",
                                             "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2", str(path)], stdin=subprocess.PIPE)
                proc.stdin.write(rgb.tobytes())
            else:
                if palette is None:
                    palette = _palette(rgb)
                gif.append(Image.fromarray(rgb).quantize(palette=palette, dither=Image.Dither.NONE))
            frames += 1
            if progress and frames % 25 == 0:
                progress("animation frames", frames / total)
    finally:
        if proc is not None:
            proc.stdin.close()
            proc.wait()
    if fmt == ".gif" and gif:
        gif[0].save(path, save_all=True, append_images=gif[1:], duration=int(round(1000 / fps)), loop=0)
    if progress:
        progress("animation frames", 1.0)
    return dict(path=str(path), frames=frames, seconds=time.monotonic() - t0, format=fmt[1:],
                targets=anim.tracker is not None)


def still(history: RunHistory, path: str | Path, round: int | None = None, targets: bool = True) -> Path:
    """One frame (round `round`, default the end) as a PNG."""
    anim = Animation(history, targets=targets)
    t = anim.T if round is None else int(min(max(round, 0), anim.T))
    for snap, scene in anim.scenes():
        if snap.round == t:
            Image.fromarray(anim.draw(snap, scene)).save(path)
            return Path(path)
    raise ValueError(f"round {round} is not in the run")
