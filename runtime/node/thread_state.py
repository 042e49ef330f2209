"""Keep a Python thread state on each Zenoh thread that runs our callbacks.

Zenoh calls a direct callback (handlers.Callback(..., indirect=False)) on its own receiving
threads, which Python did not create. For every call pyo3 takes the GIL with PyGILState_Ensure
and gives it back with PyGILState_Release, and on such a thread that pair creates a new
PyThreadState and deletes it again: per message, a fresh thread state and a 16 KiB frame stack
mapped (mmap) and unmapped (munmap). The munmap of a multi-threaded process makes the kernel
flush the TLB of every core running one of its threads (an inter-processor interrupt), and the
next callback starts on cold state. strace of a covering 2-agent agent: one mmap + munmap pair
per round, in the callback that delivers the peer's state; the baseline (no Python callback) has
none. bench-runtime, with and without it in turns: 107 µs less overhead per round with it.

`ThreadStates.keep()`, called first thing in a callback, takes one extra PyGILState_Ensure on a
thread the first time it runs there. pyo3's Release then brings the thread's count back to 1,
not 0: the thread state survives, and later callbacks on that thread re-use it (Ensure finds it
and only re-takes the GIL). The states kept are one per Zenoh receiving thread — a fixed pool —
and are freed with the interpreter. Threads Python created (the main thread, threading.Thread,
zenoh's indirect-callback threads) keep their state anyway and are skipped.
"""
from __future__ import annotations

import threading

try:
    import ctypes

    _ensure = ctypes.pythonapi.PyGILState_Ensure
except (ImportError, AttributeError):  # a build without ctypes or pythonapi: callbacks just cost more
    _ensure = None


class ThreadStates:
    """Keeps the Python thread state of the threads it is called on (one instance per process is enough)."""

    def __init__(self) -> None:
        # The mark lives in the thread state itself (threading.local is per PyThreadState), so a
        # state pyo3 just created has none, and a new thread that re-uses a dead one's ident
        # (glibc recycles pthreads) is not taken for a kept one.
        self._mark = threading.local()

    @property
    def available(self) -> bool:
        return _ensure is not None

    def keep(self) -> bool:
        """Keep the calling thread's Python thread state from now on (the GIL must be held: call it
        from inside a callback). True the first time on a thread state, then a no-op (False); on
        Python's own threads it only marks them."""
        mark = self._mark
        if _ensure is None or getattr(mark, "kept", False):
            return False
        if isinstance(threading.current_thread(), threading._DummyThread):  # not started by Python
            _ensure()  # never released: pyo3's Release leaves the count at 1 and the state alive
        mark.kept = True  # (a thread Python started keeps its state anyway)
        return True


THREAD_STATES = ThreadStates()
"""The process's one instance (poricov.runtime.node.session's direct callbacks use it)."""
