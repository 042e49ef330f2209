"""Forked worker processes for the World's build: a poricov.agent.segments.Runner.

fork_runner(w)(fn, jobs) computes fn(job) for every job and returns the results in job order: the
first share of the jobs here, the others in w − 1 forked children, one contiguous share each, whose
results come back pickled through a pipe. The World's jobs (segment chunks, blocks of
distance-table rows) do not depend on each other nor on where they run, so the World is the same
bit for bit for every w.

Fork only before this process opens a Zenoh session (DESIGN §4): a child runs numpy and scipy on
what it inherited, writes its results and leaves by os._exit, touching nothing else.
"""
from __future__ import annotations

import os
import pickle
import signal
import traceback
from typing import Any, Callable, Sequence

from poricov.agent.segments import Runner, serial_runner


def fork_runner(workers: int) -> Runner:
    """A Runner over `workers` processes (this one and workers − 1 forked); serial for ≤ 1."""
    workers = max(1, int(workers))
    if workers == 1:
        return serial_runner
    return lambda fn, jobs: fork_map(fn, jobs, workers)


def fork_map(fn: Callable[[Any], Any], jobs: Sequence[Any], workers: int) -> list:
    """[fn(j) for j in jobs], the jobs cut into `workers` contiguous shares, all but the first run
    by forked children. A child's failure raises RuntimeError here with its traceback."""
    jobs = list(jobs)
    n = len(jobs)
    w = max(1, min(int(workers), n))
    if w == 1:
        return [fn(j) for j in jobs]
    bounds = [(i * n // w, (i + 1) * n // w) for i in range(w)]
    children: list[tuple[int, int]] = []
    try:
        for lo, hi in bounds[1:]:
            read_fd, write_fd = os.pipe()
            pid = os.fork()
            if pid == 0:
                os.close(read_fd)
                _child(fn, jobs[lo:hi], write_fd)
            os.close(write_fd)
            children.append((pid, read_fd))
        lo, hi = bounds[0]
        results = [fn(j) for j in jobs[lo:hi]]
        failures = []
        while children:
            pid, read_fd = children[0]
            with os.fdopen(read_fd, "rb") as f:
                data = f.read()
            _, status = os.waitpid(pid, 0)
            children.pop(0)
            ok, payload = pickle.loads(data) if data else (False, f"worker {pid} died (wait status {status})")
            if ok:
                results.extend(payload)
            else:
                failures.append(payload)
        if failures:
            raise RuntimeError("a World build worker failed:\n" + failures[0])
        return results
    finally:
        for pid, read_fd in children:  # only after an error here: stop and reap the rest
            try:
                os.close(read_fd)
            except OSError:
                pass
            try:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
            except (ProcessLookupError, ChildProcessError):
                pass


def _child(fn, jobs, write_fd: int) -> None:
    code = 0
    try:
        data = pickle.dumps((True, [fn(j) for j in jobs]), protocol=pickle.HIGHEST_PROTOCOL)
    except BaseException:  # noqa: BLE001 - reported to the parent, which raises
        data, code = pickle.dumps((False, traceback.format_exc())), 1
    try:
        with os.fdopen(write_fd, "wb") as f:
            f.write(data)
    finally:
        os._exit(code)
