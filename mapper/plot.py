"""Picture of a map τ: S → Ξ: the surface in 3D beside its image in Ξ, both coloured by
per-face angle distortion, with the circles of Ξ drawn. Output only; no numerics live here.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from poricov.mapper.mesh import SurfaceMesh
from poricov.mapper.quality import angle_distortion_deg, check_map_arrays


def plot_map(mesh: SurfaceMesh, W, centers, radii, path, title=None) -> Path:
    """Write one PNG to `path`: S in 3D (left) and Ξ (right), coloured by per-face mean angle
    distortion in degrees on a shared colour bar, with the unit circle and hole circles drawn.

    mesh : SurfaceMesh S, W : (n, 2) mapped vertices, centers : (k, 2), radii : (k,) hole
    circles of Ξ. The colour scale tops out at the 99th percentile so one bad face does not
    wash out the rest. Returns the path written.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import Normalize
    from matplotlib.patches import Circle
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    V, F, W = check_map_arrays(mesh.vertices, mesh.faces, W)
    centers = np.asanyarray(centers, dtype=np.float64).reshape(-1, 2)
    radii = np.asanyarray(radii, dtype=np.float64).reshape(-1)
    if centers.shape[0] != radii.shape[0]:
        raise ValueError(f"Give one radius per hole centre: {centers.shape[0]} centres, "
                         f"{radii.shape[0]} radii.")
    face_distortion = angle_distortion_deg(V, F, W).mean(axis=1)
    vmax = float(np.percentile(face_distortion, 99)) if face_distortion.size else 0.0
    vmax = max(vmax, 1e-3)
    norm = Normalize(vmin=0.0, vmax=vmax)
    cmap = plt.get_cmap("viridis")

    fig = plt.figure(figsize=(13, 6), dpi=120)
    try:
        ax_s = fig.add_subplot(1, 2, 1, projection="3d")
        faces3d = Poly3DCollection(V[F], facecolors=cmap(norm(face_distortion)),
                                   edgecolors="none", linewidths=0, antialiased=False,
                                   rasterized=True)
        ax_s.add_collection3d(faces3d)
        lo, hi = V.min(axis=0), V.max(axis=0)
        span = hi - lo
        span = np.maximum(span, 1e-3 * max(float(span.max()), 1e-12))
        mid = 0.5 * (lo + hi)
        ax_s.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
        ax_s.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
        ax_s.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
        ax_s.set_box_aspect(span)                        # equal aspect in 3D
        ax_s.set_title("S")
        ax_s.set_axis_off()

        ax_x = fig.add_subplot(1, 2, 2)
        mappable = ax_x.tripcolor(W[:, 0], W[:, 1], F, facecolors=face_distortion, cmap=cmap,
                                  norm=norm, edgecolors="none", rasterized=True)
        ax_x.add_patch(Circle((0.0, 0.0), 1.0, fill=False, color="k", lw=1.0))
        for c, r in zip(centers, radii):
            ax_x.add_patch(Circle(tuple(c), float(r), fill=False, color="crimson", lw=0.8))
        lim = max(1.05, 1.02 * float(np.abs(W).max()))   # a map that leaves the disk shows it
        ax_x.set_xlim(-lim, lim)
        ax_x.set_ylim(-lim, lim)
        ax_x.set_aspect("equal")
        ax_x.set_title("Ξ")

        extend = "max" if face_distortion.size and face_distortion.max() > vmax else "neither"
        fig.colorbar(mappable, ax=[ax_s, ax_x], shrink=0.8, extend=extend,
                     label="mean angle distortion per face (degrees)")
        if title is not None:
            fig.suptitle(title)
        path = Path(path)
        fig.savefig(path, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path
