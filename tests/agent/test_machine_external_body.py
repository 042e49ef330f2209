"""AgentMachines whose bodies are robots the runtime drives (config.external_body): poses come in
as PoseMeasured, each round's command goes out as DriveBody (poricov.agent.machine.body_loop). On
the in-memory bus with simulated robots (poricov.agent.inmemory_robots) the swarm equals
`poricov simulate --body unicycle` round for round; a round never plans from a pose taken before
the previous command was carried out; a pose that is no pose is counted and dropped."""
from __future__ import annotations

import math

import numpy as np
import pytest

from poricov.agent.bodies import UnicycleBody, body_at
from poricov.agent.events import PoseMeasured
from poricov.agent.inmemory import InMemorySwarm
from poricov.agent.inmemory_robots import RobotSwarm, SimulatedRobot
from poricov.agent.machine import PHASES, TRANSITIONS, AgentConfig, AgentMachine
from poricov.agent.machine.body_loop import ExternalBody
from poricov.agent.scenario import scenario_from_dict
from poricov.agent.swarm import initial_state
from poricov.agent.world import COARSE
from poricov.mapper.inverse import InverseMap
from poricov.protocol.messages import Command, Metrics, PartitionState, envelope
from poricov.runtime.setup.prepare import prepare
from poricov.runtime.sim.simulate import simulate
from poricov.runtime.swarm.report import swarm_report

SWARM = "extbody"
BASE = dict(agents=4, iterations=40, surface=dict(generator=dict(holes=2, vertices=1000, seed=0)),
            gains=dict(K_star=3, T_eps=5.0))
TOL = 1e-9


def scenario(faults=(), noise=0.0):
    body = dict(model="unicycle", v_max=0.2, omega_max=1.0, noise_sigma=noise, seed=7)
    return scenario_from_dict(dict(BASE, faults=list(faults), body=body))


@pytest.fixture(scope="module")
def shared():
    from poricov.agent.map_phase import MapResult

    cmap, world = prepare(scenario(), resolution=COARSE)
    return cmap, world, MapResult(world, InverseMap(cmap.mesh, cmap.W).to_surface)


def robots_at_start(sc, world):
    """One unicycle robot per agent, at rest where the agent starts (as `poricov run --ros2-robots`
    places its stand-in robots)."""
    points = np.array(sc.initial.points) if sc.initial.rule == "explicit" else None
    s0 = initial_state(world, sc.agents, sc.initial.seed, sc.metric.r_a, points, sc.initial.phases)
    model = UnicycleBody(world.domain, sc.body.noise_sigma, v_max=sc.body.v_max, omega_max=sc.body.omega_max)
    return {a: SimulatedRobot(model, body_at(s0.p[k]), sc.body.seed) for k, a in enumerate(s0.ids)}


def machines(sc, result, external=True, **kw):
    return {i: AgentMachine(AgentConfig(agent_id=i, swarm=SWARM, scenario=sc, map_result=result, keep_rounds=None,
                                        external_body=external, **kw))
            for i in range(1, sc.agents + 1)}


def run_robots(sc, result, world, seed=0, kill=None, bus_cls=RobotSwarm, **kw):
    bus = bus_cls(machines(sc, result), robots_at_start(sc, world), seed=seed, **kw)
    bus.start()
    if kill is not None:
        agent, at = kill
        bus.command(agent, Command(envelope(SWARM, 0), action="fault", kind="kill", params={"at_round": at}))
    bus.run(until=lambda b: all(m.state in ("converged", "stopped") for m in b.machines.values()))
    return bus


def metric_rows(bus):
    return [dict(agent=src, round=msg.env.round, values=msg.values, t=now)
            for now, src, _, msg in bus.published if isinstance(msg, Metrics)]


def test_every_phase_takes_a_pose():
    for phase in PHASES:
        assert (phase, PoseMeasured, None) in TRANSITIONS, phase


@pytest.mark.parametrize("noise,kill", [(0.005, (2, 25)), (0.0, None)])
def test_robots_under_the_agents_equal_simulate_with_unicycle_bodies(shared, noise, kill):
    cmap, world, result = shared
    sc = scenario([] if kill is None else [dict(at_iteration=kill[1], agents=[kill[0]])], noise)
    report, trace = simulate(sc, cmap, world)
    bus = run_robots(sc, result, world, seed=3, kill=kill)
    assert bus.states() == {i: ("stopped" if kill and i == kill[0] else "converged") for i in range(1, 5)}
    hist = {i: {h["round"]: h for h in m.history} for i, m in bus.machines.items()}
    for t, rec in enumerate(trace.records):
        for k, a in enumerate(trace.ids[t]):
            h = hist[a][t]
            assert h["ids"] == trace.ids[t]
            assert np.max(np.abs(h["psi"] - rec.psi)) <= TOL and np.max(np.abs(h["m"] - rec.m)) <= TOL
            # the robot's pose, taken after the previous command, is what the agent planned from
            assert np.max(np.abs(h["p"] - trace.positions[t][k])) <= TOL, (t, a)
            assert abs(h["u"] - rec.u[k]) <= TOL
        assert abs(sum(hist[a][t]["J"] for a in trace.ids[t]) - rec.cost) <= TOL, t
    for a, robot in bus.robots.items():
        rounds = [c.round for c in robot.commands]
        assert rounds == sorted(rounds) and len(set(rounds)) == len(rounds)  # one command a round
        assert len(rounds) == (kill[1] if kill and a == kill[0] else sc.iterations)
        loop = bus.machines[a].body_loop
        assert isinstance(loop, ExternalBody) and loop.poses == len(robot.poses)
    if kill is None:
        # the report rebuilt from the agents' rows: where the robots got to is their next pose
        run_bodies = swarm_report(sc, cmap, world, metric_rows(bus))["bodies"]
        sim_bodies = report["bodies"]
        for key in ("J_actual", "max_tracking_error", "final_tracking_error", "min_agent_distance"):
            assert abs(run_bodies[key] - sim_bodies[key]) <= TOL, key
        assert run_bodies["steps_off_S"] == sim_bodies["steps_off_S"] == 0
        assert np.max(np.abs(np.array(run_bodies["positions_xi"]) - sim_bodies["positions_xi"])) <= TOL
        final = [bus.robots[a].state.p for a in trace.ids[-1]]
        assert np.max(np.abs(np.array(run_bodies["positions_xi"]) - final)) <= TOL


class _HeldRobots(RobotSwarm):
    """Robots that carry out commands but report nothing until the test releases a pose."""

    def _drive(self, agent, a):
        robot = self.robots[agent]
        robot.commands.append(a)
        robot.state = robot.model.step(robot.state, np.asarray(a.velocity, dtype=float), a.duration)


def _published_rounds(bus, agent):
    """The rounds whose values `agent` published (a value may be sent again: each round once here)."""
    return sorted({msg.env.round for _, src, _, msg in bus.published if src == agent and isinstance(msg, PartitionState)})


def _settle(bus, rounds: int):
    """Run until every agent waits for its robot with `rounds` commands given, and a while longer
    (the machines' own timers keep firing: the bus never runs dry)."""
    def waiting(b):
        return all(len(b.robots[a].commands) == rounds and m.body_loop.waiting for a, m in b.machines.items())

    bus.run(until=waiting, max_events=200_000)
    assert waiting(bus)
    bus.run(max_time=bus.now + 1.0, max_events=200_000)


def test_a_round_waits_for_a_pose_taken_after_the_last_command(shared):
    cmap, world, result = shared
    sc = scenario()
    bus = _HeldRobots(machines(sc, result), robots_at_start(sc, world), seed=1)
    bus.start()
    _settle(bus, 1)  # every agent covers round 0, commands its robot, and waits
    assert all(len(r.commands) == 1 and r.commands[0].round == 0 for r in bus.robots.values())
    assert {a: _published_rounds(bus, a) for a in bus.machines} == {a: [0] for a in bus.machines}
    m1 = bus.machines[1]
    assert m1.state == "cover" and m1.body_loop.waiting and m1.t == 1
    # a pose taken before the command was carried out (after none, or a repeat of the start) starts nothing
    start = tuple(bus.robots[1].poses[0].p_xi)
    bus.deliver_pose(1, PoseMeasured(start, 0.0, None))
    bus.run(max_time=bus.now + 1.0, max_events=200_000)
    assert _published_rounds(bus, 1) == [0] and m1.body_loop.waiting
    # the robot's pose after command 0: round 1 starts from exactly it
    for a, robot in bus.robots.items():
        bus.deliver_pose(a, robot.pose(a, 0))
    _settle(bus, 2)
    assert _published_rounds(bus, 1) == [0, 1]
    h = {r["round"]: r for r in m1.history}
    assert np.array_equal(h[1]["p"], np.array(bus.robots[1].poses[-1].p_xi))
    assert not np.array_equal(h[1]["p"], np.array(bus.robots[1].commands[0].target))  # a unicycle lags its plan


def test_poses_that_are_no_poses_are_counted_and_dropped(shared):
    cmap, world, result = shared
    sc = scenario()
    bus = _HeldRobots(machines(sc, result), robots_at_start(sc, world), seed=2)
    bus.start()
    _settle(bus, 1)
    m1 = bus.machines[1]
    garbage = [PoseMeasured((math.nan, 0.1)), PoseMeasured((0.1, math.inf), 0.0, 0), PoseMeasured((0.1,), None, 0),
               PoseMeasured("xy", None, 0), PoseMeasured(None, None, 0), PoseMeasured((0.1, 0.2), math.nan, 0),
               PoseMeasured((True, 0.2), None, 0), PoseMeasured((0.1, 0.2), None, True),
               PoseMeasured((0.1, 0.2), None, -1), PoseMeasured((0.1, 0.2), None, 7), PoseMeasured((0.1, 0.2), None, 0.5)]
    for ev in garbage:
        bus.deliver_pose(1, ev)
    bus.run(max_time=bus.now + 1.0, max_events=200_000)
    assert m1.counters.get("bad_pose") == 7 and m1.counters.get("pose_after_unknown_command") == 4
    assert m1.body_loop.waiting and _published_rounds(bus, 1) == [0]
    # far outside Ξ: projected back before anyone plans from it (counted as a projection)
    for a, robot in bus.robots.items():
        bus.deliver_pose(a, PoseMeasured((3.0, 4.0), 0.0, 0) if a == 1 else robot.pose(a, 0))
    _settle(bus, 2)
    p1 = {r["round"]: r for r in m1.history}[1]["p"]
    assert 0.99 < np.hypot(*p1) < 1.0 and np.allclose(p1 / np.hypot(*p1), [0.6, 0.8])
    assert m1.body_loop.projections == 1


def test_a_pose_for_an_agent_without_an_external_body_is_dropped(shared):
    _, _, result = shared
    sc = scenario()
    bus = InMemorySwarm(machines(sc, result, external=False), seed=0)
    bus.start()
    bus._push(0.0, 2, PoseMeasured((0.1, 0.2)))
    bus.run(until=lambda b: all(m.state in ("converged", "stopped") for m in b.machines.values()))
    m2 = bus.machines[2]
    assert m2.counters.get("pose_without_external_body") == 1 and m2.state == "converged"
    # its body is the scenario's model (InMemorySwarm would refuse a DriveBody)
    assert m2.body_loop is not None and not isinstance(m2.body_loop, ExternalBody)


def test_async_rounds_drive_the_robots_too(shared):
    cmap, world, result = shared
    sc = scenario(noise=0.005)
    bus = RobotSwarm(machines(sc, result, lockstep=False, round_period=0.01), robots_at_start(sc, world), seed=4)
    bus.start()
    bus.run(until=lambda b: all(m.state in ("converged", "stopped") for m in b.machines.values()))
    assert bus.states() == {i: "converged" for i in range(1, 5)}
    for a, m in bus.machines.items():
        assert len(bus.robots[a].commands) == sc.iterations
        assert np.linalg.norm(bus.robots[a].state.p - m.p_own) < 0.05  # the final state is measured
    last = bus.machines[1].history[-1]
    assert last["m"].max() / last["m"].min() < 1.01
