"""bench-runtime's baseline (poricov.runtime.bench.raw_lockstep): real processes over bare Zenoh that must play
exactly the rounds poricov.runtime.sim.simulate plays — a baseline doing less work would flatter the runtime."""
from __future__ import annotations

import json

import numpy as np
import pytest

from poricov.agent.world import COARSE
from poricov.runtime.bench.runtime import Baseline, _scenario
from poricov.runtime.bench.interleave import periods_in_windows
from poricov.runtime.setup.prepare import prepare_run
from poricov.runtime.sim.simulate import simulate
from tests.runtime.test_zenoh_helpers import time_limit

BASE_PORT = 19700


def test_two_raw_processes_reproduce_the_simulator_bit_for_bit(tmp_path):
    rounds = 40
    scenario = _scenario(2, rounds)
    cmap, world, options = prepare_run(scenario, tmp_path, resolution=COARSE, workers=1)
    (tmp_path / "scenario.json").write_text(json.dumps(scenario.to_dict()))
    with time_limit(150):
        results = Baseline(tmp_path, options, 2, rounds, BASE_PORT, timeout=120).results()
    report, _ = simulate(scenario, cmap, world)
    assert [r["index"] for r in results] == [0, 1]
    assert [r["psi"] for r in results] == report["psi"]  # exact: the same functions in the same order
    assert np.array_equal(np.array([r["p"] for r in results]), np.array(report["positions_xi"]))
    for r in results:
        assert len(r["starts"]) == len(r["cpu"]) == len(r["compute"]) == rounds
        assert all(b > a for a, b in zip(r["starts"], r["starts"][1:]))
    periods = periods_in_windows([dict(enumerate(r["starts"])) for r in results], [(0.0, float("inf"))], skip=0)
    assert len(periods) == rounds - 1 and min(periods) > 0


def test_bench_plot_draws_both_period_distributions(tmp_path):
    from poricov.runtime.bench.runtime import plot

    rng = np.random.default_rng(0)
    r = dict(agents=2, periods_us=list(2000 + 300 * rng.random(200)), baseline_periods_us=list(1400 + 200 * rng.random(200)),
             baseline_period_median_us=1500.0, raw_rtt_median_us=220.0, overhead_per_round_us=650.0, overhead_over_raw=2.95)
    path = plot(r, tmp_path / "figs" / "periods.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000


def test_repeated_pairs_are_summarized_by_their_median():
    from poricov.runtime.bench.runtime import summarize

    pairs = [dict(overhead_over_raw=x, overhead_per_round_us=100 * x, raw_rtt_median_us=200.0 + k)
             for k, x in enumerate([3.1, 0.9, 1.5, 2.4, 1.2])]
    s = summarize(pairs)
    assert s["overhead_over_raw_median"] == 1.5 and s["overhead_per_round_us_median"] == 150.0
    assert s["within_goal"] == 3 and s["repeat"] == 5 and s["raw_rtt_median_us"] == 202.0
    assert pairs[s["median_pair"]]["overhead_over_raw"] == 1.5
    two = summarize(pairs[:2])  # an even count: the lower middle pair is shown, the median is the mean
    assert two["overhead_over_raw_median"] == 2.0 and pairs[two["median_pair"]]["overhead_over_raw"] == 0.9
    with pytest.raises(ValueError):
        summarize([])


def test_a_result_larger_than_a_pipe_survives_sigstop_and_sigcont_while_written():
    """bench-runtime freezes and resumes the baseline in turns; its result (~100 KB for 1,500
    rounds) must still arrive whole (sys.stdout.write + flush + os._exit lost all but 64 KiB)."""
    import os
    import signal
    import subprocess
    import sys
    import threading
    import time

    code = "import os; from poricov.runtime.bench.raw_lockstep import write_all; write_all(1, b'x' * 1_000_000 + b'\\n'); os._exit(0)"
    p = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE)

    def stop_and_go():
        for _ in range(50):
            try:
                os.kill(p.pid, signal.SIGSTOP)
                time.sleep(0.002)
                os.kill(p.pid, signal.SIGCONT)
                time.sleep(0.002)
            except ProcessLookupError:
                return

    th = threading.Thread(target=stop_and_go)
    th.start()
    got = bytearray()
    try:
        while chunk := p.stdout.read1(4096):
            got += chunk
            time.sleep(0.001)
    finally:
        th.join()
        p.kill()
        p.wait(timeout=10)
    assert len(got) == 1_000_001 and got.endswith(b"x\n")
