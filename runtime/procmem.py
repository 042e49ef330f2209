"""Memory of a process from /proc (Linux): resident set, its peak, and the proportional share.

RSS counts shared pages in full in every process (the memory-mapped distance table, shared
libraries); PSS divides each shared page by the number of processes mapping it, so the PSS of
the agents adds up to what the swarm really uses.
"""
from __future__ import annotations


def proc_memory(pid: int | str = "self") -> dict[str, int] | None:
    """{"rss_kb", "hwm_kb" (peak RSS), "pss_kb"} of a live process, or None when it is gone."""
    out: dict[str, int] = {}
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(("VmRSS:", "VmHWM:")):
                    out["rss_kb" if line.startswith("VmRSS") else "hwm_kb"] = int(line.split()[1])
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        return None
    try:
        with open(f"/proc/{pid}/smaps_rollup") as fh:
            for line in fh:
                if line.startswith("Pss:"):
                    out["pss_kb"] = int(line.split()[1])
                    break
    except (FileNotFoundError, ProcessLookupError, PermissionError):
        pass
    return out or None
