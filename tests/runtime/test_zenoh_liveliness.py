"""Liveliness between real processes: joins, a clean leave, and a SIGKILL seen within ~1 s."""
from __future__ import annotations

import os
import signal
import time

from tests.runtime.test_zenoh_helpers import events, find_log, procs, time_limit, wait_for  # noqa: F401

ECHO = "runtime.fixture_core:echo_machine"


def test_sigkill_of_a_peer_yields_peer_left_within_a_second(tmp_path, procs):
    with time_limit(40):
        watcher = procs.agent(tmp_path / "a1", "lv1", 1, 17711, [17712, 17713], ECHO)
        victim = procs.agent(tmp_path / "a2", "lv1", 2, 17712, [17711, 17713], ECHO)
        other = procs.agent(tmp_path / "a3", "lv1", 3, 17713, [17711, 17712], ECHO)
        log = tmp_path / "a1" / "events.jsonl"
        wait_for(lambda: find_log(log, "PeerJoined", peer=2) and find_log(log, "PeerJoined", peer=3), 20,
                 "agent 1 to see agents 2 and 3")
        t_kill = time.time()
        os.killpg(victim.pid, signal.SIGKILL)
        left = wait_for(lambda: find_log(log, "PeerLeft", peer=2), 5, "PeerLeft(2) at agent 1")
        assert left["t"] - t_kill < 1.0
        assert find_log(log, "PeerLeft", peer=3) is None  # only the victim
        # a clean stop withdraws the token at once too
        t_term = time.time()
        os.killpg(other.pid, signal.SIGTERM)
        assert other.wait(timeout=10) == 0
        left3 = wait_for(lambda: find_log(log, "PeerLeft", peer=3), 5, "PeerLeft(3) at agent 1")
        assert left3["t"] - t_term < 1.0
        assert victim.wait(timeout=5) == -signal.SIGKILL
        assert watcher.poll() is None


def test_a_late_joiner_sees_the_peers_already_there(tmp_path, procs):
    """history=True: tokens declared before our liveliness subscriber are reported as joins."""
    with time_limit(40):
        procs.agent(tmp_path / "a1", "lv2", 1, 17721, [17722], ECHO)
        first_log = tmp_path / "a1" / "events.jsonl"
        wait_for(lambda: any(e["kind"] == "alive" for e in events(first_log)), 20, "agent 1 alive")
        procs.agent(tmp_path / "a2", "lv2", 2, 17722, [17721], ECHO)
        wait_for(lambda: find_log(tmp_path / "a2" / "events.jsonl", "PeerJoined", peer=1), 20,
                 "agent 2 to learn of agent 1")
        wait_for(lambda: find_log(first_log, "PeerJoined", peer=2), 20, "agent 1 to learn of agent 2")
