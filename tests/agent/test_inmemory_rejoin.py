"""Issue 6 / Appendix F forwards, on the in-memory bus: an agent the swarm went on without (paused
past its lease), a healed partition, a restarted agent and a new id all end in ONE ring that
re-balances to m̄ = M/N_A — no re-mapping (every machine keeps the World it has; a fresh one gets
the same prebuilt World), lockstep and async alike. And a forged round cannot end or poison a run.
"""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.inmemory import InMemorySwarm
from poricov.agent.machine import AgentConfig, AgentMachine
from poricov.agent.map_phase import MapResult
from poricov.agent.scenario import scenario_from_dict
from poricov.agent.world import COARSE
from poricov.mapper.inverse import InverseMap
from poricov.protocol import keys
from poricov.protocol.messages import Command, PartitionState, Position, envelope
from poricov.agent.events import MessageReceived, PeerLeft
from poricov.runtime.setup.prepare import prepare

SWARM = "mem"
BASE = dict(agents=4, iterations=150, surface=dict(generator=dict(holes=2, vertices=1000, seed=0)),
            gains=dict(K_star=3, T_eps=5.0), faults=[])
TARGET = 1.005


@pytest.fixture(scope="module")
def shared():
    sc = scenario_from_dict(dict(BASE, agents=4, iterations=60))  # the World does not depend on iterations
    cmap, world = prepare(sc, resolution=COARSE)
    return MapResult(world, InverseMap(cmap.mesh, cmap.W).to_surface)


def machine(i, result, lockstep=True, **kw):
    """Agent i; it keeps every round's record (keep_rounds=None: the tests read its rounds)."""
    sc = scenario_from_dict(BASE)
    return AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=result, lockstep=lockstep,
                                    round_period=0.01, keep_rounds=None, **kw))


def swarm(result, lockstep=True, seed=0):
    bus = InMemorySwarm({i: machine(i, result, lockstep) for i in range(1, 5)}, seed=seed)
    bus.start()
    return bus


def finished(bus):
    return all(bus.machines[i].state in ("converged", "stopped") for i in bus.alive)


def at_round(r):
    return lambda b: all(b.machines[i].state == "cover" and b.machines[i].t >= r
                         for i in b.alive if b.machines[i].state not in ("join",)) and any(
        b.machines[i].state == "cover" for i in b.alive)


def left_behind(bus, pause_s, until):
    """Agent 4 paused for pause_s, then its link lease runs out; the swarm goes on until `until`."""
    bus.pause(4)
    bus.run(max_time=bus.now + pause_s)
    bus.expire(4)
    bus.run(until=until)


def rejoining(shared, holds=lambda m: bool(m.inbox.psi)):
    """Agent 4 left behind (left_behind), resumed and asking to join, run until `holds(its
    machine)` (default: it holds some round values): (bus, agent 4's machine)."""
    bus = swarm(shared, True, seed=1)
    bus.run(until=at_round(20))
    left_behind(bus, 3.0, until=lambda b: b.machines[1].t >= 60)
    bus.resume(4)
    bus.run(until=lambda b: b.machines[4].state == "join" and holds(b.machines[4]))
    return bus, bus.machines[4]


def one_ring(bus, ids):
    """Every live agent converged, in the same ring of exactly `ids`, balanced at the end."""
    live = [bus.machines[i] for i in sorted(bus.alive)]
    assert all(m.state == "converged" for m in live), {m.me: m.state for m in live}
    rings = {m.ring for m in live}
    assert len(rings) == 1, rings
    ring = rings.pop()
    assert sorted(ring) == sorted(ids)
    last = [m.history[-1] for m in live]
    assert {h["round"] for h in last} == {BASE["iterations"] - 1}
    m = last[0]["m"]
    assert len(m) == len(ids) and m.max() / m.min() <= TARGET, m
    return ring


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "async"])
def test_paused_agent_past_its_lease_is_readmitted(shared, lockstep):
    bus = swarm(shared, lockstep, seed=1)
    bus.run(until=at_round(20))
    left_behind(bus, 3.0 if lockstep else 0.1, until=lambda b: b.machines[1].t >= 60)  # (async rounds go on)
    assert 4 not in bus.machines[1].ring  # the swarm went on without it
    bus.resume(4)
    bus.run(until=finished, max_time=bus.now + 120)
    ring = one_ring(bus, (1, 2, 3, 4))
    m4 = bus.machines[4]
    assert m4.counters.get("merge_join") == 1
    # it adopted the swarm's round: its history jumps from before the pause to the admission round
    rounds = [h["round"] for h in m4.history]
    assert rounds[-1] == BASE["iterations"] - 1 and max(np.diff(rounds)) > 30
    # the others kept their order; 4 was inserted by phase, its bar between its neighbours
    assert [i for i in ring if i != 4] in ([1, 2, 3], [2, 3, 1], [3, 1, 2])


def test_a_joiners_token_arriving_after_its_join_hello_does_not_hold_the_rounds(shared):
    """Data and liveliness travel apart in Zenoh: a resumed agent's Hello "join" can reach a member
    before its token does. The join Hello says it is in no other ring, so the PeerJoined behind
    it must not make the member wait merge_wait for a view (`unresolved`) that never comes —
    in a real run the whole swarm stalled 2 s at the admission round."""
    from poricov.agent.events import PeerJoined
    from poricov.protocol.messages import Hello

    bus = swarm(shared, True, seed=1)
    bus.run(until=at_round(20))
    left_behind(bus, 3.0, until=lambda b: b.machines[2].t >= 40)
    m2 = bus.machines[2]
    assert 4 not in m2.ring and 4 not in m2.live
    hello = Hello(envelope(SWARM, 4), role="agent", capabilities=("lockstep", "map.x", "join"))
    m2.handle(MessageReceived(keys.agent_key(SWARM, 4, "hello"), hello), bus.now)
    m2.handle(PeerJoined(4), bus.now)  # its token, behind the Hello
    assert 4 not in m2.unresolved and 4 in m2.live
    ahead = MessageReceived(keys.agent_key(SWARM, 4, "hello"), hello)  # and in the usual order:
    m3 = bus.machines[3]
    m3.handle(PeerJoined(4), bus.now)
    assert 4 in m3.unresolved  # a re-appeared peer, ring unknown: wait …
    m3.handle(ahead, bus.now)
    assert 4 not in m3.unresolved  # … until its Hello says it is joining


LAPSES = [((1, 2), 0.02, 1), ((1, 2), 0.1, 2), ((2, 3), 0.05, 3), ((1, 4), 0.05, 4), ((3, 4), 0.2, 5)]


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "async"])
@pytest.mark.parametrize("pair, seconds, seed", LAPSES, ids=[f"{a}-{b}-{s}s" for (a, b), s, _ in LAPSES])
def test_a_lease_lapsed_on_one_link_ends_in_one_ring(shared, lockstep, pair, seconds, seed):
    """A starved host lets the lease of ONE link lapse: its two ends see each other leave, the
    rest of the mesh sees nothing. Each end re-links without the other; the others follow the
    first re-link notices (RingKeeper.removal_notice), the two ends hear they were left out,
    leave and are admitted again. Without that the three views of the ring drove the bars
    across each other and an agent's round raised (lockstep: out of ring order; async: an
    empty sector's imbalance)."""
    a, b = pair
    bus = swarm(shared, lockstep, seed=seed)
    bus.run(until=at_round(20))
    bus.cut_link(a, b)
    bus.run(max_time=bus.now + seconds)
    bus.restore_link(a, b)
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    followed = sum(bus.machines[i].counters.get("removal_followed", 0) for i in (1, 2, 3, 4) if i not in pair)
    assert followed >= 1  # the agents off the lapsed link followed a re-link notice
    assert all(bus.machines[i].counters.get("ring_disorder", 0) == 0 for i in (1, 2, 3, 4))


@pytest.mark.parametrize("victim,unlucky", [(3, 2), (1, 4), (2, 1)])
def test_a_kill_whose_last_values_miss_one_peer_does_not_wedge_it(shared, victim, unlucky):
    """SIGKILL drops what is still queued on some of the victim's links: its last round's values
    reach all peers but one. The others re-link from the round after (they hold it) and their
    notices reach the unlucky peer before the victim's token vanishes there; it must not wait
    for values that will never come (the nemesis's rings_merge wedge): at PeerLeft it goes on
    without the victim from its first missing round, and the ring is one again."""
    bus = swarm(shared, True, seed=11)
    bus.run(until=at_round(20))
    link = bus._link

    def lossy(src, dst, event):
        if src == victim and dst == unlucky:
            if isinstance(event, MessageReceived):
                return  # the victim's last publications never leave on this link
            if isinstance(event, PeerLeft):  # its token's removal comes after the others' notices
                bus._push(bus.now + 0.5, dst, event)
                return
        link(src, dst, event)

    bus._link = lossy
    sent = len(bus.published)
    bus.run(until=lambda b: any(s == victim and isinstance(msg, PartitionState) for _, s, _, msg in b.published[sent:]))
    bus.kill(victim)
    bus._link = link
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, tuple(i for i in (1, 2, 3, 4) if i != victim))
    assert bus.machines[unlucky].counters.get("values_lost") == 1
    assert all(bus.machines[i].counters.get("ring_disorder", 0) == 0 for i in bus.alive)


def test_a_joiner_that_cannot_hear_a_member_re_dials_and_is_admitted(shared):
    """Agent 4 is left behind (paused past its lease) and, as it resumes, its link to agent 2
    does not come back (the nemesis: 2 had dialled it before the stop). The ring admits it, 2
    waits for its values and it waits for 2's, which never cross. At its first stall warning
    the joiner re-dials every link (Reconnect: a new session), and it is admitted."""
    bus = swarm(shared, True, seed=2)
    bus.run(until=at_round(20))
    bus.pause(4)
    bus.run(max_time=bus.now + 3.0)
    bus.expire(4)
    bus.cut_link(4, 2)
    bus.run(until=lambda b: b.machines[1].t >= 60)
    bus.resume(4)
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    assert bus.machines[4].counters.get("reconnect") == 1
    assert not bus.cut_links


def test_a_joiner_judges_an_admission_by_the_members_it_names(shared):
    """After a partition the smaller side's ring ran rounds ahead; one of its agents asks to join
    the other ring while its former ring-mate's last values (far ahead) are still arriving. The
    admission's round is judged by the values of the members it names, not by those: adopted
    (a nemesis run: refused as stale_round for the rest of the run, nobody admitted)."""
    from poricov.protocol.messages import RingMembership

    bus, m4 = rejoining(shared, lambda m: any(1 in by for by in m.inbox.psi.values()))
    t = max(r for r, by in m4.inbox.psi.items() if 1 in by)
    # the last values of a former ring-mate, 3, outside the ring (1, 2) that admits us
    ahead = PartitionState(envelope(SWARM, 3, round=t + 60), psi=1.0, m=None, p_xi=np.array([0.1, 0.2]))
    m4.handle(MessageReceived(keys.agent_key(SWARM, 3, "partition"), ahead), bus.now)
    assert t + 60 in m4.inbox.psi
    R = t + 2
    admission = RingMembership(envelope(SWARM, 1, round=R), ids=(1, 2, 4))
    m4.handle(MessageReceived(keys.ring_key(SWARM), admission), bus.now)
    assert m4.phase.admission is not None and m4.phase.admission[0] == R
    assert m4.counters.get("stale_round", 0) == 0


def test_a_forged_admission_naming_a_member_never_heard_is_refused(shared):
    """A forged admission 10⁶ rounds ahead from a ring of one agent we hold no values of (a
    nemesis run: the agent that admitted us killed a moment before): judged by every round value
    we hold, it is refused (future_round), not adopted to wait for values that never come."""
    from poricov.protocol.messages import RingMembership

    bus, m4 = rejoining(shared)
    for box in (m4.inbox.psi, m4.inbox.p):
        for by in box.values():
            by.pop(3, None)  # nothing heard of agent 3
    forged = RingMembership(envelope(SWARM, 3, round=max(m4.inbox.psi) + 10**6), ids=(3, 4))
    m4.handle(MessageReceived(keys.ring_key(SWARM), forged), bus.now)
    assert m4.phase.admission is None and m4.counters.get("future_round", 0) >= 1


def planning_swarm(shared, lockstep, seed):
    """Four agents, K* = 4 episodes, run until every one of them plans."""
    sc = scenario_from_dict(dict(BASE, gains=dict(K_star=4, T_eps=5.0)))
    bus = InMemorySwarm({i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=shared,
                                                     lockstep=lockstep, round_period=0.01, keep_rounds=None))
                         for i in range(1, 5)}, seed=seed)
    bus.start()
    bus.run(until=lambda b: all(m.state == "plan" for m in b.machines.values()))
    return bus


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "async"])
def test_a_lease_lapsed_while_planning_ends_in_one_ring(shared, lockstep):
    """The same lapse while the agents plan: the two ends share the episodes out over rings of
    three, the others over four; each end goes on to cover without the other, and they are
    admitted again — one ring, one k*."""
    bus = planning_swarm(shared, lockstep, seed=7)
    bus.cut_link(1, 2)
    bus.run(max_time=bus.now + 0.05)
    bus.restore_link(1, 2)
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    assert len({m.k_star for m in bus.machines.values()}) == 1


def test_a_planner_evaluates_the_episodes_nobody_sent_after_stall_warning(shared):
    """Views of the ring that differ share the episodes out differently, and an episode can fall
    to nobody: once planning stops moving a planner evaluates every episode it has not heard of
    (Plan.stall_timer; at the first warning only those of owners that left; having heard no
    peer's cost at all, from the BLIND_STALLS-th) — the same J^k bit for bit as its peers' (no
    episode_conflict)."""
    from poricov.agent.events import TimerFired
    from poricov.agent.machine.phases.plan import BLIND_STALLS

    bus = planning_swarm(shared, True, seed=7)
    m1 = bus.machines[1]
    m1.episodes.costs.clear()  # as if the episodes had been shared out to nobody
    m1.episodes.mine.clear()
    m1.phase.pending.clear()
    for _ in range(BLIND_STALLS - 1):
        m1.handle(TimerFired("plan.stall"), bus.now)
        assert "episodes_taken_over" not in m1.counters  # every owner is live: merely slow, perhaps
    m1.handle(TimerFired("plan.stall"), bus.now)
    assert m1.counters.get("episodes_taken_over") == 4 and sorted(m1.phase.pending) == [1, 2, 3, 4]
    assert m1.phase.pending[0] == 1 + m1.ring.index(1)  # from its own ring position on
    for _ in range(4):
        m1.handle(TimerFired("plan.episode"), bus.now)
    assert sorted(m1.episodes.mine) == [1, 2, 3, 4]
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    ref = bus.machines[3].episodes.costs
    assert all(m1.episodes.mine[k] == ref[k] for k in ref) and "episode_conflict" not in m1.counters


def test_a_planner_takes_over_only_once_the_costs_stop_coming(shared):
    """With a peer's cost heard, the second stall warning takes the missing episodes over only if
    no cost came in since the first; while costs keep coming (slow owners on a loaded host) it
    waits — it does not evaluate the whole of Alg. 2 on its own."""
    from poricov.agent.events import TimerFired

    bus = planning_swarm(shared, True, seed=7)
    m1 = bus.machines[1]
    m1.episodes.costs.clear()
    m1.episodes.mine.clear()
    m1.phase.pending.clear()
    m1.episodes.costs[2] = 1.0  # one peer's cost heard (the value plays no part here), 3 missing
    m1.handle(TimerFired("plan.stall"), bus.now)
    assert "episodes_taken_over" not in m1.counters  # every owner is live
    m1.episodes.costs[3] = 1.0  # a cost came in: planning moves
    m1.handle(TimerFired("plan.stall"), bus.now)
    assert "episodes_taken_over" not in m1.counters
    m1.handle(TimerFired("plan.stall"), bus.now)  # nothing since: it stopped moving
    assert m1.counters.get("episodes_taken_over") == 2 and sorted(m1.phase.pending) == [1, 4]


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "async"])
def test_healed_partition_merges_into_the_ring_with_precedence(shared, lockstep):
    bus = swarm(shared, lockstep, seed=2)
    bus.run(until=at_round(15))
    bus.partition([(1, 2), (3, 4)])
    bus.run(until=lambda b: b.machines[1].t >= 50 or b.machines[3].t >= 50)
    assert bus.machines[1].ring == (1, 2) and bus.machines[3].ring == (3, 4)
    bus.heal()
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    # equal sizes: the ring holding the lowest id (1) has precedence; 3 and 4 joined it
    assert {i for i in (1, 2, 3, 4) if bus.machines[i].counters.get("merge_join")} == {3, 4}


@pytest.mark.parametrize("lockstep", [True, False], ids=["lockstep", "async"])
def test_restart_with_the_same_id_and_a_new_id_are_admitted(shared, lockstep):
    bus = swarm(shared, lockstep, seed=3)
    bus.run(until=at_round(12))
    bus.kill(2)
    bus.run(until=lambda b: b.machines[1].t >= 30)
    assert bus.machines[1].ring == (1, 3, 4)
    bus.add(machine(2, shared, lockstep))  # restart, same id: it finds the swarm covering
    bus.run(until=lambda b: b.machines[1].t >= 50)
    bus.kill(3)
    bus.run(until=lambda b: b.machines[1].t >= 70)
    bus.add(machine(7, shared, lockstep, join=True))  # a new id
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 4, 7))
    assert bus.machines[2].history[0]["round"] >= 30 and bus.machines[7].history[0]["round"] >= 70


def test_a_full_ring_refuses_a_newcomer_and_it_stops_when_the_swarm_ends(shared):
    bus = swarm(shared, True, seed=4)
    bus.run(until=at_round(10))
    bus.add(machine(9, shared, join=True))
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    assert bus.machines[1].counters.get("ring_full", 0) >= 1
    assert bus.machines[9].state == "converged" and bus.machines[9].rounds_computed == 0


def test_crash_fault_kills_and_the_ring_relinks(shared):
    bus = swarm(shared, True, seed=5)
    bus.command(3, Command(envelope(SWARM, 0), action="fault", kind="crash", params={"at_round": 25}))
    bus.run(until=finished, max_time=200)
    assert bus.crashed == [3]
    assert bus.machines[3].rounds_computed == len(bus.machines[3].history) == 25
    one_ring(bus, (1, 2, 4))


def test_forged_rounds_neither_end_a_peer_nor_poison_async_values(shared):
    """A forged final-state (round = iterations) or far-future round on a member's own key is
    counted and dropped: the run is the same as without it."""
    runs = []
    for forge in (False, True):
        bus = swarm(shared, False, seed=6)
        bus.run(until=at_round(10))
        if forge:
            m = bus.machines[1]
            for r in (BASE["iterations"], 10 ** 8, BASE["iterations"] + 1):
                m.handle(MessageReceived(keys.agent_key(SWARM, 2, "partition"), PartitionState(envelope(SWARM, 2, r), psi=1.0)), bus.now)
                m.handle(MessageReceived(keys.agent_key(SWARM, 2, "position"),
                                         Position(envelope(SWARM, 2, r), p_xi=np.array([0.1, 0.1]))), bus.now)
            assert 2 not in m.done_peers
            assert m.counters["early_final"] == 2 and m.counters["future_round"] == 4
            assert m.latest[2][0] < 10 ** 3
        bus.run(until=finished, max_time=200)
        runs.append(bus)
    one_ring(runs[1], (1, 2, 3, 4))


class _Lossy(InMemorySwarm):
    """Drops a seeded 20 % of every message from the first Hello on (liveliness is not lost)."""

    def __init__(self, *a, loss=0.2, **kw):
        super().__init__(*a, **kw)
        self.loss, self.dropped = loss, 0

    def _link(self, src, dst, event):
        if isinstance(event, MessageReceived) and self.rng.random() < self.loss:
            self.dropped += 1
            return
        super()._link(src, dst, event)


def test_async_with_20pc_loss_from_the_start_converges(shared):
    """Discovery, planning, the first values (a Position without its PartitionState must not
    stand in for ψ) and the final-state notices all lose messages; every agent finishes."""
    ms = {i: machine(i, shared, lockstep=False) for i in range(1, 5)}
    bus = _Lossy(ms, seed=8, latency=lambda r: 0.03 + 0.04 * r.random())
    bus.start()
    bus.run(until=finished, max_time=300)
    assert bus.dropped > 500  # 20 % of the messages (one PartitionState a round carries ψ and p̂)
    one_ring(bus, (1, 2, 3, 4))


class _DeafAtStart(InMemorySwarm):
    """Every Hello sent to agent 2 before `deaf_until` is lost."""

    deaf_until = -1.0

    def _link(self, src, dst, event):
        if dst == 2 and isinstance(event, MessageReceived) and type(event.message).__name__ == "Hello" \
                and self.now < self.deaf_until:
            return
        super()._link(src, dst, event)


def test_an_agent_that_lost_every_discovery_hello_is_answered_when_it_re_announces(shared):
    """`poricov chaos` loss row, 1 run in 5: the last agent to start lost its peers' answers to its
    first Hello (20 % loss); they had moved on to planning and announced no more — it waited in
    discover, and they for its episode, for good."""
    bus = _DeafAtStart({i: machine(i, shared) for i in (1, 3, 4)}, seed=0)
    bus.start()
    bus.run(max_time=0.3)  # the others wait in discover for agent 2, which starts last
    bus.deaf_until = bus.now + 0.2  # (it re-announces every hello_period, 0.5 s)
    bus.add(machine(2, shared))
    bus.run(until=at_round(20), max_time=120)
    replay = next(msg for t, src, key, msg in bus.published if src == 2 and key.endswith("/hello"))
    assert replay.capabilities[-1] == "discover"
    answer = bus.machines[1].handle(MessageReceived(keys.agent_key(SWARM, 2, "hello"), replay), bus.now)
    assert not any(type(getattr(a, "message", None)).__name__ == "Hello" for a in answer)  # it has moved on
    bus.run(until=finished, max_time=120)
    one_ring(bus, (1, 2, 3, 4))


def test_a_stale_or_behind_member_is_no_evidence_that_we_were_left_behind(shared):
    """Round values from a member far ahead of our window are evidence that the ring went on
    without us; from one far behind they are not (it is the one left behind: a resumed agent),
    and evidence about a ring we have since re-linked is dropped. Kept, a resumed agent's
    view of a ring of its own made every member leave, and nobody was left to admit anyone
    (a 5-minute wedge of 7 agents in a 600 s nemesis run)."""
    from poricov.agent.events import PeerLeft
    from poricov.protocol.messages import RingMembership

    bus = swarm(shared, True, seed=3)
    bus.run(until=at_round(30))
    m2 = bus.machines[2]

    def values(r):
        state = PartitionState(envelope(SWARM, 3, round=r), psi=m2.psi_own, p_xi=(0.0, 0.0))
        m2.handle(MessageReceived(keys.agent_key(SWARM, 3, "partition"), state), bus.now)

    values(m2.t - 10)
    assert 3 not in m2.phase.out_of_step  # behind: no evidence
    values(m2.t + 10)
    assert 3 in m2.phase.out_of_step  # ahead: evidence …
    m2.handle(PeerLeft(3), bus.now)
    bus.run(until=lambda b: 3 not in b.machines[2].ring)
    assert 3 not in m2.phase.out_of_step  # … about a ring we no longer have
    view = RingMembership(envelope(SWARM, 3, round=m2.t - 10), ids=(3,))  # the resumed agent, alone
    m2.handle(MessageReceived(keys.ring_key(SWARM), view), bus.now)
    assert m2.state == "cover"


@pytest.mark.parametrize("ahead", [10 ** 6, 3], ids=["far-future", "plausible"])
def test_a_joiner_refuses_a_forged_admission_or_gives_it_up_and_is_admitted(shared, ahead):
    """A well-formed admission with the wrong round, to an agent asking to join: one far ahead
    of the members' rounds it holds is counted and refused (Join.plausible_round); one it cannot
    tell from a real one is given up after ADMISSION_STALLS stall warnings without its round's
    values (Join.stall_timer), and the agent asks again — one ring in the end either way.
    Adopted for good, a forged round 10⁶ ahead kept a joiner waiting for the rest of a nemesis run."""
    from poricov.protocol.messages import RingMembership

    bus, m4 = rejoining(shared)
    R = max(m4.inbox.psi) + ahead
    forged = RingMembership(envelope(SWARM, 1, round=R), ids=(1, 2, 3, 4))
    m4.handle(MessageReceived(keys.ring_key(SWARM), forged), bus.now)
    if ahead > 100:
        assert m4.phase.admission is None and m4.counters.get("future_round", 0) >= 1
    else:
        assert m4.phase.admission is not None and m4.phase.admission[0] == R
    bus.run(until=finished, max_time=bus.now + 120)
    one_ring(bus, (1, 2, 3, 4))
    assert m4.counters.get("admission_abandoned", 0) == (0 if ahead > 100 else 1)
