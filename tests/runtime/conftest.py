"""Fixtures of the runtime's process tests (helpers: tests.runtime.test_zenoh_helpers)."""
from __future__ import annotations

import pytest

from tests.runtime.test_zenoh_helpers import Procs


@pytest.fixture
def procs():
    """Start processes with procs.agent(...) / procs.popen(...): each is killed (by process group)
    and reaped at teardown, pass or fail."""
    ps = Procs()
    try:
        yield ps
    finally:
        ps.cleanup()
