"""What every phase does alike: take a message apart and route it, note peers coming and going,
obey commands — with hooks (no-ops here) where a phase does something of its own.

A handler (a method named in the transition table) — and every hook it calls — returns the next
phase, goto(name, …): its name and its constructor's arguments (the machine builds and enters it),
or None to stay; its actions are data it hands to the machine (`m.emit` …). Network input is
never fatal: a message that is foreign, mis-keyed, from a non-member or stale is dropped and
counted in `m.counters` (reported in Metrics).
"""
from __future__ import annotations

from dataclasses import dataclass, field

from poricov.agent.events import (
    CommandReceived, Event, MessageReceived, PeerJoined, PeerLeft, PoseMeasured, Publish, Tick, TimerFired,
)
from poricov.agent.machine.body_loop import note_pose
from poricov.agent.map_phase import MAP_MESSAGE_TYPES
from poricov.protocol.messages import (
    CentreConsensus, Command, EpisodeChoice, EpisodeCost, Hello, PartitionState, Position, RingMembership,
)


@dataclass(frozen=True)
class Next:
    """Where a handler takes the machine: the next phase's name and what its constructor takes
    besides the machine (gen_statem's next state and its data)."""

    phase: str
    args: dict = field(default_factory=dict)


def goto(phase: str, **args) -> Next:
    return Next(phase, args)


class Phase:
    """One phase of the agent and the data it owns (built on entry, dropped on leaving); m is the
    AgentMachine (what the agent knows whatever its phase, and the plumbing).

    NAME           : the phase name (AgentMachine.state).
    TIMERS         : the timers it sets; each has a row in the table and dies with the phase.
    DELEGATE_TIMERS: a prefix for timers armed by a delegate (the MapPhase object), handled by
                     the phase's (phase, TimerFired, None) row.
    HELLO_WHERE    : our Hello's last capability in this phase (None: assembling past discovery).
    IN_ROUNDS      : our round is m.t (else 0) for the round windows and our Hello.
    FLOOR          : lockstep: values of rounds we have computed are stale.
    FORGIVES       : a peer that left and came back before any round was played is no failure.
    """

    NAME = ""
    TIMERS: tuple[str, ...] = ()
    DELEGATE_TIMERS: str | None = None
    HELLO_WHERE: str | None = None
    IN_ROUNDS = False
    FLOOR = False
    FORGIVES = False

    def __init__(self, m):
        self.m = m

    def enter(self) -> Next | None:
        """Entering: the phase's first actions (timers, publications); may move on at once."""
        return None

    def round_now(self) -> int:
        return self.m.t if self.IN_ROUNDS else 0

    # -- table handlers ----------------------------------------------------------------------
    def ignore(self, event: Event):
        self.m.count("ignored_" + type(event).__name__)

    def on_tick(self, event: Tick):
        pass  # the machine runs on its own timers; ticks are accepted for drivers that send them

    def on_command(self, event: CommandReceived) -> Next | None:
        return self.command(event.command)

    def on_peer_joined(self, event: PeerJoined) -> Next | None:
        if self.note_joined(event.agent_id):
            self.m.hello()  # let the newcomer learn us even if it missed earlier Hellos
        return None

    def on_peer_left(self, event: PeerLeft) -> Next | None:
        self.note_left(event.agent_id)
        return self.advance()

    def on_pose(self, event: PoseMeasured) -> Next | None:
        """An external body's pose: kept (a bad one counted and dropped), then pose_in."""
        return self.pose_in() if note_pose(self.m, event) else None

    def stall_timer(self, event: TimerFired):
        m = self.m
        m.log("warning", "still waiting", waiting_for=self.waiting_for())
        m.set_timer(event.name, m.config.stall_warning)

    def on_message(self, event: MessageReceived) -> Next | None:
        m, msg = self.m, event.message
        pk = m.key_of(event.key)
        if pk is None:
            return None
        tag = getattr(type(msg), "TYPE", None)
        if tag is None or pk.message_type != tag:
            m.count("wrong_type")
            return None
        if msg.env.swarm != m.swarm:
            m.count("foreign_swarm")
            return None
        if pk.agent is not None and pk.kind != "cmd" and pk.agent != msg.env.sender:
            m.count("sender_mismatch")
            return None
        if tag == "command":
            return self.command(msg) if pk.all_agents or pk.agent == m.me else None
        sender = msg.env.sender
        if sender == m.me:
            return None  # our own publication echoed back
        if tag == "metrics":
            return None
        peer = m.members.is_peer(sender, m.n_agents)
        if peer and tag != "hello":
            m.members.moved_on.add(sender)  # only Hellos come from a discovering agent
        if tag in MAP_MESSAGE_TYPES:
            return self.map_message(event.key, msg)
        if not peer:
            m.count("unknown_sender")
            return None
        return getattr(self, "msg_" + tag)(msg, sender)

    # -- hooks: what a phase does of its own (defaults: nothing) -----------------------------
    def advance(self) -> Next | None:
        """Something the phase waits for may have come in: go as far as it can."""
        return None

    def waiting_for(self) -> list[int]:
        return []

    def pose_in(self) -> Next | None:
        """An external body's pose came in (a round may wait for it)."""
        return None

    def map_message(self, key: str, msg) -> Next | None:
        """Done mapping: still answer a peer's map re-sends (only the MapStep's publications)."""
        for a in self.m.map_phase.on_message(key, msg).actions:
            if isinstance(a, Publish):
                self.m.emit(a)
        return None

    def hello_heard(self, sender: int, where: str, msg: Hello) -> Next | None:
        return None

    def resolved(self, j: int):
        """No view of j is to be waited for: it said it is not covering, or it left."""

    def join_requested(self, x: int):
        """x asked to be admitted (its values from now on are new)."""

    def ring_view(self, msg: RingMembership, sender: int) -> Next | None:
        """A RingMembership that is no departure notice: an admission or a view."""
        return None

    def admission_lapsed(self):
        """An admitted joiner left before taking its place."""

    def centre_value(self, msg: CentreConsensus, sender: int) -> Next | None:
        return None  # after the centre phase: nobody waits for it

    def episode_cost_in(self, k: int) -> Next | None:
        return None

    def peer_planning(self, sender: int, choice: bool):
        """A plan message (EpisodeCost, or a repeated EpisodeChoice: choice) from `sender`."""

    def episode_choice_in(self) -> Next | None:
        return None

    def accepts(self, msg, sender: int) -> bool:
        m = self.m
        return m.inbox.accepts(msg.round, sender, m.members, self.round_now(), self.FLOOR and m.config.lockstep,
                               m.count)

    def values_in(self) -> Next | None:
        """Round values came in."""
        return None

    def final_near(self) -> bool:
        """Lockstep: our own round is near the end (a finished peer is at most one round ahead)."""
        return False

    def final_notice(self, msg, sender: int) -> Next | None:
        """A round-`iterations` PartitionState/Position: the sender's final state — it is done,
        if it is a member and near the end (poricov.agent.machine.inbox)."""
        m = self.m
        near = self.final_near() if m.config.lockstep else None
        if m.inbox.final_counts(sender, m.members, near, m.scenario.iterations, m.count) \
                and sender not in m.members.done_peers:
            m.members.done_peers.add(sender)
            return self.peer_done()
        return None

    def peer_done(self) -> Next | None:
        return None

    def departure_round(self, j: int) -> int:
        """The first round without j, whose token just vanished (before cover: 0)."""
        return 0

    def crash_due(self, at_round: int) -> bool:
        return False

    def before_stop(self):
        """A stop command: what to say before stopping."""

    def start_command(self) -> Next | None:
        return None

    # -- shared pieces -----------------------------------------------------------------------
    def note_joined(self, j: int) -> bool:
        """Peer j's token appeared (False: it is our own)."""
        m = self.m
        if j == m.me:
            return False
        members = m.members
        members.live.add(j)
        if j in members.dead_at:
            m.count("peer_returned")
            m.log("info", "peer re-appeared after leaving", peer=j)
            if self.FORGIVES and members.dead_at[j] == 0:
                del members.dead_at[j]  # back before any round was played without it: a flap, not a failure
        return True

    def note_left(self, j: int):
        """Peer j's token vanished: it leaves the ring (from departure_round) and any admission."""
        m, members = self.m, self.m.members
        members.live.discard(j)
        members.moved_on.discard(j)  # a process started again discovers again
        members.join_requests.discard(j)
        self.resolved(j)
        members.join_fresh.discard(j)
        if j in members.join_at:
            self.cancel_admission(j)  # admitted but gone before it took its place
        if j == m.me or j not in members.ids:
            return
        R = self.departure_round(j)
        if j not in members.dead_at:
            members.dead_at[j] = R
            m.log("warning", "peer left", peer=j, from_round=R)
        elif R < members.dead_at[j]:
            # a member's notice named a later round: it holds j's values of rounds we never got
            # (a SIGKILL lost them on our link alone) and never will, now j's token is gone —
            # without j from our first missing round, as if this PeerLeft had come first (the
            # others, past that round, take our notice as a late_removal)
            m.count("values_lost")
            m.log("warning", "peer left before its values of a round reached us", peer=j,
                  from_round=R, notice_round=members.dead_at[j])
            members.dead_at[j] = R

    def cancel_admission(self, j: int):
        m = self.m
        del m.members.join_at[j]
        m.members.sent_admissions.pop(j, None)
        m.log("warning", "admitted peer left before taking its place", peer=j)
        self.admission_lapsed()

    def command(self, cmd) -> Next | None:
        m = self.m
        if not isinstance(cmd, Command):
            m.count("bad_command")
            return None
        if cmd.action == "start":
            return self.start_command()
        if cmd.action == "stop":
            m.log("info", "stop command")
            self.before_stop()
            return goto("stopped", say_stop=True)
        if cmd.action != "fault":
            return None
        at = cmd.params.get("at_round")
        if cmd.kind == "kill" and isinstance(at, int) and not isinstance(at, bool) and at >= 0:
            m.park_at = at
            m.log("info", "kill fault armed", at_round=m.park_at)
            return None
        if cmd.kind == "crash" and (at is None or (isinstance(at, int) and not isinstance(at, bool) and at >= 0)):
            if at is None or self.crash_due(at):
                m.crash()
            else:
                m.crash_at = at
                m.log("info", "crash fault armed", at_round=at)
            return None
        m.count("unsupported_fault")
        m.log("warning", "unsupported fault command", kind=cmd.kind, params=dict(cmd.params))
        return None

    # -- messages ----------------------------------------------------------------------------
    def msg_hello(self, msg: Hello, sender: int) -> Next | None:
        m = self.m
        where = msg.capabilities[-1] if msg.capabilities else ""
        if sender not in m.members.known:
            m.members.known.add(sender)
            m.hello()  # the newcomer may have missed our earlier Hellos
        elif where == "discover" and self.NAME != "discover" and sender not in m.members.moved_on:
            # still discovering (it re-announces until it has heard every agent) and we have moved
            # on: our answer to its first Hello may have been lost, and we announce no more (a
            # replay of its discovery Hello, once it has moved on too, is not answered)
            m.hello()
        if where != "discover":
            m.members.moved_on.add(sender)
        if where != "cover":
            self.resolved(sender)
        if where == "join":
            # its later values are new (FIFO link: old ones came before)
            m.inbox.forget(sender, m.members.first_new_round(sender))
            m.members.join_fresh.add(sender)
            self.join_requested(sender)
        return self.hello_heard(sender, where, msg)

    def msg_ring(self, msg: RingMembership, sender: int) -> Next | None:
        if sender in msg.removed:
            return self.departure_notice(msg, sender)
        return self.ring_view(msg, sender)

    def departure_notice(self, msg: RingMembership, sender: int) -> Next | None:
        """The sender leaves from round msg.round on."""
        m, members = self.m, self.m.members
        if (sender not in members.ids and sender not in members.join_at) \
                or not m.inbox.window_ok(msg.round, self.round_now(), m.count):
            return None
        if sender in members.join_at:  # admitted, not placed: a dead_at of its own is from before
            if sender not in members.ids and set(msg.ids).isdisjoint(members.alive(m.t)):
                # the goodbye to the ring it left to join ours (a healed partition), overtaken
                # by our admission of it: senders are not ordered with each other
                m.count("old_ring_departure")
                return None
            self.cancel_admission(sender)
            if sender not in members.ids:
                return self.advance()
        if sender not in members.dead_at or members.dead_at[sender] > msg.round:
            members.dead_at[sender] = msg.round
            m.log("info", "departure notice", peer=sender, at_round=msg.round)
            return self.advance()
        return None

    def msg_centre(self, msg: CentreConsensus, sender: int) -> Next | None:
        if sender in self.m.members.dead_at:
            self.m.count("not_member")
            return None
        return self.centre_value(msg, sender)

    def msg_episode_cost(self, msg: EpisodeCost, sender: int) -> Next | None:
        m = self.m
        if msg.K != m.scenario.gains.K_star:
            m.count("episode_K_mismatch")
            return None
        costs = m.episodes.costs
        if msg.k in costs and costs[msg.k] != msg.cost:
            m.count("episode_conflict")
            m.log("error", "two costs for one episode", k=msg.k, ours=costs[msg.k], theirs=msg.cost)
            return None
        costs[msg.k] = msg.cost
        self.peer_planning(sender, choice=False)
        return self.episode_cost_in(msg.k)

    def msg_episode_choice(self, msg: EpisodeChoice, sender: int) -> Next | None:
        m = self.m
        if msg.K != m.scenario.gains.K_star:
            m.count("episode_K_mismatch")
            return None
        first = sender not in m.episodes.choices
        m.episodes.choices[sender] = msg.k_star
        self.peer_planning(sender, choice=not first)
        return self.episode_choice_in()

    def msg_partition(self, msg: PartitionState, sender: int) -> Next | None:
        m = self.m
        m.episodes.cover_heard.add(sender)
        if msg.round >= m.scenario.iterations:
            return self.final_state(msg, sender)
        if self.accepts(msg, sender):
            m.inbox.put_partition(msg.round, sender, msg.psi, msg.p_xi)
            return self.values_in()
        return None

    def msg_position(self, msg: Position, sender: int) -> Next | None:
        m = self.m
        if msg.round >= m.scenario.iterations:
            return self.final_state(msg, sender)
        if self.accepts(msg, sender):
            m.inbox.put_position(msg.round, sender, msg.p_xi)
            return self.values_in()
        return None

    def final_state(self, msg, sender: int) -> Next | None:
        if msg.round > self.m.scenario.iterations:
            self.m.count("future_round")
            return None
        return self.final_notice(msg, sender)
