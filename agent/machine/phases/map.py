"""map — a MapPhase (poricov.agent.map_phase) yields the World; the reference one holds it already.
Then every agent builds the same initial SwarmState (poricov.agent.swarm.initial_state) and goes on
to the centre — or, when it found the swarm running, to join it."""
from __future__ import annotations

import numpy as np

from poricov.agent.events import PeerJoined, PeerLeft, SetTimer, TimerFired
from poricov.agent.machine.phases.base import Phase, goto
from poricov.agent.map_phase import MapStep
from poricov.agent.swarm import initial_state
from poricov.protocol.messages import CentreConsensus


class Map(Phase):
    """joining: after mapping, join the running swarm (no centre, no plan)."""

    NAME = "map"
    TIMERS = ("map.begin",)
    DELEGATE_TIMERS = "map."  # the MapPhase object's own timers (e.g. poricov.agent.patch_map_phase)
    FORGIVES = True  # the map phase re-assigns patches on its own (poricov.agent.patch_map_phase)

    def __init__(self, m, joining: bool):
        super().__init__(m)
        self.joining = joining

    def enter(self):
        self.m.log("info", "swarm assembled; mapping", agents=self.m.n_agents)
        self.m.set_timer("map.begin", 0.0)

    def begin_timer(self, event: TimerFired):
        m = self.m
        return self.step(m.map_phase.begin(m.swarm, m.me, m.scenario))

    def delegate_timer(self, event: TimerFired):
        return self.step(self.m.map_phase.on_timer(event.name))

    def on_peer_joined(self, event: PeerJoined):
        j = event.agent_id
        if not self.note_joined(j):
            return None
        nxt = self.step(self.m.map_phase.on_peer_joined(j)) if hasattr(self.m.map_phase, "on_peer_joined") else None
        self.m.hello()
        return nxt

    def on_peer_left(self, event: PeerLeft):
        j = event.agent_id
        self.note_left(j)
        if j != self.m.me and hasattr(self.m.map_phase, "on_peer_left"):
            return self.step(self.m.map_phase.on_peer_left(j))  # e.g. re-assign its patches
        return None

    def map_message(self, key: str, msg):
        return self.step(self.m.map_phase.on_message(key, msg))

    def centre_value(self, msg: CentreConsensus, sender: int):
        self.m.centre_mail.put(msg, sender)

    def step(self, step: MapStep):
        m = self.m
        for a in step.actions:
            if isinstance(a, SetTimer):
                m.arm(a.name)
            m.emit(a)
        if step.result is None:
            return None
        m.world, m.to_surface = step.result.world, step.result.to_surface
        sc = m.scenario
        points = np.array(sc.initial.points) if sc.initial.rule == "explicit" else None
        m.state0 = initial_state(m.world, sc.agents, sc.initial.seed, sc.metric.r_a, points, sc.initial.phases)
        m.members.ids = m.state0.ids
        if self.joining:
            return goto("join", why="the swarm is running")
        return goto("centre")
