"""The patch pipeline's script (poricov.mapper.patches.algorithm3.map_surface) run between the agents:
ordinary sequential code run as a coroutine — a worker thread that runs only while the map phase
waits for it and hands every exchange back as a request (one thread runs at a time, nothing reads a
clock) — and the Exchange through which the script's all-gathers become those requests."""
from __future__ import annotations

import queue
import threading
from typing import Callable


class _Abort(BaseException):
    """Raised inside the worker to end an abandoned script (a restart)."""


class ScriptCoroutine:
    """fn(suspend) run in a worker thread that runs only between resume() and its next suspend."""

    def __init__(self, fn: Callable):
        self._fn = fn
        self._to_worker: queue.Queue = queue.Queue()
        self._to_main: queue.Queue = queue.Queue()
        self._thread = threading.Thread(target=self._run, name="patch-map-script", daemon=True)
        self.finished = False

    def _run(self):
        try:
            if self._to_worker.get()[0] == "abort":
                return
            self._to_main.put(("done", self._fn(self._suspend)))
        except _Abort:
            pass
        except BaseException as exc:  # noqa: BLE001 — handed to the machine's thread
            self._to_main.put(("error", exc))

    def _suspend(self, request):
        self._to_main.put(("wait", request))
        cmd = self._to_worker.get()
        if cmd[0] == "abort":
            raise _Abort()
        return cmd[1]

    def start(self):
        self._thread.start()
        return self.resume(None)

    def resume(self, value):
        self._to_worker.put(("go", value))
        out = self._to_main.get()
        if out[0] != "wait":
            self.finished = True
        if out[0] == "error":
            raise out[1]
        return out

    def abort(self):
        if not self.finished and self._thread.is_alive():
            self._to_worker.put(("abort",))
            self._thread.join(timeout=5.0)
        self.finished = True


class NetExchange:
    """poricov.mapper.patches.algorithm3.Exchange over the swarm: every call suspends the script."""

    virtual = None

    def __init__(self, owner_of_patch: dict[int, int], me: int, suspend: Callable):
        self._owner = owner_of_patch
        self._me = me
        self._suspend = suspend

    def owns(self, patch: int) -> bool:
        return self._owner[int(patch)] == self._me

    def _slot_owner(self, owners, slot):
        return self._owner[int(owners[slot])]

    def exchange(self, stage, messages, slots, owners, rounds=1):
        from poricov.mapper.patches.messages import sorted_by_sender

        mine: dict[int, list] = {}
        for m in messages:
            s = int(getattr(m, "sender", getattr(m, "receiver", -1)))
            mine.setdefault(s, []).append(m)
        expect = {int(s): self._slot_owner(owners, s) for s in slots}
        got = self._suspend((stage, mine, expect))
        return sorted_by_sender([r for s in sorted(got) for r in got[s]])

    def replicate(self, stage, blocks, slots, owners):
        expect = {int(s): self._slot_owner(owners, s) for s in slots}
        got = self._suspend((stage, {int(b.sender): [b] for b in blocks}, expect))
        return {s: recs[0].values for s, recs in got.items()}

    def local_only(self, stage, messages, rounds=1):
        from poricov.mapper.patches.messages import sorted_by_sender

        return sorted_by_sender(messages)
