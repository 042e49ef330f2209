"""run.mcap of a run directory: every cover round's scene of S and Ξ and its time series
(poricov.runtime.view.foxglove_log's channels), rebuilt after the fact from the agents' row logs
(poricov.runtime.view.history). Messages are stamped with the wall clock at which each round
completed, so a viewer plays the run at the pace it ran."""
from __future__ import annotations

import os
import time
from collections import defaultdict
from pathlib import Path

import foxglove
from foxglove import Context
from foxglove.messages import LogLevel

from poricov.runtime.view.centroids import CentroidTracker
from poricov.runtime.view.foxglove_log import ViewChannels
from poricov.runtime.view.history import RunHistory, load_history
from poricov.runtime.view.scene import SceneBuilder

MCAP_FILE = "run.mcap"
PROFILE = "poricov"


def round_times_ns(history: RunHistory) -> list[int]:
    """Log time of round 0 … T−1 and of the end (T + 1 values, strictly increasing, ns)."""
    t = [int(round(s * 1e9)) for s in history.round_t]
    if not t:
        t = [time.time_ns()]
    steps = [b - a for a, b in zip(t[:-1], t[1:]) if b > a]
    step = sorted(steps)[len(steps) // 2] if steps else 50_000_000
    t.append(t[-1] + step)
    for k in range(1, len(t)):
        t[k] = max(t[k], t[k - 1] + 1)
    return t


def write_recording(run_dir: str | Path, path: str | Path | None = None, history: RunHistory | None = None,
                    targets: bool = True, progress=None) -> dict:
    """Write <run_dir>/run.mcap (or `path`), atomically; returns path, rounds, scenes (per frame),
    targets, centroid_searches, seconds. targets: the sectors' centroids (needs the run's World;
    skipped without it). progress(stage, frac) as the other long jobs."""
    t0 = time.monotonic()
    run_dir = Path(run_dir)
    h = history if history is not None else load_history(run_dir)
    path = Path(path) if path is not None else run_dir / MCAP_FILE
    builder = SceneBuilder(h.cmap, h.scenario, rho_hat=None if h.world is None else h.world.rho_hat)
    tracker = CentroidTracker(h.world) if targets and h.world is not None else None
    times = round_times_ns(h)
    tmp = path.with_name(path.name + ".tmp")
    context = Context()
    scenes = 0
    with foxglove.open_mcap(tmp, allow_overwrite=True, context=context,
                            writer_options=foxglove.mcap.MCAPWriteOptions(profile=PROFILE)) as writer:
        ch = ViewChannels(context)
        writer.write_metadata("poricov", {"scenario": h.scenario.name, "rounds": str(h.rounds),
                                          "agents": str(h.scenario.agents), "run_dir": str(run_dir.resolve())})
        ch.log_static(builder.surfaces(), times[0] - 1)
        changes = defaultdict(list)
        for t, kind, ids in h.changes():
            changes[t].append((kind, ids))
        for snap in h.snapshots(tracker):
            t = snap.round
            ch.log_scene(builder.scene(snap), times[t])
            scenes += 1
            for kind, ids in changes.get(t, ()):
                who = ", ".join(map(str, ids))
                ch.log_text(f"round {t}: agent{'s' if len(ids) > 1 else ''} {who} {kind}", times[t],
                            LogLevel.Warning if kind == "failed" else LogLevel.Info)
            if t < h.rounds:
                rec = h.trace.records[t]
                gone = [a for kind, ids in changes.get(t, ()) if kind == "failed" for a in ids]
                ch.log_numbers(t, snap.ids, rec.m, rec.u, rec.psi, snap.p, rec.cost,
                               lambda a, t=t: h.agent_cost.get((t, a)), float(sum(rec.m)) / len(snap.ids),
                               times[t], gone)
            if progress and t % 50 == 0:
                progress("recording run.mcap", (t + 1) / (h.rounds + 1))
    os.replace(tmp, path)
    if progress:
        progress("recording run.mcap", 1.0)
    return dict(path=str(path), rounds=h.rounds, scenes=scenes, targets=tracker is not None,
                centroid_searches=0 if tracker is None else tracker.searches, seconds=time.monotonic() - t0)
