"""A process seen from /proc (Linux): whether it still runs, and its memory — resident set, its
peak, and the proportional share.

RSS counts shared pages in full in every process (the memory-mapped distance table, shared
libraries); PSS divides each shared page by the number of processes mapping it, so the PSS of
the agents adds up to what the swarm really uses.
"""
from __future__ import annotations

import os


def pid_alive(pid: int) -> bool:
    """Does process `pid` still run? A zombie (exited, not yet reaped) does not."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's: it exists
        pass
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except (OSError, IndexError):
        return False


def proc_memory(pid: int | str = "self", pss: bool = True) -> dict[str, int] | None:
    """{"rss_kb", "hwm_kb" (peak RSS), "pss_kb"} of a live process, or None when it is gone.
    pss=False skips the PSS: /proc/<pid>/smaps_rollup makes the kernel walk every mapping of the
    process (~4 ms for an agent, which it may hold up), where /proc/<pid>/status is a read."""
    out: dict[str, int] = {}
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    out["rss_kb" if line.startswith("VmRSS") else "hwm_kb"] = int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    if not pss:
        return out or None
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith("Pss:"):
                    out["pss_kb"] = int(line.split()[1])
                    break
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        pass
    return out or None
