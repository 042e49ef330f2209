"""`poricov simulate --body`: the closed loop in the in-process simulator on a small scenario —
a pushed and a blocked unicycle under noise re-converge, every round is planned from where the
bodies really are (never from where the plan sent them), exact bodies leave the run unchanged."""
from __future__ import annotations

import numpy as np
import pytest

from poricov.agent.bodies import contain, disturbance_effect
from poricov.agent.scenario import scenario_from_dict
from poricov.agent.world import COARSE
from poricov.runtime.cli import build_parser
from poricov.runtime.commands.common import scenario_from_args
from poricov.runtime.setup.prepare import prepare
from poricov.runtime.sim.closed_loop import converged_phases
from poricov.runtime.sim.simulate import simulate

SMALL = dict(agents=4, iterations=150, faults=[dict(at_iteration=60, kind="kill", agents=[4])],
             gains=dict(K_star=2, T_eps=5), surface=dict(generator=dict(vertices=1000)))
SIGMA = 0.005
UNICYCLE = dict(model="unicycle", v_max=0.2, omega_max=1.0, noise_sigma=SIGMA)
PUSH = dict(at_iteration=30, agent=2, kind="push", offset=[0.2, 0.0])
BLOCK = dict(at_iteration=60, agent=1, kind="block", duration=25)  # from the fault on: the survivors re-deploy
BACK_WITHIN = 60


def scenario(body=None, disturbances=()):
    return scenario_from_dict(dict(SMALL, body=body or {}, disturbances=list(disturbances)))


@pytest.fixture(scope="module")
def runs():
    cmap, world = prepare(scenario(), resolution=COARSE)
    out = {"ideal": simulate(scenario(), cmap, world)}
    for name, dist in (("unicycle", []), ("push", [PUSH]), ("block", [BLOCK])):
        out[name] = simulate(scenario(UNICYCLE, dist), cmap, world)
    return cmap, world, out


def _by_id(ids, rows):
    return dict(zip(ids, np.asarray(rows, dtype=float)))


def _settled(ok):
    bad = [k for k, good in enumerate(ok) if not good]
    return 0 if not bad else (None if bad[-1] == len(ok) - 1 else bad[-1] + 1)


@pytest.mark.parametrize("name, disturbance", [("push", PUSH), ("block", BLOCK)])
def test_a_disturbed_robot_and_the_swarm_reconverge(runs, name, disturbance):
    _, _, out = runs
    (ref, ref_trace), (rep, trace) = out["unicycle"], out[name]
    end = disturbance["at_iteration"] + disturbance.get("duration", 1)
    stop = len(trace.records)
    J, J_ref = rep["bodies"]["history"]["J"], ref["bodies"]["history"]["J"]
    pos, pos_ref = rep["bodies"]["history"]["positions"], ref["bodies"]["history"]["positions"]
    assert trace.ids[end:] == ref_trace.ids[end:]
    # the disturbance mattered: the bodies were away from the undisturbed run's when it ended
    assert np.max(np.abs(np.array(pos[end - 1]) - np.array(pos_ref[end - 1]))) > 0.05
    by_J = _settled([J[t] <= 1.02 * J_ref[t] for t in range(end, stop)])
    by_p = _settled([np.max(np.hypot(*(np.array(pos[t]) - np.array(pos_ref[t])).T)) <= 0.02 for t in range(end, stop)])
    assert by_J is not None and by_J <= BACK_WITHIN, by_J
    assert by_p is not None and by_p <= BACK_WITHIN, by_p
    assert rep["phases"][-1]["imbalance"] <= 1.005
    assert rep["bodies"]["iterations_imbalance"]["post-fault"] is not None
    assert converged_phases(rep)  # `poricov simulate --body` exits 0: the imbalance converged
    assert rep["bodies"]["steps_off_S"] == 0 and rep["bodies"]["min_agent_distance"] >= 2 * 0.02


@pytest.mark.parametrize("name", ["unicycle", "push", "block"])
def test_every_round_is_planned_from_the_bodies_true_positions(runs, name):
    """p̂_i^t (what agent i planned from and published: the trace's positions) is its body's
    position when measured (after round t's push) plus noise — never the target it was sent to."""
    _, world, out = runs
    rep, trace = out[name]
    sc = scenario(UNICYCLE, {"push": [PUSH], "block": [BLOCK]}.get(name, []))
    hist = rep["bodies"]["history"]["positions"]
    worst = 0.0
    for t in range(1, len(trace.records)):
        body = _by_id(trace.ids[t - 1], hist[t - 1])  # where round t−1 left the bodies
        for aid, p in _by_id(trace.ids[t], trace.positions[t]).items():
            push, _ = disturbance_effect(sc.disturbances, aid, t)
            b = body[aid] if push is None else contain(world.domain, body[aid] + push)[0]
            worst = max(worst, float(np.hypot(*(p - b))))
    assert worst <= 6 * SIGMA  # noise alone: a Gaussian of σ per coordinate, a few hundred draws
    # … and the check can tell: a stale p̂ (the target) would be off by the tracking error (or the push)
    assert rep["bodies"]["max_tracking_error"] > 6 * SIGMA


def test_exact_bodies_are_the_open_loop_run_and_non_exact_ones_close_the_loop(runs):
    cmap, world, out = runs
    ideal, trace = out["ideal"]
    assert "bodies" not in ideal
    named, trace2 = simulate(scenario(dict(model="ideal", v_max=0.5)), cmap, world)
    assert "bodies" not in named
    for a, b in zip(trace.records, trace2.records):
        assert a.psi.tobytes() == b.psi.tobytes() and a.m.tobytes() == b.m.tobytes() and a.cost == b.cost
    assert all(p.tobytes() == q.tobytes() for p, q in zip(trace.positions, trace2.positions))
    # ideal bodies with a push are not exact: the loop is closed, the report says so
    pushed, _ = simulate(scenario(dict(model="ideal"), [PUSH]), cmap, world)
    assert pushed["bodies"]["model"] == "ideal" and pushed["bodies"]["max_tracking_error"] < 1e-12
    assert pushed["bodies"]["disturbances"][0]["kind"] == "push"


def test_body_flag_is_the_body_model_override():
    parser = build_parser()
    args = parser.parse_args(["simulate", "--body", "unicycle", "--set", "body.noise_sigma=0.005"])
    sc = scenario_from_args(args)
    assert sc.body.model == "unicycle" and sc.body.noise_sigma == 0.005
    args = parser.parse_args(["run", "--body", "integrator", "--set", "body.model=\"unicycle\""])
    assert scenario_from_args(args).body.model == "unicycle"  # an explicit --set wins
    assert scenario_from_args(parser.parse_args(["simulate"])).body.model == "ideal"
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "--body", "hovercraft"])
