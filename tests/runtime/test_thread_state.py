"""poricov.runtime.node.thread_state: a Zenoh thread that runs our direct callbacks keeps its Python thread
state between messages. Two real Zenoh sessions in this process on loopback (fixed ports 17640,
17641, multicast off): the subscriber's callbacks run on Zenoh's receiving threads.

A thread state that survives is seen through threading.local, whose values live in the thread
state: a value set in one callback is there in the next one on that thread only if the state was
kept."""
from __future__ import annotations

import json
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from poricov.runtime.node.thread_state import THREAD_STATES, ThreadStates
from poricov.runtime.node.session import LOOPBACK_CONFIG, ZenohLink, load_config, loopback_endpoint
from tests.runtime.test_zenoh_helpers import time_limit, wait_for

N = 200


def _pair(port_a: int, port_b: int):
    a = ZenohLink(load_config(LOOPBACK_CONFIG, listen=[loopback_endpoint(port_a)], multicast=False))
    b = ZenohLink(load_config(LOOPBACK_CONFIG, listen=[loopback_endpoint(port_b)],
                              connect=[loopback_endpoint(port_a)], multicast=False))
    return a, b


def _deliver(pub: ZenohLink, key: str, got: list, what: str) -> None:
    """Put until the subscriber hears one (routes up), then N more, one at a time."""
    wait_for(lambda: pub.put(key, b"warm") or got, 20, f"{what}: a first sample")
    start = len(got)
    for k in range(N):
        pub.put(key, k.to_bytes(4, "little"))
        wait_for(lambda: len(got) > start + k, 10, f"{what}: sample {k}")


def _seen_before(records) -> list[bool]:
    """For each callback after a thread's first: did it find the value its thread set before?"""
    first: set[int] = set()
    out = []
    for ident, seen in records:
        if ident in first:
            out.append(seen)
        first.add(ident)
    return out


def test_a_zenoh_thread_keeps_its_python_state_between_direct_callbacks():
    with time_limit(60):
        a, b = _pair(17640, 17641)
        try:
            local, records = threading.local(), []

            def on_bytes(_key, _data):
                records.append((threading.get_ident(), getattr(local, "seen", False)))
                local.seen = True

            assert b.direct_callbacks and THREAD_STATES.available
            b.subscribe("poricov/ts/x", on_bytes)
            _deliver(a, "poricov/ts/x", records, "direct callbacks")
        finally:
            b.close()
            a.close()
        later = _seen_before(records)
        assert len(records) > N and len(later) >= N // 2
        assert all(later), f"{later.count(False)} of {len(later)} callbacks started on a fresh thread state"
        assert threading.get_ident() not in {i for i, _ in records}  # they did run on Zenoh's threads


BARE = """
import json, sys, threading, zenoh
sys.path.insert(0, sys.argv[1])
from tests.runtime.test_thread_state import _deliver, _pair
a, b = _pair(17642, 17643)
local, records = threading.local(), []
def listener(_sample):
    records.append((threading.get_ident(), getattr(local, "seen", False)))
    local.seen = True
sub = b.session.declare_subscriber("poricov/ts/y", zenoh.handlers.Callback(listener, indirect=False),
                                   allowed_origin=zenoh.Locality.REMOTE)
try:
    _deliver(a, "poricov/ts/y", records, "bare callbacks")
finally:
    b.close()
    a.close()
print(json.dumps(records))
"""


def test_without_keeping_a_direct_callback_starts_on_a_fresh_thread_state():
    """Why the module exists (zenoh-python/pyo3 behaviour): a bare direct callback gets a new thread
    state per message. In a fresh process (Zenoh's threads are shared by every session of a process,
    and this one's are kept by the test above). If a zenoh release stops doing this, this test says
    keep() is no longer needed."""
    repo = Path(__file__).resolve().parents[2]
    run = subprocess.run([sys.executable, "-c", BARE, str(repo)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stderr[-2000:]
    records = [tuple(r) for r in json.loads(run.stdout.strip().splitlines()[-1])]
    later = _seen_before(records)
    assert len(records) > N and len(later) >= N // 2 and not any(later)


def test_keep_marks_a_thread_once():
    states = ThreadStates()
    assert [states.keep() for _ in range(3)] == [True, False, False]


def test_a_new_thread_that_reuses_an_ident_is_not_taken_for_a_kept_one():
    """glibc recycles the pthread of a joined thread, so a new thread often has a dead one's ident:
    in the full test suite a Zenoh thread was once never kept because its ident had been seen.
    The mark lives in the thread state, so a new thread is new."""
    states = ThreadStates()
    got = []

    def body():
        got.append((threading.get_ident(), states.keep(), states.keep()))

    for _ in range(20):  # until a thread re-uses the ident of the one before (the first try, here)
        t = threading.Thread(target=body)
        t.start()
        t.join(5)
        if len(got) >= 2 and got[-1][0] == got[-2][0]:
            break
    else:
        pytest.skip("no thread re-used an ident in 20 tries: the case cannot be made here")
    assert all((first, again) == (True, False) for _i, first, again in got)  # each marked anew


def test_keep_on_a_python_thread_only_marks_it():
    states = ThreadStates()
    done = []

    def body():
        done.append((threading.get_ident(), states.keep(), states.keep()))

    t = threading.Thread(target=body)
    t.start()
    t.join(5)
    (ident, first, again), = done
    assert (first, again) == (True, False) and ident != threading.get_ident()
