"""The paper's figures (Figs. 1, 3–9) as PNG files from one `poricov simulate` run: the density on
S and Ξ, the swarm's evolution and metrics, the response to a fault and the Voronoi baseline.

Output only: every number drawn comes from the run (report, Trace) or the World it used; the one
computation done here is the Riemannian centroid of each drawn sector (poricov.agent.cost.centroid).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.colors import Normalize  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Circle  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection  # noqa: E402

from poricov.agent.cost import centroid  # noqa: E402
from poricov.agent.scenario import Scenario  # noqa: E402
from poricov.agent.world import World  # noqa: E402
from poricov.mapper.inverse import InverseMap  # noqa: E402
from poricov.mapper.reference import ConformalMap  # noqa: E402

# Bars are straight segments and buffer arcs in Ξ but curves on S: resample them this finely in Ξ
# (about the mesh spacing of the mapped 1,850-vertex surface, so τ⁻¹ bends them face by face).
BAR_SAMPLE_STEP = 0.01
# Sectors in Ξ are shaded on a raster of this many pixels a side (membership is exact per pixel,
# so the shading meets the bars cleanly; on S the faces carry it).
XI_RASTER = 420
# Sectors are shaded with the owner's colour mixed with this much white, so bars and markers stay legible.
SECTOR_TINT = 0.7
DPI = 110
SHADE_FLOOR = 0.65  # the darkest a face of S gets under the light (1 = no shading)
VIEW_3D = dict(elev=48.0, azim=-62.0)  # the generated surface is a height-field sheet: look from above
# mplot3d leaves a wide margin round the box; this fills the panel with the surface instead.
ZOOM_3D = 1.35
CENTROID_STYLE = dict(marker="*", s=150, c="limegreen", edgecolors="darkgreen", linewidths=0.8)
FAILED_STYLE = dict(marker="x", s=90, c="k", linewidths=2.2)
HOLE_FILL = "0.82"


@dataclass(frozen=True)
class Snapshot:
    """The swarm at the start of round t (t = T: after the last round), as the trace recorded it.

    ids : 1-based agent ids in ring order; psi (N,) phases ψ^t; p (N, 2) positions p̂^t in Ξ.
    centroids : (N, 2) Riemannian centroid of each agent's sector (NaN for a massless sector).
    """

    t: int
    label: str
    ids: tuple[int, ...]
    psi: np.ndarray
    p: np.ndarray
    centroids: np.ndarray


class _Run:
    """Everything the figures share: per-id histories, τ⁻¹, face data of both meshes."""

    def __init__(self, scenario: Scenario, cmap: ConformalMap, world: World, report: dict, trace):
        self.scenario, self.cmap, self.world, self.report, self.trace = scenario, cmap, world, report, trace
        self.V, self.F, self.W = cmap.mesh.vertices, cmap.mesh.faces, cmap.W
        self.T = len(trace.records)
        self.n_ids = max(max(ids) for ids in trace.ids) if trace.ids else scenario.agents
        self.inverse = InverseMap(cmap.mesh, cmap.W)
        self.face_xi = self.W[self.F].mean(axis=1)
        self.face_shade = _lambert(self.V, self.F)
        self.anchored_until = min(int(round(scenario.gains.T_eps / scenario.dt)), self.T)
        self.faults = sorted({f.at_iteration for f in scenario.faults if 0 < f.at_iteration < self.T})
        # history[t, id − 1] with NaN where the agent is dead; rows 0…T−1 are rounds, row T the end
        n = self.n_ids
        self.traj = np.full((self.T + 1, n, 2), np.nan)
        self.m = np.full((self.T, n), np.nan)
        self.u = np.full((self.T, n), np.nan)
        self.psi = np.full((self.T, n), np.nan)
        for t, (ids, rec, p) in enumerate(zip(trace.ids, trace.records, trace.positions)):
            col = np.asarray(ids) - 1
            self.traj[t, col] = p
            self.m[t, col], self.u[t, col], self.psi[t, col] = rec.m, rec.u, rec.psi
        self.traj[self.T, np.asarray(report["ids"]) - 1] = np.asarray(report["positions_xi"])
        self.psi = _unwrap_columns(self.psi)
        self._snapshots: dict[int, Snapshot] = {}

    # -- states -----------------------------------------------------------------------------
    def snapshot(self, t: int, label: str) -> Snapshot:
        t = int(min(max(t, 0), self.T))
        if t not in self._snapshots:
            if t < self.T:
                ids, psi, p = self.trace.ids[t], self.trace.records[t].psi, self.trace.positions[t]
            else:
                ids, psi, p = tuple(self.report["ids"]), np.asarray(self.report["psi"]), np.asarray(self.report["positions_xi"])
            self._snapshots[t] = Snapshot(t, label, tuple(ids), np.asarray(psi, float), np.asarray(p, float),
                                          riemannian_centroids(self.world, psi, p))
        s = self._snapshots[t]
        return Snapshot(s.t, label, s.ids, s.psi, s.p, s.centroids)

    def failed_before(self, t: int) -> dict[int, np.ndarray]:
        """id → last recorded position in Ξ of every agent that failed at or before round t."""
        alive = set(self.trace.ids[min(t, self.T - 1)]) if t < self.T else set(self.report["ids"])
        out = {}
        for a in range(1, self.n_ids + 1):
            if a in alive:
                continue
            rows = np.flatnonzero(np.isfinite(self.traj[: t + 1, a - 1, 0]))
            if rows.size:
                out[a] = self.traj[rows[-1], a - 1]
        return out

    def sector_colors(self, points: np.ndarray, snap: Snapshot) -> np.ndarray:
        """(q, 4) RGBA: the tinted colour of the agent owning each point's sector (transparent
        outside Ξ)."""
        lab = self.world.workload.sector_of(points, snap.psi)
        palette = _tint(np.array([agent_color(a) for a in snap.ids] + [(1.0, 1.0, 1.0, 0.0)]), SECTOR_TINT)
        palette[-1, 3] = 0.0
        return palette[np.where(lab >= 0, lab, len(snap.ids))]

    def sector_face_colors(self, snap: Snapshot) -> np.ndarray:
        """(m, 4) RGBA per face of S, by the sector of its image's centroid."""
        return self.sector_colors(self.face_xi, snap)

    def sector_raster(self, snap: Snapshot) -> np.ndarray:
        """(XI_RASTER, XI_RASTER, 4) image of the sectors over [−1.05, 1.05]², row 0 at the bottom."""
        g = np.linspace(-1.05, 1.05, XI_RASTER)
        X, Y = np.meshgrid(g, g)
        return self.sector_colors(np.column_stack([X.ravel(), Y.ravel()]), snap).reshape(XI_RASTER, XI_RASTER, 4)

    def bar_curves_xi(self, psi: np.ndarray) -> list[np.ndarray]:
        return [_resample(b, BAR_SAMPLE_STEP) for b in self.world.workload.geometry.polylines(psi)]

    def to_s(self, points: np.ndarray) -> np.ndarray:
        return self.inverse.to_surface(np.asarray(points, float).reshape(-1, 2))


def agent_color(agent_id: int):
    """One colour per 1-based agent id, the same in every figure."""
    return plt.get_cmap("tab10")((agent_id - 1) % 10)


def riemannian_centroids(world: World, psi: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(N, 2) Riemannian centroid of each sector of ψ (the paper's green stars); NaN if a sector
    carries no mass or the search fails. Started from the agent, which sits near it once converged."""
    labels = world.workload.sector_of(world.quad_points, psi)
    out = np.full((len(psi), 2), np.nan)
    for i in range(len(psi)):
        member = labels == i
        if not member.any():
            continue
        for start in (np.asarray(p[i], float), None):
            try:
                out[i] = centroid(world.cost, member, start=start)[0]
                break
            except ValueError:  # a start outside the table's support, or an empty sector
                continue
    return out


def _unwrap_columns(a: np.ndarray) -> np.ndarray:
    """np.unwrap down each column over its finite entries (a dead agent's NaNs stay NaN)."""
    out = a.copy()
    for j in range(a.shape[1]):
        ok = np.isfinite(a[:, j])
        if ok.any():
            out[ok, j] = np.unwrap(a[ok, j])
    return out


def _lambert(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(m,) brightness factor per face from a light over the viewer's shoulder, so the relief of
    S reads in a flat-coloured 3D panel."""
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    light = np.array([-0.45, -0.35, 0.82])
    return SHADE_FLOOR + (1.0 - SHADE_FLOOR) * np.abs(n @ (light / np.linalg.norm(light)))


def _tint(rgba: np.ndarray, amount: float) -> np.ndarray:
    out = np.array(rgba, float)
    out[:, :3] = out[:, :3] * (1 - amount) + amount
    return out


def _resample(poly: np.ndarray, step: float) -> np.ndarray:
    """The polyline with every segment split into pieces no longer than step."""
    pts = [poly[:1]]
    for a, b in zip(poly[:-1], poly[1:]):
        k = max(int(np.ceil(np.linalg.norm(b - a) / step)), 1)
        pts.append(a + (b - a) * (np.arange(1, k + 1) / k)[:, None])
    return np.vstack(pts)


def _finite_runs(P: np.ndarray) -> list[np.ndarray]:
    """Split an (n, d) polyline at its NaN rows (points τ⁻¹ could not place) into pieces of ≥ 2 points."""
    ok = np.all(np.isfinite(P), axis=1)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    return [P[a:b] for a, b in zip(edges[::2], edges[1::2]) if b - a >= 2]


# ------------------------------------------------------------------------------------------------
# Panels


def _xi_frame(ax, run: _Run, title: str | None = None) -> None:
    d = run.cmap.domain
    ax.add_patch(Circle((0.0, 0.0), 1.0, fill=False, color="k", lw=1.0, zorder=3))
    for c, r in zip(d.centers, d.radii):
        ax.add_patch(Circle(tuple(c), float(r), facecolor=HOLE_FILL, edgecolor="k", lw=0.9, zorder=3))
    ax.set_xlim(-1.05, 1.05)
    ax.set_ylim(-1.05, 1.05)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=10)


def _s_frame(ax, run: _Run, facecolors, title: str | None = None) -> None:
    V, F = run.V, run.F
    ax.computed_zorder = False  # overlays are drawn over the sheet, not depth-sorted into it
    facecolors = np.array(facecolors, float)
    facecolors[:, :3] *= run.face_shade[:, None]
    ax.add_collection3d(Poly3DCollection(V[F], facecolors=facecolors, edgecolors="none", linewidths=0,
                                         antialiased=False, rasterized=True, zorder=1))
    loops = [V[np.append(loop, loop[0])] for loop in run.cmap.mesh.loops]
    ax.add_collection3d(Line3DCollection(loops, colors="k", linewidths=0.9, zorder=2))
    lo, hi = V.min(axis=0), V.max(axis=0)
    span = np.maximum(hi - lo, 1e-3 * float((hi - lo).max()))
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
    ax.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
    ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
    ax.set_box_aspect(span, zoom=ZOOM_3D)
    ax.view_init(**VIEW_3D)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=10)


def _swarm_xi(ax, run: _Run, snap: Snapshot) -> None:
    """One Fig. 3/6 panel: sectors, bars, trajectories, agents, centroids, failed agents in Ξ."""
    ax.imshow(run.sector_raster(snap), origin="lower", extent=(-1.05, 1.05, -1.05, 1.05), interpolation="nearest",
              zorder=1)
    _xi_frame(ax, run, snap.label)
    ax.add_collection(LineCollection(run.bar_curves_xi(snap.psi), colors="k", linewidths=1.4, zorder=4))
    for a in range(1, run.n_ids + 1):
        tr = run.traj[: snap.t + 1, a - 1]
        ax.plot(tr[:, 0], tr[:, 1], "-", color=agent_color(a), lw=1.0, alpha=0.9, zorder=5)
    ok = np.isfinite(snap.centroids[:, 0])
    ax.scatter(snap.centroids[ok, 0], snap.centroids[ok, 1], zorder=6, **CENTROID_STYLE)
    ax.scatter(snap.p[:, 0], snap.p[:, 1], s=60, c=[agent_color(a) for a in snap.ids], edgecolors="k",
               linewidths=1.0, zorder=7)
    for a, q in run.failed_before(snap.t).items():
        ax.scatter([q[0]], [q[1]], zorder=7, **FAILED_STYLE)


def _swarm_s(ax, run: _Run, snap: Snapshot) -> None:
    """One Fig. 4/7 panel: the same as _swarm_xi carried to S by τ⁻¹."""
    _s_frame(ax, run, run.sector_face_colors(snap), snap.label)
    bars = [seg for b in run.bar_curves_xi(snap.psi) for seg in _finite_runs(run.to_s(b))]
    ax.add_collection3d(Line3DCollection(bars, colors="k", linewidths=1.4, zorder=4))
    for a in range(1, run.n_ids + 1):
        tr = run.traj[: snap.t + 1, a - 1]
        for seg in _finite_runs(run.to_s(tr[np.isfinite(tr[:, 0])])):
            ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], "-", color=agent_color(a), lw=1.0, zorder=5)
    c = run.to_s(snap.centroids[np.isfinite(snap.centroids[:, 0])])
    c = c[np.isfinite(c[:, 0])]
    ax.scatter(c[:, 0], c[:, 1], c[:, 2], zorder=6, depthshade=False, **CENTROID_STYLE)
    P = run.to_s(snap.p)
    ax.scatter(P[:, 0], P[:, 1], P[:, 2], s=60, c=[agent_color(a) for a in snap.ids], edgecolors="k",
               linewidths=1.0, depthshade=False, zorder=7)
    failed = run.failed_before(snap.t)
    if failed:
        Q = run.to_s(np.array(list(failed.values())))
        ax.scatter(Q[:, 0], Q[:, 1], Q[:, 2], depthshade=False, zorder=7, **FAILED_STYLE)


def _swarm_legend(fig, run: _Run, failed: bool) -> None:
    h = [Line2D([], [], color="k", lw=1.4, label="partition bar"),
         Line2D([], [], ls="", **{k: v for k, v in dict(marker="*", ms=12, mfc="limegreen", mec="darkgreen").items()},
                label="Riemannian centroid cᵢ*")]
    h += [Line2D([], [], ls="", marker="o", ms=8, mfc=agent_color(a), mec="k", label=f"agent {a}")
          for a in range(1, run.n_ids + 1)]
    if failed:
        h.append(Line2D([], [], ls="", marker="x", ms=9, mew=2.2, color="k", label="failed agent (last position)"))
    fig.legend(handles=h, loc="lower center", ncol=len(h) if len(h) <= 10 else int(np.ceil(len(h) / 2)), fontsize=9,
               frameon=False)


def _snapshots_figure(run: _Run, snaps: list[Snapshot], surface: bool, title: str, path: Path, failed: bool) -> Path:
    n = len(snaps)
    cols = 2 if n == 4 else n
    rows = int(np.ceil(n / cols))
    fig = plt.figure(figsize=(5.0 * cols, 5.0 * rows + 0.9), dpi=DPI)
    try:
        for k, s in enumerate(snaps):
            if surface:
                _swarm_s(fig.add_subplot(rows, cols, k + 1, projection="3d"), run, s)
            else:
                _swarm_xi(fig.add_subplot(rows, cols, k + 1), run, s)
        _swarm_legend(fig, run, failed)
        fig.suptitle(title, fontsize=12)
        fig.subplots_adjust(left=0.02, right=0.98, top=0.92 if rows > 1 else 0.86, bottom=0.1 if rows > 1 else 0.16,
                            wspace=0.05, hspace=0.12)
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


def _metrics_figure(run: _Run, lo: int, hi: int, title: str, path: Path, fault_lines: list[int]) -> Path:
    """Figs. 5/8: m_i, |u_i| (log), ψ_i (unwrapped) over rounds lo…hi−1, one line per agent id."""
    t = np.arange(lo, hi)
    fig, axes = plt.subplots(3, 1, figsize=(8.0, 8.5), dpi=DPI, sharex=True)
    try:
        ax_m, ax_u, ax_p = axes
        for a in range(1, run.n_ids + 1):
            col, kw = a - 1, dict(color=agent_color(a), lw=1.3, label=f"agent {a}")
            ax_m.plot(t, run.m[lo:hi, col], **kw)
            u = run.u[lo:hi, col]
            ax_u.plot(t, np.where(u > 0, u, np.nan), **kw)  # |u| = 0 has no place on a log axis
            ax_p.plot(t, run.psi[lo:hi, col], **kw)
        alive = np.isfinite(run.m[lo:hi]).sum(axis=1)
        ax_m.step(t, run.world.total_mass / np.maximum(alive, 1), where="post", color="0.4", ls=":", lw=1.2,
                  label="equilibrium m̄ = M / N")
        ax_m.set_ylabel("workload mᵢ")
        ax_u.set_yscale("log")
        ax_u.set_ylabel("control input |uᵢ|")
        ax_p.set_ylabel("partition phase ψᵢ (rad, unwrapped)")
        ax_p.set_xlabel("round t")
        for ax in axes:
            if lo < run.anchored_until < hi:
                ax.axvline(run.anchored_until, color="0.3", ls="--", lw=1.0)
            for f in fault_lines:
                ax.axvline(f, color="crimson", ls="--", lw=1.3)
            ax.grid(True, alpha=0.3)
        if lo < run.anchored_until < hi:
            ax_m.text(run.anchored_until, 1.01, " end of anchored part (Alg. 2)", transform=ax_m.get_xaxis_transform(),
                      fontsize=8, color="0.3", va="bottom")
        for f in fault_lines:
            ax_m.text(f, 1.01, f" fault at t = {f}", transform=ax_m.get_xaxis_transform(), fontsize=8,
                      color="crimson", va="bottom")
        ax_m.legend(fontsize=8, loc="best", ncol=2)
        ax_m.set_xlim(lo, max(hi - 1, lo + 1))
        fig.suptitle(title, fontsize=11)
        fig.tight_layout()
        fig.savefig(path)
    finally:
        plt.close(fig)
    return path


# ------------------------------------------------------------------------------------------------
# Figures


def fig1_density(run: _Run, path: Path) -> Path:
    """S (3D) and Ξ coloured by the density: ρ̂ at the mapped faces' centroids on Ξ, and on S the
    same face's ρ = ρ̂ · area_Ξ / area_S (eq. after (1): ρ̂ dA_Ξ = ρ dA_S), holes drawn."""
    V, F, W = run.V, run.F, run.W
    rho_hat = np.asarray(run.world.rho_hat(run.face_xi), float)
    X, Xi = V[F], W[F]
    area_s = 0.5 * np.linalg.norm(np.cross(X[:, 1] - X[:, 0], X[:, 2] - X[:, 0]), axis=1)
    e1, e2 = Xi[:, 1] - Xi[:, 0], Xi[:, 2] - Xi[:, 0]
    area_xi = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    rho = rho_hat * area_xi / area_s
    cm = plt.get_cmap("viridis")
    fig = plt.figure(figsize=(13.0, 6.0), dpi=DPI)
    try:
        n_s = Normalize(float(np.percentile(rho, 1)), float(np.percentile(rho, 99)))
        n_x = Normalize(float(rho_hat.min()), float(rho_hat.max()))
        ax_s = fig.add_subplot(1, 2, 1, projection="3d")
        _s_frame(ax_s, run, cm(n_s(rho)), "S: ρ = ρ̂ · area_Ξ / area_S per face (holes outlined)")
        fig.colorbar(plt.cm.ScalarMappable(norm=n_s, cmap=cm), ax=ax_s, shrink=0.7, label="ρ on S", extend="both")
        ax_x = fig.add_subplot(1, 2, 2)
        m = ax_x.tripcolor(W[:, 0], W[:, 1], F, facecolors=rho_hat, cmap=cm, norm=n_x, edgecolors="none",
                           rasterized=True)
        _xi_frame(ax_x, run, "Ξ = τ(S): ρ̂ at face centroids (holes grey)")
        fig.colorbar(m, ax=ax_x, shrink=0.8, label="ρ̂ on Ξ")
        expr = run.scenario.density.expr or "per-vertex values"
        fig.suptitle(f"Fig. 1 — density on the surface S and the ball world Ξ ({run.scenario.density.on}: {expr})",
                     fontsize=12)
        fig.savefig(path, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def _unique_snapshots(run: _Run, rounds_labels: list[tuple[int, str]]) -> list[Snapshot]:
    seen, out = set(), []
    for t, label in rounds_labels:
        t = int(min(max(t, 0), run.T))
        if t not in seen:
            seen.add(t)
            out.append(run.snapshot(t, label))
    return out


def write_figures(out_dir: Path, scenario: Scenario, cmap: ConformalMap, world: World, report: dict, trace) -> list[Path]:
    """Write the paper's figures of one run into out_dir (created) and return their paths:
    fig1_density, fig3_evolution_xi, fig4_evolution_s, fig5_metrics; with a fault also
    fig6_failure_xi, fig7_failure_s, fig8_failure_metrics; with report["baseline"] holding
    labels, generators and centroids also fig9_voronoi_baseline."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    run = _Run(scenario, cmap, world, report, trace)
    paths = [fig1_density(run, out / "fig1_density.png")]

    fault = run.faults[0] if run.faults else None
    end = fault if fault is not None else run.T  # end of the nominal phase
    last = end - 1 if fault is not None else end  # the last state recorded with every agent alive
    a = run.anchored_until
    nominal = _unique_snapshots(run, [
        (0, "round 0 (start)"),
        (a, f"round {a} (end of Alg. 2's anchored part)"),
        ((a + last) // 2, f"round {(a + last) // 2}"),
        (last, f"round {last} (final{' before the fault' if fault is not None else ''})"),
    ])
    n = scenario.agents
    paths.append(_snapshots_figure(
        run, nominal, False, f"Fig. 3 — evolution of the swarm in the ball world Ξ (N = {n}): "
        "sectors, bars, agents, Riemannian centroids, trajectories", out / "fig3_evolution_xi.png", False))
    paths.append(_snapshots_figure(
        run, nominal, True, f"Fig. 4 — the same evolution on the surface S through τ⁻¹ (N = {n})",
        out / "fig4_evolution_s.png", False))
    paths.append(_metrics_figure(
        run, 0, end, f"Fig. 5 — nominal phase, rounds 0–{end - 1} (N = {n}): workloads mᵢ, control inputs |uᵢ|, "
        "phases ψᵢ",
        out / "fig5_metrics.png", []))

    if fault is not None:
        failed = sorted(set(trace.ids[fault - 1]) - set(trace.ids[fault]))
        who = ("agent " if len(failed) == 1 else "agents ") + ", ".join(map(str, failed))
        around = _unique_snapshots(run, [
            (fault - 1, f"round {fault - 1} (just before the fault)"),
            (fault, f"round {fault} (just after: {who} failed)"),
            (run.T, f"round {run.T} (final)"),
        ])
        paths.append(_snapshots_figure(
            run, around, False, f"Fig. 6 — self-healing in Ξ: {who} fail{'s' if len(failed) == 1 else ''} at t = {fault}", out / "fig6_failure_xi.png", True))
        paths.append(_snapshots_figure(
            run, around, True, f"Fig. 7 — reconfiguration on S after the failure at t = {fault}",
            out / "fig7_failure_s.png", True))
        paths.append(_metrics_figure(
            run, 0, run.T, f"Fig. 8 — metrics over the whole run, fault at t = {', '.join(map(str, run.faults))} "
            "(dashed red)", out / "fig8_failure_metrics.png", run.faults))

    baseline = report.get("baseline")
    if isinstance(baseline, dict) and all(k in baseline for k in ("labels", "generators", "centroids")):
        paths.append(fig9_voronoi_baseline(run, baseline, out / "fig9_voronoi_baseline.png"))
    return paths


def _cells(value) -> str:
    """A problem-cell entry of the baseline report (a list of cell indices or a count) as text."""
    if value is None:
        return "—"
    if np.ndim(value) == 0:
        return str(int(value))
    v = [int(x) for x in np.asarray(value).reshape(-1)]
    return "[" + ", ".join(map(str, v)) + "]" if v else "none"


def _indices(value) -> set[int]:
    """The cell indices of a problem-cell entry (empty when the report gives only a count)."""
    if value is None or np.ndim(value) == 0:
        return set()
    return {int(x) for x in np.asarray(value).reshape(-1)}


def fig9_voronoi_baseline(run: _Run, baseline: dict, path: Path) -> Path:
    """S coloured by Euclidean-Voronoi cell; cells with a problem in full colour, the rest tinted."""
    labels = np.asarray(baseline["labels"], int).reshape(-1)
    G = np.asarray(baseline["generators"], float).reshape(-1, 3)
    C = np.asarray(baseline["centroids"], float).reshape(-1, 3)
    if labels.shape[0] != run.F.shape[0]:
        raise ValueError(f"report['baseline']['labels'] has {labels.shape[0]} entries for {run.F.shape[0]} faces.")
    problems = {k: baseline.get(k) for k in ("disconnected_cells", "cells_with_hole", "centroids_in_hole",
                                             "centroids_off_surface")}
    bad = _indices(problems["disconnected_cells"]) | _indices(problems["cells_with_hole"])
    cm = plt.get_cmap("tab10" if len(G) <= 10 else "tab20")
    colors = np.array([cm(c % cm.N) for c in labels])
    tinted = np.array([c not in bad for c in labels])
    colors[tinted] = _tint(colors[tinted], 0.55)
    fig = plt.figure(figsize=(9.0, 8.0), dpi=DPI)
    try:
        ax = fig.add_subplot(1, 1, 1, projection="3d")
        _s_frame(ax, run, colors)
        ax.scatter(G[:, 0], G[:, 1], G[:, 2], s=50, c="k", depthshade=False, zorder=6)
        ax.scatter(C[:, 0], C[:, 1], C[:, 2], depthshade=False, zorder=7, **CENTROID_STYLE)
        stray = sorted(_indices(problems["centroids_in_hole"]) | _indices(problems["centroids_off_surface"]))
        stray = [i for i in stray if 0 <= i < len(C)]
        if stray:
            ax.scatter(C[stray, 0], C[stray, 1], C[stray, 2], s=260, facecolors="none", edgecolors="red",
                       linewidths=1.8, depthshade=False, zorder=7)
        for i, g in enumerate(G):
            ax.text(g[0], g[1], g[2], f" {i}", fontsize=10, fontweight="bold", zorder=8)
        h = [Line2D([], [], ls="", marker="o", ms=7, color="k", label="generator pᵢ (cell i)"),
             Line2D([], [], ls="", marker="*", ms=12, mfc="limegreen", mec="darkgreen", label="Euclidean centroid of cell i"),
             Line2D([], [], ls="", marker="o", ms=13, mfc="none", mec="red", mew=1.8,
                    label="centroid over a hole or off S"),
             Line2D([], [], ls="", marker="s", ms=9, color=cm(0), label="full colour: cell disconnected or holding a hole")]
        ax.legend(handles=h, loc="lower left", fontsize=9, frameon=False)
        lines = [f"Fig. 9 — Euclidean-Voronoi baseline on S: {len(G)} cells (numbered from 0)",
                 f"disconnected cells {_cells(problems['disconnected_cells'])}; cells holding a hole "
                 f"{_cells(problems['cells_with_hole'])}",
                 f"centroids over a hole {_cells(problems['centroids_in_hole'])}; centroids off S "
                 f"{_cells(problems['centroids_off_surface'])}"]
        ax.set_title("\n".join(lines), fontsize=10)
        fig.savefig(path, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path
