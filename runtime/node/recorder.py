"""A run directory: events.jsonl (one JSON object per event or metric), report.json, figures/.

Lines are flushed as written, so whatever a killed process managed to record is on disk.
Thread-safe: the driver, the supervisor's watcher and Zenoh-fed counters may all write.
"""
from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path
from typing import Any


def to_jsonable(x: Any) -> Any:
    """numpy arrays/scalars, dataclasses, tuples, sets, non-finite floats → plain JSON values."""
    if x is None or isinstance(x, (bool, int, str)):
        return x
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): to_jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in (sorted(x) if isinstance(x, (set, frozenset)) else x)]
    if hasattr(x, "tolist"):
        return to_jsonable(x.tolist())
    if hasattr(x, "__dataclass_fields__"):
        return {"type": type(x).__name__, **{k: to_jsonable(getattr(x, k)) for k in x.__dataclass_fields__}}
    if isinstance(x, bytes):
        return x.hex()
    return repr(x)


class Recorder:
    """Writes one run directory. `source` tags every line (e.g. "supervisor", "agent-3")."""

    def __init__(self, out: str | Path, source: str = "run", clock=time.time):
        self.dir = Path(out)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.figures = self.dir / "figures"
        self.source = source
        self.clock = clock
        self._lock = threading.Lock()
        self._fh = open(self.dir / "events.jsonl", "a", buffering=1, encoding="utf-8")

    @property
    def events_path(self) -> Path:
        return self.dir / "events.jsonl"

    def event(self, kind: str, /, **fields: Any) -> None:
        line = json.dumps({"t": self.clock(), "src": self.source, "kind": kind, **to_jsonable(fields)})
        with self._lock:
            if not self._fh.closed:
                self._fh.write(line + "\n")

    def log(self, level: str, text: str, /, **fields: Any) -> None:
        self.event("log", level=level, text=text, **fields)

    def metric(self, name: str, value: Any, /, **fields: Any) -> None:
        self.event("metric", name=name, value=value, **fields)

    def write_report(self, report: dict, name: str = "report.json") -> Path:
        path = self.dir / name
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(to_jsonable(report), indent=2) + "\n")
        tmp.replace(path)  # atomic: a reader never sees half a report
        return path

    def figures_dir(self) -> Path:
        self.figures.mkdir(parents=True, exist_ok=True)
        return self.figures

    def close(self) -> None:
        with self._lock:
            if not self._fh.closed:
                self._fh.close()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def read_events(path: str | Path) -> list[dict]:
    """All complete lines of an events.jsonl (a torn last line, from a SIGKILL, is skipped)."""
    out = []
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out
