"""The live view: a Foxglove WebSocket server (foxglove-sdk, default ws://127.0.0.1:8765) showing
the swarm while it runs, on the channels of poricov.runtime.view.foxglove_log.

LiveView holds the latest state of every agent and draws it at most every `period` seconds: a
failed agent turns grey at its last position and drops out of the ring, a joiner appears with
its first row. `poricov simulate --view` feeds it every round (on_round) in its own process;
`poricov run --view` runs it in a process of its own at the lowest priority, fed by the
supervisor (poricov.runtime.view.live_run). Output only: nothing it does reaches the agents.
"""
from __future__ import annotations

import threading
import time

import foxglove
import numpy as np
from foxglove import Context
from foxglove.websocket import ServerListener

from poricov.runtime.view.centroids import CentroidTracker
from poricov.runtime.view.foxglove_log import ViewChannels
from poricov.runtime.view.scene import SceneBuilder, Snapshot

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8765
PERIOD = 0.2  # seconds between two drawn scenes
MAP_POLL = 1.0  # seconds between two looks for the run's map


def parse_address(value: str | None) -> tuple[str, int]:
    """HOST:PORT, :PORT, PORT or None (the default) → (host, port)."""
    if not value:
        return DEFAULT_HOST, DEFAULT_PORT
    host, _, port = value.rpartition(":") if ":" in value else ("", "", value)
    try:
        return host or DEFAULT_HOST, int(port)
    except ValueError:
        raise ValueError(f"--view {value!r}: give HOST:PORT, e.g. 127.0.0.1:8765.") from None


class _Subscriptions(ServerListener):
    """A viewer subscribing to a surface topic asks for the static scene again (it was logged
    before that viewer came). Runs on the server's thread: sets a flag."""

    def __init__(self, flag: threading.Event):
        self.flag = flag

    def on_subscribe(self, client, channel) -> None:
        if channel.topic.endswith("/surface") or channel.topic == "/tf":
            self.flag.set()


class LiveView:
    """The server and the latest state (module docstring). set_map() before anything is drawn."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, period: float = PERIOD,
                 targets: bool = True, clock=time.monotonic):
        self.context = Context()
        self.resend = threading.Event()
        self.server = foxglove.start_server(name="poricov", host=host, port=port, context=self.context,
                                            server_listener=_Subscriptions(self.resend))
        self.host = host
        self.channels = ViewChannels(self.context)
        self.period, self.targets, self.clock = period, targets, clock
        self.builder: SceneBuilder | None = None
        self.tracker: CentroidTracker | None = None
        self.rows: dict[int, dict] = {}  # agent → latest cover row (psi, m, u, J, x, y, round)
        self.alive: set[int] = set()
        self.failed: dict[int, np.ndarray] = {}  # agent → last p̂
        self.gone: list[int] = []  # failed since the last drawing
        self._drawn = -1e18
        self.scenes = 0

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.server.port}"

    def set_map(self, cmap, scenario, world=None) -> None:
        self.builder = SceneBuilder(cmap, scenario, rho_hat=None if world is None else world.rho_hat)
        self.tracker = CentroidTracker(world) if self.targets and world is not None else None
        self.resend.set()

    # -- what happens ------------------------------------------------------------------------
    def row(self, agent: int, round: int, values: dict) -> None:
        self.rows[int(agent)] = dict(values, round=int(round))
        self.alive.add(int(agent))
        self.failed.pop(int(agent), None)

    def left(self, agent: int) -> None:
        a = int(agent)
        self.alive.discard(a)
        last = self.rows.pop(a, None)
        if last is not None:
            self.failed[a] = np.array([float(last["x"]), float(last["y"])])
            self.gone.append(a)

    def apply(self, rows: dict[int, dict], failed: dict[int, tuple[float, float]], gone) -> None:
        """Take over a whole state: the live agents' latest rows, the failed agents' last p̂ and
        who failed since the last one (poricov.runtime.view.live_run's snapshots)."""
        self.rows = {int(a): dict(r) for a, r in rows.items()}
        self.alive = set(self.rows)
        self.failed = {int(a): np.asarray(q, float) for a, q in failed.items()}
        self.gone += [int(a) for a in gone]

    def on_round(self, t, ids, p, rec) -> None:
        """poricov.runtime.sim.simulate's on_round: round t's exact state."""
        for a in set(self.rows) - set(ids):
            self.left(a)
        for k, a in enumerate(ids):
            self.row(a, t, dict(psi=float(rec.psi[k]), m=float(rec.m[k]), u=float(rec.u[k]), J=None,
                                x=float(p[k][0]), y=float(p[k][1])))
        self.poll()

    # -- drawing -----------------------------------------------------------------------------
    def poll(self, force: bool = False) -> bool:
        """Draw the latest state if `period` has passed (or force); True if drawn."""
        now = self.clock()
        if self.builder is None or (not force and now - self._drawn < self.period):
            return False
        self._drawn = now
        stamp = time.time_ns()
        if self.resend.is_set():
            self.resend.clear()
            self.channels.log_static(self.builder.surfaces(), stamp)
        ids = tuple(sorted(a for a in self.rows if a in self.alive))
        if not ids:
            return False
        v = [self.rows[a] for a in ids]
        psi = np.array([float(r["psi"]) for r in v])
        p = np.array([[float(r["x"]), float(r["y"])] for r in v])
        t = max(int(r["round"]) for r in v)
        c = None
        if self.tracker is not None:
            try:
                c = self.tracker(ids, psi, p)
            except ValueError:
                c = None
        try:  # rows of different rounds can put the phases out of ring order for a moment
            scene = self.builder.scene(Snapshot(t, ids, psi, p, c, dict(self.failed)))
        except ValueError:
            return False
        self.channels.log_scene(scene, stamp)
        m = np.array([float(r["m"]) for r in v])
        u = np.array([float(r["u"]) for r in v])
        cost = {a: (None if r.get("J") is None else float(r["J"])) for a, r in zip(ids, v)}
        J = sum(c for c in cost.values() if c is not None)
        self.channels.log_numbers(t, ids, m, u, psi, p, J, cost.get, float(m.sum()) / len(ids), stamp, self.gone)
        for a in self.gone:
            self.channels.log_text(f"round {t}: agent {a} failed", stamp)
        self.gone = []
        self.scenes += 1
        return True

    def close(self) -> None:
        self.server.stop()
