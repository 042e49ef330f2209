"""`poricov surface` (write the built-in poriferous surface) and `poricov map` (the conformal map
τ: S → Ξ of a mesh, with its quality report)."""
from __future__ import annotations

import json
from pathlib import Path

from poricov.runtime.progress import Progress


def cmd_surface(args) -> int:
    from poricov.mapper.surface import write_surface

    path = write_surface(args.out, holes=args.holes, vertices=args.vertices, seed=args.seed)
    print(f"wrote {path}")
    return 0


def cmd_map(args) -> int:
    from poricov.mapper.reference import reference_map, save_map
    from poricov.mapper.validate import load_mesh

    mesh = load_mesh(args.mesh, outer_loop=args.outer_loop)
    extra = {}
    show = None if args.json else Progress()
    if args.pipeline == "patches":
        from poricov.mapper.patches import run_pipeline

        cmap, extra = run_pipeline(mesh, args.patches, progress=show)
    else:
        cmap = reference_map(
            mesh, refine_iterations=args.refine, balance_area=args.balance_area, progress=show
        )
    if show is not None:
        show.done()
    if args.out:
        save_map(args.out, cmap)
    if args.plot:
        from poricov.mapper.plot import plot_map

        plot_map(mesh, cmap.W, cmap.domain.centers, cmap.domain.radii, args.plot, title=Path(args.mesh).name)
    q = cmap.quality()
    q.update(extra)
    if args.json:
        print(json.dumps(q, default=float))
    else:
        print(
            f"{Path(args.mesh).name}: {q['vertices']} vertices, {q['holes']} holes, {q['seconds']:.2f} s; "
            f"angle distortion mean {q['angle_distortion_mean_deg']:.3f}° std {q['angle_distortion_std_deg']:.3f}° "
            f"max {q['angle_distortion_max_deg']:.2f}°; |μ| mean {q['mu_mean']:.4f} max {q['mu_max']:.4f}; "
            f"flipped {q['flipped_faces']}; circle errors outer {q['outer_circle_error']:.1e} holes {q['hole_circle_error_max']:.1e}"
        )
    return 0


def register(sub) -> None:
    s = sub.add_parser("surface", help="write the built-in poriferous surface")
    s.add_argument("--holes", type=int, default=4)
    s.add_argument("--vertices", type=int, default=1850)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--out", required=True)
    s.set_defaults(func=cmd_surface)

    m = sub.add_parser("map", help="conformal map τ: S → Ξ of a mesh")
    m.add_argument("mesh")
    m.add_argument("--out", help="write the map as .npz")
    m.add_argument("--plot", help="write S and Ξ side by side as PNG")
    m.add_argument("--json", action="store_true", help="print the quality report as one JSON object")
    m.add_argument("--outer-loop", type=int, default=None, help="index of the outer loop (by decreasing length)")
    m.add_argument("--pipeline", choices=["reference", "patches"], default="reference",
                   help="reference: one global solve; patches: Algorithm 3 patch by patch (mapper/patches)")
    m.add_argument("--patches", type=int, default=None, help="number of patches M (default: the fewest admissible)")
    m.add_argument("--refine", type=int, default=0, help="distortion-refinement iterations (0 = off)")
    m.add_argument("--no-balance-area", dest="balance_area", action="store_false", help="skip the area-balancing Möbius normalisation (eq. tfm)")
    m.set_defaults(func=cmd_map)
