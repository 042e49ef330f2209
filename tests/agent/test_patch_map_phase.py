"""The distributed map phase (poricov.agent.patch_map_phase): a swarm of machines on the in-memory bus
computes τ between them by the patch pipeline and every agent ends with run_pipeline's τ to the
last bit — whatever the delivery order, with lost messages, and when a patch owner dies while
mapping (its patches are re-assigned)."""
from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from poricov.agent.events import PeerJoined, PeerLeft
from poricov.agent.inmemory import InMemorySwarm
from poricov.agent.machine import AgentConfig, AgentMachine
from poricov.agent.map_phase import MapResult
from poricov.agent.patch_map_phase import PatchMapPhase, attempt_of, decode_records, encode_records, left_out, reassign
from poricov.agent.scenario import scenario_from_dict
from poricov.agent.world import COARSE, build_world
from poricov.mapper.patches import run_pipeline
from poricov.mapper.patches.messages import InterfaceValues, NormalEquations, PartialSums, SchurContribution
from poricov.mapper.patches.algorithm3 import Block
from poricov.runtime.setup.prepare import scenario_mesh

SWARM = "pmap"


@pytest.fixture(scope="module")
def default():
    sc = scenario_from_dict({})  # the paper's scenario: 6 agents on the built-in 4-hole surface
    mesh = scenario_mesh(sc)
    ref, _ = run_pipeline(mesh, n_agents=sc.agents, compare=False)
    return sc, mesh, ref


class _Builder:
    """result_builder: the World once per distinct τ (COARSE), every agent's τ kept."""

    worlds: dict[str, object] = {}  # shared by the module's tests (same τ, same World)

    def __init__(self):
        self.maps: list = []

    def __call__(self, scenario, cmap, stats):
        self.maps.append((cmap, stats))
        h = hashlib.sha256(cmap.W.tobytes()).hexdigest()
        if h not in self.worlds:
            self.worlds[h] = build_world(scenario, cmap, resolution=COARSE)
        return MapResult(self.worlds[h], None)


def _swarm(sc, mesh, builder, bus_cls=InMemorySwarm, seed=0, latency=None, grace=1.0):
    ms = {i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc,
                                      map_phase=PatchMapPhase(lambda s: mesh, builder, restart_grace=grace)))
          for i in range(1, sc.agents + 1)}
    return bus_cls(ms, seed=seed, latency=latency)


def _mapped(bus):
    return all(m.state not in ("discover", "map") for i, m in bus.machines.items() if i in bus.alive)


def _assert_same_tau(builder, ref, n):
    assert len(builder.maps) == n
    for cmap, _ in builder.maps:
        assert np.array_equal(cmap.W, ref.W)  # to the last bit
        assert np.array_equal(cmap.domain.centers, ref.domain.centers)
        assert np.array_equal(cmap.domain.radii, ref.domain.radii)
        assert cmap.normalisation == ref.normalisation


@pytest.mark.parametrize("seed, spread, part_values", [(0, 0.002, None), (7, 0.05, 997)])
def test_swarm_maps_the_default_surface_to_run_pipelines_tau(default, close_phases, monkeypatch, seed, spread,
                                                             part_values):
    """Different seeded latencies per link: messages of one exchange arrive in other orders; in
    the second case every large record (Schur complements, solution blocks) travels cut into
    many MapData parts."""
    import poricov.agent.patch_map_phase as pmp

    if part_values is not None:
        monkeypatch.setattr(pmp, "PART_VALUES", part_values)
    sc, mesh, ref = default
    builder = _Builder()
    bus = _swarm(sc, mesh, builder, seed=seed, latency=lambda r: 0.001 + spread * r.random())
    close_phases(bus)
    bus.start()
    bus.run(until=_mapped, max_time=600.0)
    assert _mapped(bus), bus.states()
    _assert_same_tau(builder, ref, sc.agents)
    stats = [s for _, s in builder.maps]
    owning = [s for s in stats if not s.followed]
    rounds = {s.rounds for s in owning}
    assert len(rounds) == 1 and rounds.pop() > 300  # every patch owner went through the same exchanges
    # an agent without a patch ran no exchange: it waited for the owners' final τ
    assert all(s.rounds == 0 and s.adopted_final for s in stats if s.followed)
    assert all(s.restarts == 0 and s.dropped == 0 for s in stats)
    assert all(s.assignments_checked >= 1 for s in stats)  # every agent saw peers' PatchAssignments
    # the per-patch work was divided: agent 6 owns no patch (N = 6 > M = 5 patches)
    owners = [m.map_phase._own_patches() for m in bus.machines.values()]
    M = bus.machines[1].map_phase.dec.n_patches
    assert sorted(p for o in owners for p in o) == list(range(M))
    if M < sc.agents:
        assert owners[-1] == [] and bus.machines[sc.agents].map_phase.stats.followed
        from poricov.protocol import keys

        # it stopped hearing the owners' exchanges (the final τ comes on agent/*/map/final)
        assert keys.agent_wildcard(SWARM, "map_data") not in bus.subs[sc.agents]
        assert keys.agent_wildcard(SWARM, "map_final") in bus.subs[sc.agents]
    assert {m.state for m in bus.machines.values()} <= {"centre", "plan", "cover"}
    parts = max(m.parts for _, _, _, m in bus.published if getattr(m, "TYPE", "") == "map_data")
    assert parts > 10 if part_values is not None else parts >= 1


class _LosesFirstCopies(InMemorySwarm):
    """Drops the first copy of every MapData on every link: the re-sends must recover it."""

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.dropped = 0
        self._seen: set = set()

    def _link(self, src, dst, event):
        msg = getattr(event, "message", None)
        if getattr(type(msg), "TYPE", "") == "map_data":
            key = (src, dst, msg.attempt, msg.seq, msg.slot, msg.part, msg.reply)
            if key not in self._seen:
                self._seen.add(key)
                self.dropped += 1
                return
        super()._link(src, dst, event)


def test_lost_map_messages_are_re_sent(default, close_phases):
    sc, mesh, ref = default
    builder = _Builder()
    bus = _swarm(sc, mesh, builder, bus_cls=_LosesFirstCopies, seed=3)
    close_phases(bus)
    bus.start()
    bus.run(until=_mapped, max_time=3000.0)
    assert _mapped(bus), bus.states()
    assert bus.dropped > 1000
    _assert_same_tau(builder, ref, sc.agents)
    assert sum(s.resends for _, s in builder.maps) > 0 and sum(s.replies for _, s in builder.maps) > 0


class _AfterMapMessages(InMemorySwarm):
    """Calls fire() once agent `src_id` has published `after` map messages."""

    src_id, after = 1, 40

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.count = 0
        self.fired_at = None

    def _execute(self, src, actions):
        super()._execute(src, actions)
        if src == self.src_id and self.fired_at is None:
            self.count += sum(1 for a in actions if getattr(getattr(a, "message", None), "TYPE", "") == "map_data")
            if self.count >= self.after:
                self.fired_at = self.now
                self.fire()

    def fire(self):
        raise NotImplementedError


class _KillsMidMap(_AfterMapMessages):
    """SIGKILLs agent 2 once it has published 40 map messages."""

    src_id, after = 2, 40

    def fire(self):
        self.kill(self.src_id)


def _run_fault(default, close_phases, bus_cls, seed, grace=1.0, **attrs):
    """(bus, builder): the default swarm on bus_cls (an _AfterMapMessages) with `attrs` set on it,
    run until every live agent has mapped; its fault fired."""
    sc, mesh, _ = default
    builder = _Builder()
    bus = _swarm(sc, mesh, builder, bus_cls=bus_cls, seed=seed, grace=grace)
    for k, v in attrs.items():
        setattr(bus, k, v)
    close_phases(bus)
    bus.start()
    bus.run(until=_mapped, max_time=600.0)
    assert bus.fired_at is not None and _mapped(bus), bus.states()
    return bus, builder


def test_a_patch_owner_dying_while_mapping_is_replaced(default, close_phases):
    sc, _, ref = default
    bus, builder = _run_fault(default, close_phases, _KillsMidMap, 1)
    assert 2 not in bus.alive
    _assert_same_tau(builder, ref, sc.agents - 1)  # the re-assigned swarm computes the same bits
    assert all(s.restarts == 1 and s.attempt == bus.machines[1].map_phase.attempt_without({2}) for _, s in builder.maps)
    owner = reassign(bus.machines[1].map_phase.dec.patch_agent, bus.machines[1].map_phase._served, {2})
    assert 2 not in owner.values()


class _Flaps(_AfterMapMessages):
    """After 60 map messages of agent 1, it alone sees agent `peer`'s token vanish (PeerLeft) —
    and, when `back` is set, come back `back` seconds later — while `peer` lives on: a liveliness
    flap on a loaded host, seen by one agent only."""

    src_id, after, peer, back = 1, 60, 2, None

    def fire(self):
        self._push(self.now, self.src_id, PeerLeft(self.peer))
        if self.back is not None:
            self._push(self.now + self.back, self.src_id, PeerJoined(self.peer))


def test_a_flap_within_the_grace_costs_no_restart(default, close_phases):
    sc, _, ref = default
    bus, builder = _run_fault(default, close_phases, _Flaps, 3, grace=0.2, back=0.1)
    _assert_same_tau(builder, ref, sc.agents)
    assert bus.now - bus.fired_at > 0.2  # the map phase outlived the grace: a restart had time
    assert all(s.restarts == 0 and s.attempt == 0 for _, s in builder.maps)
    assert 2 not in bus.machines[1].dead_at  # forgiven: agent 2 stays in agent 1's ring


def test_one_agents_view_of_a_failure_becomes_the_swarms(default, close_phases):
    """Only agent 1 sees agent 2 leave (for good, past the grace) while 2 is alive and mapping:
    agent 1's MapData carry {2} as left out, every other agent — agent 2 included — takes the
    union and restarts under it, so all end on one attempt, with run_pipeline's τ."""
    sc, _, ref = default
    bus, builder = _run_fault(default, close_phases, _Flaps, 4, grace=0.02)
    assert 2 in bus.alive
    _assert_same_tau(builder, ref, sc.agents)
    assert {s.attempt for _, s in builder.maps} == {bus.machines[1].map_phase.attempt_without({2})}
    assert all(s.restarts == 1 for _, s in builder.maps)
    assert bus.machines[2].map_phase._own_patches() == []  # left out while alive: it owned nothing


def test_a_follower_leaving_restarts_nothing(default, close_phases):
    """Six agents, five patches: agent 6 owns none in attempt 0 (it follows the owners' τ). Agent
    1 sees it leave for good: the script needs nothing of a follower, so nobody restarts — a
    swarm larger than its patch count loses and regains followers under load without re-mapping."""
    sc, mesh, ref = default
    builder = _Builder()
    bus = _swarm(sc, mesh, builder, bus_cls=_Flaps, seed=4, grace=0.02)
    bus.peer = 6
    close_phases(bus)
    bus.start()
    bus.run(until=_mapped, max_time=600.0)
    assert bus.machines[1].map_phase.dec.n_patches < sc.agents
    assert bus.fired_at is not None and _mapped(bus), bus.states()
    assert bus.now - bus.fired_at > 0.02  # the map phase outlived the grace: a restart had time
    _assert_same_tau(builder, ref, sc.agents)
    assert all(s.restarts == 0 and s.attempt == 0 for _, s in builder.maps)
    assert bus.machines[1].map_phase._idle_gone == {6}


def test_left_out_keeps_someone_mapping():
    assert left_out(set(), 3) == set()
    assert left_out({2, 3}, 3) == {2, 3}
    assert left_out({1, 2, 3}, 3) == {2, 3}  # everyone saw everyone leave: the lowest id maps
    first = {0: 1, 1: 2, 2: 3}
    assert attempt_of(dict(first), first) == 0
    assert attempt_of({0: 1, 1: 1, 2: 3}, first) == attempt_of({2: 3, 1: 1, 0: 1}, first) != attempt_of({0: 1, 1: 3, 2: 3}, first) > 0


def test_an_agent_with_another_surface_is_counted_never_raised(default, close_phases):
    from poricov.mapper.surface import generate_surface
    from poricov.mapper.validate import validate_mesh

    sc, mesh, _ = default
    other = validate_mesh(*generate_surface(holes=4, vertices=1850, seed=1))
    builder = _Builder()
    ms = {i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc,
                                      map_phase=PatchMapPhase(lambda s, m=(other if i == 3 else mesh): m, builder)))
          for i in range(1, sc.agents + 1)}
    bus = InMemorySwarm(ms, seed=0)
    close_phases(bus)
    bus.start()
    bus.run(until=_mapped, max_time=600.0)  # its contradictions are counted and dropped, never raised
    honest = [i for i in ms if i != 3]
    assert all(ms[i].map_phase.stats.assignments_rejected >= 1 for i in honest)
    for cmap, _ in builder.maps:  # nobody took its records into a τ of ours
        assert cmap.mesh is mesh or cmap.mesh is other


SHARED_MESHES = Path(__file__).resolve().parents[2].parent / "shared" / "meshes"


@pytest.mark.parametrize("name", ["default", "peaks_7.ply"])
def test_the_agents_script_in_one_process_is_run_pipeline(default, name):
    """poricov.mapper.patches.algorithm3.map_surface with LocalExchange (one process plays every patch) gives
    run_pipeline's τ and ledger bit for bit: the agents run the same steps. If this fails after a
    change to mapper/patches/pipeline.py, port the change into mapper/patches/algorithm3.py."""
    from poricov.mapper.patches.messages import Ledger
    from poricov.mapper.patches.algorithm3 import LocalExchange, decomposition, map_surface
    from poricov.mapper.validate import load_mesh

    if name == "default":
        mesh, ref = default[1], default[2]
    else:
        if not (SHARED_MESHES / name).exists():
            pytest.skip(f"{SHARED_MESHES / name} is absent")
        mesh = load_mesh(SHARED_MESHES / name)
        ref, _ = run_pipeline(mesh, compare=False)
    _, rep = run_pipeline(mesh, compare=False)
    ledger = Ledger()
    W, dom, norm, _, _, _ = map_surface(mesh, decomposition(mesh, None, None), LocalExchange(ledger))
    assert np.array_equal(W, ref.W), "roles.map_surface no longer equals run_pipeline: port pipeline.py's change"
    assert np.array_equal(dom.radii, ref.domain.radii) and norm == ref.normalisation
    assert (ledger.rounds, ledger.nbytes) == (rep["pipeline_rounds"], rep["interface_bytes"])


def _replace_machine(bus, machine):
    """SIGKILL agent `machine.me` and start `machine` in its place (a restarted process)."""
    i = machine.me
    bus.kill(i)
    bus.machines[i] = machine
    bus.subs[i] = set()
    bus.alive.add(i)
    bus._execute(i, machine.start(bus.now))
    for j in sorted(bus.alive - {i}):
        bus._link(i, j, PeerJoined(i))
        bus._link(j, i, PeerJoined(j))


@pytest.mark.parametrize("how", ["replay", "final"])
def test_a_restarted_agent_gets_tau_from_peers_done_mapping(default, close_phases, how):
    """Agent 2 restarts after the swarm has mapped: its peers (already covering) answer its
    exchanges one by one (replay: it recomputes τ from their re-sent records), or — when it maps
    under another attempt (here: it believes agent 5 dead) — send their final τ, which it adopts."""
    sc, mesh, ref = default
    builder = _Builder()
    bus = _swarm(sc, mesh, builder, seed=2)
    close_phases(bus)
    bus.start()
    bus.run(until=_mapped, max_time=600.0)
    assert _mapped(bus)
    phase = PatchMapPhase(lambda s: mesh, builder)
    if how == "final":
        phase._excluded = {5}
    fresh = AgentMachine(AgentConfig(agent_id=2, swarm=SWARM, scenario=sc, map_phase=phase))
    _replace_machine(bus, fresh)
    bus.run(until=lambda b: fresh.state not in ("discover", "map"), max_time=bus.now + 600.0)
    assert fresh.state not in ("discover", "map")
    _assert_same_tau(builder, ref, sc.agents + 1)
    assert phase.stats.adopted_final == (how == "final")
    if how == "replay":
        assert phase.stats.rounds > 300 and phase.stats.resends > 0


def test_reassign_prefers_mirrors_then_the_least_loaded():
    patch_agent = np.array([0, 1, 2])
    served = [[0], [1], [2], [0]]  # agent 4 mirrors patch 0
    assert reassign(patch_agent, served, set()) == {0: 1, 1: 2, 2: 3}
    assert reassign(patch_agent, served, {1}) == {0: 4, 1: 2, 2: 3}
    assert reassign(patch_agent, served, {2}) == {0: 1, 1: 4, 2: 3}
    assert reassign(patch_agent, served, {2, 3}) == {0: 1, 1: 4, 2: 1}
    with pytest.raises(RuntimeError):
        reassign(patch_agent, served, {1, 2, 3, 4})


def test_the_largest_part_fits_a_message():
    from poricov.protocol import codec
    from poricov.protocol.messages import MapData, envelope

    import poricov.agent.patch_map_phase as pmp

    n = pmp.PART_VALUES
    m = MapData(envelope("s", 1), attempt=0, seq=0, stage="x" * 128, slot=1, reply=False, part=0, parts=1,
                header=np.full(n, -(1 << 40)), data=np.full(n, np.pi))
    assert len(codec.encode(m)) < codec.MAX_MESSAGE_BYTES


def test_records_round_trip_bit_exactly():
    recs = [InterfaceValues(1, 2, np.array([3, 9]), np.array([[0.1, -0.0], [1e-300, 2.0]]), np.array([0.5, 0.25])),
            NormalEquations(0, np.array([[0, 1]]), np.arange(8.0).reshape(1, 8), np.arange(4.0)),
            SchurContribution(4, np.arange(3), np.eye(3), np.zeros((3, 0))),
            PartialSums(2, np.array([np.pi])),
            Block(5, np.array([1 + 2j, -3j])), Block(6, np.array([7, 8]))]
    h, d = encode_records(recs)
    back = decode_records(h, d)
    assert [type(r) for r in back] == [type(r) for r in recs]
    for a, b in zip(recs, back):
        for k, v in vars(a).items():
            w = getattr(b, k)
            if isinstance(v, np.ndarray):
                assert w.dtype == v.dtype and w.shape == v.shape and w.tobytes() == v.tobytes()
            else:
                assert v == w
    for bad in (h[:-1], np.concatenate([h, [0]])):
        with pytest.raises(ValueError):
            decode_records(bad, d)
    with pytest.raises(ValueError):
        decode_records(h, d[:-1])


class _AllFlap(_AfterMapMessages):
    """After 60 map messages of agent 1, it alone sees every peer's token vanish at once (its own
    links closed on a loaded host) and come back `back` seconds later; the peers map on."""

    src_id, after, back = 1, 60, None

    def fire(self):
        for j in self.machines:
            if j != self.src_id:
                self._push(self.now, self.src_id, PeerLeft(j))
                self._push(self.now + self.back, self.src_id, PeerJoined(j))


def test_an_agent_that_sees_most_peers_go_at_once_waits_for_its_links(default, close_phases):
    """Past the grace but within ISOLATION_GRACES of them, agent 1 — which saw all five peers go at
    once — leaves nobody out: its left-out set would have become the whole swarm's (the union),
    leaving agent 1 to map alone."""
    import poricov.agent.patch_map_phase as pmp

    ISOLATION_GRACES = pmp.ISOLATION_GRACES
    sc, _, ref = default
    grace = 0.02
    assert ISOLATION_GRACES > 4
    bus, builder = _run_fault(default, close_phases, _AllFlap, 4, grace=grace, back=4 * grace)
    assert bus.now - bus.fired_at > bus.back  # the links came back while mapping
    _assert_same_tau(builder, ref, sc.agents)
    assert all(s.restarts == 0 and s.attempt == 0 for _, s in builder.maps)


def test_fruitless_re_sends_back_off(default):
    """A follower's requests for the final τ and an owner's re-sends at an exchange that does not
    complete wait resend_period, then twice as long each time, up to 2^RESEND_DOUBLINGS periods."""
    from poricov.agent.events import SetTimer
    from poricov.agent.patch_map_phase import RESEND_DOUBLINGS, RESEND_TIMER

    sc, mesh, _ = default
    for me in (1, sc.agents):  # agent 1 owns a patch; the last agent owns none (5 patches, 6 agents)
        phase = PatchMapPhase(lambda s: mesh, _Builder(), resend_period=0.5)
        first = phase.begin(SWARM, me, sc)
        assert phase.following == (me == sc.agents)
        assert [a.delay for a in first.actions if isinstance(a, SetTimer) and a.name == RESEND_TIMER] == [0.5]
        delays = []
        for _ in range(RESEND_DOUBLINGS + 2):
            step = phase.on_timer(RESEND_TIMER)
            assert any(getattr(a, "message", None) is not None for a in step.actions)  # it did re-send
            delays += [a.delay for a in step.actions if isinstance(a, SetTimer) and a.name == RESEND_TIMER]
        assert delays == [0.5 * 2 ** min(k + 1, RESEND_DOUBLINGS) for k in range(RESEND_DOUBLINGS + 2)]
        phase.close()


class _ForgesFollower(_AfterMapMessages):
    """After 60 map messages of agent 1, agent 1 hears a PatchAssignment that contradicts its
    decomposition in the name of agent 6, which owns no patch (5 patches, 6 agents)."""

    src_id, after = 1, 60

    def fire(self):
        from poricov.agent.events import MessageReceived
        from poricov.protocol import keys
        from poricov.protocol.messages import PatchAssignment, envelope

        forged = PatchAssignment(envelope(SWARM, 6, round=0), patch=0, owner=6, vertices=np.arange(3), neighbours=())
        self._push(self.now, 1, MessageReceived(keys.patch_key(SWARM, 0, "patch_assignment"), forged))


def test_leaving_out_an_agent_that_owns_no_patch_restarts_nobody(default, close_phases):
    """Agent 1 maps without agent 6 (a contradicting assignment in its name) and every MapData of
    agent 1 carries {6} as left out; the others take the union — the assignment of patches is the
    same, so it is the same attempt: nobody restarts, and all end with run_pipeline's τ."""
    sc, _, ref = default
    bus, builder = _run_fault(default, close_phases, _ForgesFollower, 4)
    assert bus.machines[1].map_phase.stats.assignments_rejected >= 1
    assert bus.machines[1].map_phase.attempt_without({6}) == 0
    _assert_same_tau(builder, ref, sc.agents)
    assert all(s.restarts == 0 and s.attempt == 0 for _, s in builder.maps)
    assert 6 in bus.machines[2].map_phase._excluded  # the union reached agent 2
