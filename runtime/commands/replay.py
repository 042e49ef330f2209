"""`poricov replay RUN_DIR`: a run directory written earlier (by `poricov run` or `poricov simulate
--out`) made into a Foxglove/Lichtblick recording (run.mcap) or an animation of S and Ξ side by
side (GIF, or MP4 when ffmpeg is installed), from the agents' own row logs — a run whose
supervisor was killed replays too (poricov.runtime.view)."""
from __future__ import annotations

import json
from pathlib import Path


def cmd_replay(args) -> int:
    from poricov.runtime.progress import Progress
    from poricov.runtime.view.history import load_history
    from poricov.runtime.view.recording import MCAP_FILE, write_recording
    from poricov.runtime.view.replay import render, still

    show = None if args.json else Progress()
    run_dir = Path(args.run_dir)
    history = load_history(run_dir)
    out: dict = dict(run_dir=str(run_dir), rounds=history.rounds, world=history.world is not None)
    targets = not args.no_targets
    wants_mcap = args.mcap or not (args.gif or args.mp4 or args.png)
    if wants_mcap:
        out["mcap"] = write_recording(run_dir, args.mcap_out or run_dir / MCAP_FILE, history=history,
                                      targets=targets, progress=show)
    for path in (args.gif, args.mp4):
        if path:
            out.setdefault("animations", []).append(render(history, path, fps=args.fps, targets=targets,
                                                           progress=show))
    if args.png:
        out["png"] = str(still(history, args.png, round=args.round, targets=targets))
    if show is not None:
        show.done()
    if args.json:
        print(json.dumps(out))
        return 0
    if history.world is None:
        print("note: the run's World is not in its directory (or no longer loads): no target centroids drawn")
    if "mcap" in out:
        m = out["mcap"]
        print(f"wrote {m['path']}: {m['scenes']} scenes per frame (S, Ξ) in {m['seconds']:.1f} s — open it in "
              "Foxglove or Lichtblick (docs/viewing.md)")
    for a in out.get("animations", []):
        print(f"wrote {a['path']}: {a['frames']} frames in {a['seconds']:.1f} s")
    if "png" in out:
        print(f"wrote {out['png']}")
    return 0


def register(sub) -> None:
    r = sub.add_parser("replay", help="a run directory as a Foxglove recording (run.mcap) or an animation")
    r.add_argument("run_dir", help="a run directory of `poricov run` or `poricov simulate --out`")
    r.add_argument("--mcap", action="store_true", help="write RUN_DIR/run.mcap (the default when nothing else is asked)")
    r.add_argument("--mcap-out", metavar="FILE", help="write the recording here instead of RUN_DIR/run.mcap")
    group = r.add_mutually_exclusive_group()
    group.add_argument("--gif", metavar="FILE", help="render the animation as a GIF")
    group.add_argument("--mp4", metavar="FILE", help="render the animation as an MP4 (needs ffmpeg)")
    r.add_argument("--png", metavar="FILE", help="write one frame as a PNG (round --round, default the end)")
    r.add_argument("--round", type=int, default=None, help="the round of --png")
    r.add_argument("--fps", type=int, default=20, help="frames per second of the animation (one frame per round)")
    r.add_argument("--no-targets", action="store_true", help="leave out the target centroids (faster)")
    r.add_argument("--json", action="store_true", help="print what was written as one JSON object")
    r.set_defaults(func=cmd_replay)
