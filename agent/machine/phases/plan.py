"""plan — Algorithm 2: episodes k = 1..K* are shared out over the ring (episode k to the alive
agent at ring position (k−1) mod n); each is evaluated WHOLE on the agent's own copy of the swarm
(poricov.agent.planning.run_episode — identical inputs, identical J^k) and published as
EpisodeCost(k, J^k). Each agent takes k* = argmin J^k (lowest k on ties, as np.argmin), publishes
EpisodeChoice, and enters cover once every alive agent's choice is in (disagreement is logged and
counted). Planning messages are re-sent (hello_period, backing off to 8×) until every member is
seen covering (a lost EpisodeCost/EpisodeChoice would otherwise stall planning forever)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from poricov.agent.events import PeerLeft, TimerFired
from poricov.agent.machine.phases.base import Phase, goto
from poricov.agent.planning import run_episode
from poricov.protocol.messages import EpisodeChoice, EpisodeCost


@dataclass
class EpisodeLedger:
    """Alg. 2's costs and choices as heard, whatever the phase (peers plan ahead of us and
    re-send after). costs: k → J^k; mine: the ones we computed (re-sent); choices: peer → its
    k*; choice: ours; cover_heard: peers seen covering (they need no more re-sends)."""

    costs: dict[int, float] = field(default_factory=dict)
    mine: dict[int, float] = field(default_factory=dict)
    choices: dict[int, int] = field(default_factory=dict)
    choice: int | None = None
    cover_heard: set[int] = field(default_factory=set)


def resend_plan(m):
    """Our episode costs and our choice again (a peer may have lost them)."""
    K = m.scenario.gains.K_star
    led = m.episodes
    for k, J in sorted(led.mine.items()):
        m.publish("episode_cost", EpisodeCost(m.env(), k=k, K=K, cost=float(J)))
    if led.choice is not None:
        m.publish("episode_choice", EpisodeChoice(m.env(), k_star=led.choice, K=K, cost=float(led.costs[led.choice])))


def plan_unconfirmed(m) -> bool:
    """Some alive member has not been seen covering yet (it may still miss our plan messages)."""
    return any(j not in m.episodes.cover_heard for j in m.members.alive(0) if j != m.me)


BLIND_STALLS = 4
"""Stall warnings after which a planner that has heard no peer's episode cost at all takes every
missing episode over (with costs heard, it does once they stop coming)."""
RESEND_DOUBLINGS = 3
"""The plan re-send period doubles up to hello_period × 2^RESEND_DOUBLINGS."""


class Plan(Phase):
    """pending: our episodes still to evaluate (one per plan.episode timer: a round of other
    events between two episodes)."""

    NAME = "plan"
    TIMERS = ("plan.episode", "plan.stall", "plan.resend")

    def __init__(self, m):
        super().__init__(m)
        self.pending: list[int] = []
        self.stalls = 0  # stall warnings while planning
        self.heard_at_stall = 0  # episode costs held at the last stall warning
        self.resends = 0  # plan re-sends so far (their period backs off)

    def enter(self):
        m = self.m
        self.assign()
        m.set_timer("plan.stall", m.config.stall_warning)
        m.set_timer("plan.resend", m.config.hello_period)
        return self.advance()

    def assign(self):
        """Our share of the episodes over the alive ring (again after a member left)."""
        m = self.m
        alive = [i for i in m.members.ids if i not in m.members.dead_at]
        idx, n = alive.index(m.me), len(alive)
        K = m.scenario.gains.K_star
        mine = [k for k in range(1, K + 1) if (k - 1) % n == idx and k not in m.episodes.costs]
        for k in mine:
            if k not in self.pending:
                self.pending.append(k)
        if self.pending and not m.armed("plan.episode"):
            m.set_timer("plan.episode", 0.0)

    def episode_timer(self, event: TimerFired):
        m = self.m
        if self.pending:
            k = self.pending.pop(0)
            K = m.scenario.gains.K_star
            _, J = run_episode(m.world, m.state0, k, K, m.steps, m.gains, m.balanced)
            m.episodes.costs[k] = J
            m.episodes.mine[k] = J
            m.publish("episode_cost", EpisodeCost(m.env(), k=k, K=K, cost=float(J)))
            if self.pending:
                m.set_timer("plan.episode", 0.0)
        return self.advance()

    def stall_timer(self, event: TimerFired):
        """Still planning after stall_warning: evaluate episodes nobody has sent yet, too — at the
        first warning those whose owner in our view has left (its token is gone); from the second
        on every one, starting from our own ring position, once planning has stopped moving: no
        episode cost came in since the previous warning, and some peer's cost came in before (or
        it is the BLIND_STALLS-th warning). Agents whose views of the ring differ (one link's lease
        lapsed: its two ends each saw the other leave, nobody else did) share the episodes out
        differently, and an episode can fall to nobody; but on a loaded host a live owner is
        merely slow — with every agent taking every episode over at its second warning (48 agents
        on 2 cores, an episode slower than two warnings) planning took each of them K*
        evaluations. Every agent computes J^k from the same inputs, so a copy agrees bit for bit
        with any that arrives later (msg_episode_cost: no conflict), and an episode heard
        meanwhile leaves our queue."""
        m = self.m
        K = m.scenario.gains.K_star
        self.stalls += 1
        heard, self.heard_at_stall = self.heard_at_stall, len(m.episodes.costs)
        alive = [i for i in m.members.ids if i not in m.members.dead_at]
        idx, n = (alive.index(m.me), len(alive)) if m.me in alive else (0, max(1, len(alive)))
        missing = [k for k in range(1, K + 1) if k not in m.episodes.costs and k not in self.pending]
        still = heard == len(m.episodes.costs) and (bool(set(m.episodes.costs) - set(m.episodes.mine))
                                                    or self.stalls >= BLIND_STALLS)
        if self.stalls == 1 or not still:
            missing = [k for k in missing if not alive or alive[(k - 1) % n] not in m.members.live | {m.me}]
        missing.sort(key=lambda k: (k - 1 - idx) % K)
        if missing:
            m.count("episodes_taken_over", len(missing))
            m.log("warning", "evaluating the episodes nobody sent", episodes=missing)
            self.pending.extend(missing)
            if not m.armed("plan.episode"):
                m.set_timer("plan.episode", 0.0)
        super().stall_timer(event)

    def resend_timer(self, event: TimerFired):
        """Our costs and choice again, hello_period × 1, 2, 4, then 8 apart: every agent's reach
        every agent, so a swarm of N costs N² deliveries a re-send."""
        resend_plan(self.m)
        self.resends += 1
        self.m.set_timer("plan.resend", self.m.config.hello_period * (1 << min(self.resends, RESEND_DOUBLINGS)))

    def on_peer_left(self, event: PeerLeft):
        m = self.m
        self.note_left(event.agent_id)
        if m.me in m.members.ids and event.agent_id in m.members.ids:
            self.assign()  # the leaver's episodes are shared out again
        return self.advance()

    def episode_cost_in(self, k: int):
        if k in self.pending:
            self.pending.remove(k)
        return self.advance()

    def episode_choice_in(self):
        return self.advance()

    def advance(self):
        m, led = self.m, self.m.episodes
        K = m.scenario.gains.K_star
        if led.choice is None and len(led.costs) == K:
            costs = np.array([led.costs[k] for k in range(1, K + 1)])
            led.choice = int(np.argmin(costs)) + 1
            m.publish("episode_choice", EpisodeChoice(m.env(), k_star=led.choice, K=K,
                                                      cost=float(costs[led.choice - 1])))
        if led.choice is None:
            return None
        others = [j for j in m.members.alive(0) if j != m.me]
        if any(j not in led.choices for j in others):
            return None
        differ = {j: led.choices[j] for j in others if led.choices[j] != led.choice}
        if differ:
            m.count("choice_disagreement")
            m.log("error", "agents chose different episodes", ours=led.choice, theirs=differ)
        m.k_star = led.choice
        return goto("cover")

    def waiting_for(self) -> list[int]:
        return [j for j in self.m.members.alive(0) if j not in self.m.episodes.choices and j != self.m.me]
