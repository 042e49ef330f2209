"""A swarm spread over several "hosts" — Linux network namespaces of poricov.runtime.chaos.netns — each with
its own Zenoh router, routers linked to each other, agents Zenoh clients of their host's router —
and real network faults on those hosts.

    with Hosts(3, out=run_dir) as hosts:                   # namespaces + one router per host
        sup = HostSupervisor(hosts, placement={1: 1, 2: 1, 3: 2, 4: 3}, swarm=…, out=…,
                             scenario_path=…, options=…, host_faults=[HostFault("cut", 40, hosts=(3,))])
        with sup:
            sup.wait(timeout)
    run_hosts(…) does all of it and returns one row (analyse()).

Layout: host h is namespace …-h<h> at 10.231.0.<h>; its router (`python -m poricov.runtime.swarm.router`) listens
on tcp/0.0.0.0:7447 inside that namespace and dials the routers of hosts 1 … h−1 at
tcp/10.231.0.<j>:7447 (a full mesh, router ↔ router). An agent on host h is started as
`ip netns exec <ns> python -m poricov.runtime.node.process … --zenoh-config deploy/zenoh/client.json5`:
the config's endpoint tcp/127.0.0.1:7447 is *its own host's* router, because 127.0.0.1 is that
namespace's loopback. The supervisor stays in the calling (root) namespace and watches the swarm
as a Zenoh client of host 1's router over a Unix socket (`unixsock-stream/…/h1.sock`, which the
router also listens on): a side door for the observer only — a client does not route, so it never
bridges a cut or a partition. Host faults therefore keep host 1 on the supervisor's side.

Host faults (HostFault, fired when the supervisor's highest round reaches at_iteration, undone
after duration_s): cut (the hosts' links down), partition (groups of hosts on separate bridges),
rate (tc tbf on the hosts' links), netem (delay/loss — refused with the kernel's reason where
sch_netem is missing; see poricov.runtime.chaos.netns).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from poricov.runtime.chaos.analysis import (count_crashes, departure_latency, first_shrunk_round, last_complete_round,
                                            metrics_by_round, rounds_to_reconverge)
from poricov.runtime.chaos.netns import VirtualNetwork
from poricov.runtime.node.recorder import to_jsonable
from poricov.runtime.swarm.report import first_round_after, metric_rows_from_run
from poricov.runtime.swarm.supervisor import Supervisor
from poricov.runtime.node.session import DEPLOY_ZENOH

ROUTER_PORT = 7447  # inside each host's namespace
CLIENT_CONFIG = DEPLOY_ZENOH / "client.json5"  # tcp/127.0.0.1:7447 = the own host's router


def spread(agent_ids: Sequence[int], hosts: int) -> dict[int, int]:
    """Agents in contiguous blocks over hosts 1 … hosts (6 over 3: {1,2}→1, {3,4}→2, {5,6}→3)."""
    ids = sorted(int(a) for a in agent_ids)
    if not 1 <= hosts <= len(ids):
        raise ValueError(f"cannot spread {len(ids)} agents over {hosts} hosts")
    blocks = np.array_split(np.array(ids), hosts)
    return {int(a): h for h, b in enumerate(blocks, start=1) for a in b}


class Hosts:
    """K namespace hosts, each running one Zenoh router; routers in a full mesh. Context manager:
    exit stops the routers (SIGTERM, then SIGKILL) and deletes the namespaces (poricov.runtime.chaos.netns)."""

    def __init__(self, k: int, *, out: str | Path, python: str = sys.executable, ready_timeout: float = 30.0):
        self.k, self.out, self.python, self.ready_timeout = int(k), Path(out), python, ready_timeout
        self.net = VirtualNetwork(self.k)
        # Unix socket paths must stay under ~108 bytes: a short private directory, not `out`
        self.sock_dir = Path(tempfile.mkdtemp(prefix=f"{self.net.tag}-"))
        self.routers: dict[int, subprocess.Popen] = {}
        self.router_info: dict[int, dict] = {}

    def socket_endpoint(self, h: int) -> str:
        return f"unixsock-stream/{self.sock_dir}/h{h}.sock"

    def router_endpoint(self, h: int) -> str:
        return f"tcp/{self.net.address(h)}:{ROUTER_PORT}"

    def start(self) -> "Hosts":
        self.net.build()
        try:
            (self.out / "routers").mkdir(parents=True, exist_ok=True)
            env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
            for h in range(1, self.k + 1):
                ready = self.out / "routers" / f"h{h}.json"
                cmd = [self.python, "-m", "poricov.runtime.swarm.router", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}",
                       "--listen", self.socket_endpoint(h), "--ready-file", str(ready)]
                for j in range(1, h):
                    cmd += ["--connect", self.router_endpoint(j)]
                log = open(self.out / "routers" / f"h{h}.log", "wb")
                self.routers[h] = self.net.popen(h, cmd, stdout=log, stderr=subprocess.STDOUT,
                                                 env=env, start_new_session=True)
                log.close()
            deadline = time.monotonic() + self.ready_timeout
            for h, p in self.routers.items():
                ready = self.out / "routers" / f"h{h}.json"
                while not ready.exists():
                    if p.poll() is not None or time.monotonic() > deadline:
                        log = (self.out / "routers" / f"h{h}.log").read_text(errors="replace")
                        raise RuntimeError(f"router of host {h} did not start (exit {p.poll()}): {log.strip()[-500:]}")
                    time.sleep(0.05)
                self.router_info[h] = json.loads(ready.read_text())
        except BaseException:
            self.stop()
            raise
        return self

    def observer_config(self, h: int = 1) -> Path:
        """A Zenoh client config (JSON) for a process in the root namespace: host h's router over
        its Unix socket. Written under out/zenoh/."""
        doc = {"mode": "client",
               "connect": {"endpoints": [self.socket_endpoint(h)], "timeout_ms": 10000, "exit_on_failure": True,
                           "retry": {"period_init_ms": 100, "period_max_ms": 1000, "period_increase_factor": 2}},
               "scouting": {"multicast": {"enabled": False}},
               "transport": {"link": {"tx": {"lease": 3000, "keep_alive": 4}}}}
        path = self.out / "zenoh" / f"observer-h{h}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(doc, indent=2) + "\n")
        return path

    def stop(self) -> None:
        for p in self.routers.values():
            if p.poll() is None:
                try:
                    os.killpg(p.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        for p in self.routers.values():
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.wait(timeout=10)
        self.net.teardown()
        shutil.rmtree(self.sock_dir, ignore_errors=True)

    def __enter__(self) -> "Hosts":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()


@dataclass
class HostFault:
    """A real network fault on namespace hosts. kind: cut | partition | rate | netem.

    hosts: the hosts cut / rate-limited / netem'd; groups: the partition's groups of hosts;
    duration_s: undo after this long (restore, heal, clear the qdisc); None = for the rest of the run.
    rate/burst/latency: tc tbf parameters; delay_ms/jitter_ms/loss_pct: netem parameters."""

    kind: str
    at_iteration: int
    hosts: tuple[int, ...] = ()
    groups: tuple[tuple[int, ...], ...] = ()
    duration_s: float | None = None
    rate: str = "1mbit"
    burst: str = "32kbit"
    latency: str = "100ms"
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    loss_pct: float = 0.0
    fired_round: int | None = None
    fired_wall: float | None = None  # time.time(), the clock of every events.jsonl
    undone_wall: float | None = None
    error: str | None = None
    qdisc: dict[int, dict] = field(default_factory=dict)  # rate/netem: tc counters per host at the end

    def apply(self, net: VirtualNetwork) -> None:
        if self.kind == "cut":
            for h in self.hosts:
                net.cut(h)
        elif self.kind == "partition":
            net.partition(self.groups)
        elif self.kind == "rate":
            for h in self.hosts:
                net.rate_limit(h, self.rate, self.burst, self.latency)
        elif self.kind == "netem":
            for h in self.hosts:
                net.netem(h, delay_ms=self.delay_ms, jitter_ms=self.jitter_ms, loss_pct=self.loss_pct)
        else:
            raise ValueError(f"unknown host fault kind {self.kind!r} (cut | partition | rate | netem)")

    def undo(self, net: VirtualNetwork) -> None:
        if self.kind == "cut":
            for h in self.hosts:
                net.restore(h)
        elif self.kind == "partition":
            net.heal()
        else:
            for h in self.hosts:
                net.clear_qdisc(h)

    def isolated_hosts(self, k: int) -> set[int]:
        """Hosts not on host 1's side of this fault (the supervisor's side)."""
        if self.kind == "cut":
            return set(self.hosts)
        if self.kind == "partition":
            side = next((set(g) for g in self.groups if 1 in g), {1})
            return set(range(1, k + 1)) - side
        return set()


class HostSupervisor(Supervisor):
    """A Supervisor whose agents run on namespace hosts (placement: agent id → host) as clients of
    their host's router, which watches the swarm through host 1's router (Hosts.observer_config),
    and which fires HostFaults from its watch loop (SIGKILL/pause faults of the scenario still
    work: signals reach a process in any network namespace)."""

    def __init__(self, hosts: Hosts, placement: dict[int, int], *, host_faults: Sequence[HostFault] = (),
                 agent_config: str | Path = CLIENT_CONFIG, **kw):
        bad = {a: h for a, h in placement.items() if h not in hosts.net.hosts}
        if bad:
            raise ValueError(f"agents placed on hosts that do not exist: {bad}")
        self.hosts, self.placement = hosts, {int(a): int(h) for a, h in placement.items()}
        self.agent_config_path = str(agent_config)
        self.host_faults = sorted(host_faults, key=lambda f: f.at_iteration)
        kw.setdefault("agent_ids", sorted(self.placement))
        super().__init__(zenoh_config=str(hosts.observer_config(1)), base_port=0,
                         launcher=lambda a: hosts.net.prefix(self.placement[int(a)]), **kw)

    def _agent_config(self, agent_id: int) -> str:
        return self.agent_config_path

    def _fire_due_faults(self) -> None:
        super()._fire_due_faults()
        r = self.max_round()
        for f in self.host_faults:
            if f.fired_wall is None and r >= f.at_iteration:
                f.fired_round, f.fired_wall = r, time.time()
                try:
                    f.apply(self.hosts.net)
                except Exception as exc:  # noqa: BLE001 — recorded in the row, the run goes on
                    f.error = str(exc)
                self.rec.event("host_fault", fault=f.kind, hosts=f.hosts, groups=f.groups, round=r, error=f.error)
            elif (f.fired_wall is not None and f.undone_wall is None and f.duration_s is not None
                  and time.time() - f.fired_wall >= f.duration_s):
                f.undone_wall = time.time()
                f.undo(self.hosts.net)
                self.rec.event("host_fault_undone", fault=f.kind, hosts=f.hosts, groups=f.groups, round=r)

    def report(self) -> dict:
        rep = super().report()
        rep["placement"] = dict(self.placement)
        rep["hosts"] = {h: dict(namespace=x.ns, address=x.address) for h, x in self.hosts.net.hosts.items()}
        rep["host_faults"] = [dict(kind=f.kind, at_iteration=f.at_iteration, hosts=list(f.hosts),
                                   groups=[list(g) for g in f.groups], fired_round=f.fired_round,
                                   fired_wall=f.fired_wall, undone_wall=f.undone_wall, error=f.error,
                                   qdisc=f.qdisc)
                              for f in self.host_faults]
        return rep


# -- one run, analysed ---------------------------------------------------------------------------
def run_hosts(*, scenario, scenario_path: str, options: dict, out: str | Path, swarm: str, hosts: int = 3,
              placement: dict[int, int] | None = None, host_faults: Sequence[HostFault] = (),
              faults: Sequence[Any] = (), timeout: float = 150.0, cmap=None, world=None) -> dict:
    """Run the scenario's agents over `hosts` namespace hosts to the end; return analyse()'s row.
    faults: the scenario's own schedule (e.g. SIGKILL at an iteration), fired as `poricov run` does.
    With cmap and world, row["report"] is the simulate-shaped report (poricov.runtime.swarm.report) — only
    complete when every round has every ring member's Metrics, i.e. not after a cut or partition
    (the far side's values of the round it was cut in never arrive: report_error says so)."""
    out = Path(out)
    placement = placement or spread(range(1, scenario.agents + 1), hosts)
    t0 = time.monotonic()
    with Hosts(hosts, out=out) as hs:
        t_net = time.monotonic() - t0
        sup = HostSupervisor(hs, placement, host_faults=host_faults, swarm=swarm, out=out,
                             scenario_path=scenario_path, options=options, faults=faults)
        with sup:
            outcome = sup.wait(timeout)
        wall = time.monotonic() - t0
        for f in host_faults:  # the shaper's own counters, read before the namespaces go
            if f.kind in ("rate", "netem") and f.fired_wall is not None and f.error is None:
                f.qdisc = {h: hs.net.qdisc_stats(h) for h in f.hosts}
        report = sup.report()
        report["outcome"] = outcome
        history = sup.metric_history()
        namespaces = hs.net.namespaces()
    row = analyse(scenario, report, history, out, host_faults, hosts, wall)
    row["network_setup_s"] = t_net  # namespaces + routers up
    row["sup_wall_s"] = report["wall_s"]  # the supervisor's: agents launched → last one exited
    row["namespaces"] = namespaces
    if cmap is not None and world is not None:
        from poricov.runtime.swarm.report import metric_rows_from_history, swarm_report

        try:
            row["report"] = swarm_report(scenario, cmap, world, metric_rows_from_history(history), report)
        except (ValueError, IndexError) as exc:  # incomplete rounds; a phase without any round
            row["report_error"] = str(exc)
    (out / "hosts.json").write_text(json.dumps(to_jsonable({k: v for k, v in row.items() if k != "report"}),
                                               indent=2) + "\n")
    return row


def analyse(scenario, report: dict, history: list[dict], out: Path, host_faults: Sequence[HostFault],
            k: int, wall: float) -> dict:
    """One row: who was cut off, detection latency, rounds to re-converge, final imbalance of the
    supervisor's side, rings, crashes, exit codes.

    survivors   agents on host 1's side of every host fault (the supervisor sees their Metrics);
    detection_s fault → first survivor logging "peer left"/"departure notice" for an isolated agent;
    reconverge  rounds from the first round a survivor computed without the isolated agents (or,
                for faults that isolate nobody, the first round after the fault's undo) to the round
                from which the survivors' max imbalance stays ≤ 1.005;
    imbalance   survivors' max reported imbalance at the last round all reported (the very last is
                skipped: finishing peers may leave before their last values arrive);
    isolated_*  what the agents on the far side report about themselves (agent.json): their ring
                and final imbalance over it, from their last round."""
    placement = {int(a): int(h) for a, h in report["placement"].items()}
    far_hosts = set().union(*(f.isolated_hosts(k) for f in host_faults)) if host_faults else set()
    isolated = sorted(a for a, h in placement.items() if h in far_hosts)
    killed = sorted({int(a) for f in report.get("faults") or [] if f.get("kind") == "kill" and f.get("fired_round")
                     is not None for a in f["agents"]})  # the scenario's own SIGKILL faults
    gone = sorted(set(isolated) | set(killed))
    survivors = sorted(a for a in placement if a not in gone)
    codes = {p["agent"]: p["exit_code"] for p in report["processes"]}
    crashes, _ = count_crashes(out, codes, killed)
    by_round = metrics_by_round(history)
    r_final = last_complete_round(by_round, survivors)
    if gone:
        start = first_shrunk_round(by_round, survivors, len(placement))
    else:
        marks = [f.undone_wall or f.fired_wall for f in host_faults if f.fired_wall is not None]
        start = first_round_after(metric_rows_from_run(out), survivors, max(marks)) if marks else 0
    # (a round only far-side agents' values reached the supervisor for is skipped)
    reconverge = rounds_to_reconverge(by_round, survivors, start, r_final)
    imbalance = None if r_final is None else max(float(by_round[r_final][a]["imbalance"]) for a in survivors)
    phases = _phases(scenario, by_round, sorted(placement), survivors, start if gone else None, r_final)
    ring_size = None if r_final is None else sorted({int(by_round[r_final][a]["agents"]) for a in survivors})
    agents = report.get("agents") or {}
    rings = sorted({tuple(sorted(s["core"]["ring"])) for s in agents.values() if s and "core" in s})  # memberships
    far = {}
    for a in isolated:
        s = agents.get(a) or agents.get(str(a))
        last = ((s or {}).get("core") or {}).get("last_round")
        m = np.array(last["m"]) if last else None
        far[a] = dict(ring=((s or {}).get("core") or {}).get("ring"), rounds=((s or {}).get("core") or {}).get("rounds"),
                      imbalance=None if m is None or m.min() <= 0 else float(m.max() / m.min()))
    return dict(hosts=k, placement=placement, survivors=survivors, isolated=isolated, killed=killed,
                faults=report.get("host_faults"), detection_s=_detection(out, host_faults, survivors, isolated),
                reconverge=reconverge, reconverge_from_round=start, final_round=r_final, imbalance=imbalance,
                survivor_ring_sizes=ring_size, rings=[list(r) for r in rings], isolated_agents=far, phases=phases,
                ring_of={int(a): sorted(s["core"]["ring"]) for a, s in agents.items() if s and "core" in s},
                history_m=[_round_m(by_round.get(r), survivors if gone and start is not None and r >= start
                                    else sorted(placement)) for r in range(0, (r_final or -1) + 1)],
                crashes=crashes, exit_codes=codes, outcome=report.get("outcome"), wall_s=wall,
                rounds=report.get("rounds"), messages=report.get("messages"), bytes=report.get("bytes"),
                rejected=report.get("rejected"),
                counters={a: ((s or {}).get("core") or {}).get("counters") for a, s in agents.items()})


class _Round:
    """What poricov.runtime.sim.simulate.converged_after reads of a round: m and |u| per ring member."""

    def __init__(self, rows: list[dict]):
        self.m = np.array([float(v["m"]) for v in rows])
        self.u = np.array([float(v["u"]) for v in rows])


def _round_m(got: dict[int, dict] | None, members: Sequence[int]) -> list[float] | None:
    """Round t's workloads in id order when every member reported it with that ring size, else None."""
    if not got or any(a not in got or int(got[a]["agents"]) != len(members) for a in members):
        return None
    return [float(got[a]["m"]) for a in members]


def _phases(scenario, by_round: dict[int, dict[int, dict]], everyone: list[int], survivors: list[int],
            start: int | None, r_final: int | None) -> list[dict]:
    """Phases as poricov.runtime.sim.simulate names them, from the supervisor's Metrics: "nominal" = the
    complete rounds with every agent from round 0 on (before the fault), "post-fault" = the
    complete rounds of the survivors alone from the first such round after `start` (the first
    round a survivor computed without the isolated agents). Rounds in between — cut through by
    the fault: a far-side agent's values never arrived, or the survivors learnt of the far-side
    agents one lease expiry at a time — are counted as "transition_rounds", in no phase.
    iterations is converged_after over the phase's rounds (from its first round); imbalance and
    m̄ at its last round."""
    from poricov.runtime.sim.simulate import converged_after

    last = r_final if r_final is not None else max(by_round, default=-1)
    conv = scenario.convergence

    def phase(name, members, lo, hi):
        recs = []
        for r in range(lo, hi):
            if _round_m(by_round.get(r), members) is None:
                break
            recs.append(_Round([by_round[r][a] for a in members]))
        if not recs:
            return None
        return dict(name=name, agents=len(members), first_round=lo, rounds=len(recs),
                    m_bar=float(recs[-1].m.mean()), imbalance=float(recs[-1].m.max() / recs[-1].m.min()),
                    iterations=converged_after(recs, conv.imbalance, conv.u))

    out = []
    nominal = phase("nominal", everyone, 0, start if start is not None else last + 1)
    if nominal:
        out.append(nominal)
    if start is not None:
        lo = next((r for r in range(start, last + 1) if _round_m(by_round.get(r), survivors) is not None), None)
        post = None if lo is None else phase("post-fault", survivors, lo, last + 1)
        if post:
            post["transition_rounds"] = lo - (nominal["rounds"] if nominal else 0)
            out.append(post)
    return out


def phases_from_events(scenario, events_path: str | Path, agents: Sequence[int], killed: Sequence[int] = ()) -> list[dict]:
    """_phases from a supervisor's events.jsonl (any run, e.g. `poricov run` on one host): nominal
    with every agent, post-fault with the agents not killed, as for the namespace hosts."""
    by_round: dict[int, dict[int, dict]] = {}
    for r in metric_rows_from_run(Path(events_path).parent):  # the supervisor's and the agents' rows
        v = r.get("values") or {}
        if "imbalance" in v:
            by_round.setdefault(int(r["round"]), {})[int(r["agent"])] = v
    everyone = sorted(int(a) for a in agents)
    survivors = [a for a in everyone if a not in set(killed)]
    start = first_shrunk_round(by_round, survivors, len(everyone)) if killed else None
    return _phases(scenario, by_round, everyone, survivors, start, last_complete_round(by_round, survivors))


def _detection(out: Path, host_faults: Sequence[HostFault], survivors: Sequence[int],
               isolated: Sequence[int]) -> float | None:
    lat = []
    for f in host_faults:
        if f.fired_wall is None or f.kind not in ("cut", "partition") or not isolated:
            continue
        seen = departure_latency(out, survivors, set(isolated), f.fired_wall)
        if seen is not None:
            lat.append(seen)
    return max(lat) if lat else None
