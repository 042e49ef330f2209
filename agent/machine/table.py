"""The agent machine's transition table: (phase, event type, timer name) → handler, checked when
this module is imported (a malformed machine fails when it is defined, not at 3 a.m.).

The timer name is given only for TimerFired (None otherwise); (phase, TimerFired, None) handles
the timers of a phase's delegate (the MapPhase object's own). A handler is a method of the phase's
class; its targets are the phases it may leave the machine in (entering a phase may move on at
once: map → centre → plan for a leader).
"""
from __future__ import annotations

from dataclasses import dataclass

from poricov.agent.events import (
    EVENT_TYPES, CommandReceived, Event, MessageReceived, PeerJoined, PeerLeft, PoseMeasured, Tick, TimerFired,
)
from poricov.agent.machine.phases.base import Phase
from poricov.agent.machine.phases.centre import Centre
from poricov.agent.machine.phases.converged import Converged, Stopped
from poricov.agent.machine.phases.cover import Cover
from poricov.agent.machine.phases.discover import Discover
from poricov.agent.machine.phases.join import Join
from poricov.agent.machine.phases.map import Map
from poricov.agent.machine.phases.plan import Plan


class IllegalEventError(RuntimeError):
    """The driver fed an event the machine does not accept in its current phase."""


class TransitionTableError(ValueError):
    """The transition table is malformed (raised when it is defined)."""


@dataclass(frozen=True)
class Transition:
    """handler: a method name of the phase's class; targets: the phases the handler may leave the machine in."""

    handler: str
    targets: frozenset[str]


def _t(handler: str, *targets: str) -> Transition:
    return Transition(handler, frozenset(targets))


PHASE_CLASSES: dict[str, type[Phase]] = {
    cls.NAME: cls for cls in (Discover, Map, Centre, Plan, Join, Cover, Converged, Stopped)}
PHASES = tuple(PHASE_CLASSES)
INITIAL_PHASE = "discover"
TERMINAL_PHASES = frozenset({"converged", "stopped"})
REQUIRED_EVERYWHERE = (MessageReceived, PeerJoined, PeerLeft, CommandReceived, PoseMeasured)
"""Events that come when the world sends them: legal in every phase (peer join/leave handled
everywhere; an external body's pose kept whatever the phase, and resuming a round that waits for it)."""

_MAPPED = ("map", "centre", "plan", "join")
_AFTER_PLAN = ("plan", "cover", "converged", "stopped")
_ROUNDS = ("cover", "converged", "stopped")
_AFTER_COVER = ("cover", "join", "converged", "stopped")
_AFTER_JOIN = ("join", "cover", "converged", "stopped")

TRANSITIONS: dict[tuple[str, type[Event], str | None], Transition] = {
    ("discover", MessageReceived, None): _t("on_message", "discover", "map", "converged"),
    ("discover", TimerFired, "discover.hello"): _t("hello_timer", "discover"),
    ("discover", PeerJoined, None): _t("on_peer_joined", "discover"),
    ("discover", PeerLeft, None): _t("on_peer_left", "discover"),
    ("discover", CommandReceived, None): _t("on_command", "discover", "map", "stopped"),
    ("discover", Tick, None): _t("on_tick", "discover"),
    ("discover", PoseMeasured, None): _t("on_pose", "discover"),

    ("map", MessageReceived, None): _t("on_message", *_MAPPED),
    ("map", TimerFired, "map.begin"): _t("begin_timer", *_MAPPED),
    ("map", TimerFired, None): _t("delegate_timer", *_MAPPED),
    ("map", PeerJoined, None): _t("on_peer_joined", "map"),
    ("map", PeerLeft, None): _t("on_peer_left", "map"),
    ("map", CommandReceived, None): _t("on_command", "map", "stopped"),
    ("map", Tick, None): _t("on_tick", "map"),
    ("map", PoseMeasured, None): _t("on_pose", "map"),

    ("centre", MessageReceived, None): _t("on_message", "centre", "plan"),
    ("centre", TimerFired, "centre.stall"): _t("stall_timer", "centre"),
    ("centre", PeerJoined, None): _t("on_peer_joined", "centre"),
    ("centre", PeerLeft, None): _t("on_peer_left", "centre", "plan"),
    ("centre", CommandReceived, None): _t("on_command", "centre", "stopped"),
    ("centre", Tick, None): _t("on_tick", "centre"),
    ("centre", PoseMeasured, None): _t("on_pose", "centre"),

    ("plan", MessageReceived, None): _t("on_message", *_AFTER_PLAN),
    ("plan", TimerFired, "plan.episode"): _t("episode_timer", *_AFTER_PLAN),
    ("plan", TimerFired, "plan.stall"): _t("stall_timer", "plan"),
    ("plan", TimerFired, "plan.resend"): _t("resend_timer", "plan"),
    ("plan", PeerJoined, None): _t("on_peer_joined", "plan"),
    ("plan", PeerLeft, None): _t("on_peer_left", *_AFTER_PLAN),
    ("plan", CommandReceived, None): _t("on_command", "plan", "stopped"),
    ("plan", Tick, None): _t("on_tick", "plan"),
    ("plan", PoseMeasured, None): _t("on_pose", "plan"),

    # join (Appendix F, forwards): a restarted or new agent, or one the swarm went on without,
    # asks to be admitted, adopts the swarm's round and enters the ring (poricov.agent.machine.ring)
    ("join", MessageReceived, None): _t("on_message", *_AFTER_JOIN),
    ("join", TimerFired, "join.request"): _t("request_timer", "join"),
    ("join", TimerFired, "join.stall"): _t("stall_timer", "join"),
    ("join", PeerJoined, None): _t("on_peer_joined", "join"),
    ("join", PeerLeft, None): _t("on_peer_left", *_AFTER_JOIN),
    ("join", CommandReceived, None): _t("on_command", "join", "stopped"),
    ("join", Tick, None): _t("on_tick", "join"),
    ("join", PoseMeasured, None): _t("on_pose", "join"),

    ("cover", MessageReceived, None): _t("on_message", *_AFTER_COVER),
    ("cover", TimerFired, "cover.round"): _t("round_timer", *_ROUNDS),
    ("cover", TimerFired, "cover.stall"): _t("stall_timer", "cover"),
    ("cover", TimerFired, "cover.merge_wait"): _t("merge_wait_timer", *_ROUNDS),
    ("cover", TimerFired, "cover.alone"): _t("alone_timer", *_ROUNDS),
    ("cover", TimerFired, "cover.probation"): _t("probation_timer", "cover"),
    ("cover", TimerFired, "cover.views"): _t("views_timer", "cover"),
    ("cover", TimerFired, "cover.resend_plan"): _t("resend_plan_timer", "cover"),
    ("cover", PeerJoined, None): _t("on_peer_joined", "cover"),
    ("cover", PeerLeft, None): _t("on_peer_left", *_AFTER_COVER),
    ("cover", CommandReceived, None): _t("on_command", "cover", "stopped"),
    ("cover", Tick, None): _t("on_tick", "cover"),
    # an external body's pose: a round that waits for it goes on (and may finish or park)
    ("cover", PoseMeasured, None): _t("on_pose", *_ROUNDS),

    # terminal: the phase's timers died with it (CancelTimer on leaving) but the final-state re-send
    ("converged", MessageReceived, None): _t("on_message", "converged"),
    ("converged", TimerFired, "converged.resend"): _t("resend_timer", "converged"),
    ("converged", PeerJoined, None): _t("on_peer_joined", "converged"),
    ("converged", PeerLeft, None): _t("on_peer_left", "converged"),
    ("converged", CommandReceived, None): _t("on_command", "converged", "stopped"),
    ("converged", Tick, None): _t("on_tick", "converged"),
    ("converged", PoseMeasured, None): _t("on_pose", "converged"),

    ("stopped", MessageReceived, None): _t("ignore", "stopped"),
    ("stopped", PeerJoined, None): _t("ignore", "stopped"),
    ("stopped", PeerLeft, None): _t("ignore", "stopped"),
    ("stopped", CommandReceived, None): _t("ignore", "stopped"),
    ("stopped", Tick, None): _t("ignore", "stopped"),
    ("stopped", PoseMeasured, None): _t("ignore", "stopped"),
}


def _name(ev) -> str:
    return getattr(ev, "__name__", repr(ev))


def _reach(edges: dict[str, set[str]], start: str) -> set[str]:
    seen, todo = {start}, [start]
    while todo:
        for q in edges[todo.pop()]:
            if q not in seen:
                seen.add(q)
                todo.append(q)
    return seen


def validate_table(table: dict, phases: dict[str, type[Phase]] = PHASE_CLASSES, initial: str = INITIAL_PHASE,
                   terminal=TERMINAL_PHASES) -> None:
    """Raise TransitionTableError unless: every key is (known phase, known event type, timer name
    for TimerFired only); every handler is a method of the phase's class; every target is a phase;
    every phase handles the network events; every timer a phase sets (its TIMERS) has a row, and
    every timer row names one it sets (or, with None, its delegate's: DELEGATE_TIMERS); every phase
    is reachable from `initial`; every non-terminal phase can reach a terminal one (no trap
    states); terminal phases only lead to terminal phases."""
    problems: list[str] = []
    known = set(phases)
    if initial not in known:
        problems.append(f"initial phase {initial!r} is not a phase")
    if not set(terminal) <= known:
        problems.append(f"terminal phases {sorted(set(terminal) - known)} are not phases")
    for name, cls in phases.items():
        if getattr(cls, "NAME", None) != name:
            problems.append(f"phase {name!r} is class {cls.__name__} named {getattr(cls, 'NAME', None)!r}")
    edges: dict[str, set[str]] = {p: set() for p in phases}
    for key, tr in table.items():
        if not (isinstance(key, tuple) and len(key) == 3):
            problems.append(f"key {key!r} is not (phase, event type, timer name)")
            continue
        phase, ev, timer = key
        row = f"({phase!r}, {_name(ev)}, {timer!r})"
        if phase not in known:
            problems.append(f"{row} names an unknown phase")
            continue
        cls = phases[phase]
        if ev not in EVENT_TYPES:
            problems.append(f"{row} names an unknown event type")
        elif ev is TimerFired:
            if timer is None and cls.DELEGATE_TIMERS is None:
                problems.append(f"{row}: phase {phase!r} has no delegate whose timers it could handle")
            elif timer is not None and timer not in cls.TIMERS:
                problems.append(f"{row} names a timer that phase {phase!r} never sets")
        elif timer is not None:
            problems.append(f"{row} names a timer for an event that is no timer")
        if not callable(getattr(cls, tr.handler, None)):
            problems.append(f"{row} → handler {tr.handler!r} does not exist on {cls.__name__}")
        bad = set(tr.targets) - known
        if bad:
            problems.append(f"{row} targets unknown phases {sorted(bad)}")
        edges[phase] |= set(tr.targets) & known
    for phase, cls in phases.items():
        for ev in REQUIRED_EVERYWHERE:
            if (phase, ev, None) not in table:
                problems.append(f"phase {phase!r} does not handle {ev.__name__}")
        for timer in cls.TIMERS:
            if (phase, TimerFired, timer) not in table:
                problems.append(f"phase {phase!r} sets timer {timer!r} but has no row for it")
    if initial in known:
        seen = _reach(edges, initial)
        for p in phases:
            if p not in seen:
                problems.append(f"phase {p!r} is unreachable from {initial!r}")
    for p in phases:
        if p in terminal:
            if edges[p] - set(terminal):
                problems.append(f"terminal phase {p!r} leads out to {sorted(edges[p] - set(terminal))}")
        elif not _reach(edges, p) & set(terminal):
            problems.append(f"phase {p!r} is a trap: no path to a terminal phase {sorted(terminal)}")
    if problems:
        raise TransitionTableError("malformed transition table: " + "; ".join(problems) + ".")


validate_table(TRANSITIONS)

TIMED_PHASES = frozenset(p for p, ev, _ in TRANSITIONS if ev is TimerFired)
"""Phases that take timers: there a timer that is no longer armed is stale (counted), elsewhere illegal."""
