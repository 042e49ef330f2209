"""poricov.runtime.node.procmem — is a process alive, its memory — and the supervisor's memory
sampling: RSS often (a read of /proc/<pid>/status), PSS seldom (smaps_rollup walks every mapping
of the agent)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import poricov.runtime.swarm.supervisor as supervisor_mod
from poricov.runtime.node.procmem import pid_alive, proc_memory
from poricov.runtime.swarm.supervisor import AgentProcess, Supervisor


def test_proc_memory_of_this_process_with_and_without_pss():
    m = proc_memory()
    assert m["rss_kb"] > 0 and m["hwm_kb"] >= m["rss_kb"] and m["pss_kb"] > 0
    lite = proc_memory(os.getpid(), pss=False)
    assert set(lite) == {"rss_kb", "hwm_kb"}
    assert proc_memory(2 ** 22 + 12345) is None  # no such process


def test_pid_alive_until_the_process_exits_a_zombie_counts_as_gone():
    assert pid_alive(os.getpid())
    p = subprocess.Popen([sys.executable, "-c", "import sys; sys.stdin.read()"], stdin=subprocess.PIPE)
    try:
        assert pid_alive(p.pid)
        p.stdin.close()
        os.waitid(os.P_PID, p.pid, os.WEXITED | os.WNOWAIT)  # exited, not reaped: a zombie
        assert not pid_alive(p.pid)
    finally:
        p.wait()
    assert not pid_alive(p.pid)


def test_supervisor_samples_rss_every_half_second_and_pss_every_five(tmp_path, monkeypatch):
    sup = Supervisor(swarm="memtest", out=tmp_path, n_agents=1, base_port=None)
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        sup.procs = {1: AgentProcess(1, p, Path(tmp_path), None, 0.0)}
        asked, clock = [], {"t": 1000.0}
        monkeypatch.setattr(supervisor_mod.time, "monotonic", lambda: clock["t"])

        def fake(pid, pss=True):
            asked.append((clock["t"], pss))
            return {"rss_kb": 10 + len(asked), "hwm_kb": 50, **({"pss_kb": 7 * len(asked)} if pss else {})}

        monkeypatch.setattr(supervisor_mod, "proc_memory", fake)
        for k in range(121):  # 0 … 12 s in steps of 0.1 s
            clock["t"] = 1000.0 + k / 10
            sup._sample_memory()
        assert len(asked) == 25  # every 0.5 s
        assert [round(t - 1000.0, 1) for t, pss in asked if pss] == [0.0, 5.0, 10.0]
        assert sup.procs[1].memory["pss_kb"] == 7 * 21  # the largest PSS sample (the third, 21st call)
        assert sup.procs[1].memory["rss_kb"] == 10 + 25 and sup.procs[1].memory["hwm_kb"] == 50
        # the agent's own figures at exit count too
        merged = sup._memory_of(1, {"memory": {"hwm_kb": 80, "pss_kb": 9999}})
        assert merged["hwm_kb"] == 80 and merged["pss_kb"] == 9999
    finally:
        p.kill()
        p.wait()
        sup.rec.close()
