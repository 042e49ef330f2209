"""`poricov run --view`: the live view in a process of its own at the lowest CPU priority, fed by
the supervisor.

LiveRun is a Supervisor listener (Supervisor.listeners): it keeps each agent's latest live row —
a sample, at most one per agent every 20 ms (poricov.runtime.node.telemetry) — and what
liveliness says, and every `period` seconds hands one small snapshot to the view process
(a bounded queue: a snapshot the view has not taken yet is dropped, never waited for). The view
process (nice 19) finds the map in the run directory once the agents have it, draws, and serves
Foxglove. So the drawing never holds the supervisor's interpreter, and on a loaded machine the
scheduler gives the agents' CPU to the agents: the view slows down, not the swarm.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import queue
import socket
import time
from pathlib import Path

from poricov.runtime.view.live import DEFAULT_HOST, DEFAULT_PORT, MAP_POLL, PERIOD

NICE = 19


class ViewProcess:
    """The view process's handle. Started without waiting for it (its imports take a second or
    two, while the agents start): the port is tried here first, so a taken one is a ValueError at
    once; send(snapshot) never blocks; close() stops it."""

    def __init__(self, out: str | Path, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, targets: bool = True):
        try:
            with socket.create_server((host, port)):
                pass
        except OSError as exc:
            raise ValueError(f"--view: cannot serve on {host}:{port} ({exc.strerror or exc}); "
                             "choose another with --view-at.") from None
        ctx = mp.get_context("spawn")  # nothing of the supervisor's (its Zenoh session) in the child
        self.queue = ctx.Queue(maxsize=2)
        self.status, child = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=serve, args=(self.queue, child, str(out), host, port, targets),
                                   name="poricov-view", daemon=True)
        self.process.start()
        child.close()
        self.url = f"ws://{host}:{port}"

    def error(self) -> str | None:
        """Why the view process could not serve, once it said so (None: serving or starting)."""
        try:
            if self.status.poll():
                kind, text = self.status.recv()
                self.problem = None if kind == "ready" else text
        except (EOFError, OSError):
            pass
        return getattr(self, "problem", None)

    def send(self, snapshot: dict) -> bool:
        try:
            self.queue.put_nowait(snapshot)
            return True
        except queue.Full:
            return False

    def close(self, timeout: float = 5.0) -> None:
        if self.process.is_alive():
            try:
                self.queue.put(None, timeout=timeout)
            except queue.Full:
                pass
            self.process.join(timeout)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout)


class LiveRun:
    """The supervisor's side (module docstring): listener(kind, **fields)."""

    def __init__(self, view: ViewProcess, period: float = PERIOD, clock=time.monotonic):
        self.view, self.period, self.clock = view, period, clock
        self.rows: dict[int, dict] = {}
        self.failed: dict[int, tuple[float, float]] = {}
        self.gone: list[int] = []
        self.finished: set[int] = set()  # reported their final state: their exit is no failure
        self._tokens_gone: list[int] = []
        self._sent = -1e18
        self._changed = False

    def __call__(self, kind: str, **f) -> None:
        if kind == "metric":
            v = f.get("values") or {}
            if "psi" in v and "x" in v:
                a = int(f["agent"])
                self.rows[a] = dict(v, round=int(f["round"]))
                self.failed.pop(a, None)
                self._changed = True
            elif "psi_final" in v:
                self.finished.add(int(f["agent"]))
        elif kind == "peer" and not f.get("alive"):
            self._tokens_gone.append(int(f["agent"]))
        elif kind == "tick":
            # judged after the loop drained the data: an agent's token goes as it exits after its
            # final Metrics, which may still have been queued when the token went
            for a in self._tokens_gone:
                last = None if a in self.finished else self.rows.pop(a, None)
                if last is not None:
                    self.failed[a] = (float(last["x"]), float(last["y"]))
                    self.gone.append(a)
                    self._changed = True
            self._tokens_gone = []
            self.flush()

    def flush(self, force: bool = False) -> None:
        """Hand the latest state to the view process (every `period` s, or now with force)."""
        now = self.clock()
        if not force and (not self._changed or now - self._sent < self.period):
            return
        # copies: the queue pickles in its own thread while the supervisor goes on
        if self.view.send(dict(rows=dict(self.rows), failed=dict(self.failed), gone=list(self.gone))):
            self._sent, self._changed, self.gone = now, False, []


def serve(snapshots, ready, out: str, host: str, port: int, targets: bool) -> None:
    """The view process: a LiveView fed by `snapshots` until None comes (or the parent is gone)."""
    try:
        os.nice(NICE)
    except OSError:
        pass
    from poricov.runtime.view.live import LiveView

    try:
        view = LiveView(host, port, period=0.0, targets=targets)
    except Exception as exc:  # the port is taken, the host unknown: the parent says so and goes on
        ready.send(("error", str(exc)))
        return
    ready.send(("ready", view.url))
    ready.close()
    out_dir, looked, parent = Path(out), -1e18, os.getppid()
    try:
        while True:
            try:
                snap = snapshots.get(timeout=MAP_POLL)
            except queue.Empty:
                snap = ...
                if os.getppid() != parent:
                    return
            if snap is None:
                view.poll(force=True)
                return
            if view.builder is None and time.monotonic() - looked >= MAP_POLL:
                looked = time.monotonic()
                _load_map(view, out_dir)
            if snap is not ...:
                view.apply(snap["rows"], snap["failed"], snap["gone"])
                view.poll(force=True)
    finally:
        view.close()


def _load_map(view, out_dir: Path) -> None:
    """The run's map (and World, for the targets) once the agents have it (history.find_map)."""
    from poricov.mapper.reference import load_map
    from poricov.runtime.view.history import find_map, load_run_world, load_scenario_of

    map_path, world_path = find_map(out_dir)
    if map_path is None:
        return
    scenario = load_scenario_of(out_dir)
    cmap = load_map(map_path)
    view.set_map(cmap, scenario, load_run_world(scenario, cmap, world_path) if view.targets else None)
