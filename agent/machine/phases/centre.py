"""centre — leader-following consensus on the virtual centre (poricov.agent.consensus) over ring
neighbours. Leaders are the agents whose sector touches the outer circle: in a sectorial
partition every sector does (bars run from the centre to the outer circle), so by default every
agent is a leader, holds c* = 0 and is done at round 0; config.centre_leaders narrows the set
(tests exercise the follower iteration). A follower stops when its own step and its neighbours'
last steps are ≤ tol. The consensus uses only ring neighbours' values."""
from __future__ import annotations

import numpy as np

from poricov.agent.consensus import consensus_step
from poricov.agent.machine.phases.base import Phase, goto
from poricov.protocol.messages import CentreConsensus

C_STAR = np.zeros(2)
"""The virtual centre of Ξ: the mapper normalises Ξ to the unit disk, so c* is the origin."""


class CentreMail:
    """Neighbours' ĉ_j by round, and each one's final value (it stopped iterating). Held from
    the start: a faster neighbour's values come before we reach the centre phase."""

    def __init__(self):
        self.by_round: dict[int, dict[int, CentreConsensus]] = {}
        self.final: dict[int, CentreConsensus] = {}

    def put(self, msg: CentreConsensus, sender: int):
        if msg.done:
            self.final[sender] = msg
        self.by_round.setdefault(msg.round, {})[sender] = msg

    def value_of(self, j: int, r: int) -> CentreConsensus | None:
        """j's round-r value — or its final one, if it stopped at or before r."""
        msg = self.by_round.get(r, {}).get(j)
        if msg is not None:
            return msg
        fin = self.final.get(j)
        return fin if fin is not None and fin.round <= r else None


class Centre(Phase):
    """mail: the neighbours' values (taken over from the machine); done: our last value is final.
    The round and ĉ_i are the machine's centre_round and centre_value (its report)."""

    NAME = "centre"
    TIMERS = ("centre.stall",)

    def __init__(self, m):
        super().__init__(m)
        self.mail, m.centre_mail = m.centre_mail, None
        self.done = False

    def is_leader(self) -> bool:
        lead = self.m.config.centre_leaders
        return lead is None or self.m.me in lead

    def neighbours(self) -> list[int]:
        m = self.m
        alive = [i for i in m.members.ids if i not in m.members.dead_at]
        k = alive.index(m.me)
        n = len(alive)
        return sorted({alive[(k - 1) % n], alive[(k + 1) % n]} - {m.me})

    def enter(self):
        m = self.m
        m.centre_round = 0
        if self.is_leader():
            m.centre_value = C_STAR.copy()
        else:
            m.centre_value = m.state0.p[m.state0.ids.index(m.me)].copy()
        self.publish(0.0, done=self.is_leader())
        if self.is_leader():
            return self.finish()
        m.set_timer("centre.stall", m.config.stall_warning)
        return self.advance()

    def publish(self, step: float, done: bool):
        m = self.m
        self.done = done
        m.publish("centre", CentreConsensus(m.env(m.centre_round), value=m.centre_value, residual=float(step),
                                            leader=self.is_leader(), done=done))

    def centre_value(self, msg: CentreConsensus, sender: int):
        self.mail.put(msg, sender)
        return self.advance()

    def advance(self):
        m, cfg = self.m, self.m.config
        while not self.done:
            nbrs = self.neighbours()
            got = [self.mail.value_of(j, m.centre_round) for j in nbrs]
            if any(g is None for g in got):
                return None
            # ĉ_j ← (deg_j + 1)⁻¹ (ĉ_j + Σ_l ĉ_l) on the star of this agent (poricov.agent.consensus)
            vals = np.vstack([m.centre_value] + [g.value for g in got])
            star = [list(range(1, len(nbrs) + 1))] + [[0] for _ in nbrs]
            new = consensus_step(vals, star, np.zeros(len(vals), dtype=bool), C_STAR)[0]
            step = float(np.linalg.norm(new - m.centre_value))
            self.mail.by_round.pop(m.centre_round - 1, None)
            m.centre_value = new
            m.centre_round += 1
            quiet = step <= cfg.centre_tol and all(g.done or g.residual <= cfg.centre_tol for g in got)
            capped = m.centre_round >= cfg.centre_max_rounds
            if capped and not quiet:
                m.log("warning", "centre consensus hit its round cap", rounds=m.centre_round, step=step)
            self.publish(step, done=quiet or capped)
            if self.done:
                return self.finish()
        return None

    def finish(self):
        m = self.m
        residual = float(np.linalg.norm(m.centre_value - C_STAR))
        m.metrics(0, centre_rounds=m.centre_round, centre_residual=residual, centre_leader=int(self.is_leader()))
        m.log("info", "virtual centre agreed", rounds=m.centre_round, residual=residual)
        return goto("plan")

    def waiting_for(self) -> list[int]:
        return [j for j in self.neighbours() if self.mail.value_of(j, self.m.centre_round) is None]
