"""AgentMachine without a world: the transition table, illegal events, discovery, drop counters."""
from __future__ import annotations

import dataclasses

import pytest

from poricov.agent import machine as mm
from poricov.agent.events import (
    CancelTimer, CommandReceived, MessageReceived, PeerJoined, PeerLeft, Publish, SetTimer, Stop, Subscribe, Tick,
    TimerFired,
)
from poricov.agent.machine import (
    PHASE_CLASSES, PHASES, TRANSITIONS, AgentConfig, AgentMachine, IllegalEventError, Transition,
    TransitionTableError, machine_from_scenario, validate_table,
)
from poricov.agent.machine.phases.base import Phase, goto
from poricov.agent.machine.phases.cover import Cover
from poricov.agent.machine.phases.discover import Discover
from poricov.agent.machine.phases.map import Map
from poricov.agent.scenario import scenario_from_dict
from poricov.protocol import keys
from poricov.protocol.messages import Command, Hello, Metrics, PartitionState, envelope

SC = scenario_from_dict(dict(agents=3, faults=[]))


def never(_sc):
    pytest.fail("the map builder must not run in these tests")


def machine(agent_id=1, **kw) -> AgentMachine:
    return AgentMachine(AgentConfig(agent_id=agent_id, swarm="t", scenario=SC, map_builder=never, **kw))


def hello(sender, swarm="t"):
    return MessageReceived(keys.agent_key(swarm, sender, "hello"), Hello(envelope(swarm, sender)))


def published(actions, cls=None):
    return [a.message for a in actions if isinstance(a, Publish) and (cls is None or isinstance(a.message, cls))]


# -- the table -----------------------------------------------------------------------------
def test_the_table_is_valid_and_complete():
    validate_table(TRANSITIONS)
    assert PHASES == tuple(PHASE_CLASSES) and PHASES[0] == "discover"
    for phase, cls in PHASE_CLASSES.items():
        for ev in mm.EVENT_TYPES:
            if ev is not TimerFired:
                assert (phase, ev, None) in TRANSITIONS, (phase, ev)
                continue
            timers = {t for p, e, t in TRANSITIONS if p == phase and e is TimerFired}
            # every timer the phase sets has a row of its own; None only for a delegate's timers
            assert timers - {None} == set(cls.TIMERS), phase
            assert (None in timers) == (cls.DELEGATE_TIMERS is not None), phase
            # only a timer in "stopped" is illegal: it sets none (converged keeps a re-send)
            assert bool(timers) == (phase != "stopped"), phase


class _Napping(Cover):
    TIMERS = Cover.TIMERS + ("cover.nap",)


class _Limbo(Phase):
    NAME = "limbo"


_LIMBO_ROWS = {("limbo", ev, None): Transition("on_tick", frozenset({"limbo"}))
               for ev in (MessageReceived, PeerJoined, PeerLeft, CommandReceived)}


@pytest.mark.parametrize("table,phases,message", [
    ({k: v for k, v in TRANSITIONS.items() if k != ("cover", PeerLeft, None)}, PHASE_CLASSES,
     "'cover' does not handle PeerLeft"),
    (TRANSITIONS | {("map", TimerFired, "map.begin"): Transition("map_timr", frozenset({"centre"}))}, PHASE_CLASSES,
     "handler 'map_timr' does not exist on Map"),
    (TRANSITIONS | {("plan", TimerFired, "plan.episode"): Transition("episode_timer", frozenset({"plan", "nowhere"}))},
     PHASE_CLASSES, "targets unknown phases ['nowhere']"),
    (TRANSITIONS | {("stopped", CommandReceived, None): Transition("ignore", frozenset({"discover"}))}, PHASE_CLASSES,
     "terminal phase 'stopped' leads out"),
    (TRANSITIONS | _LIMBO_ROWS, PHASE_CLASSES | {"limbo": _Limbo}, "phase 'limbo' is unreachable"),
    ({k: (Transition(v.handler, frozenset({"plan"})) if k[0] == "plan" else v) for k, v in TRANSITIONS.items()},
     PHASE_CLASSES, "phase 'plan' is a trap"),
    (TRANSITIONS | {("cover", str, None): Transition("on_tick", frozenset({"cover"}))}, PHASE_CLASSES,
     "unknown event type"),
    # timers: one a phase sets without a row, a row for one it never sets, a name where none belongs
    ({k: v for k, v in TRANSITIONS.items() if k != ("cover", TimerFired, "cover.views")}, PHASE_CLASSES,
     "phase 'cover' sets timer 'cover.views' but has no row for it"),
    (TRANSITIONS, PHASE_CLASSES | {"cover": _Napping}, "phase 'cover' sets timer 'cover.nap' but has no row for it"),
    (TRANSITIONS | {("plan", TimerFired, "plan.nap"): Transition("stall_timer", frozenset({"plan"}))}, PHASE_CLASSES,
     "names a timer that phase 'plan' never sets"),
    (TRANSITIONS | {("cover", TimerFired, None): Transition("stall_timer", frozenset({"cover"}))}, PHASE_CLASSES,
     "phase 'cover' has no delegate"),
    (TRANSITIONS | {("cover", Tick, "cover.round"): Transition("on_tick", frozenset({"cover"}))}, PHASE_CLASSES,
     "names a timer for an event that is no timer"),
    (TRANSITIONS | {("cover", PeerLeft): Transition("on_peer_left", frozenset({"cover"}))}, PHASE_CLASSES,
     "is not (phase, event type, timer name)"),
])
def test_malformed_tables_fail_at_definition(table, phases, message):
    with pytest.raises(TransitionTableError) as err:
        validate_table(table, phases=phases)
    assert message in str(err.value)


def test_declared_targets_are_enforced(monkeypatch):
    m = machine()
    m.start(0.0)
    monkeypatch.setitem(TRANSITIONS, ("discover", Tick, None), Transition("to_converged", frozenset({"discover"})))
    monkeypatch.setattr(Discover, "to_converged", lambda self, ev: goto("converged", rounds_done=False), raising=False)
    with pytest.raises(AssertionError, match="from 'discover' to 'converged', outside its declared targets"):
        m.handle(Tick(1.0), 1.0)
    assert m.state == "discover" and isinstance(m.phase, Discover)  # refused before it was entered


def test_a_phase_sets_only_the_timers_it_declares(monkeypatch):
    monkeypatch.setattr(Discover, "TIMERS", ())
    with pytest.raises(AssertionError, match="phase 'discover' sets timer 'discover.hello', which it does not declare"):
        machine().start(0.0)


def test_timers_die_with_their_phase_and_are_dispatched_by_name():
    m = machine(1)
    m.start(0.0)
    m.handle(TimerFired("map.begin"), 0.05)  # not armed: stale, whatever phase it names
    assert m.counters == {"stale_timer": 1} and m.state == "discover"
    m.handle(hello(2), 0.1)
    a = m.handle(hello(3), 0.1)
    assert m.state == "map" and isinstance(m.phase, Map) and not hasattr(m.phase, "go")  # discover's data is gone
    assert a.index(CancelTimer("discover.hello")) < a.index(SetTimer("map.begin", 0.0))
    assert m.handle(TimerFired("discover.hello"), 0.5) == [] and m.counters["stale_timer"] == 2


# -- illegal events ------------------------------------------------------------------------
def test_event_before_start_is_illegal():
    with pytest.raises(IllegalEventError, match=r"PeerJoined\(agent_id=2\).*'discover' before start"):
        machine().handle(PeerJoined(2), 0.0)


def test_non_event_is_illegal():
    m = machine()
    m.start(0.0)
    with pytest.raises(IllegalEventError, match="'discover'.*not an event"):
        m.handle("hello", 0.0)


def test_timer_in_a_terminal_phase_names_event_and_phase():
    m = machine()
    m.start(0.0)
    acts = m.handle(CommandReceived(Command(envelope("t", 0), action="stop")), 1.0)
    assert m.state == "stopped"
    assert Stop("stopped") in acts and CancelTimer("discover.hello") in acts
    m.handle(PeerLeft(2), 2.0)  # peers may still come and go
    m.handle(hello(2), 2.0)
    with pytest.raises(IllegalEventError) as err:
        m.handle(TimerFired("discover.hello"), 3.0)
    assert "TimerFired(name='discover.hello')" in str(err.value) and "'stopped'" in str(err.value)
    assert "agent 1" in str(err.value)


def test_start_twice_is_illegal():
    m = machine()
    m.start(0.0)
    with pytest.raises(IllegalEventError, match="twice"):
        m.start(0.0)


# -- discovery -----------------------------------------------------------------------------
def test_start_subscribes_before_announcing():
    acts = machine(2).start(0.0)
    subs = [a.key_expr for a in acts if isinstance(a, Subscribe)]
    first_pub = next(i for i, a in enumerate(acts) if isinstance(a, Publish))
    assert all(isinstance(a, Subscribe) for a in acts[:first_pub])
    assert {"poricov/t/agent/*/partition", "poricov/t/agent/*/position", "poricov/t/agent/*/hello",
            "poricov/t/cmd/2", "poricov/t/cmd/all", "poricov/t/ring"} <= set(subs)
    assert isinstance(acts[first_pub].message, Hello) and acts[first_pub].key == "poricov/t/agent/2/hello"
    assert SetTimer("discover.hello", 0.5) in acts


def test_discovery_answers_new_peers_and_moves_to_map():
    m = machine(1)
    m.start(0.0)
    a = m.handle(hello(2), 0.1)
    assert len(published(a, Hello)) == 1 and m.state == "discover"
    assert published(m.handle(hello(2), 0.2), Hello) == []  # known already: no reply
    a = m.handle(hello(3), 0.3)
    assert m.state == "map"
    assert SetTimer("map.begin", 0.0) in a and CancelTimer("discover.hello") in a


def test_discovery_can_wait_for_start():
    m = machine(1, wait_for_start=True)
    m.start(0.0)
    m.handle(hello(2), 0.1)
    m.handle(hello(3), 0.1)
    assert m.state == "discover"
    m.handle(MessageReceived(keys.cmd_key("t", "all"), Command(envelope("t", 0), action="start")), 0.2)
    assert m.state == "map"


def test_hello_timer_rearms_backing_off_and_peer_join_reannounces():
    m = machine(1)
    m.start(0.0)
    delays, t = [], 0.0
    for _ in range(6):
        t += 0.5
        a = m.handle(TimerFired("discover.hello"), t)
        assert published(a, Hello)
        delays += [x.delay for x in a if isinstance(x, SetTimer) and x.name == "discover.hello"]
    assert delays == [1.0, 2.0, 4.0, 4.0, 4.0, 4.0]  # doubling up to 8 hello periods
    assert published(m.handle(PeerJoined(3), 0.6), Hello)
    assert published(m.handle(Tick(0.7), 0.7)) == []


def test_a_peer_that_leaves_during_discovery_must_say_hello_again():
    m = machine(1)
    m.start(0.0)
    m.handle(hello(2), 0.1)
    m.handle(PeerLeft(2), 0.2)
    m.handle(hello(3), 0.3)
    assert m.state == "discover"
    m.handle(hello(2), 0.4)
    assert m.state == "map"


# -- bad input is counted, never fatal -----------------------------------------------------
def test_bad_messages_are_dropped_and_counted():
    m = machine(1)
    m.start(0.0)
    cases = [
        (MessageReceived("poricov/other/agent/2/hello", Hello(envelope("other", 2))), "bad_key"),
        (MessageReceived("elsewhere/x", Hello(envelope("t", 2))), "bad_key"),
        (MessageReceived(keys.agent_key("t", 2, "hello"), Hello(envelope("t", 3))), "sender_mismatch"),
        (MessageReceived(keys.agent_key("t", 2, "hello"), PartitionState(envelope("t", 2), psi=1.0)), "wrong_type"),
        (MessageReceived(keys.agent_key("t", 2, "hello"), "not a message"), "wrong_type"),
        (MessageReceived(keys.agent_key("t", 2, "hello"), Hello(envelope("u", 2))), "foreign_swarm"),
        (MessageReceived(keys.agent_key("t", 9, "hello"), Hello(envelope("t", 9))), "unknown_sender"),
        (CommandReceived("not a command"), "bad_command"),
        (CommandReceived(Command(envelope("t", 0), action="fault", kind="melt")), "unsupported_fault"),
    ]
    for ev, reason in cases:
        m.handle(ev, 1.0)
        assert m.counters.get(reason, 0) >= 1, reason
    assert m.state == "discover" and m.known == set()
    m.handle(MessageReceived(keys.metrics_key("t", 2), Metrics(envelope("t", 2), values={"x": 1})), 1.0)
    m.handle(hello(1), 1.0)  # our own echo
    assert m.known == set()


def test_kill_fault_is_armed():
    m = machine(1)
    m.start(0.0)
    m.handle(CommandReceived(Command(envelope("t", 0), action="fault", kind="kill", params={"at_round": 40})), 0.0)
    assert m.park_at == 40


# -- construction --------------------------------------------------------------------------
def test_config_is_checked():
    with pytest.raises(ValueError, match="agent_id"):
        machine(4)
    with pytest.raises(ValueError, match="exactly one"):
        AgentMachine(AgentConfig(agent_id=1, swarm="t", scenario=SC))
    with pytest.raises(ValueError, match="swarm"):
        AgentMachine(AgentConfig(agent_id=1, swarm="a/b", scenario=SC, map_builder=never))
    with pytest.raises(ValueError, match="map_builder"):
        machine_from_scenario(SC, swarm="t", agent_id=1)
    m = machine_from_scenario(SC, swarm="t", agent_id=2, map_builder=never, lockstep=False)
    assert m.config.lockstep is False and m.state == "discover"
    assert dataclasses.is_dataclass(m.config)
