"""What a long command is doing, on stderr, while a person watches: the phase, its detail, an
ETA when the fraction done is known, and failures as they happen.

On a terminal one line is rewritten in place (at most every `min_interval` seconds); otherwise
(a pipe, a log file, CI) one line per phase and one per failure. Commands pass None instead
with --json. Progress(stage, frac) is also the (stage, frac) callback the mapper and
poricov.runtime.setup.prepare already take. SwarmProgress turns what `poricov run`'s supervisor
hears (poricov.runtime.swarm.supervisor listeners) and the agents' own event logs into phases.
"""
from __future__ import annotations

import json
import sys
import threading
import time
from pathlib import Path
from typing import Callable, TextIO


def _seconds(s: float) -> str:
    s = max(0.0, s)
    return f"{s:.0f} s" if s < 120 else f"{int(s // 60)} min {int(s % 60):02d} s"


class Progress:
    """One job's progress line (module docstring)."""

    def __init__(self, stream: TextIO | None = None, live: bool | None = None, min_interval: float = 0.1,
                 clock: Callable[[], float] = time.monotonic, heartbeat: float | None = 1.0):
        self.stream = sys.stderr if stream is None else stream
        self.live = bool(getattr(self.stream, "isatty", lambda: False)()) if live is None else bool(live)
        self.min_interval, self.clock = min_interval, clock
        self.t0 = clock()
        self.phase: str | None = None
        self.phase_t0 = self.t0
        self._shown = -1e18
        self._width = 0
        self._last: tuple[str, float | None] = ("", None)
        self._lock = threading.RLock()
        # on a terminal, the line is drawn again every `heartbeat` s so the clock moves while a
        # long step (a sparse solve, the distance table) reports nothing
        self._beat: threading.Event | None = None
        if self.live and heartbeat:
            self._beat = threading.Event()
            threading.Thread(target=self._heartbeat, args=(heartbeat,), daemon=True, name="progress").start()

    def _heartbeat(self, every: float) -> None:
        while not self._beat.wait(every):
            with self._lock:
                if self.phase is not None and self._width:
                    self._draw(self.phase, *self._last, self.clock())

    def __call__(self, stage: str, frac: float) -> None:
        self.update(stage, frac=frac)

    def update(self, phase: str, detail: str = "", frac: float | None = None) -> None:
        """Phase `phase` is at `detail`, `frac` of it done (None: unknown)."""
        with self._lock:
            now = self.clock()
            self._last = (detail, frac)
            if phase != self.phase:
                self._end_line()
                self.phase, self.phase_t0 = phase, now
                if not self.live:
                    self._write(self._text(phase, detail, frac if frac is not None and frac >= 1 else None, now) + "\n")
                    return
            if not self.live:
                return
            if now - self._shown < self.min_interval and not (frac is not None and frac >= 1):
                return
            self._draw(phase, detail, frac, now)

    def _draw(self, phase: str, detail: str, frac: float | None, now: float) -> None:
        self._shown = now
        text = self._text(phase, detail, frac, now)
        self._write("\r" + text + " " * max(0, self._width - len(text)))
        self._width = len(text)

    def note(self, text: str) -> None:
        """A line of its own that stays (a failure, a join), on a terminal and off."""
        with self._lock:
            self._end_line()
            self._write(f"  [{_seconds(self.clock() - self.t0):>7}] {text}\n")
            self._shown = -1e18  # the phase line comes back at the next update

    def done(self) -> None:
        """End the last line (call once the job is over)."""
        with self._lock:
            self._end_line()
            self.phase = None

    def _text(self, phase: str, detail: str, frac: float | None, now: float) -> str:
        out = f"  [{_seconds(now - self.t0):>7}] {phase}"
        if detail:
            out += f": {detail}"
        if frac is not None:
            out += f" — {100 * min(max(frac, 0.0), 1.0):5.1f} %"
            spent = now - self.phase_t0
            if 0.01 < frac < 1 and spent > 1.0:
                out += f", ETA {_seconds(spent * (1 - frac) / frac)}"
        return out

    def _end_line(self) -> None:
        if self.live and self._width:
            self._write("\n")
        self._width = 0

    def _write(self, s: str) -> None:
        try:
            self.stream.write(s)
            self.stream.flush()
        except (OSError, ValueError):  # a closed stderr must not stop the job
            pass


# the agents' own log lines that open a phase (poricov.agent.machine, runtime/node/process.py)
PHASE_OF_LOG = {
    "swarm assembled; mapping": "mapping τ",
    "patch map: decomposed": "mapping τ",
    "patch map: τ computed": "World",
    "virtual centre agreed": "plan",
    "covering": "cover",
}


class SwarmProgress:
    """`poricov run`'s progress: a Supervisor listener (listener(kind, **fields) with kind peer,
    metric, fault or tick) that also follows the agents' events.jsonl under <out>/agents/ (read
    every `follow_every` seconds, only what was appended) for the phases the supervisor does not
    hear: starting → mapping τ → World → centre → plan → cover (round, imbalance, max |u|, agents
    alive, ETA); failures and joins as notes."""

    def __init__(self, progress: Progress, out: str | Path, n_agents: int, iterations: int, episodes: int,
                 follow_every: float = 0.5, clock: Callable[[], float] = time.monotonic):
        self.p, self.out = progress, Path(out)
        self.n, self.T, self.K = int(n_agents), int(iterations), int(episodes)
        self.follow_every, self.clock = follow_every, clock
        self.alive: set[int] = set()
        self.ever: set[int] = set()
        self.rows: dict[int, dict] = {}  # agent → its latest cover row
        self.finished: set[int] = set()  # agents that reported their final state
        self.gone: list[int] = []  # tokens gone since the last tick
        self.round = -1
        self.phase = "starting"
        self.detail = ""
        self._offsets: dict[Path, int] = {}
        self._followed = -1e18

    def __call__(self, kind: str, **f) -> None:
        if kind == "peer":
            a, alive = int(f["agent"]), bool(f["alive"])
            if alive:
                if a in self.ever and a not in self.alive:
                    self.p.note(f"agent {a} is back")
                elif self.phase == "cover" and a not in self.ever:
                    self.p.note(f"agent {a} joined")
                self.alive.add(a)
                self.ever.add(a)
            elif a in self.alive:
                self.gone.append(a)  # judged at the next tick: its last Metrics may still be queued
        elif kind == "metric":
            v = f.get("values") or {}
            if "psi" in v and "x" in v:
                self.rows[int(f["agent"])] = v
                self.round = max(self.round, int(f["round"]))
                self._enter("cover")
            elif "psi_final" in v:
                self.finished.add(int(f["agent"]))
            elif "k_star" in v:
                self._enter("cover")
            elif "centre_rounds" in v:
                self._enter("plan")
        elif kind == "tick":
            self._judge_gone()
        elif kind == "fault":
            planned = f" (scheduled for round {f['at_iteration']})" if "at_iteration" in f else ""
            self.p.note(f"fault: {f.get('fault')} of agent(s) {', '.join(map(str, f.get('agents', ())))}"
                        f" at round {f.get('round')}{planned}")
        self._show()

    def _judge_gone(self) -> None:
        """Agents whose token went: failed, unless they had reported their final state (an agent's
        token goes as it exits after its last round)."""
        for a in self.gone:
            if a in self.finished or a not in self.alive:
                continue
            self.alive.discard(a)
            self.rows.pop(a, None)
            at = f" at round {self.round}" if self.round >= 0 else ""
            self.p.note(f"agent {a} failed{at}: its liveliness token is gone ({len(self.alive)} alive)")
        self.gone = []

    _ORDER = ("starting", "mapping τ", "World", "centre", "plan", "cover")

    def _enter(self, phase: str) -> None:
        if self._ORDER.index(phase) > self._ORDER.index(self.phase):
            self.phase = phase

    def _follow(self) -> None:
        """New lines of the agents' event logs: their phase changes."""
        for path in sorted(self.out.glob("agents/*/events.jsonl")):
            try:
                with open(path, "rb") as fh:
                    fh.seek(self._offsets.get(path, 0))
                    data = fh.read()
            except OSError:
                continue
            end = data.rfind(b"\n") + 1  # a torn last line is read next time
            self._offsets[path] = self._offsets.get(path, 0) + end
            for line in data[:end].splitlines():
                try:
                    e = json.loads(line)
                except ValueError:
                    continue
                if e.get("kind") == "map_ready":
                    self._enter("centre")
                elif e.get("kind") == "log" and e.get("text") in PHASE_OF_LOG:
                    self._enter(PHASE_OF_LOG[e["text"]])
                    if e["text"] == "patch map: τ computed" and "rounds" in e:
                        self.detail = f"τ in {e['rounds']} mapping rounds"

    def _show(self) -> None:
        now = self.clock()
        if now - self._followed >= self.follow_every:
            self._followed = now
            self._follow()
        if self.phase == "cover":
            live = [v for a, v in self.rows.items() if a in self.alive] or list(self.rows.values())
            imb = max((float(v.get("imbalance", 1.0)) for v in live), default=float("nan"))
            u = max((float(v.get("u", 0.0)) for v in live), default=float("nan"))
            self.p.update("cover", f"round {max(self.round, 0)}/{self.T}, imbalance {imb:.4f}, max |u| {u:.1e}, "
                                   f"{len(self.alive)} alive", frac=(self.round + 1) / self.T if self.T else None)
        elif self.phase == "starting":
            self.p.update("starting", f"{len(self.alive)}/{self.n} agents alive", frac=len(self.alive) / self.n)
        elif self.phase == "plan":
            self.p.update("plan", f"Algorithm 2, K* = {self.K} episodes")
        else:
            self.p.update(self.phase, self.detail)


def simulate_round_progress(progress: Progress, iterations: int):
    """on_round(t, ids, p, record) for poricov.runtime.sim.simulate: the cover line of each round."""
    def on_round(t, ids, p, rec) -> None:
        progress.update("cover", f"round {t}/{iterations}, imbalance {float(rec.m.max() / rec.m.min()):.4f}, "
                                 f"max |u| {float(rec.u.max()):.1e}, {len(ids)} alive",
                        frac=(t + 1) / iterations if iterations else None)

    return on_round
