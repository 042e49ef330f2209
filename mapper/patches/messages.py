"""The interface data patches send each other: flat, frozen records of ints, floats and int64 /
float64 arrays (what the runtime will serialise with msgpack), and the ledger that counts them.

Every sum over received messages goes through `sorted_by_sender`, so a result does not depend on
the order in which messages arrive (floating-point addition is not associative).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class InterfaceValues:
    """Values of a patch's map at interface vertices, sent to one neighbour.

    sender, receiver : patch ids.
    vertices         : (q,) int64 global vertex ids, ascending.
    values           : (q, 2) float64 mapped positions (x, y) at those vertices.
    weights          : (q,) float64 arc-length weights ds(p) of the vertices along the interface.
    """

    sender: int
    receiver: int
    vertices: np.ndarray
    values: np.ndarray
    weights: np.ndarray


@dataclass(frozen=True)
class NormalEquations:
    """One piece's contribution to the global-welding normal equations (eq. eg).

    sender : piece id.
    blocks : (b, 2) int64, the (row piece, column piece) of each 2×2 complex block.
    values : (b, 8) float64, each block's four complex entries as (re, im) pairs, row-major.
    rhs    : (2,) complex entries of the piece's right-hand side as (4,) float64 (re, im, re, im).
    """

    sender: int
    blocks: np.ndarray
    values: np.ndarray
    rhs: np.ndarray


@dataclass(frozen=True)
class SimilarityEstimate:
    """A piece's current similarity T(z) = α z + γ, sent to its neighbours in the iterative solve.

    sender : piece id.  value : (4,) float64 (Re α, Im α, Re γ, Im γ).
    """

    sender: int
    value: np.ndarray


@dataclass(frozen=True)
class SchurContribution:
    """A patch's Schur complement onto its interface (and kept) unknowns, and its reduced rhs.

    sender : patch id.
    dofs   : (s,) int64 global unknown ids, ascending.
    matrix : (s, s) float64 A_SS − A_SP A_PP⁻¹ A_PS (empty (0, 0) when only the rhs is sent).
    rhs    : (s, c) float64 b_S − A_SP A_PP⁻¹ b_P.
    """

    sender: int
    dofs: np.ndarray
    matrix: np.ndarray
    rhs: np.ndarray


@dataclass(frozen=True)
class InterfaceSolution:
    """Interface unknowns sent back to a patch after the interface solve.

    receiver : patch id.  dofs : (s,) int64.  values : (s, c) float64.
    """

    receiver: int
    dofs: np.ndarray
    values: np.ndarray


@dataclass(frozen=True)
class PartialSums:
    """Per-patch sums of face terms (objective values, moments), sent for a global reduction.

    sender : patch id.  values : (q,) float64.
    """

    sender: int
    values: np.ndarray


def message_nbytes(msg) -> int:
    """Sum of the nbytes of the message's arrays (what a neighbour would be sent)."""
    return int(sum(v.nbytes for v in (getattr(msg, f.name) for f in dataclasses.fields(msg)) if isinstance(v, np.ndarray)))


def sorted_by_sender(messages):
    """Messages in ascending sender id (ties by receiver), the one order sums are taken in."""
    return sorted(messages, key=lambda m: (getattr(m, "sender", -1), getattr(m, "receiver", -1)))


@dataclass
class Ledger:
    """Counts what the pipeline's patches would exchange: rounds and bytes per stage.

    A round is one exchange step in which every patch may send to its neighbours (or to the
    interface solver) and receive before it computes again.
    """

    rounds: int = 0
    nbytes: int = 0
    by_stage: dict = field(default_factory=dict)

    def exchange(self, stage: str, messages, rounds: int = 1) -> list:
        """Record one round (or `rounds` rounds) of `messages`; returns them sorted by sender."""
        messages = list(messages)
        b = sum(message_nbytes(m) for m in messages)
        self.rounds += rounds
        self.nbytes += b
        r, nb = self.by_stage.get(stage, (0, 0))
        self.by_stage[stage] = (r + rounds, nb + b)
        return sorted_by_sender(messages)
