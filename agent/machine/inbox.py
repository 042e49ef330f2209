"""The round inbox: the ring's round values ψ_j^r, p̂_j^r held by round, and the window rules
that keep forged, stale or premature ones out (each refusal counted by reason).

Round windows: values are kept only within t … t+2 (lockstep: no peer can be more than one round
ahead, and none that is behind still counts) or t ± round_window (async agents drift apart); before
cover our round is 0. Senders: a member that has not left by round r (`not_member`), an admitted
joiner only once its "join" Hello is in and from its first round on (`before_admission`). A final
state (round = iterations) counts only from a member near the end — lockstep: our own t ≥
iterations − 2 (the phase says); async: its own last ψ within FINAL_SLACK of the end
(`early_final`). An admission notice names a first round a coordinator within the window could
have named (`admission_ok`). Rejects are counted as future_round, stale_round, early_final,
before_admission, not_member.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

from poricov.agent.machine.ring import LATE_ADMISSION, NEVER, Membership

FINAL_SLACK = 5
"""Async: a final-state notice counts only if the sender's last ψ we hold is this near the end."""

Count = Callable[[str], None]


class RoundInbox:
    """psi[r][j], p[r][j]: round-r values of j; latest[j] = (ψ round, ψ, p̂, p̂ round), the newest
    of each (async rounds use them whatever their round). window: 2 (lockstep) or round_window."""

    def __init__(self, window: int):
        self.window = window
        self.psi: dict[int, dict[int, float]] = {}
        self.p: dict[int, dict[int, np.ndarray]] = {}
        self.latest: dict[int, tuple[int, float, np.ndarray | None, int]] = {}

    # -- the rules ---------------------------------------------------------------------------
    def in_window(self, r: int, t: int) -> bool:
        return t - self.window <= r <= t + self.window

    def window_ok(self, r: int, t: int, count: Count) -> bool:
        """Is round r inside the window around our round t? Otherwise counted."""
        if r > t + self.window:
            count("future_round")
            return False
        if r < t - self.window:
            count("stale_round")
            return False
        return True

    def admission_ok(self, R: int, t: int, steps: int, count: Count) -> bool:
        """Could a coordinator within the round window of our round t have named R as a joiner's
        first round? It names max(t_c + 2, steps) (poricov.agent.machine.ring): an admission notice
        further ahead (a forged round) or older than the window and LATE_ADMISSION (a replay) is
        counted and refused."""
        return self._not_far(R, max(t + self.window + 2, steps), t, count)

    def notice_ok(self, r: int, t: int, count: Count) -> bool:
        """A re-link notice of round r, around our round t: inside the window, or up to
        LATE_ADMISSION rounds late (links that reorder); otherwise counted and refused."""
        return self._not_far(r, t + self.window, t, count)

    def _not_far(self, r: int, latest: int, t: int, count: Count) -> bool:
        """r ≤ latest (else counted future_round) and at most the window or LATE_ADMISSION rounds
        before our round t (else stale_round)."""
        if r > latest:
            count("future_round")
            return False
        if r < t - max(self.window, LATE_ADMISSION):
            count("stale_round")
            return False
        return True

    def accepts(self, r: int, sender: int, members: Membership, t: int, floor: bool, count: Count) -> bool:
        """Round-r values of `sender` we keep: from a member (or an admitted joiner whose "join"
        Hello is in, from its first round on), not below t when `floor` (lockstep: a round once
        computed takes no more values), inside the window around t."""
        if sender in members.join_at:
            if sender not in members.join_fresh or r < members.join_at[sender]:
                count("before_admission")
                return False
        elif members.dead_at.get(sender, NEVER) <= r:
            count("not_member")
            return False
        if floor and r < t:
            count("stale_round")
            return False
        return self.window_ok(r, t, count)

    def keeps_any(self, r: int) -> bool:
        """Before admission a joiner does not know the swarm's round: keep any, but only the last
        few rounds (bounded memory; a forged far-future round cannot make us drop real ones)."""
        rounds = sorted(set(self.psi) | set(self.p))
        if len(rounds) >= 4 * self.window and r not in rounds:
            for old in rounds[: len(rounds) - 4 * self.window + 1]:
                self.psi.pop(old, None)
                self.p.pop(old, None)
        return True

    def final_counts(self, sender: int, members: Membership, near: bool | None, iterations: int,
                     count: Count) -> bool:
        """Does a final-state notice of `sender` count? near: lockstep, whether our round is near
        the end (the phase knows); None in async mode (judged by the sender's own last ψ)."""
        if near is None:
            near = self.latest.get(sender, (-1,))[0] >= iterations - FINAL_SLACK
        if sender not in members.ids or not near:
            count("early_final")
            return False
        return True

    # -- holding values ----------------------------------------------------------------------
    def put_partition(self, r: int, sender: int, psi: float, p_xi: np.ndarray | None):
        """A PartitionState: ψ (and p̂, when it carries one) of round r."""
        self.psi.setdefault(r, {})[sender] = psi
        r0, psi0, p, pr = self.latest.get(sender, (-1, 0.0, None, -1))
        if r >= r0:
            r0, psi0 = r, psi
        if p_xi is not None:
            self.p.setdefault(r, {})[sender] = p_xi
            if r >= pr:
                p, pr = p_xi, r
        self.latest[sender] = (r0, psi0, p, pr)

    def put_position(self, r: int, sender: int, p_xi: np.ndarray):
        self.p.setdefault(r, {})[sender] = p_xi
        r0, psi0, p, pr = self.latest.get(sender, (-1, 0.0, None, -1))
        if r >= pr:
            self.latest[sender] = (r0, psi0, p_xi, r)

    def holds(self, j: int, r: int) -> bool:
        """Both round-r values of j are in."""
        return j in self.psi.get(r, {}) and j in self.p.get(r, {})

    def has_latest(self, j: int) -> bool:
        """Async: both a ψ and a p̂ of j are held (a Position alone leaves ψ a placeholder)."""
        v = self.latest.get(j)
        return v is not None and v[0] >= 0 and v[2] is not None

    # -- letting go --------------------------------------------------------------------------
    def forget(self, x: int, from_round: int = 0):
        """Drop x's values of rounds ≥ from_round (those it sent as a member of our ring stay)."""
        if from_round == 0:
            self.latest.pop(x, None)
        for box in (self.psi, self.p):
            for r in box:
                if r >= from_round:
                    box[r].pop(x, None)

    def drop_sender(self, j: int):
        self.latest.pop(j, None)
        for box in (self.psi, self.p):
            for r in box:
                box[r].pop(j, None)

    def drop_through(self, t: int):
        """Round t is computed: its values and older ones are no longer needed."""
        for box in (self.psi, self.p):
            for r in [r for r in box if r <= t]:
                del box[r]

    def drop_before(self, R: int):
        for box in (self.psi, self.p):
            for r in [r for r in box if r < R]:
                del box[r]
