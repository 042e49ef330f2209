"""Helpers for the runtime's process tests (no tests here): bounded time, real processes, cleanup.

Every test that uses the `procs` fixture (tests/runtime/conftest.py: a Procs) gets each process
it started killed (by process group) and reaped at teardown, pass or fail; `time_limit` bounds a
whole test with SIGALRM.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import pytest

from tests.paths import REPO

LOOPBACK = str(REPO / "deploy" / "zenoh" / "loopback.json5")


class TimeLimitExceeded(Exception):
    pass


@contextmanager
def time_limit(seconds: float):
    """Raise TimeLimitExceeded in the main thread after `seconds` (our own pytest-timeout)."""
    def on_alarm(_signum, _frame):
        raise TimeLimitExceeded(f"test exceeded {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.setitimer(signal.ITIMER_REAL, seconds)
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGALRM, old)


class Procs:
    """Start processes in their own groups; kill and reap all of them at the end."""

    def __init__(self):
        self.started: list[subprocess.Popen] = []

    def agent(self, out: Path, swarm: str, agent_id: int, port: int, peers: list[int], machine: str,
              **options) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "poricov.runtime.node.process", "--swarm", swarm, "--id", str(agent_id),
               "--zenoh-config", LOOPBACK, "--listen", f"tcp/127.0.0.1:{port}", "--out", str(out),
               "--machine", machine]
        for p in peers:
            cmd += ["--connect", f"tcp/127.0.0.1:{p}"]
        for k, v in options.items():
            cmd += ["--option", f"{k}={v}"]
        return self.popen(cmd, stdout=subprocess.DEVNULL, stderr=open(Path(out).parent / f"stderr-{agent_id}.log", "wb"))

    def popen(self, cmd, **kw) -> subprocess.Popen:
        env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
        p = subprocess.Popen(cmd, cwd=str(REPO), env=env, start_new_session=True, stdin=subprocess.DEVNULL, **kw)
        self.started.append(p)
        return p

    def cleanup(self):
        for p in self.started:
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            p.wait(timeout=10)


def events(path: Path) -> list[dict]:
    if not Path(path).exists():
        return []
    out = []
    for line in Path(path).read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            pass
    return out


def wait_for(predicate, timeout: float, what: str, period: float = 0.02):
    """Poll predicate() until truthy (returned) or fail the test after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        v = predicate()
        if v:
            return v
        time.sleep(period)
    pytest.fail(f"timed out after {timeout} s waiting for {what}")


def find_log(path: Path, text: str, **fields) -> dict | None:
    for e in events(path):
        if e.get("kind") == "log" and e.get("text") == text and all(e.get(k) == v for k, v in fields.items()):
            return e
    return None


def swarm_processes(swarm: str) -> list[int]:
    """Pids of live (non-zombie) processes whose command line names this swarm — a /proc scan."""
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            argv = (d / "cmdline").read_bytes().split(b"\0")
            state = (d / "stat").read_text().rsplit(")", 1)[1].split()[0]
        except (FileNotFoundError, ProcessLookupError, PermissionError):
            continue
        if state != "Z" and b"--swarm" in argv and swarm.encode() in argv:
            pids.append(int(d.name))
    return pids
