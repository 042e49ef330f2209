"""Per-round overhead of the runtime against the raw Zenoh round trip, both measured in one run.

    python -m runtime.bench_runtime [--agents 2] [--iterations 150] [--raw-rounds 1000] [--json]

1. A small scenario (generated 1000-vertex surface, no faults, K* = 1, COARSE World) is prepared
   once (runtime.prepare.prepare_run) — before this process opens any Zenoh session.
2. Raw Zenoh publish→receive round trips between two processes (runtime.bench_zenoh.measure,
   which also measures the driver path), before and after the swarm.
3. A real lockstep swarm of `agents` processes (run_swarm, loopback, multicast off) runs the
   rounds; the supervisor's Metrics arrival times give each round's wall time (differences of
   consecutive round completions, so the constant latency to the supervisor cancels).
4. The pure compute of a round is replayed in this process on the run's own states: exactly what
   AgentMachine._compute_round does per agent (sector workloads of ψ, sector labels, the agent's
   motion, the partition step); a round's compute is the slowest agent's (they run in parallel).
5. Overhead per round = median round wall − median round compute; printed with its ratio to the
   raw round trip (the issue's goal: ≤ 2×). On a loaded machine the wall figure includes waiting
   for a core, so the CPU view is printed too: CPU seconds per round of the busiest agent process
   (/proc/<pid>/stat over a window of rounds) minus the replayed compute.

A benchmark prints figures; it asserts nothing (the machine may be loaded by others; the raw
baseline is measured in the same run so both see the same load).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


def _scenario(agents: int, iterations: int):
    from runtime.scenario_file import load_scenario

    return load_scenario(None, [f"agents={agents}", f"iterations={iterations}", "faults=[]", "gains.K_star=1",
                                "gains.T_eps=2", "surface.generator.vertices=1000"])


def _cpu_seconds(sup) -> dict[int, float]:
    """utime + stime of every live agent process (/proc/<pid>/stat), in seconds."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for i, p in sup.procs.items():
        try:
            f = open(f"/proc/{p.pid}/stat").read().rsplit(")", 1)[1].split()
        except (FileNotFoundError, ProcessLookupError):
            continue
        out[i] = (int(f[11]) + int(f[12])) / tick
    return out


def replay_compute(world, scenario, trace) -> list[float]:
    """Seconds of the slowest agent's round computation, per round, replayed on the trace."""
    from agent.partition_dynamics import partition_step
    from agent.swarm import agent_motion, sector_labels
    from runtime.simulate import gains_of

    g = gains_of(scenario)
    out = []
    for rec, p in zip(trace.records, trace.positions):
        worst = 0.0
        for i in range(len(rec.psi)):
            t0 = time.perf_counter()
            m = world.workload.sector_workloads(rec.psi)
            labels = sector_labels(world, rec.psi)
            agent_motion(world, i, p, labels, g)
            partition_step(rec.psi, m, g.k_psi, g.dt, anchor=None)
            worst = max(worst, time.perf_counter() - t0)
        out.append(worst)
    return out


def measure(agents: int = 2, iterations: int = 150, raw_rounds: int = 1000, base_port: int | None = None,
            out: str | Path | None = None) -> dict:
    from agent.world import COARSE
    from runtime import bench_zenoh
    from runtime.prepare import prepare_run
    from runtime.run_report import metric_rows_from_history, trace_from_metrics
    from runtime.supervisor import Supervisor, free_base_port

    scenario = _scenario(agents, iterations)
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="poricov-bench-")
        out = tmp.name
    out = Path(out)
    try:
        _, world, options = prepare_run(scenario, out, resolution=COARSE)  # forks: before any session
        (out / "scenario.json").write_text(json.dumps(scenario.to_dict()))
        zport = None if base_port is None else base_port + agents + 1  # the raw pair, beside the swarm
        raw_before = bench_zenoh.measure(rounds=raw_rounds, port=zport)
        port = base_port if base_port is not None else free_base_port(agents)
        sup = Supervisor(swarm=f"benchrt{os.getpid()}", out=out, n_agents=agents, scenario_path=str(out / "scenario.json"),
                         base_port=port, options={"lockstep": "1", **options})
        lo, hi = 5, max(6, iterations - 5)
        with sup:
            sup.wait(timeout=300, until=lambda x: x.max_round() >= lo)
            c0, w0, r0 = _cpu_seconds(sup), time.monotonic(), sup.max_round()
            sup.wait(timeout=300, until=lambda x: x.max_round() >= hi)
            c1, w1, r1 = _cpu_seconds(sup), time.monotonic(), sup.max_round()
            outcome = sup.wait(timeout=300)
        raw_after = bench_zenoh.measure(rounds=raw_rounds, port=zport)
        trace, _, extra = trace_from_metrics(metric_rows_from_history(sup.history))
        if outcome != "exited" or len(trace.records) < 10:
            raise RuntimeError(f"the swarm did not finish ({outcome}, {len(trace.records)} rounds)")
        ends = extra["round_end_t"]
        wall = [b - a for a, b in zip(ends[1:-1], ends[2:])]  # skip round 0 (start-up skew)
        compute = replay_compute(world, scenario, trace)[2:]
        summaries = sup.agent_summaries()
    finally:
        if tmp is not None:
            tmp.cleanup()
    raw = statistics.median([raw_before["raw"]["median_us"], raw_after["raw"]["median_us"]])
    cpu_round = 1e6 * max(c1[i] - c0[i] for i in c0 if i in c1) / max(1, r1 - r0)
    compute_mean = 1e6 * statistics.fmean(compute)
    wall_med, comp_med = 1e6 * statistics.median(wall), 1e6 * statistics.median(compute)
    overhead = wall_med - comp_med
    return dict(
        agents=agents, rounds=len(wall),
        round_wall_median_us=wall_med, round_wall_p90_us=1e6 * sorted(wall)[int(0.9 * len(wall))],
        round_compute_median_us=comp_med,
        overhead_per_round_us=overhead,
        raw_rtt_median_us=raw, raw_rtt_before_us=raw_before["raw"]["median_us"],
        raw_rtt_after_us=raw_after["raw"]["median_us"],
        driver_rtt_median_us=statistics.median([raw_before["driver"]["median_us"], raw_after["driver"]["median_us"]]),
        overhead_over_raw=overhead / raw,
        # load-independent view: CPU seconds an agent process spends per round (from /proc, the
        # busiest agent, rounds lo…hi) minus the replayed compute — what the runtime costs in CPU
        cpu_per_round_us=cpu_round, round_compute_mean_us=compute_mean,
        cpu_overhead_per_round_us=cpu_round - compute_mean,
        cpu_overhead_over_raw=(cpu_round - compute_mean) / raw,
        wall_per_round_window_us=1e6 * (w1 - w0) / max(1, r1 - r0),
        messages_per_agent_per_round=None if not summaries else statistics.median(
            s["transport"]["published"] / max(1, len(trace.records)) for s in summaries.values() if s and "transport" in s),
    )


def main(agents: int = 2, iterations: int = 150, raw_rounds: int = 1000, as_json: bool = False,
         base_port: int | None = None) -> int:
    """The `poricov bench-runtime` command body: prints the figures (or one JSON object)."""
    r = measure(agents, iterations, raw_rounds, base_port=base_port)
    if as_json:
        print(json.dumps(r))
        return 0
    print(f"lockstep swarm of {r['agents']} agent processes, {r['rounds']} rounds (loopback, multicast off)")
    print(f"round wall     median {r['round_wall_median_us']:9.1f} µs  p90 {r['round_wall_p90_us']:9.1f} µs")
    print(f"round compute  median {r['round_compute_median_us']:9.1f} µs  (slowest agent, replayed in-process)")
    print(f"overhead       {r['overhead_per_round_us']:9.1f} µs per round")
    print(f"raw Zenoh RTT  median {r['raw_rtt_median_us']:9.1f} µs  (before {r['raw_rtt_before_us']:.1f}, after "
          f"{r['raw_rtt_after_us']:.1f}; driver path {r['driver_rtt_median_us']:.1f})")
    print(f"overhead / raw round trip = {r['overhead_over_raw']:.2f}× (goal ≤ 2×)  [wall: includes CPU contention]")
    print(f"CPU per round  {r['cpu_per_round_us']:9.1f} µs per agent (busiest, /proc) − compute {r['round_compute_mean_us']:.1f} µs "
          f"= {r['cpu_overhead_per_round_us']:.1f} µs = {r['cpu_overhead_over_raw']:.2f}× raw RTT")
    return 0


if __name__ == "__main__":
    p = argparse.ArgumentParser(prog="bench_runtime", description=__doc__.splitlines()[0])
    p.add_argument("--agents", type=int, default=2)
    p.add_argument("--iterations", type=int, default=150)
    p.add_argument("--raw-rounds", type=int, default=1000)
    p.add_argument("--json", action="store_true")
    p.add_argument("--base-port", type=int, default=None)
    a = p.parse_args()
    sys.exit(main(a.agents, a.iterations, a.raw_rounds, a.json, a.base_port))
