"""The terminal phases. converged — the scenario's iterations are done (still answers Hellos). The
agent publishes its final state as round `iterations` (PartitionState and Position, the state
after the last round) and emits Stop only once every other ring member has published its own or
left (departure notice or PeerLeft): a finished agent's token must not vanish while a slower peer
still waits for its last-round values — Zenoh may deliver the PeerLeft before those values (seen
with 24 agents on 2 cores), and the peer would then finish its last round without it. It re-sends
its final state every hello_period until then: a lost copy must not hold a peer.
stopped — Command "stop", or parked by a "kill" fault: every event is ignored (counted)."""
from __future__ import annotations

from poricov.agent.events import Stop, TimerFired
from poricov.agent.machine.phases.base import Phase


class Converged(Phase):
    """rounds_done: we played the iterations (False: the swarm finished before we could join);
    left: Stop emitted."""

    NAME = "converged"
    TIMERS = ("converged.resend",)
    HELLO_WHERE = "converged"
    IN_ROUNDS = True

    def __init__(self, m, rounds_done: bool):
        super().__init__(m)
        self.rounds_done = rounds_done
        self.left = False

    def enter(self):
        m = self.m
        if not self.rounds_done:
            self.left = True
            m.emit(Stop("converged"))
            return
        m.publish_state(m.t)  # round `iterations`: the final state, also "I am done"
        self.advance()
        if not self.left:
            m.set_timer("converged.resend", m.config.hello_period)

    def advance(self):
        """Stop once every other ring member is done (its final state) or gone."""
        m = self.m
        if self.left:
            return
        if all(j == m.me or j in m.members.dead_at or j in m.members.done_peers for j in m.members.ids):
            self.left = True
            m.emit(Stop("converged"))

    def peer_done(self):
        return self.advance()

    def final_near(self) -> bool:
        return True

    def resend_timer(self, event: TimerFired):
        m = self.m
        if not self.left:
            m.publish_state(m.t)
            m.set_timer("converged.resend", m.config.hello_period)


class Stopped(Phase):
    """say_stop: emit Stop (a stop command; a parked agent is SIGKILLed by its supervisor)."""

    NAME = "stopped"

    def __init__(self, m, say_stop: bool):
        super().__init__(m)
        self.say_stop = say_stop

    def enter(self):
        if self.say_stop:
            self.m.emit(Stop("stopped"))
