"""Per-round overhead of the runtime against the raw Zenoh round trip, both measured in one run.

    python -m poricov.runtime.bench.runtime [--agents 2] [--iterations 150] [--raw-rounds 1000] [--repeat 1]
                                    [--block-ms 150] [--json] [--plot PNG]

1. A small scenario (generated 1000-vertex surface, no faults, K* = 1, COARSE World) is prepared
   once (poricov.runtime.setup.prepare.prepare_run) — before this process opens any Zenoh session.
2. Raw Zenoh publish→receive round trips between two processes (poricov.runtime.bench.zenoh.measure,
   which also measures the driver path), before and after the swarms.
3. The real swarm: a lockstep run_swarm of `agents` processes (loopback, multicast off).
4. The baseline swarm: `agents` processes of poricov.runtime.bench.raw_lockstep play the same lockstep rounds
   over bare Zenoh (the same World, start state and pure round functions; no driver, state
   machine, codec, Metrics or supervisor). Its round period is the compute as a woken process
   does it plus one bare hop — what any lockstep swarm on this machine must pay.
5. The two swarms take turns (poricov.runtime.bench.interleave): once the real swarm is covering and the
   baseline's processes have met, each runs `--block-ms` (150 ms, ~80 rounds) while the other is
   frozen (SIGSTOP), real, baseline, real, … until the real swarm nears its last round or the
   baseline ends. On a shared 2-core VM whose speed drifts by 10–25 % over seconds, one swarm
   after the other compared windows seconds apart (one such pair measured anywhere
   from −0.2× to 3×); in turns both see the same machine at a 150 ms scale. The supervisor
   works only in the real swarm's turns (it is part of the runtime's cost).
6. Round periods come from the processes' own round records (when each round's computing event
   began; perf_counter is the host's monotonic clock, so records of different processes and the
   turns compare): per round the latest start among the agents, differenced, kept when both
   starts lie in one turn, the first three of each turn dropped (a resumed process starts cold:
   its first three periods ran 15–40 % slower, in both swarms).
   Overhead per round = median real period − median baseline period, printed with its ratio to
   the raw round trip (goal: ≤ 2×). A lockstep round has ONE one-way trip on its
   critical path, so comparing with a full round trip is generous to the runtime. The CPU view:
   CPU seconds per round inside the turns of the busiest real agent process (/proc, every
   thread) minus the busiest baseline process's (process_time, every thread).
7. Diagnostics: the round's compute replayed back to back in this process (hot caches: a woken
   process computes slower, which is why the baseline, not this, is the reference), the agents'
   handle and publishing times from their driver records, the machine's load average.
8. --repeat K: K such measurements; the figure is the median of their overheads over their own
   raw round trips (`summarize`), each printed.
9. Progress on stderr (poricov.runtime.progress; none with --json): the preparation's phases,
   then one step per measurement — raw round trips, the swarms in turns (round of T), the ETA.

A benchmark prints figures; it asserts nothing (the machine may be loaded by others; the
baseline is measured in the same run, in turns, so both see the same load).
"""
from __future__ import annotations

import os


import json  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402


BLOCK_S = 0.15  # seconds each swarm runs before the other's turn (poricov.runtime.bench.interleave)
SKIP = 3  # round periods dropped at the start of each block: a resumed swarm's first three ran
# 15–40 % slower than the rest, the baseline's and the runtime's alike (cold caches)


def _scenario(agents: int, iterations: int):
    from poricov.runtime.setup.scenario_file import load_scenario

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
    """Per round: seconds of the slowest agent's share (poricov.agent.swarm.agent_round), replayed back to
    back on the trace in this process."""
    from poricov.agent.swarm import agent_round
    from poricov.runtime.sim.simulate import gains_of

    g = gains_of(scenario)
    out = []
    for rec, p in zip(trace.records, trace.positions):
        worst = 0.0
        for i in range(len(rec.psi)):
            t0 = time.perf_counter()
            agent_round(world, i, rec.psi, p, g)
            worst = max(worst, time.perf_counter() - t0)
        out.append(worst)
    return out


class Baseline:
    """poricov.runtime.bench.raw_lockstep in `agents` processes (started at once, not waited for): the
    baseline swarm. timeout (default 60 s + 50 ms a round) bounds them: each also exits by itself
    after it. ready_dir: each writes <ready_dir>/raw-<i>.ready once its rounds begin."""

    def __init__(self, out: Path, options: dict, agents: int, rounds: int, base_port: int,
                 timeout: float | None = None, ready_dir: Path | None = None):
        import subprocess

        self.timeout = 60.0 + 0.05 * rounds if timeout is None else float(timeout)
        self.deadline = time.monotonic() + self.timeout
        cmd = [sys.executable, "-m", "poricov.runtime.bench.raw_lockstep", "--out", str(out), "--map", options["map"],
               "--world", options["world"], "--agents", str(agents), "--base-port", str(base_port),
               "--rounds", str(rounds), "--timeout", str(self.timeout)]
        self.ready = [] if ready_dir is None else [Path(ready_dir) / f"raw-{i}.ready" for i in range(agents)]
        for f in self.ready:
            f.unlink(missing_ok=True)
        self.procs = []
        try:
            for i in range(agents):
                extra = ["--ready-file", str(self.ready[i])] if self.ready else []
                self.procs.append(subprocess.Popen(cmd + ["--index", str(i)] + extra, stdout=subprocess.PIPE,
                                                   stderr=subprocess.PIPE, text=True,
                                                   env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}))
        except BaseException:
            self.kill()
            raise

    def wait_ready(self, timeout: float = 60.0) -> None:
        """Until every process began its rounds (its ready file exists); RuntimeError if one
        exits first or the timeout passes."""
        deadline = time.monotonic() + timeout
        while not all(f.exists() for f in self.ready):
            if any(p.poll() is not None for p in self.procs):
                self.results()  # raises with the failing process's error
                raise RuntimeError("the baseline swarm (poricov.runtime.bench.raw_lockstep) ended before its rounds began")
            if time.monotonic() > deadline:
                raise RuntimeError(f"the baseline swarm (poricov.runtime.bench.raw_lockstep) did not begin its rounds in {timeout:.0f} s")
            time.sleep(0.002)

    def signal(self, signum: int) -> None:
        for p in self.procs:
            if p.poll() is None:
                os.kill(p.pid, signum)

    def done(self) -> bool:
        return any(p.poll() is not None for p in self.procs)

    def results(self) -> list[dict]:
        """Wait for every process (until the deadline); their JSON results, by ring index."""
        import subprocess

        results, errors = [], []
        try:
            for p in self.procs:
                try:
                    o, e = p.communicate(timeout=max(1.0, self.deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    p.kill()
                    o, e = p.communicate()
                if p.returncode == 0 and o.strip():
                    results.append(json.loads(o.strip().splitlines()[-1]))
                else:
                    errors.append(f"index {len(results) + len(errors)}: exit {p.returncode}: {e.strip()[-300:]}")
        finally:
            self.kill()
        if errors:
            raise RuntimeError("the baseline swarm (poricov.runtime.bench.raw_lockstep) failed: " + "; ".join(errors))
        return sorted(results, key=lambda r: r["index"])

    def kill(self) -> None:
        """Leave no baseline process behind (also when interrupted: SIGTERM, Ctrl-C; SIGKILL ends
        a stopped process too)."""
        for p in self.procs:
            if p.poll() is None:
                p.kill()
                p.wait()


def _driver_rounds(summaries: dict) -> dict[int, dict[int, tuple]]:
    """Per agent id: round → (handle s, execute s, start perf_counter, handle CPU s, execute CPU s)."""
    return {i: {r: (h, x, t0, hc, xc) for r, h, x, t0, hc, xc in (s.get("driver") or {}).get("rounds") or ()}
            for i, s in summaries.items() if s}


def _median_us(v) -> float | None:
    v = list(v)
    return 1e6 * statistics.median(v) if v else None


def prepare(agents: int, iterations: int, out: Path, progress=None) -> tuple:
    """The bench scenario's map and World in `out` (poricov.runtime.setup.prepare.prepare_run; it forks, so
    before any Zenoh session): (scenario, world, agent options). Every measurement of a --repeat uses it.
    progress: prepare_run's (stage, frac) callback."""
    from poricov.agent.world import COARSE
    from poricov.runtime.setup.prepare import prepare_run

    scenario = _scenario(agents, iterations)
    _, world, options = prepare_run(scenario, out, resolution=COARSE, progress=progress)
    (out / "scenario.json").write_text(json.dumps(scenario.to_dict()))
    return scenario, world, options


def _window_cpu(cpu: list[float], rounds_by_window: list[list[int]]) -> tuple[float, int]:
    """CPU seconds and rounds inside the windows, from a per-round CPU stamp (at each start)."""
    sec, n = 0.0, 0
    for rs in rounds_by_window:
        if len(rs) >= 2:
            sec += cpu[rs[-1]] - cpu[rs[0]]
            n += rs[-1] - rs[0]
    return sec, n


def measure(agents: int = 2, iterations: int = 150, raw_rounds: int = 1000, base_port: int | None = None,
            out: str | Path | None = None, prepared: tuple | None = None, block_s: float = BLOCK_S,
            skip: int = SKIP, agent_options: dict[str, str] | None = None, step=None) -> dict:
    """One measurement: the raw round trip, the two swarms alternating in blocks of block_s
    (poricov.runtime.bench.interleave), the raw round trip again. prepared: prepare(agents, iterations, out)'s
    result for this `out` (else made here). agent_options: extra options of the real agents
    (`poricov agent --option`, e.g. inline_dispatch=0) — to measure what one of them is worth.
    step: the command's poricov.runtime.progress.Steps (None: quiet); told on the supervisor's
    ticks only, so the swarm measured pays nothing more per round."""
    import signal

    from poricov.runtime.bench import zenoh as bench_zenoh
    from poricov.runtime.bench.interleave import Swarm, alternate, periods_in_windows, rounds_in_windows
    from poricov.runtime.progress import RoundWatch
    from poricov.runtime.swarm.report import metric_rows_from_history, trace_from_metrics
    from poricov.runtime.swarm.supervisor import Supervisor, free_base_port

    load_before = os.getloadavg()
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="poricov-bench-")
        out = tmp.name
    out = Path(out)
    lo, hi = 5, max(6, iterations - 5)  # the real swarm's rounds that may be timed
    try:
        scenario, world, options = prepared if prepared is not None else prepare(agents, iterations, out)
        say = (lambda detail: None) if step is None else step.update
        zport = None if base_port is None else base_port + agents + 1  # the raw pair, beside the swarm
        say("raw Zenoh round trips, before the swarms")
        raw_before = bench_zenoh.measure(rounds=raw_rounds, port=zport)
        port = base_port if base_port is not None else free_base_port(agents)
        sup = Supervisor(swarm=f"benchrt{os.getpid()}", out=out, n_agents=agents, scenario_path=str(out / "scenario.json"),
                         base_port=port, options={"lockstep": "1", **options, **(agent_options or {})})
        cpu_real: dict[int, float] = {}  # agent → CPU seconds inside its windows

        def real_run_for(seconds: float) -> None:
            c0 = _cpu_seconds(sup)
            sup.wait(timeout=seconds)
            for i, c in _cpu_seconds(sup).items():
                if i in c0:
                    cpu_real[i] = cpu_real.get(i, 0.0) + c - c0[i]

        def real_signal(kind: str):
            return lambda: [sup.signal(a, kind) for a in list(sup.procs)]

        watch = RoundWatch(step, iterations, "the real swarm starting") if step is not None else None
        if watch is not None:
            sup.listeners.append(watch)
        with sup:
            sup.wait(timeout=300, until=lambda x: x.max_round() >= lo)
            real_signal("pause")()
            bport = free_base_port(agents) if base_port is None else base_port + agents + 5  # the swarm's are taken now
            base = Baseline(out, options, agents, iterations, bport, ready_dir=out)
            try:
                base.wait_ready()
                base.signal(signal.SIGSTOP)
                if watch is not None:
                    watch.stage = f"the two swarms in turns of {1e3 * block_s:.0f} ms"
                windows = alternate(
                    Swarm("runtime", real_signal("pause"), real_signal("resume"), real_run_for, lambda: not sup.running()),
                    Swarm("baseline", lambda: base.signal(signal.SIGSTOP), lambda: base.signal(signal.SIGCONT), time.sleep,
                          base.done),
                    block_s, until=lambda: sup.max_round() >= hi)
                base.signal(signal.SIGCONT)
                real_signal("resume")()
                if watch is not None:
                    watch.stage = "both swarms to their end"
                outcome = sup.wait(timeout=300)
                baseline = base.results()
            finally:
                base.kill()
        say("raw Zenoh round trips, after the swarms")
        raw_after = bench_zenoh.measure(rounds=raw_rounds, port=zport)
        trace, _, _ = trace_from_metrics(metric_rows_from_history(sup.metric_history()))
        if outcome != "exited":
            raise RuntimeError(f"the swarm did not finish ({outcome}, {len(trace.records)} rounds in its Metrics)")
        hot = replay_compute(world, scenario, trace) if len(trace.records) > hi else None  # no Metrics: no replay
        summaries = sup.agent_summaries()
    finally:
        if tmp is not None:
            tmp.cleanup()
    by_agent = _driver_rounds(summaries)
    rec = list(by_agent.values())
    # the event that publishes round r + 1 computed round r: its start is round r's start
    real_by_agent = {i: {r - 1: v[2] for r, v in d.items()} for i, d in by_agent.items()}
    real_starts = list(real_by_agent.values())
    base_starts = [dict(enumerate(b["starts"])) for b in baseline]
    real = periods_in_windows(real_starts, windows["runtime"], skip)
    base = periods_in_windows(base_starts, windows["baseline"], skip)
    real_in = {i: rounds_in_windows(st, windows["runtime"]) for i, st in real_by_agent.items()}
    base_in = [rounds_in_windows(st, windows["baseline"]) for st in base_starts]
    if not real or not base:
        raise RuntimeError(f"no rounds to time ({len(real)} real, {len(base)} baseline)")
    raw = statistics.median([raw_before["raw"]["median_us"], raw_after["raw"]["median_us"]])
    real_med, base_med = 1e6 * statistics.median(real), 1e6 * statistics.median(base)
    overhead = real_med - base_med
    real_rounds = {i: sum(len(rs) - 1 for rs in per if rs) for i, per in real_in.items()}
    cpu_real_us = 1e6 * max(cpu_real.get(i, 0.0) / max(1, n) for i, n in real_rounds.items())
    cpu_base_us = 1e6 * max(c / max(1, n) for c, n in (_window_cpu(b["cpu"], per) for b, per in zip(baseline, base_in)))
    timed_real = sorted({r for per in real_in.values() for rs in per for r in rs[skip:]})
    timed_base = sorted({r for per in base_in for rs in per for r in rs[skip:]})

    def slowest(k: int, r: int) -> float | None:  # field k of the agent with the longest handle
        vs = [d[r] for d in rec if r in d]
        return max(vs, key=lambda v: v[0])[k] if vs else None

    def per_round(k: int):  # driver record r + 1 is the computation of round r
        return [v for v in (slowest(k, r + 1) for r in timed_real) if v is not None]

    return dict(
        agents=agents, rounds=len(real), baseline_rounds=len(base), block_ms=1e3 * block_s, skip=skip,
        blocks=len(windows["runtime"]), baseline_blocks=len(windows["baseline"]),
        load_before=load_before, load_after=os.getloadavg(),
        period_median_us=real_med, period_p90_us=1e6 * sorted(real)[int(0.9 * len(real))],
        baseline_period_median_us=base_med, baseline_period_p90_us=1e6 * sorted(base)[int(0.9 * len(base))],
        overhead_per_round_us=overhead, overhead_over_raw=overhead / raw,
        compute_hot_median_us=None if hot is None else 1e6 * statistics.median(hot[lo:hi]),
        baseline_compute_cpu_median_us=1e6 * statistics.median(
            max(b["compute"][r] for b in baseline if r < len(b["compute"])) for r in timed_base),
        handle_median_us=_median_us(per_round(0)), handle_cpu_median_us=_median_us(per_round(3)),
        publish_median_us=_median_us(per_round(1)), publish_cpu_median_us=_median_us(per_round(4)),
        raw_rtt_median_us=raw, raw_rtt_before_us=raw_before["raw"]["median_us"],
        raw_rtt_after_us=raw_after["raw"]["median_us"],
        driver_rtt_median_us=statistics.median([raw_before["driver"]["median_us"], raw_after["driver"]["median_us"]]),
        raw_payload_bytes=raw_before["payload_bytes"],
        cpu_per_round_us=cpu_real_us, baseline_cpu_per_round_us=cpu_base_us,
        cpu_overhead_per_round_us=cpu_real_us - cpu_base_us, cpu_overhead_over_raw=(cpu_real_us - cpu_base_us) / raw,
        baseline_final_psi=[b["psi"] for b in baseline],
        periods_us=[1e6 * x for x in real], baseline_periods_us=[1e6 * x for x in base],
        messages_per_agent_per_round=None if not summaries else statistics.median(
            s["transport"]["published"] / max(1, iterations) for s in summaries.values() if s and "transport" in s),
        bytes_per_message=None if not summaries else statistics.median(
            s["transport"]["published_bytes"] / max(1, s["transport"]["published"])
            for s in summaries.values() if s and "transport" in s),
    )


def parse_options(items) -> dict[str, str]:
    """["KEY=VALUE", …] → {KEY: VALUE}; ValueError naming an item without "="."""
    out = {}
    for item in items or ():
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise ValueError(f"--option wants KEY=VALUE (e.g. inline_dispatch=0), got {item!r}")
        out[key] = value
    return out


def summarize(pairs: list[dict]) -> dict:
    """The figure of K measurements: the median of their overhead / raw RTT (and of the
    overhead in µs), how many meet the goal (≤ 2×), and which measurement is the median one (`median_pair`) (its details
    are printed and plotted)."""
    if not pairs:
        raise ValueError("no measurements to summarize")
    ratios = [p["overhead_over_raw"] for p in pairs]
    order = sorted(range(len(pairs)), key=lambda k: ratios[k])
    return dict(repeat=len(pairs), overhead_over_raw_median=statistics.median(ratios),
                overhead_per_round_us_median=statistics.median(p["overhead_per_round_us"] for p in pairs),
                raw_rtt_median_us=statistics.median(p["raw_rtt_median_us"] for p in pairs),
                within_goal=sum(1 for x in ratios if x <= 2.0), ratios=ratios, median_pair=order[(len(order) - 1) // 2])


def plot(r: dict, path: str | Path) -> Path:
    """PNG: the distribution (CDF) of the real and the baseline round periods, medians marked,
    and the raw round trip added to the baseline's median for scale."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7, 4))
    for key, label, colour in (("periods_us", "runtime (agents, driver, codec, Metrics, supervisor)", "C0"),
                               ("baseline_periods_us", "baseline (poricov.runtime.bench.raw_lockstep, bare Zenoh)", "C1")):
        v = np.sort(np.asarray(r[key]))
        ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", color=colour, label=label)
        ax.axvline(np.median(v), color=colour, linestyle=":")
    goal = r["baseline_period_median_us"] + 2 * r["raw_rtt_median_us"]
    ax.axvline(goal, color="k", linestyle="--", label=f"goal: baseline median + 2 × raw RTT ({goal:.0f} µs)")
    ax.set_xlabel("round period (µs)")
    ax.set_ylabel("fraction of rounds")
    ax.set_title(f"{r['agents']} lockstep agents: overhead {r['overhead_per_round_us']:.0f} µs "
                 f"= {r['overhead_over_raw']:.2f}× the raw RTT")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_xlim(0, np.percentile(r["periods_us"], 98))
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _measurement_text(p: dict) -> str:
    return (f"runtime {p['period_median_us']:.1f} µs, baseline {p['baseline_period_median_us']:.1f} µs, overhead "
            f"{p['overhead_per_round_us']:.1f} µs, raw RTT {p['raw_rtt_median_us']:.1f} µs → {p['overhead_over_raw']:.2f}×")


def main(agents: int = 2, iterations: int = 150, raw_rounds: int = 1000, as_json: bool = False,
         base_port: int | None = None, plot_path: str | None = None, repeat: int = 1, block_ms: float = 1e3 * BLOCK_S,
         agent_options: dict[str, str] | None = None) -> int:
    """The `poricov bench-runtime` command body: prints the figures (or one JSON object)."""
    if agents < 2 or iterations < 20 or repeat < 1 or not 10 <= block_ms <= 10_000:
        print(f"poricov bench-runtime: needs --agents ≥ 2 (a round's critical path is a peer's message; "
              f"got {agents}), --iterations ≥ 20 (rounds 5 … iterations − 5 are timed; got {iterations}), "
              f"--repeat ≥ 1 (got {repeat}) and 10 ≤ --block-ms ≤ 10000 (got {block_ms})", file=sys.stderr)
        return 2
    from poricov.runtime.progress import Progress, Steps

    progress = None if as_json else Progress()
    steps = None if progress is None else Steps(progress, "bench-runtime", repeat)
    pairs = []
    with tempfile.TemporaryDirectory(prefix="poricov-bench-") as tmp:
        if progress is not None:
            progress.update("bench-runtime: preparing the scenario", f"{agents} agents, {iterations} rounds")
        prepared = prepare(agents, iterations, Path(tmp), progress=progress)  # once for every measurement
        for _ in range(repeat):
            if steps is not None:
                steps.start("measurement")
            try:
                pairs.append(measure(agents, iterations, raw_rounds, base_port=base_port, out=tmp, prepared=prepared,
                                     block_s=block_ms / 1e3, agent_options=agent_options, step=steps))
            except Exception as exc:
                if steps is not None:
                    steps.end(failure=str(exc))
                raise
            if steps is not None:
                steps.end(_measurement_text(pairs[-1]))
    if progress is not None:
        progress.done()
    summary = summarize(pairs)
    r = pairs[summary["median_pair"]]
    if plot_path:
        print(f"wrote {plot(r, plot_path)}", file=sys.stderr)
    if as_json:
        print(json.dumps(dict(r, summary=summary, pairs=pairs) if repeat > 1 else r))
        return 0
    if repeat > 1:
        print(f"{repeat} measurements (the swarms in turns): overhead / raw RTT median {summary['overhead_over_raw_median']:.2f}× "
              f"(goal ≤ 2×; {summary['within_goal']} of {repeat} within it; each: "
              f"{', '.join(f'{x:.2f}' for x in summary['ratios'])}); median overhead {summary['overhead_per_round_us_median']:.1f} µs, "
              f"raw RTT {summary['raw_rtt_median_us']:.1f} µs. The median one:")
    raw = r["raw_rtt_median_us"]
    print(f"lockstep swarms of {r['agents']} processes, {r['rounds']} rounds timed (loopback, multicast off); "
          f"load average {r['load_before'][0]:.2f} → {r['load_after'][0]:.2f}")
    print(f"round period   runtime  median {r['period_median_us']:8.1f} µs  p90 {r['period_p90_us']:8.1f} µs  "
          f"(agents, driver, codec, Metrics, supervisor)")
    print(f"round period   baseline median {r['baseline_period_median_us']:8.1f} µs  p90 {r['baseline_period_p90_us']:8.1f} µs  "
          f"(poricov.runtime.bench.raw_lockstep: the same rounds over bare Zenoh)")
    print(f"overhead       {r['overhead_per_round_us']:8.1f} µs per round = {r['overhead_over_raw']:.2f}× the raw round trip "
          f"(goal ≤ 2×)")
    print(f"raw Zenoh RTT  median {raw:8.1f} µs  ({r['raw_payload_bytes']} B; before {r['raw_rtt_before_us']:.1f}, after "
          f"{r['raw_rtt_after_us']:.1f}; driver path {r['driver_rtt_median_us']:.1f})")
    print(f"CPU per round  runtime {r['cpu_per_round_us']:8.1f} µs, baseline {r['baseline_cpu_per_round_us']:.1f} µs "
          f"(busiest process, every thread) → {r['cpu_overhead_per_round_us']:.1f} µs = {r['cpu_overhead_over_raw']:.2f}× raw RTT")
    if r.get("handle_median_us") is not None:
        print(f"in the agents  handle() {r['handle_median_us']:.1f} µs ({r['handle_cpu_median_us']:.1f} on a core), "
              f"publishing {r['publish_median_us']:.1f} µs ({r['publish_cpu_median_us']:.1f} on a core); the "
              f"baseline's compute {r['baseline_compute_cpu_median_us']:.1f} µs on a core; replayed back to back here: "
              f"{r['compute_hot_median_us'] or float('nan'):.1f} µs; "
              f"{r['messages_per_agent_per_round']:.2f} messages per agent per round, {r['bytes_per_message']:.0f} B each")
    return 0


def _add_arguments(br) -> None:
    br.add_argument("--agents", type=int, default=2)
    br.add_argument("--iterations", type=int, default=150)
    br.add_argument("--raw-rounds", type=int, default=1000)
    br.add_argument("--json", action="store_true")
    br.add_argument("--base-port", type=int, default=None, help="Zenoh ports base … base+2·agents+5 (default: free ones)")
    br.add_argument("--plot", default=None, metavar="PNG", help="also write the round periods' CDF to this PNG")
    br.add_argument("--repeat", type=int, default=1, metavar="K",
                    help="K measurements (the two swarms alternating in blocks); the figure is their median")
    br.add_argument("--block-ms", type=float, default=150.0, metavar="MS",
                    help="each swarm runs MS milliseconds, then the other (the one waiting is frozen)")
    br.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="an option of the real agents (poricov agent --option), e.g. inline_dispatch=0")


def _command(a) -> int:
    return main(a.agents, a.iterations, a.raw_rounds, a.json, a.base_port, a.plot, a.repeat, a.block_ms,
                parse_options(a.option))


def register(sub) -> None:
    """`poricov bench-runtime`."""
    br = sub.add_parser("bench-runtime", help="per-round runtime overhead vs the raw Zenoh round trip, same run")
    _add_arguments(br)
    br.set_defaults(func=_command)


if __name__ == "__main__":  # the same command as `poricov bench-runtime`
    import argparse

    from poricov.runtime.commands.common import dispatch

    parser = argparse.ArgumentParser(prog="poricov bench-runtime", description=__doc__.splitlines()[0])
    _add_arguments(parser)
    parser.set_defaults(func=_command)
    sys.exit(dispatch(parser.parse_args()))
