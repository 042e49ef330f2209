"""Liveliness between real processes: joins, a clean leave, and a SIGKILL seen within ~1 s."""
from __future__ import annotations

import os
import signal
import time

import pytest

from tests.runtime.test_zenoh_helpers import events, find_log, time_limit, wait_for

ECHO = "poricov.runtime.bench.echo_core:echo_machine"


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


def test_every_pair_of_a_loopback_swarm_is_dialled_from_one_side_only():
    """Both sides dialling one another is what lost a resumed agent's token (Zenoh kept
    one side's transport and closed the other's); a newcomer, last in the order, dials all."""
    from poricov.runtime.node.session import loopback_config_dict, loopback_endpoint, loopback_ports

    ports = loopback_ports(17800, [1, 2, 3, 4])
    dials = {me: {p for p in loopback_config_dict(me, ports)["connect"]} for me in ports}
    by_port = {loopback_endpoint(p): i for i, p in ports.items()}
    pairs = [frozenset((me, by_port[ep])) for me, eps in dials.items() for ep in eps]
    assert len(pairs) == len(set(pairs)) == 5 * 4 // 2  # every pair once, from one side
    assert dials[0] == set() and dials[4] == {loopback_endpoint(ports[i]) for i in (0, 1, 2, 3)}
    ports[9] = 17809
    late = loopback_config_dict(2, ports, order=[0, 3, 4, 9, 2])["connect"]  # 2 restarted after 9 joined
    assert late == [loopback_endpoint(ports[i]) for i in (0, 3, 4, 9)]


def test_an_agent_stopped_past_its_lease_is_seen_again_by_everyone_when_resumed(tmp_path, procs):
    """SIGSTOP 4 s (the lease is 3 s), SIGCONT, twice: each time every peer sees it leave and come
    back, and it sees every peer again — with each pair dialled from one side (as the supervisor
    configures them)."""
    from poricov.runtime.node.session import loopback_config_dict, loopback_ports

    ports = loopback_ports(17730, [1, 2, 3, 4])
    with time_limit(120):
        ps = {i: procs.agent(tmp_path / f"a{i}", "lv3", i, ports[i],
                             [int(ep.rsplit(":", 1)[1]) for ep in loopback_config_dict(i, ports)["connect"]
                              if not ep.endswith(f":{ports[0]}")], ECHO)
              for i in (1, 2, 3, 4)}
        logs = {i: tmp_path / f"a{i}" / "events.jsonl" for i in ps}

        def count(i, text, peer):
            return sum(1 for e in events(logs[i]) if e.get("kind") == "log" and e.get("text") == text
                       and e.get("peer") == peer)

        wait_for(lambda: all(count(i, "PeerJoined", j) for i in ps for j in ps if j != i), 20, "every pair to meet")
        for victim in (4, 2):
            left0 = {i: count(i, "PeerLeft", victim) for i in ps}
            seen0 = {i: count(i, "PeerJoined", victim) for i in ps}
            back0 = {j: count(victim, "PeerJoined", j) for j in ps}
            os.killpg(ps[victim].pid, signal.SIGSTOP)
            wait_for(lambda: all(count(i, "PeerLeft", victim) > left0[i] for i in ps if i != victim), 8,
                     f"every peer to see {victim} leave")
            time.sleep(1.0)
            os.killpg(ps[victim].pid, signal.SIGCONT)
            try:  # 1 s retries: ~1–2 s here; once (full suite, 2 busy cores) 15 s were not enough
                wait_for(lambda: all(count(i, "PeerJoined", victim) > seen0[i] for i in ps if i != victim), 25,
                         f"every peer to see {victim} again")
            except pytest.fail.Exception:
                missing = [i for i in ps if i != victim and count(i, "PeerJoined", victim) <= seen0[i]]
                pytest.fail(f"peers {missing} never saw agent {victim} again in 25 s after SIGCONT; their "
                            f"liveliness logs: { {i: [(e.get('text'), e.get('peer')) for e in events(logs[i]) if e.get('text') in ('PeerJoined', 'PeerLeft')] for i in missing} }")
            wait_for(lambda: all(count(victim, "PeerJoined", j) > back0[j] for j in ps if j != victim), 15,
                     f"{victim} to see every peer again")
