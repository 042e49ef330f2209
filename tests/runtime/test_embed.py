"""poricov.runtime.node.embed: one real agent (the real core, `poricov agent`'s run_agent path) inside this
process, driving deploy/examples/toy_robot.py's robot; loopback port 18931, multicast off."""
from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from tests.paths import REPO
from tests.runtime.test_zenoh_helpers import LOOPBACK, time_limit


def _toy():
    spec = importlib.util.spec_from_file_location("toy_robot", REPO / "deploy" / "examples" / "toy_robot.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_an_embedded_agent_drives_a_toy_robot_to_its_converged_position(tmp_path):
    from poricov.runtime.node.embed import EmbeddedAgent

    toy = _toy()
    sc = tmp_path / "toy.toml"
    sc.write_text(toy.TOY_SCENARIO)
    robot = toy.ToyRobot(lag=0.1)
    agent = EmbeddedAgent(robot, swarm="emb1", agent_id=1, scenario=sc, zenoh_config=LOOPBACK, out=tmp_path / "a1",
                          listen=["tcp/127.0.0.1:18931"], connect=[],
                          options={"resolution": "coarse", "lockstep": "0", "round_period": "0.1"})
    with time_limit(150):
        code = toy.drive(agent, robot, seconds=120, quiet=True)
    assert code == 0
    summary = json.loads((tmp_path / "a1" / "agent.json").read_text())
    core = summary["core"]
    assert core["phase"] == "converged" and core["rounds"] == 40
    assert core["embed"]["commands"] > 50 and robot.commands == core["embed"]["commands"] + 1  # + the final stop
    target = agent.surface_map.to_surface(np.array([core["position_xi"]]))[0]
    assert np.linalg.norm(robot.position() - target) < 0.02  # the robot sits where the agent ended
    assert agent.status()["error"] < 0.02


def test_a_body_without_the_protocol_is_refused():
    from poricov.runtime.node.embed import EmbeddedAgent

    with pytest.raises(TypeError, match="position"):
        EmbeddedAgent(object(), swarm="emb2", agent_id=1)
