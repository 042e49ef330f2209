"""discover — Hello from every scenario agent 1..N (answering each new Hello, re-announcing on a
timer; peers past discovery answer each re-announcement); with config.wait_for_start also a
Command "start". A "cover" Hello (a restart with an old
id, or config.join for a new id) means the swarm is running: map, then join it; a "converged" one
means it has finished: nothing to join."""
from __future__ import annotations

from poricov.agent.events import PeerLeft, TimerFired
from poricov.agent.machine.phases.base import Phase, goto
from poricov.protocol.messages import CentreConsensus, Hello

HELLO_BACKOFF = 2.0
"""discover: each re-announcement waits this many times longer than the one before …"""
HELLO_BACKOFF_MAX = 8.0
"""… up to this many config.hello_period."""


class Discover(Phase):
    """go: the start command is in (or not needed); joining: map, then join the running swarm."""

    NAME = "discover"
    TIMERS = ("discover.hello",)
    HELLO_WHERE = "discover"  # peers that have moved on answer it (our first answers may be lost)
    FORGIVES = True

    def __init__(self, m):
        super().__init__(m)
        self.go = not m.config.wait_for_start
        self.joining = m.config.join
        self.swarm_running = False  # a "cover" Hello was heard
        self.hello_delay = m.config.hello_period * HELLO_BACKOFF  # after the next re-announcement

    def hello_timer(self, event: TimerFired):
        """Re-announce, each time HELLO_BACKOFF times later, up to HELLO_BACKOFF_MAX periods: a
        newcomer's Hello is answered at once by everyone (Phase.msg_hello), so re-announcements
        only mend lost messages — at a fixed period N discovering agents cost N² deliveries a
        period, which under load starved the links whose lapses made them discover again."""
        m = self.m
        m.hello()
        m.set_timer("discover.hello", self.hello_delay)
        self.hello_delay = min(self.hello_delay * HELLO_BACKOFF, m.config.hello_period * HELLO_BACKOFF_MAX)

    def on_peer_left(self, event: PeerLeft):
        # before the swarm is assembled a vanished peer may still come back: forget its Hello
        self.m.members.known.discard(event.agent_id)

    def start_command(self):
        self.go = True
        return self.advance()

    def map_message(self, key: str, msg):
        return None  # not mapping yet

    def centre_value(self, msg: CentreConsensus, sender: int):
        self.m.centre_mail.put(msg, sender)

    def hello_heard(self, sender: int, where: str, msg: Hello):
        m = self.m
        if where == "converged":
            m.log("info", "the swarm has finished; nothing to join", peer=sender)
            return goto("converged", rounds_done=False)
        if where == "cover" and not self.swarm_running:
            self.joining = self.swarm_running = True
            m.log("info", "the swarm is already covering: joining it", peer=sender, round=msg.round)
        return self.advance()

    def advance(self):
        m = self.m
        missing = [i for i in range(1, m.n_agents + 1) if i != m.me and i not in m.members.known]
        if self.joining:
            if not self.swarm_running:
                return None  # a joiner waits for a Hello from the covering swarm
        elif missing or not self.go:
            return None
        return goto("map", joining=self.joining)
