"""What a long command is doing, on stderr, while a person watches: the phase, its detail, an
ETA when the fraction done is known, and failures as they happen.

On a terminal one line is rewritten in place (at most every `min_interval` seconds); otherwise
(a pipe, a log file, CI) one line per phase and one per failure. Commands pass None instead
with --json. Progress(stage, frac) is also the (stage, frac) callback the mapper and
poricov.runtime.setup.prepare already take. SwarmProgress turns what `poricov run`'s supervisor
hears (poricov.runtime.swarm.supervisor listeners) and the agents' own event logs into phases.
Steps is a job of k of n steps (chaos cases, benchmark runs), one phase each, with the whole
job's ETA; FaultProgress follows a swarm under a chaos schedule (`poricov chaos`, `poricov nemesis`).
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
        self._drawn: tuple[str, float | None] | None = None  # (detail, frac) drawn last
        self._width = 0
        self._last: tuple[str, float | None] = ("", None)
        self._since: float | None = None  # where the ETA's fraction is counted from (None: the phase's start)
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

    def update(self, phase: str, detail: str = "", frac: float | None = None, since: float | None = None) -> None:
        """Phase `phase` is at `detail`, `frac` of it done (None: unknown). since: the clock
        reading `frac` counts from when it is a whole job's, begun before this phase (Steps);
        off a terminal the phase's line then shows it and its ETA too."""
        with self._lock:
            now = self.clock()
            self._last, self._since = (detail, frac), since
            if phase != self.phase:
                self._end_line()
                self.phase, self.phase_t0 = phase, now
                if not self.live:
                    shown = frac if frac is not None and (frac >= 1 or since is not None) else None
                    self._write(self._text(phase, detail, shown, now) + "\n")
                    return
            if not self.live:
                return
            done = frac is not None and frac >= 1 and (detail, frac) != self._drawn  # drawn at once, once
            if now - self._shown < self.min_interval and not done:
                return
            self._draw(phase, detail, frac, now)

    def _draw(self, phase: str, detail: str, frac: float | None, now: float) -> None:
        self._shown, self._drawn = now, (detail, frac)
        text = self._text(phase, detail, frac, now)
        self._write("\r" + text + " " * max(0, self._width - len(text)))
        self._width = len(text)

    def note(self, text: str) -> None:
        """A line of its own that stays (a failure, a join), on a terminal and off."""
        with self._lock:
            self._end_line()
            self._write(f"  [{_seconds(self.clock() - self.t0):>7}] {text}\n")
            self._shown = -1e18  # the phase line comes back at the next update

    def echo(self, text: str, file: TextIO | None = None) -> None:
        """A line of the command's own output (a table row, on stdout by default) that does not
        tear the progress line: that line is ended first and comes back at the next update."""
        with self._lock:
            self._end_line()
            try:
                print(text, file=sys.stdout if file is None else file, flush=True)
            except (OSError, ValueError):
                pass
            self._shown = -1e18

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
            spent = now - (self.phase_t0 if self._since is None else self._since)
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


class Steps:
    """A job of n steps (chaos cases, benchmark runs) on a Progress: step k is a phase of its own,
    "<job> k/n, <name>", so off a terminal each step has its line; the fraction is the job's (the
    steps done plus the running one's share, when it tells it), counted from the first step's
    start, so the ETA is the whole job's. end() notes a step's result or failure."""

    def __init__(self, progress: Progress, job: str, n: int):
        self.p, self.job, self.n = progress, job, max(1, int(n))
        self.k = 0  # steps ended
        self.name = ""
        self.t0: float | None = None
        self.failures = 0

    @property
    def label(self) -> str:
        return f"{self.job} {self.k + 1}/{self.n}, {self.name}"

    def start(self, name: str, detail: str = "") -> None:
        if self.t0 is None:
            self.t0 = self.p.clock()
        self.name = name
        self.update(detail)

    def update(self, detail: str = "", frac: float | None = None) -> None:
        """The running step is at `detail`, `frac` of it done (None: unknown)."""
        share = 0.0 if frac is None else min(max(float(frac), 0.0), 1.0)
        self.p.update(self.label, detail, frac=min(1.0, (self.k + share) / self.n), since=self.t0)

    def end(self, result: str = "", failure: str | None = None) -> None:
        """The running step is over: a note with its failure (counted) or its result, if any."""
        label = self.label
        self.k += 1
        if failure:
            self.failures += 1
            self.p.note(f"FAILED {label}: {failure}")
        elif result:
            self.p.note(f"{label}: {result}")


def fault_text(f) -> str:
    """One chaos fault (poricov.runtime.chaos.faults.ChaosFault) in a few words."""
    if f.kind == "partition":
        who = " into " + " | ".join(",".join(map(str, g)) for g in f.groups)
    else:
        who = f" of agent(s) {', '.join(map(str, f.agents))}" if f.agents else ""
    s = f.settings if f.kind == "net" else None
    what = "" if s is None else f" (loss {100 * s.loss:g} %, delay {1e3 * s.delay_s:g} ms)"
    if f.kind == "garbage":
        what = f" ({f.rate:g}/s)" if f.rate else f" ({f.count:,} on every key)"
    return f"{f.kind}{who}{what}" + (f" for {f.duration_s:g} s" if f.duration_s else "")


class FaultProgress(SwarmProgress):
    """SwarmProgress's watch of a swarm under a chaos schedule (a listener of
    poricov.runtime.chaos.faults.ChaosSupervisor): its notes (an agent failed, back, joined), one
    for each fault of `faults` (ChaosFault) as it fires and as it is undone, and the line drawn by
    draw(self) — a chaos case's step, the nemesis' clock. seen_round(r) for a supervisor that is not
    in this process (its rounds read from its log)."""

    def __init__(self, progress: Progress, faults, n_agents: int, iterations: int,
                 draw: Callable[["FaultProgress"], None]):
        super().__init__(progress, ".", n_agents, iterations, episodes=0)
        self.faults, self.draw = list(faults), draw
        self._told: set[tuple[int, str]] = set()

    def seen_round(self, r: int) -> None:
        self.round = max(self.round, int(r))
        self._show()

    @property
    def fired(self) -> int:
        return sum(1 for f in self.faults if f.fired_wall is not None)

    def _show(self) -> None:
        for f in self.faults:
            if f.fired_wall is not None and (id(f), "fired") not in self._told:
                self._told.add((id(f), "fired"))
                when = "from the start" if f.fired_round == -1 else f"at round {f.fired_round}"
                self.p.note(f"fault: {fault_text(f)} {when}")
            if f.undone_wall is not None and (id(f), "undone") not in self._told:
                self._told.add((id(f), "undone"))
                self.p.note(f"fault over: {fault_text(f)}, at round {max(self.round, 0)}")
        self.draw(self)


class RoundWatch:
    """A Supervisor listener for a benchmark's swarm: its highest cover round of `iterations` and
    its live agents, drawn on `step` (a Steps) at each tick only — a round's messages are counted,
    never drawn, so the swarm measured pays next to nothing. `stage` (settable) heads the detail."""

    def __init__(self, step: Steps, iterations: int, stage: str = ""):
        self.step, self.T, self.stage = step, int(iterations), stage
        self.round = -1
        self.alive: set[int] = set()

    def __call__(self, kind: str, **f) -> None:
        if kind == "metric" and "psi" in (f.get("values") or {}):
            self.round = max(self.round, int(f["round"]))
        elif kind == "peer":
            (self.alive.add if f.get("alive") else self.alive.discard)(int(f["agent"]))
        elif kind == "tick":
            head = f"{self.stage}: " if self.stage else ""
            if self.round < 0:
                self.step.update(f"{head}{len(self.alive)} agents alive")
            else:
                self.step.update(f"{head}round {self.round}/{self.T}, {len(self.alive)} alive",
                                 frac=(self.round + 1) / self.T if self.T else None)
