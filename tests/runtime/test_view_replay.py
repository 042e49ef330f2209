"""`poricov simulate --out`'s run directory read back equals the simulation round for round;
its recording and animation have one scene / frame per round and one of the end; the live view
serves those scenes to a connected viewer. On the small scenario of test_lockstep_equality
with a COARSE World."""
from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from PIL import Image

from poricov.agent.world import COARSE
from poricov.runtime.bench.view import Viewer
from poricov.runtime.setup.prepare import prepare
from poricov.runtime.setup.scenario_file import load_scenario
from poricov.runtime.sim.simulate import simulate
from poricov.runtime.view.history import load_history, save_simulation
from poricov.runtime.view.live import LiveView
from poricov.runtime.view.mcap_read import read_messages
from poricov.runtime.view.recording import write_recording
from poricov.runtime.view.replay import render, still
from tests.runtime.test_lockstep_equality import OVERRIDES


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    scenario = load_scenario(None, OVERRIDES)
    cmap, world = prepare(scenario, resolution=COARSE)
    rounds = []
    report, trace = simulate(scenario, cmap, world, on_round=lambda t, ids, p, rec: rounds.append((t, ids, p.copy())))
    out = save_simulation(tmp_path_factory.mktemp("sim") / "run", scenario, cmap, world, report, trace)
    return scenario, cmap, world, report, trace, out, rounds


def test_on_round_sees_every_round_as_the_trace_records_it(simulated):
    _, _, _, _, trace, _, rounds = simulated
    assert [t for t, _, _ in rounds] == list(range(60))
    for (t, ids, p), ids_t, p_t in zip(rounds, trace.ids, trace.positions):
        assert ids == ids_t and np.array_equal(p, p_t)


def test_the_run_directory_of_simulate_reads_back_as_the_simulation(simulated):
    _, _, _, report, trace, out, _ = simulated
    h = load_history(out, with_world=False)
    assert h.rounds == len(trace.records) == 60
    for t in range(60):
        assert h.trace.ids[t] == trace.ids[t]
        assert np.array_equal(h.trace.positions[t], trace.positions[t])
        assert np.array_equal(h.trace.records[t].psi, trace.records[t].psi)
        assert np.array_equal(h.trace.records[t].m, trace.records[t].m)
        assert h.trace.records[t].cost == trace.records[t].cost  # Σ Ĵ_i in ring order, recomputed per agent
    assert h.final.ids == tuple(report["ids"]) and np.array_equal(h.final.p, np.array(report["positions_xi"]))
    assert h.changes() == [(40, "failed", (2,))]


def test_recording_and_animation_have_a_scene_and_a_frame_per_round(simulated, tmp_path):
    _, _, world, _, _, out, _ = simulated
    h = load_history(out, with_world=False)
    h.world = world  # simulate keeps its World in memory; with it the targets are drawn
    info = write_recording(out, tmp_path / "r.mcap", history=h)
    assert info["scenes"] == 61 and info["targets"]
    xi = [m for _, _, m in read_messages(tmp_path / "r.mcap", topics=["/Xi/swarm"])]
    assert len(xi) == 61
    assert all(len(e["cubes"]) == 1 for m in xi for e in m["entities"] if e["id"].startswith("agent-"))
    a = render(h, tmp_path / "r.gif", fps=25)
    assert a["frames"] == 61
    with Image.open(tmp_path / "r.gif") as gif:
        assert gif.n_frames == 61 and gif.size == (1200, 680)
        gif.seek(0)
        first = np.asarray(gif.convert("RGB"))
        gif.seek(60)
        last = np.asarray(gif.convert("RGB"))
    assert np.mean(np.any(first != last, axis=2)) > 0.001  # the agents moved
    png = still(h, tmp_path / "r.png", round=45)
    with Image.open(png) as im:
        assert im.size == (1200, 680)


def test_mp4_without_ffmpeg_says_so(simulated, tmp_path, monkeypatch):
    from poricov.runtime.view import replay

    monkeypatch.setattr(replay, "ffmpeg", lambda: None)
    with pytest.raises(ValueError, match="ffmpeg"):
        render(load_history(simulated[5], with_world=False), tmp_path / "r.mp4")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_the_live_view_serves_every_round_to_a_viewer_and_drops_the_failed_agent(simulated):
    scenario, cmap, _, _, trace, _, _ = simulated
    port = _free_port()
    view = LiveView("127.0.0.1", port, period=0.0)
    viewer = Viewer("127.0.0.1", port, connect_timeout=10.0)
    try:
        viewer.start()
        assert viewer.connected.wait(10.0)
        view.set_map(cmap, scenario)
        time.sleep(0.3)  # the viewer subscribes to what the server advertised
        for t, (ids, rec, p) in enumerate(zip(trace.ids, trace.records, trace.positions)):
            view.on_round(t, ids, p, rec)
            time.sleep(0.005)
        assert view.scenes == 60
        assert view.failed.keys() == {2} and sorted(view.alive) == [1, 3, 4]
        deadline = time.monotonic() + 5.0
        while viewer.messages.get("/Xi/swarm", 0) < 50 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert viewer.messages.get("/S/surface") == 1 and viewer.messages.get("/Xi/swarm", 0) >= 50
    finally:
        view.close()
        viewer.stop()
        viewer.join(5.0)
