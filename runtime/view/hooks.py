"""What `poricov run` and `poricov simulate` call to be watched: their options (--view, --view-hold,
--mcap/--no-mcap; simulate: --out), the progress line, the live view, and run.mcap at the end.
The commands make one call before the swarm runs and one after (RunWatch, SimulateWatch)."""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from poricov.runtime.progress import Progress, SwarmProgress, simulate_round_progress


def add_view_arguments(p: argparse.ArgumentParser, simulate: bool = False) -> None:
    p.add_argument("--view", action="store_true",
                   help="serve a live 3-D view for Foxglove/Lichtblick (ws://127.0.0.1:8765; see --view-at)")
    p.add_argument("--view-at", metavar="HOST:PORT", default=None, help="where the live view listens")
    p.add_argument("--view-hold", action="store_true", help="with --view: keep serving after the run, until Ctrl-C")
    p.add_argument("--mcap", action=argparse.BooleanOptionalAction, default=True,
                   help="write run.mcap into the run directory at the end (default on"
                        + (", with --out" if simulate else "") + ")")
    if simulate:
        p.add_argument("--out", metavar="DIR", help="write a run directory (scenario, map, rows, report.json, run.mcap)")


def _start_view(args, show):
    """The in-process live view of `poricov simulate --view` (None without --view)."""
    if not getattr(args, "view", False):
        return None
    from poricov.runtime.view.live import LiveView, parse_address

    host, port = parse_address(args.view_at)
    try:
        view = LiveView(host, port)
    except RuntimeError as exc:  # the port is taken: one line, exit 2 (commands.common.dispatch)
        raise ValueError(f"--view: cannot serve on {host}:{port} ({exc}); choose another with --view-at.") from None
    _announce(view.url, show)
    return view


def _announce(url: str, show) -> None:
    if show is not None:
        show.note(f"live view on {url} — open it in Foxglove or Lichtblick (docs/viewing.md)")


def _hold(args, url: str, show) -> None:
    """--view-hold: serve the last scene until Ctrl-C (or SIGTERM)."""
    if not args.view_hold:
        return
    if show is not None:
        show.note(f"run over; still serving {url} — Ctrl-C to quit")
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass


def _record(out: Path, args, show, world=None) -> None:
    """run.mcap of the run directory `out`; world: the run's World when it is in memory (simulate
    does not save it), for the targets."""
    if not args.mcap:
        return
    from poricov.runtime.view.history import NotARunError, load_history
    from poricov.runtime.view.recording import write_recording

    try:
        history = load_history(out, with_world=world is None)
        if world is not None:
            history.world = world
        info = write_recording(out, history=history, progress=show)
    except NotARunError as exc:
        print(f"no run.mcap: {exc}", file=sys.stderr)
        return
    if show is not None:
        show.done()
    if not args.json:
        print(f"wrote {info['path']} ({info['scenes']} scenes, {info['seconds']:.1f} s)")


class RunWatch:
    """`poricov run`: progress (None with --json) and the live view as supervisor listeners."""

    def __init__(self, args, out: Path, scenario):
        self.args, self.out = args, Path(out)
        self.progress = None if args.json else Progress()
        self.listeners = []
        if self.progress is not None:
            self.listeners.append(SwarmProgress(self.progress, out, scenario.agents, scenario.iterations,
                                                scenario.gains.K_star))
        self.view = self.live = None
        if args.view:
            from poricov.runtime.view.live import parse_address
            from poricov.runtime.view.live_run import LiveRun, ViewProcess

            host, port = parse_address(args.view_at)
            self.view = ViewProcess(out, host, port)  # ValueError when it cannot serve there
            self.live = LiveRun(self.view)
            self.listeners.append(self.live)
            _announce(self.view.url, self.progress)

    def swarm_done(self) -> None:
        """The swarm has stopped: end the progress line."""
        if self.progress is not None:
            self.progress.done()

    def finish(self) -> None:
        """After report.json: run.mcap, then the live view's end."""
        _record(self.out, self.args, self.progress)
        if self.view is not None:
            self.live.flush(force=True)
            _hold(self.args, self.view.url, self.progress)
            self.view.close()


class SimulateWatch:
    """`poricov simulate`: progress, on_round for the live view and the cover line; with --out the
    run directory and its run.mcap."""

    def __init__(self, args, scenario):
        self.args = args
        self.progress = None if args.json else Progress()
        self.view = _start_view(args, self.progress)
        self._cover = None if self.progress is None else simulate_round_progress(self.progress, scenario.iterations)

    def stage(self, stage: str, frac: float) -> None:
        """The (stage, frac) callback of prepare and simulate; the rounds have the cover line."""
        if self.progress is not None and stage != "rounds":
            self.progress(stage, frac)

    def on_round(self, t, ids, p, rec) -> None:
        if self._cover is not None:
            self._cover(t, ids, p, rec)
        if self.view is not None:
            self.view.on_round(t, ids, p, rec)

    def started(self, cmap, scenario, world) -> None:
        """The map and World are there (before the rounds)."""
        if self.progress is not None:
            self.progress.update("plan", f"Algorithm 2, K* = {scenario.gains.K_star} episodes")
        if self.view is not None:
            self.view.set_map(cmap, scenario, world)

    def finish(self, scenario, cmap, world, report, trace) -> None:
        if self.progress is not None:
            self.progress.done()
        out = getattr(self.args, "out", None)
        if out:
            from poricov.runtime.view.history import save_simulation

            save_simulation(out, scenario, cmap, world, report, trace)
            if not self.args.json:
                print(f"wrote {out}/ (scenario.json, map.npz, agents/<id>/rows.msgpack, report.json)")
            _record(Path(out), self.args, self.progress, world)
        if self.view is not None:
            self.view.poll(force=True)
            _hold(self.args, self.view.url, self.progress)
            self.view.close()
