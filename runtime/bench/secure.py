"""Secure mode's cost per round: the same scenario plain and secure, side by side, in one run.

    python -m poricov.runtime.bench.secure [--scenario FILE] [--set KEY=VALUE ...] [--repeats 2]
                                   [--resolution default|coarse] [--base-port 19100] [--json]
    poricov bench-secure …

1. The scenario (default: deploy/scenarios/default.toml, faults included) is prepared once
   (poricov.runtime.setup.prepare.prepare_run; the agents load the map and World) before any Zenoh session.
2. deploy/certs.sh makes the swarm's CA and a certificate per agent id (--agents N) plus the
   supervisor's; the router's access control names each agent (it writes only its own keys).
3. The same lockstep swarm runs in three deployments, interleaved (plain, router, secure, plain,
   …, `repeats` times) so that a change of load on the host hits all three alike:
     plain   the default: agents and supervisor are Zenoh peers on loopback TCP (no router);
     router  every process a client of one plain-TCP router (poricov.runtime.swarm.router) — secure mode's
             topology without its security, to tell the router hop from TLS + access control;
     secure  every process a client of the secure router: mutual TLS with per-agent
             certificates, access control on (what deploy/README.md calls secure mode).
4. Per-round time of a run = median over its rounds of the differences of consecutive round
   completions (the supervisor's Metrics arrival times; a round completes when its last agent
   reports), the first round skipped — per ring size (the default scenario runs 6 agents, then
   3 after its failures), over the ring sizes every run completed. A deployment's figure per
   ring size is the median over its repeats; a ratio is taken per ring size, then the median.

Prints each deployment's per-round time and the ratios secure/plain (goal: ≤ 1.20)
and secure/router. A benchmark prints figures; it asserts nothing. Progress on stderr
(poricov.runtime.progress; none with --json): the preparation, then one step per run (its round
of T, the ETA) and each run's per-round time as it ends.
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import signal  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from poricov.deploy import deploy_file  # noqa: E402
DEFAULT_SCENARIO_FILE = deploy_file("scenarios", "default.toml")
MODES = ("plain", "router", "secure")


def make_certs(swarm: str, out: Path, agents: int, listen: str) -> Path:
    """deploy/certs.sh SWARM OUT --agents N, the router listening on `listen`."""
    subprocess.run(["bash", str(deploy_file("certs.sh")), swarm, str(out), "--agents", str(agents)],
                   check=True, env={**os.environ, "PORICOV_ROUTER_LISTEN": listen}, stdout=subprocess.DEVNULL,
                   timeout=120)
    return out


def plain_client_config(path: Path, endpoint: str) -> Path:
    """deploy/zenoh/client.json5 pointed at `endpoint`."""
    text = deploy_file("zenoh", "client.json5").read_text()
    path.write_text(text.replace('"tcp/127.0.0.1:7447"', json.dumps(endpoint)))
    return path


class _Router:
    """A poricov.runtime.swarm.router subprocess, up once its ready file exists; stopped with SIGTERM."""

    def __init__(self, out: Path, config: Path, listen: list[str] | None = None):
        ready = out / "router-ready.json"
        ready.unlink(missing_ok=True)
        cmd = [sys.executable, "-m", "poricov.runtime.swarm.router", "--config", str(config), "--ready-file", str(ready)]
        for ep in listen or ():
            cmd += ["--listen", ep]
        self.log = open(out / "router.out", "wb")
        self.p = subprocess.Popen(cmd, stdout=self.log, stderr=subprocess.STDOUT, start_new_session=True)
        deadline = time.monotonic() + 30
        while not ready.exists():
            if self.p.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"router did not start: {(out / 'router.out').read_text()[-1000:]}")
            time.sleep(0.05)

    def stop(self) -> None:
        if self.p.poll() is None:
            os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait()
        self.log.close()


def _supervisor_class(per_agent_dir: Path | None):
    from poricov.runtime.swarm.supervisor import Supervisor

    if per_agent_dir is None:
        return Supervisor

    class PerAgentSupervisor(Supervisor):
        """Each agent gets its own certificate's config (agent-<id>.json5)."""

        def _agent_config(self, agent_id: int) -> str:
            return str(per_agent_dir / f"agent-{agent_id}.json5")

    return PerAgentSupervisor


def run_once(mode: str, scenario, out: Path, options: dict, certs: Path, port: int, timeout: float,
             step=None) -> dict:
    """One lockstep swarm in deployment `mode`; its per-round times and outcome. step: the
    command's poricov.runtime.progress.Steps (None: quiet), told on the supervisor's ticks."""
    from poricov.runtime.progress import RoundWatch
    from poricov.runtime.swarm.report import metric_rows_from_history, trace_from_metrics

    out.mkdir(parents=True, exist_ok=True)
    router = None
    per_agent = None
    zenoh_config = None
    if mode == "router":
        ep = f"tcp/127.0.0.1:{port}"
        router = _Router(out, deploy_file("zenoh", "router.json5"), listen=[ep])
        zenoh_config = str(plain_client_config(out / "client.json5", ep))
    elif mode == "secure":
        router = _Router(out, certs / "router.json5")
        zenoh_config = str(certs / "supervisor.json5")
        per_agent = certs
    try:
        cls = _supervisor_class(per_agent)
        sup = cls(swarm=certs.name, out=out, n_agents=scenario.agents, scenario_path=str(out.parent / "scenario.json"),
                  zenoh_config=zenoh_config, base_port=port, faults=scenario.faults,
                  options={"lockstep": "1", **options})
        if step is not None:
            sup.listeners.append(RoundWatch(step, scenario.iterations))
        t0 = time.monotonic()
        with sup:
            outcome = sup.wait(timeout=timeout)
        wall = time.monotonic() - t0
    finally:
        if router is not None:
            router.stop()
    trace, _, extra = trace_from_metrics(metric_rows_from_history(sup.metric_history()))
    ends = extra["round_end_t"]
    # round t's time: completion of t − completion of t−1, t ≥ 2; by ring size (before and after
    # the scenario's failures), so runs are compared over the same kind of rounds
    sizes = [len(ids) for ids in trace.ids] if getattr(trace, "ids", None) else [scenario.agents] * len(ends)
    per: dict[int, list[float]] = {}
    for t in range(2, len(ends)):
        per.setdefault(sizes[t] if t < len(sizes) else 0, []).append(ends[t] - ends[t - 1])
    rounds = [x for v in per.values() for x in v]
    return dict(mode=mode, outcome=outcome, rounds=len(trace.records), wall_s=wall,
                round_median_us=1e6 * statistics.median(rounds) if rounds else None,
                by_agents_us={n: 1e6 * statistics.median(v) for n, v in sorted(per.items(), reverse=True)},
                incomplete_round=extra.get("incomplete_round"),
                cover_s=(ends[-1] - ends[0]) if len(ends) > 1 else None)


def measure(scenario_path: str | None = None, overrides: list[str] = (), repeats: int = 2,
            resolution: str | None = None, base_port: int = 19100, timeout: float = 600,
            modes: tuple[str, ...] = MODES, out: str | Path | None = None, progress=None) -> dict:
    """The runs and their figures (module docstring). progress: a poricov.runtime.progress.Progress
    (None: quiet)."""
    from poricov.runtime.progress import Steps
    from poricov.runtime.setup.prepare import prepare_run, resolution_from_option
    from poricov.runtime.setup.scenario_file import load_scenario

    scenario = load_scenario(scenario_path or str(DEFAULT_SCENARIO_FILE), list(overrides))
    tmp = None
    if out is None:
        tmp = tempfile.TemporaryDirectory(prefix="poricov-bench-secure-")
        out = tmp.name
    out = Path(out)
    load_before = os.getloadavg()
    try:
        t0 = time.monotonic()
        if progress is not None:
            progress.update("bench-secure: preparing the scenario", f"{scenario.agents} agents")
        _, _, options = prepare_run(scenario, out, resolution=resolution_from_option(resolution),
                                    progress=progress)  # before any session
        prepare_s = time.monotonic() - t0
        (out / "scenario.json").write_text(json.dumps(scenario.to_dict()))
        swarm = f"bsec{os.getpid()}"
        secure_port = base_port + scenario.agents + 2
        if progress is not None:
            progress.update("bench-secure: certificates (deploy/certs.sh)", f"{scenario.agents} agents")
        certs = make_certs(swarm, out / swarm, scenario.agents, f"tls/127.0.0.1:{secure_port}")
        steps = None if progress is None else Steps(progress, "bench-secure", repeats * len(modes))
        runs = []
        for k in range(repeats):
            for mode in modes:
                port = secure_port if mode == "secure" else base_port + (scenario.agents + 1 if mode == "router" else 0)
                if steps is not None:
                    steps.start(f"{mode} (run {k + 1}/{repeats})", "starting")
                try:
                    runs.append(run_once(mode, scenario, out / f"{mode}-{k}", options, certs, port, timeout, step=steps))
                except Exception as exc:
                    if steps is not None:
                        steps.end(failure=str(exc))
                    raise
                if steps is not None:
                    r = runs[-1]
                    per = "n/a" if r["round_median_us"] is None else f"{r['round_median_us'] / 1000:.2f} ms per round"
                    steps.end(f"{per}, {r['rounds']} rounds", failure=None if r["outcome"] == "exited"
                              else f"outcome {r['outcome']} ({per}, {r['rounds']} rounds)")
        if progress is not None:
            progress.done()
    finally:
        if tmp is not None:
            tmp.cleanup()
    # compare over the kinds of rounds (ring sizes) every run completed
    sizes = set.intersection(*(set(r["by_agents_us"]) for r in runs)) if runs else set()
    by_mode = {}
    for mode in modes:
        rs = [r for r in runs if r["mode"] == mode and r["round_median_us"] is not None]
        per_size = {n: statistics.median(r["by_agents_us"][n] for r in rs) for n in sorted(sizes, reverse=True)}
        by_mode[mode] = dict(round_median_us=statistics.median(per_size.values()) if per_size else None,
                             by_agents_us=per_size,
                             runs=[[r["by_agents_us"][n] for n in sorted(sizes, reverse=True)] for r in rs],
                             outcomes=[r["outcome"] for r in runs if r["mode"] == mode],
                             rounds=[r["rounds"] for r in runs if r["mode"] == mode])

    def ratio(a, b):
        x, y = by_mode.get(a, {}).get("by_agents_us"), by_mode.get(b, {}).get("by_agents_us")
        if not x or not y:
            return None
        return statistics.median(x[n] / y[n] for n in x)  # per ring size, then the median

    return dict(scenario=scenario.name, agents=scenario.agents, iterations=scenario.iterations, repeats=repeats,
                prepare_s=prepare_s, load_before=load_before, load_after=os.getloadavg(), modes=by_mode, runs=runs,
                secure_over_plain=ratio("secure", "plain"), secure_over_router=ratio("secure", "router"),
                router_over_plain=ratio("router", "plain"))


def main(scenario_path: str | None = None, overrides: list[str] = (), repeats: int = 2, resolution: str | None = None,
         base_port: int = 19100, as_json: bool = False, out: str | None = None) -> int:
    """The `poricov bench-secure` command body (out: keep the run directories there)."""
    from poricov.runtime.progress import Progress

    r = measure(scenario_path, overrides, repeats, resolution, base_port, out=out,
                progress=None if as_json else Progress())
    if as_json:
        print(json.dumps(r))
        return 0
    print(f"scenario {r['scenario']!r}: {r['agents']} agents, {r['iterations']} iterations, lockstep; "
          f"{r['repeats']} interleaved runs per deployment; load average {r['load_before'][0]:.2f} → {r['load_after'][0]:.2f}")
    what = {"plain": "peers on loopback TCP, no router (the default)",
            "router": "clients of one plain-TCP router",
            "secure": "clients of the secure router: mTLS, per-agent certificates, ACL"}
    for mode, m in r["modes"].items():
        per = "  ".join(f"{n} agents {x / 1000:6.2f} ms" for n, x in m["by_agents_us"].items()) or "n/a"
        runs = "; ".join("/".join(f"{x / 1000:.2f}" for x in run) for run in m["runs"])
        print(f"{mode:7s} per round  {per}   (runs: {runs} ms; rounds {m['rounds']}, {', '.join(m['outcomes'])})  "
              f"{what[mode]}")
    f = lambda x: "n/a" if x is None else f"{x:.3f}"  # noqa: E731
    print(f"secure / plain  = {f(r['secure_over_plain'])}  (goal ≤ 1.20; per ring size, then the median)")
    print(f"secure / router = {f(r['secure_over_router'])}  (TLS + access control alone);  router / plain = "
          f"{f(r['router_over_plain'])}  (the router hop)")
    return 0


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", default=None, help="scenario TOML (default deploy/scenarios/default.toml)")
    p.add_argument("--set", action="append", default=[], dest="overrides", metavar="KEY=VALUE")
    p.add_argument("--repeats", type=int, default=2, help="interleaved runs per deployment")
    p.add_argument("--resolution", default=None, help="World resolution: default | coarse")
    p.add_argument("--base-port", type=int, default=19100)
    p.add_argument("--json", action="store_true")
    p.add_argument("--out", default=None, help="keep the run directories here (default: a temporary one)")


def _command(a: argparse.Namespace) -> int:
    return main(a.scenario, a.overrides, a.repeats, a.resolution, a.base_port, a.json, a.out)


def register(sub) -> None:
    """`poricov bench-secure`."""
    p = sub.add_parser("bench-secure", help="per-round time plain vs secure mode (mTLS + ACL), same scenario, side by side")
    _add_arguments(p)
    p.set_defaults(func=_command)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(prog="bench_secure", description=__doc__.splitlines()[0])
    _add_arguments(parser)
    sys.exit(_command(parser.parse_args()))
