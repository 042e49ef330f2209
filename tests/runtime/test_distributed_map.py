"""Real agent processes computing τ between them (poricov.agent.patch_map_phase over Zenoh): an agent
SIGKILLed while the swarm is mapping has its patches re-assigned, the survivors still agree on
the τ of their script played by one process (poricov.mapper.patches.roles.patch_map, which is
run_pipeline's) to the last bit, and the run goes on without it. (Lockstep equality with
`poricov simulate --map-source patches`: tests/runtime/test_lockstep_equality.py.)"""
from __future__ import annotations

import json
import signal
from pathlib import Path

import numpy as np

from poricov.mapper.reference import load_map
from poricov.runtime.setup.prepare import scenario_map
from poricov.runtime.node.recorder import read_events
from poricov.runtime.setup.scenario_file import load_scenario
from poricov.runtime.swarm.supervisor import Supervisor
from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit

OVERRIDES = ["agents=4", "iterations=30", "surface.generator.vertices=1000", "gains.K_star=2", "gains.T_eps=5",
             "faults=[]"]


def _events(out: Path, i: int) -> list[dict]:
    path = out / "agents" / str(i) / "events.jsonl"
    return read_events(path) if path.exists() else []


def test_an_agent_killed_while_mapping_is_replaced(tmp_path):
    scenario = load_scenario(None, OVERRIDES)
    ref = scenario_map(scenario, "patches")  # the agents' script in this one process (= run_pipeline's τ)
    scenario_path = tmp_path / "scenario.json"
    scenario_path.write_text(json.dumps(scenario.to_dict()))
    options = {"lockstep": "1", "resolution": "coarse", "map_source": "patches", "cache": str(tmp_path / "world-cache")}
    swarm = "pmkill"
    with time_limit(240):
        sup = Supervisor(swarm=swarm, out=tmp_path, n_agents=4, scenario_path=str(scenario_path), base_port=19800,
                         options=options)
        with sup:
            def mapping(_s):
                return any("patch map: decomposed" in json.dumps(e) for e in _events(tmp_path, 2))

            assert sup.wait(90, until=mapping) == "condition"
            sup.signal(2, "kill")
            outcome = sup.wait(180)
        report = sup.report()
    assert outcome == "exited"
    codes = {p["agent"]: p["exit_code"] for p in report["processes"]}
    assert codes == {1: 0, 2: -signal.SIGKILL, 3: 0, 4: 0}
    assert not any(e.get("kind") == "map_ready" for e in _events(tmp_path, 2))  # it died mapping
    ready = {i: next(e for e in _events(tmp_path, i) if e.get("kind") == "map_ready") for i in (1, 3, 4)}
    assert {e["restarts"] for e in ready.values()} == {1} and len({e["attempt"] for e in ready.values()}) == 1
    assert 0 not in {e["attempt"] for e in ready.values()}  # a new assignment: agent 2 owned a patch
    assert len({e["digest"] for e in ready.values()}) == 1
    agreed = load_map(Path(ready[1]["world_dir"]) / "map.npz")
    assert np.array_equal(agreed.W, ref.W)  # the re-assigned swarm computed the same bits
    finals = [json.loads((tmp_path / "agents" / str(i) / "agent.json").read_text())["core"] for i in (1, 3, 4)]
    assert all(f["phase"] == "converged" and f["rounds"] == 30 for f in finals)
    assert swarm_processes(swarm) == []
