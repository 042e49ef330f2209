"""The in-process simulator with robot bodies (`poricov simulate --body MODEL`): the rounds of
poricov.agent.bodies.coupled_round, and the report's `bodies` section — the same figures from the
simulator's body records and from a `poricov run`'s Metrics rows, so the two stay comparable.

An agent process with an inexact body (poricov.agent.machine.body_loop) reports, in each cover
round's Metrics, its measured position (x, y: the p̂ it planned from and published), the planned
target (tx, ty), where its body is after the round's step (bx, by), sep (1: it stepped apart from
an overlapping neighbour) and proj (its body's steps projected back into Ξ so far).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from poricov.agent.bodies import (
    BodyModel, BodyRecord, BodySwarm, bodies_summary, body_model, coupled_round, is_exact, remove_bodies, start_bodies,
)
from poricov.agent.scenario import Scenario
from poricov.agent.swarm import ControlParams, RoundRecord, SwarmState, sector_labels
from poricov.agent.world import World
from poricov.mapper.inverse import InverseMap
from poricov.mapper.reference import ConformalMap

BODY_ROW_KEYS = ("bx", "by", "tx", "ty", "sep", "proj")


@dataclass
class ClosedLoop:
    """The bodies of a simulated run: bs (the swarm and its bodies, ring order), the records of
    the rounds played, and each agent's projections (kept when it fails)."""

    model: BodyModel
    scenario: Scenario
    bs: BodySwarm
    records: list[BodyRecord] = field(default_factory=list)
    projections: dict[int, int] = field(default_factory=dict)

    def round(self, world: World, state: SwarmState, g: ControlParams,
              anchor: int | None) -> tuple[SwarmState, RoundRecord, np.ndarray]:
        """Round state.iteration from the bodies' measured positions: (next state, its record,
        the measured positions it started from)."""
        bs = BodySwarm(state, self.bs.bodies)
        sc = self.scenario
        self.bs, rec, brec = coupled_round(world, bs, g, self.model, sc.disturbances, sc.body.seed, anchor=anchor)
        self.records.append(brec)
        for aid, b in zip(state.ids, self.bs.bodies):
            self.projections[aid] = b.projections
        return self.bs.swarm, rec, brec.measured

    def remove(self, failed: tuple[int, ...]) -> None:
        self.bs = remove_bodies(self.bs, failed)

    def fork(self) -> "ClosedLoop":
        """The same bodies, no records (a continuation from here)."""
        return ClosedLoop(self.model, self.scenario, self.bs, [], dict(self.projections))


def closed_loop(scenario: Scenario, world: World, state: SwarmState) -> ClosedLoop | None:
    """The bodies of the scenario at rest at state's positions, or None when they are exact
    (poricov.agent.bodies.is_exact: the open-loop rounds, bit for bit)."""
    if is_exact(scenario.body, scenario.disturbances):
        return None
    return ClosedLoop(body_model(scenario.body, world.domain), scenario, start_bodies(state))


def _settled(ok: list[bool]) -> int | None:
    bad = [k for k, good in enumerate(ok) if not good]
    if not bad:
        return 0 if ok else None
    return None if bad[-1] == len(ok) - 1 else bad[-1] + 1


def bodies_section(scenario: Scenario, cmap: ConformalMap, trace, records: list[BodyRecord],
                   projections: dict[int, int]) -> dict:
    """The report's `bodies` entry: poricov.agent.bodies.bodies_summary plus, at the bodies' true
    positions over the run, steps_off_S (outside the mesh image), min_agent_distance (against
    two_r_a), the final cost J_actual and positions_xi; projections (all agents), separations
    (separation steps), final_tracking_error; iterations_imbalance per phase (rounds to imbalance
    ≤ the threshold with no condition on |u| — under measurement noise u is computed at noisy
    positions and the |u| test never passes); history: per round, J at the true positions, the
    largest tracking error and the true positions after the round's step (ring order)."""
    out = bodies_summary(scenario.body, scenario.disturbances, records)
    actual = [r.actual for r in records]
    faces, _ = InverseMap(cmap.mesh, cmap.W).locate(np.vstack(actual))
    pairs = [float(np.min(np.linalg.norm(p[:, None] - p[None], axis=2)[np.triu_indices(len(p), 1)]))
             for p in actual if len(p) > 1]
    thr = scenario.convergence.imbalance
    ok = [float(r.m.max() / r.m.min()) <= thr for r in trace.records]
    first_fault = min((f.at_iteration for f in scenario.faults), default=len(ok))
    if first_fault >= len(ok):
        conv = {"nominal": _settled(ok)}
    else:
        conv = {"pre-fault": _settled(ok[:first_fault]), "post-fault": _settled(ok[first_fault:])}
    out.update(
        steps_off_S=int(np.sum(faces < 0)),
        min_agent_distance=min(pairs, default=None),
        two_r_a=2.0 * scenario.metric.r_a,
        J_actual=float(records[-1].cost),
        final_tracking_error=float(records[-1].tracking_error.max()),
        positions_xi=records[-1].actual.tolist(),
        projections=int(sum(projections.values())),
        separations=int(sum(len(r.separated) for r in records)),
        iterations_imbalance=conv,
        history=dict(J=[float(r.cost) for r in records],
                     tracking_error=[float(r.tracking_error.max()) for r in records],
                     positions=[r.actual.tolist() for r in records]),
    )
    return out


def body_records_from_rows(world: World, trace, rows: list[dict]) -> tuple[list[BodyRecord], dict[int, int]]:
    """The body records of a run's trace (poricov.runtime.swarm.report.trace_from_metrics) from its
    Metrics rows (module docstring): round t's values in trace.ids[t] order, the cost at the
    true positions computed as coupled_round does.

    An external body's row (ext = 1: a robot the agent drives, poricov.agent.machine.body_loop)
    has no bx, by: where the robot got to in round t is its measurement at the start of round
    t + 1 (after the last round: the final state it measured); a robot that left the ring with
    round t (a kill) has no later measurement, and its target stands in."""
    by = {(int(r["agent"]), int(r["round"])): r["values"] for r in rows
          if isinstance(r.get("values"), dict) and ("bx" in r["values"] or "ext" in r["values"])
          and "psi" in r["values"]}
    final = {int(r["agent"]): r["values"] for r in rows
             if isinstance(r.get("values"), dict) and "x_final" in r["values"]}
    records, projections = [], {}
    for t, ids in enumerate(trace.ids):
        vals = [by.get((a, t)) for a in ids]
        if any(v is None for v in vals):
            raise ValueError(f"round {t}: an agent of {ids} reported no body values.")
        actual = np.array([[float(v["bx"]), float(v["by"])] if "bx" in v else _reached(trace, t, a, final, v)
                           for a, v in zip(ids, vals)]).reshape(-1, 2)
        targets = np.array([[float(v["tx"]), float(v["ty"])] for v in vals]).reshape(-1, 2)
        for a, v in zip(ids, vals):
            projections[a] = int(v["proj"])
        labels = sector_labels(world, trace.records[t].psi)
        records.append(BodyRecord(measured=trace.positions[t], targets=targets, actual=actual,
                                  tracking_error=np.hypot(*(actual - targets).T),
                                  cost=float(world.cost.total_cost(actual, labels)),
                                  separated=tuple(a for a, v in zip(ids, vals) if int(v["sep"]))))
    return records, projections


def _reached(trace, t: int, agent: int, final: dict, values: dict) -> list[float]:
    """Where an external body got to in round t (body_records_from_rows)."""
    if t + 1 < len(trace.ids) and agent in trace.ids[t + 1]:
        return [float(c) for c in trace.positions[t + 1][trace.ids[t + 1].index(agent)]]
    f = final.get(agent)
    if t + 1 == len(trace.ids) and f is not None:
        return [float(f["x_final"]), float(f["y_final"])]
    return [float(values["tx"]), float(values["ty"])]


def converged_phases(report: dict) -> list[str]:
    """The phases of a report that converged: iterations not None — or, with noisy bodies
    (bodies.noise_sigma > 0), the imbalance alone (bodies.iterations_imbalance)."""
    names = [ph["name"] for ph in report.get("phases") or [] if ph.get("iterations") is not None]
    b = report.get("bodies")
    if not names and isinstance(b, dict) and b.get("noise_sigma", 0) > 0:
        names = [k for k, v in (b.get("iterations_imbalance") or {}).items() if v is not None]
    return names


def bodies_line(b: dict) -> str:
    """One line of the bodies section for the phase table."""
    conv = ", ".join(f"{k} {'—' if v is None else v}" for k, v in b["iterations_imbalance"].items())
    md = b["min_agent_distance"]
    return (f"bodies: {b['model']} (noise σ {b['noise_sigma']:g}, {len(b['disturbances'])} disturbances): "
            f"steps off S {b['steps_off_S']}, min agent distance {'—' if md is None else f'{md:.4f}'} "
            f"(2 r_a {b['two_r_a']:g}), max tracking error {b['max_tracking_error']:.4f}, J at the bodies "
            f"{b['J_actual']:.4f}, projections {b['projections']}, separations {b['separations']}; "
            f"iters (imbalance alone): {conv}")
