"""Per-round overhead of the runtime against the raw Zenoh round trip, both measured in one run.

    python -m runtime.bench_runtime [--agents 2] [--iterations 150] [--raw-rounds 1000] [--json]

1. A small scenario (generated 1000-vertex surface, no faults, K* = 1, COARSE World) is prepared
   once (runtime.prepare.prepare_run) — before this process opens any Zenoh session.
2. Raw Zenoh publish→receive round trips between two processes (runtime.bench_zenoh.measure,
   which also measures the driver path), before and after the swarm.
3. A real lockstep swarm of `agents` processes (run_swarm, loopback, multicast off) runs the
   rounds; the supervisor's Metrics arrival times give each round's wall time (differences of
   consecutive round completions, so the constant latency to the supervisor cancels).
4. The pure compute of a round is replayed on the run's own states: exactly what
   AgentMachine._compute_round does per agent (sector workloads of ψ, sector labels, the agent's
   motion, the partition step); a round's compute is the slowest agent's (they run in parallel).
   Twice: in this process, one agent after the other (quiet), and in `agents` spawned processes
   at once (each replays its own agent) — the swarm's agents share the machine's cores and caches
   the same way, which by itself slows a round's compute (measured here: two CPU-bound replays
   at once are ~15 % slower each); that is the machine, not the runtime, so the overhead is
   taken against the concurrent replay. Both are timed in wall and in thread CPU time.
5. Overhead per round = median round wall − median round compute (concurrent replay); printed
   with its ratio to the raw round trip (the issue's goal: ≤ 2×). A lockstep round has ONE
   one-way trip on its critical path (each agent publishes, the peer receives), so comparing
   with a full round trip is generous to the runtime. On a loaded machine the wall figure
   includes waiting for a core, so the CPU view is printed too: CPU seconds per round of the
   busiest agent process (/proc/<pid>/stat over a window of rounds, every thread: driver, Zenoh,
   callbacks) minus the replayed compute's CPU time.
6. The machine's load average before and after, since other work on the host moves every figure.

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


def replay_compute(world, scenario, trace, agents: list[int] | None = None) -> dict[str, list[float]]:
    """Per round: seconds of the slowest agent's round computation ("wall", perf_counter) and the
    largest thread CPU time ("cpu", thread_time), replayed on the trace; `agents`: ring indices
    to replay (default all)."""
    from agent.partition_dynamics import partition_step
    from agent.swarm import agent_motion, sector_labels
    from runtime.simulate import gains_of

    g = gains_of(scenario)
    wall, cpu = [], []
    for rec, p in zip(trace.records, trace.positions):
        worst = worst_cpu = 0.0
        for i in (range(len(rec.psi)) if agents is None else agents):
            c0, t0 = time.thread_time(), time.perf_counter()
            m = world.workload.sector_workloads(rec.psi)
            labels = sector_labels(world, rec.psi)
            agent_motion(world, i, p, labels, g)
            partition_step(rec.psi, m, g.k_psi, g.dt, anchor=None)
            worst = max(worst, time.perf_counter() - t0)
            worst_cpu = max(worst_cpu, time.thread_time() - c0)
        wall.append(worst)
        cpu.append(worst_cpu)
    return dict(wall=wall, cpu=cpu)


def _replay_worker(out: str, options: dict, index: int, psi: list, pos: list, start, conn) -> None:
    """Spawned process: load the run's World, wait for the common start, replay agent `index`."""
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    from agent.world import COARSE
    from runtime.prepare import load_prepared
    from runtime.scenario_file import load_scenario
    from runtime.simulate import Trace
    from types import SimpleNamespace

    import numpy as np

    scenario = load_scenario(str(Path(out) / "scenario.json"))
    _, world = load_prepared(scenario, options["map"], options.get("world"), resolution=COARSE)
    trace = Trace(records=[SimpleNamespace(psi=np.asarray(x)) for x in psi], positions=[np.asarray(x) for x in pos])
    replay_compute(world, scenario, SimpleNamespace(records=trace.records[:3], positions=trace.positions[:3]),
                   [index])  # warm-up (page in the table)
    start.wait()
    conn.send(replay_compute(world, scenario, trace, [index]))
    conn.close()


def replay_concurrently(out: Path, options: dict, trace, n: int) -> dict[str, list[float]]:
    """replay_compute with each of the n agents in its own spawned process, all at once."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")  # never fork a process that has had Zenoh sessions
    start = ctx.Event()
    psi = [r.psi.tolist() for r in trace.records]
    pos = [p.tolist() for p in trace.positions]
    pipes, procs = [], []
    for i in range(n):
        a, b = ctx.Pipe(duplex=False)
        pr = ctx.Process(target=_replay_worker, args=(str(out), options, i, psi, pos, start, b), daemon=True)
        pr.start()
        pipes.append(a)
        procs.append(pr)
    time.sleep(0.5)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not all(pr.is_alive() for pr in procs):
        time.sleep(0.05)
    time.sleep(1.0)  # let every worker load its World and reach the start line
    start.set()
    res = [c.recv() for c in pipes]
    for pr in procs:
        pr.join(10)
    return dict(wall=[max(r["wall"][t] for r in res) for t in range(len(psi))],
                cpu=[max(r["cpu"][t] for r in res) for t in range(len(psi))])


PROBE_ROUNDS, PROBE_INTERVAL = 300, 0.003


def _start_probe(port: int | None):
    """bench_zenoh --raw-only in a subprocess: light raw round trips (one per PROBE_INTERVAL)
    while the swarm runs, so the raw baseline sees the swarm's own load."""
    import subprocess

    cmd = [sys.executable, "-m", "runtime.bench_zenoh", "--raw-only", "--rounds", str(PROBE_ROUNDS),
           "--interval", str(PROBE_INTERVAL)]
    if port is not None:
        cmd += ["--port", str(port)]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            cwd=str(Path(__file__).resolve().parent.parent),
                            env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}, start_new_session=True)


def _finish_probe(p) -> dict | None:
    try:
        out, _ = p.communicate(timeout=60)
        return json.loads(out.strip().splitlines()[-1])
    except Exception:  # noqa: BLE001 — the probe is a side figure; the bench goes on without it
        p.kill()
        p.wait()
        return None


def measure(agents: int = 2, iterations: int = 150, raw_rounds: int = 1000, base_port: int | None = None,
            out: str | Path | None = None) -> dict:
    from agent.world import COARSE
    from runtime import bench_zenoh
    from runtime.prepare import prepare_run
    from runtime.run_report import metric_rows_from_history, trace_from_metrics
    from runtime.supervisor import Supervisor, free_base_port

    scenario = _scenario(agents, iterations)
    load_before = os.getloadavg()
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
        probe_port = None if zport is None else zport + 2
        with sup:
            sup.wait(timeout=300, until=lambda x: x.max_round() >= lo)
            c0, w0, r0 = _cpu_seconds(sup), time.monotonic(), sup.max_round()
            probe = _start_probe(probe_port)  # raw round trips beside the running swarm
            sup.wait(timeout=300, until=lambda x: x.max_round() >= hi)
            c1, w1, r1 = _cpu_seconds(sup), time.monotonic(), sup.max_round()
            raw_during = _finish_probe(probe)
            outcome = sup.wait(timeout=300)
        raw_after = bench_zenoh.measure(rounds=raw_rounds, port=zport)
        trace, _, extra = trace_from_metrics(metric_rows_from_history(sup.history))
        if outcome != "exited" or len(trace.records) < 10:
            raise RuntimeError(f"the swarm did not finish ({outcome}, {len(trace.records)} rounds)")
        ends = extra["round_end_t"]
        wall = [b - a for a, b in zip(ends[1:-1], ends[2:])]  # skip round 0 (start-up skew)
        quiet = replay_compute(world, scenario, trace)
        together = replay_concurrently(out, options, trace, agents)
        summaries = sup.agent_summaries()
    finally:
        if tmp is not None:
            tmp.cleanup()
    # in-agent view (driver.rounds in agent.json): the event that publishes round r+1 computed
    # round r; per round the slowest agent's core time (handle) and its publishing (execute)
    core_r: dict[int, float] = {}
    pub_r: dict[int, float] = {}
    core_cpu_r: dict[int, float] = {}  # the same agent's handle in thread-CPU time
    pub_cpu_r: dict[int, float] = {}
    for s in summaries.values():
        for r, h, x, _t0, h_cpu, x_cpu in ((s or {}).get("driver") or {}).get("rounds") or ():
            if r >= 1 and h >= core_r.get(r - 1, 0.0):
                core_r[r - 1], core_cpu_r[r - 1] = h, h_cpu
            if r >= 1 and x >= pub_r.get(r - 1, 0.0):
                pub_r[r - 1], pub_cpu_r[r - 1] = x, x_cpu
    rounds_in = [r for r in range(2, len(trace.records)) if r in core_r]
    quiet = {k: v[2:] for k, v in quiet.items()}  # the rounds `wall` covers
    together = {k: v[2:] for k, v in together.items()}
    compute = together["wall"]
    raw = statistics.median([raw_before["raw"]["median_us"], raw_after["raw"]["median_us"]])
    cpu_round = 1e6 * max(c1[i] - c0[i] for i in c0 if i in c1) / max(1, r1 - r0)
    compute_mean = 1e6 * statistics.fmean(together["cpu"][max(0, r0 - 2):max(r0 - 1, r1 - 2)])  # the /proc window
    wall_med, comp_med = 1e6 * statistics.median(wall), 1e6 * statistics.median(compute)
    overhead = wall_med - comp_med
    return dict(
        agents=agents, rounds=len(wall), load_before=load_before, load_after=os.getloadavg(),
        round_wall_median_us=wall_med, round_wall_p90_us=1e6 * sorted(wall)[int(0.9 * len(wall))],
        round_compute_median_us=comp_med,
        round_compute_quiet_median_us=1e6 * statistics.median(quiet["wall"]),
        round_compute_cpu_median_us=1e6 * statistics.median(together["cpu"]),
        overhead_per_round_us=overhead,
        overhead_vs_quiet_compute_us=wall_med - 1e6 * statistics.median(quiet["wall"]),
        core_in_agent_median_us=1e6 * statistics.median(core_r[r] for r in rounds_in) if rounds_in else None,
        core_cpu_in_agent_median_us=1e6 * statistics.median(core_cpu_r[r] for r in rounds_in) if rounds_in else None,
        publish_in_agent_median_us=1e6 * statistics.median(pub_r[r] for r in rounds_in) if rounds_in else None,
        publish_cpu_in_agent_median_us=1e6 * statistics.median(pub_cpu_r[r] for r in rounds_in) if rounds_in else None,
        outside_core_median_us=1e6 * statistics.median(wall[r - 2] - core_r[r] for r in rounds_in if r - 2 < len(wall))
        if rounds_in else None,
        raw_rtt_median_us=raw, raw_rtt_before_us=raw_before["raw"]["median_us"],
        raw_rtt_after_us=raw_after["raw"]["median_us"],
        driver_rtt_median_us=statistics.median([raw_before["driver"]["median_us"], raw_after["driver"]["median_us"]]),
        raw_payload_bytes=raw_before["payload_bytes"],
        raw_rtt_during_us=None if not raw_during else raw_during["raw"]["median_us"],
        raw_rtt_during_n=None if not raw_during else raw_during["raw"]["n"],
        overhead_over_raw=overhead / raw,
        # load-independent view: CPU seconds an agent process spends per round (from /proc, the
        # busiest agent, rounds lo…hi) minus the replayed compute — what the runtime costs in CPU
        cpu_per_round_us=cpu_round, round_compute_mean_us=compute_mean,
        cpu_overhead_per_round_us=cpu_round - compute_mean,
        cpu_overhead_over_raw=(cpu_round - compute_mean) / raw,
        wall_per_round_window_us=1e6 * (w1 - w0) / max(1, r1 - r0),
        messages_per_agent_per_round=None if not summaries else statistics.median(
            s["transport"]["published"] / max(1, len(trace.records)) for s in summaries.values() if s and "transport" in s),
        bytes_per_message=None if not summaries else statistics.median(
            s["transport"]["published_bytes"] / max(1, s["transport"]["published"])
            for s in summaries.values() if s and "transport" in s),
    )


def main(agents: int = 2, iterations: int = 150, raw_rounds: int = 1000, as_json: bool = False,
         base_port: int | None = None) -> int:
    """The `poricov bench-runtime` command body: prints the figures (or one JSON object)."""
    if agents < 2 or iterations < 20:
        print(f"poricov bench-runtime: needs --agents ≥ 2 (a round's critical path is a peer's message; "
              f"got {agents}) and --iterations ≥ 20 (rounds 5 … iterations − 5 are timed; got {iterations})",
              file=sys.stderr)
        return 2
    r = measure(agents, iterations, raw_rounds, base_port=base_port)
    if as_json:
        print(json.dumps(r))
        return 0
    print(f"lockstep swarm of {r['agents']} agent processes, {r['rounds']} rounds (loopback, multicast off); "
          f"load average {r['load_before'][0]:.2f} → {r['load_after'][0]:.2f}")
    print(f"round wall     median {r['round_wall_median_us']:9.1f} µs  p90 {r['round_wall_p90_us']:9.1f} µs")
    print(f"round compute  median {r['round_compute_median_us']:9.1f} µs  (slowest agent, {r['agents']} replays at once; "
          f"quiet, one at a time: {r['round_compute_quiet_median_us']:.1f}; CPU time {r['round_compute_cpu_median_us']:.1f})")
    print(f"overhead       {r['overhead_per_round_us']:9.1f} µs per round  (against the quiet replay: "
          f"{r['overhead_vs_quiet_compute_us']:.1f})")
    if r.get("core_in_agent_median_us") is not None:
        print(f"in the agents  core handle() {r['core_in_agent_median_us']:.1f} µs per round, of which "
              f"{r['core_cpu_in_agent_median_us']:.1f} µs on a core (thread CPU; compute + the state machine's own "
              f"per-round work, slowest agent), publishing {r['publish_in_agent_median_us']:.1f} µs "
              f"({r['publish_cpu_in_agent_median_us']:.1f} on a core); round wall − core "
              f"= {r['outside_core_median_us']:.1f} µs (median per round) = {r['outside_core_median_us'] / r['raw_rtt_median_us']:.2f}× raw RTT")
    print(f"raw Zenoh RTT  median {r['raw_rtt_median_us']:9.1f} µs  ({r['raw_payload_bytes']} B; before {r['raw_rtt_before_us']:.1f}, after "
          f"{r['raw_rtt_after_us']:.1f}; driver path {r['driver_rtt_median_us']:.1f}); swarm messages "
          f"{r['messages_per_agent_per_round']:.2f} per agent per round, {r['bytes_per_message']:.0f} B each")
    if r.get("raw_rtt_during_us"):
        d = r["raw_rtt_during_us"]
        print(f"raw Zenoh RTT  median {d:9.1f} µs  while the swarm runs ({r['raw_rtt_during_n']} round trips, one per "
              f"{PROBE_INTERVAL * 1e3:.0f} ms: the swarm's load) → overhead / that = {r['overhead_per_round_us'] / d:.2f}×")
    print(f"overhead / raw round trip = {r['overhead_over_raw']:.2f}× (goal ≤ 2×)  [wall: includes CPU contention]")
    stretch = r["round_compute_median_us"] / max(1e-9, r["round_compute_cpu_median_us"])
    if stretch > 1.5:
        print(f"WARNING the replay's wall time is {stretch:.1f}× its CPU time: the host is loaded by other work "
              f"(load {r['load_before'][0]:.1f} → {r['load_after'][0]:.1f} on {os.cpu_count()} CPUs), so the wall "
              f"overhead above is not meaningful; read the in-agent (same-moment) and CPU views")
    print(f"CPU per round  {r['cpu_per_round_us']:9.1f} µs per agent (busiest, /proc) − compute CPU {r['round_compute_mean_us']:.1f} µs "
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
