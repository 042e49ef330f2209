"""The supervisor: launches N agent processes, watches them, injects faults, stops them cleanly.

Each agent is `python -m poricov.runtime.node.process …` in its own session and process group (so a
terminal's Ctrl-C reaches only the supervisor, which then shuts the agents down in order, and
killing the supervisor leaves a running swarm running). The supervisor has its own Zenoh session:
it watches liveliness, collects the agents' Metrics, and fires the scenario's faults
when the swarm reaches their iteration. Stop = SIGTERM to every group, SIGKILL after a timeout,
every child reaped — no orphans, no stuck sessions.
"""
from __future__ import annotations

import json
import os
import queue
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

from poricov.protocol import codec as protocol_codec
from poricov.protocol.keys import cmd_key
from poricov.protocol.messages import Command, Metrics, envelope
from poricov.runtime.node.process import DEFAULT_MACHINE
from poricov.runtime.node.procmem import proc_memory
from poricov.runtime.node.recorder import Recorder, to_jsonable
from poricov.runtime.node.transport import round_of, sender_of
from poricov.runtime.node.session import (DEFAULT_BASE_PORT, LOOPBACK_CONFIG, ZenohLink, config_lease_ms, load_config,
                                   GOSSIP_DIALS_NOBODY, loopback_config_dict, loopback_crowded, loopback_lease_ms, loopback_ports, write_loopback_config)

SIGNALS = {"kill": signal.SIGKILL, "pause": signal.SIGSTOP, "resume": signal.SIGCONT, "term": signal.SIGTERM}


@dataclass
class AgentProcess:
    agent_id: int
    popen: subprocess.Popen
    out: Path
    config: str | None
    started: float
    signals: list[tuple[float, str]] = field(default_factory=list)
    exit_code: int | None = None
    exited: float | None = None
    memory: dict[str, int] = field(default_factory=dict)  # peak rss_kb / pss_kb seen by sampling /proc

    @property
    def pid(self) -> int:
        return self.popen.pid


@dataclass
class FaultRecord:
    at_iteration: int
    kind: str
    agents: tuple[int, ...]
    fired_round: int | None = None
    fired_t: float | None = None
    armed: set[int] = field(default_factory=set)  # victims told to park at at_iteration (kill)
    detected_s: dict[int, float] = field(default_factory=dict)  # victim → supervisor saw PeerLeft after


def _rss_parts(pid: int) -> dict[str, int]:
    """RssAnon / RssFile of a process in kB (its private heap, and the file pages it maps — the
    memory-mapped distance table, paged in as the agent moves): {} when gone."""
    out = {}
    try:
        with open(f"/proc/{pid}/status") as fh:
            for line in fh:
                if line.startswith(("RssAnon:", "RssFile:")):
                    out["anon_kb" if line.startswith("RssAnon") else "file_kb"] = int(line.split()[1])
    except OSError:
        pass
    return out


def free_base_port(n: int, start: int = 20000, stop: int = 60000) -> int:
    """A base port b with b … b+n free on 127.0.0.1 now (racy by nature; good enough on one host)."""
    for base in range(start, stop, n + 1):
        socks = []
        try:
            for p in range(base, base + n + 1):
                s = socket.socket()
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                s.bind(("127.0.0.1", p))
                socks.append(s)
            return base
        except OSError:
            continue
        finally:
            for s in socks:
                s.close()
    raise RuntimeError(f"no {n + 1} consecutive free ports in {start}–{stop}")


class Supervisor:
    """Launch and watch one swarm. Use as a context manager (stop() on exit, whatever happens).

    zenoh_config None: explicit loopback (multicast off) — agent i on base_port + i, the
    supervisor on base_port, each agent's config written to <out>/zenoh/agent-<i>.json. Otherwise
    that file is used by every agent and by the supervisor (e.g. deploy/zenoh/peer.json5).
    codec: for the Metrics (default poricov.protocol.codec); round_keys: the keys they come on.
    launcher(agent_id) → a command prefix for that agent's process (e.g. `ip netns exec <ns>`
    to place it on a host of poricov.runtime.chaos.netns; poricov.runtime.chaos.multihost), None: run it directly.
    agent_options(agent_id) → options for that agent alone (e.g. which robot it drives), over `options`.
    """

    POLL_S = 0.02
    """The watch loop's period: round data waiting since then is handled, faults fire, children are
    reaped (liveliness changes wake it at once). The agents send a live row at most every 20 ms
    (poricov.runtime.node.telemetry), so polling faster sees no more; at 10 ms the loop took ~64 µs of CPU per
    round of a 2-agent lockstep swarm, at 20 ms ~52 µs — CPU the agents' 2 cores lack."""

    def __init__(self, *, swarm: str, out: str | Path, n_agents: int | None = None,
                 agent_ids: Sequence[int] | None = None, scenario_path: str | None = None,
                 zenoh_config: str | None = None, base_port: int | None = DEFAULT_BASE_PORT,
                 machine: str = DEFAULT_MACHINE, options: dict[str, str] | None = None,
                 faults: Sequence[Any] = (), codec=None, python: str = sys.executable,
                 stop_timeout: float = 5.0, round_keys: Sequence[str] | None = None,
                 tick_interval: float | None = None, env: dict[str, str] | None = None,
                 launcher: Callable[[int], Sequence[str]] | None = None,
                 agent_options: Callable[[int], dict[str, str]] | None = None):
        if agent_ids is None:
            if n_agents is None:
                raise ValueError("give n_agents or agent_ids")
            agent_ids = range(1, n_agents + 1)
        self.ids = [int(i) for i in agent_ids]
        self.swarm, self.out = swarm, Path(out).resolve()  # agents may run in another folder
        self.scenario_path, self.zenoh_config = scenario_path, zenoh_config
        self.base_port = base_port if base_port is not None else free_base_port(max(self.ids))
        # explicit loopback: the template's lease, scaled with the agents a core
        self.lease_ms = loopback_lease_ms(len(self.ids), config_lease_ms(LOOPBACK_CONFIG))
        self.machine, self.options = machine, dict(options or {})
        self.crowded = zenoh_config is None and loopback_crowded(len(self.ids))  # more agents than the cores carry
        if self.crowded:
            self.options.setdefault("direct_callbacks", "0")
        self.faults = [FaultRecord(int(f.at_iteration), str(f.kind), tuple(int(a) for a in f.agents))
                       for f in sorted(faults, key=lambda f: f.at_iteration)]
        self.codec = codec if codec is not None else protocol_codec
        self.python, self.stop_timeout, self.tick_interval = python, stop_timeout, tick_interval
        self.round_keys = list(round_keys) if round_keys is not None else [
            f"poricov/{swarm}/metrics/*"]
        self.env = env
        self.launcher = launcher
        self.agent_options = agent_options
        self.rec = Recorder(self.out, source="supervisor")
        self.procs: dict[int, AgentProcess] = {}
        self.past: list[AgentProcess] = []  # earlier incarnations of restarted agents
        self.link: ZenohLink | None = None
        self.events: queue.Queue = queue.Queue()  # liveliness changes: each wakes the loop
        # round data (Metrics): the Zenoh callback only appends here and wakes nobody; the loop
        # drains it every POLL_S. Waking the supervisor for each of the N agents' per-round
        # Metrics cost the swarm ~0.4 ms a round on 2 cores (bench-runtime).
        self.data: deque = deque()
        self.rounds: dict[int, int] = {}
        self.last_metrics: dict[int, Any] = {}
        self.history: list[dict] = []  # every decoded round message: {agent, round, key, values}
        self.alive: set[int] = set()
        self.liveliness: list[dict] = []
        self.rejected: dict[str, int] = {}
        self.t0 = time.monotonic()
        self.t0_wall = time.time()  # the agents' recorders stamp rows with the wall clock
        self._stop_requested = False
        self._stopped = False
        self.memory_every = 0.5  # seconds between /proc samples of every agent's RSS (peak: VmHWM)
        self.pss_every = 5.0  # … and of its PSS (smaps_rollup: a walk of every mapping, ~4 ms an agent)
        self._memory_t = 0.0
        self._pss_t = -1e9
        # listener(kind, **fields), kind peer | metric | fault | tick: watchers of the run (the
        # progress line, the live view; poricov.runtime.progress, poricov.runtime.view.live). Output
        # only: one that raises is dropped, the swarm goes on.
        self.listeners: list[Callable[..., None]] = []
        self.memory_log_every: float | None = None  # seconds between "rss" events (None: peaks only)
        self._memory_log_t = -1e9

    # -- start -------------------------------------------------------------------------------
    @property
    def _dial_order(self) -> list[int]:
        """Loopback participants in arrival order (each dials those before it): us, then the
        agents as they were first spawned (a restart keeps its place, a new id comes last)."""
        return [0, *self.ids]

    def _agent_config(self, agent_id: int) -> str:
        if self.zenoh_config is not None:
            return str(self.zenoh_config)
        ports = loopback_ports(self.base_port, self.ids)
        return str(write_loopback_config(self.out / "zenoh" / f"agent-{agent_id}.json", agent_id, ports,
                                         order=self._dial_order, lease_ms=self.lease_ms, gossip_dials=not self.crowded))

    def _command(self, agent_id: int, config: str, out: Path, options: dict[str, str] | None = None) -> list[str]:
        cmd = [self.python, "-m", "poricov.runtime.node.process", "--swarm", self.swarm, "--id", str(agent_id),
               "--zenoh-config", config, "--out", str(out), "--machine", self.machine]
        if self.scenario_path is not None:
            cmd += ["--scenario", str(self.scenario_path)]
        if self.tick_interval:
            cmd += ["--tick", str(self.tick_interval)]
        own = self.agent_options(agent_id) if self.agent_options is not None else {}
        for k, v in {**self.options, **own, **(options or {})}.items():
            cmd += ["--option", f"{k}={v}"]
        return cmd

    def spawn(self, agent_id: int, options: dict[str, str] | None = None,
              env: dict[str, str] | None = None) -> AgentProcess:
        """Start (or restart, same id) one agent process; options/env: extra for this one.
        A restart keeps the earlier incarnation in `past` (its exit code stays on record)."""
        if agent_id not in self.ids:
            self.ids.append(int(agent_id))  # a new id: last in the dial order, it dials every other
        old = self.procs.get(agent_id)
        if old is not None:
            self.past.append(old)
        out = self.out / "agents" / str(agent_id)
        out.mkdir(parents=True, exist_ok=True)
        config = self._agent_config(agent_id)
        env = dict(os.environ if self.env is None else self.env, **(env or {}))
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        env.setdefault("OMP_NUM_THREADS", "1")
        with open(out / "stdout.log", "ab") as so, open(out / "stderr.log", "ab") as se:
            cmd = self._command(agent_id, config, out, options)
            if self.launcher is not None:
                cmd = [*self.launcher(agent_id), *cmd]
            popen = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=so,
                                     stderr=se, env=env, start_new_session=True)
        proc = AgentProcess(agent_id, popen, out, config, time.monotonic())
        self.procs[agent_id] = proc
        self.rec.event("spawned", agent=agent_id, pid=popen.pid, config=config)
        return proc

    def _open_link(self) -> None:
        """Our Zenoh session: the round keys' subscribers and the liveliness watch (whose history
        reports the tokens already there)."""
        if self.zenoh_config is None:
            o = loopback_config_dict(0, loopback_ports(self.base_port, self.ids), order=self._dial_order)
            conf = load_config(LOOPBACK_CONFIG, listen=o["listen"], connect=o["connect"], multicast=False,
                               lease_ms=self.lease_ms,
                               extra={"scouting/gossip/autoconnect": GOSSIP_DIALS_NOBODY} if self.crowded else None)
        else:
            conf = load_config(self.zenoh_config)
        self.link = ZenohLink(conf)
        for key in self.round_keys:
            self.link.subscribe(key, lambda k, data: self.data.append(("data", time.monotonic(), k, data)))
        self.link.watch_peers(self.swarm, lambda i, alive: self.events.put(("peer", time.monotonic(), i, alive)))

    def _close_link(self) -> None:
        """Close our session (the agents lose their links to us; they do not need us to go on)."""
        link, self.link = self.link, None
        if link is not None:
            link.close()
            self.rec.event("link_closed")

    def start(self) -> "Supervisor":
        """Open our session (subscribers, liveliness watch), then launch every agent."""
        self._open_link()
        from poricov.runtime.node.telemetry import clear_rows

        stale = clear_rows(self.out, self.ids)  # this run's rows only (poricov.runtime.node.telemetry)
        if stale:
            self.rec.event("cleared_rows", files=[str(p) for p in stale])
        for i in self.ids:
            self.spawn(i)
        self.rec.event("started", agents=self.ids, base_port=self.base_port, zenoh_config=self.zenoh_config)
        return self

    # -- watching ----------------------------------------------------------------------------
    def request_stop(self, *_args) -> None:
        """Signal-handler safe: the loop returns at its next wake-up (≤ 0.1 s)."""
        self._stop_requested = True

    def _reap(self) -> None:
        for p in self.procs.values():
            if p.exit_code is None:
                rc = p.popen.poll()
                if rc is not None:
                    p.exit_code, p.exited = rc, time.monotonic()
                    self.rec.event("exited", agent=p.agent_id, pid=p.pid, exit_code=rc)

    def running(self) -> list[int]:
        self._reap()
        return [i for i, p in self.procs.items() if p.exit_code is None]

    def _handle(self, item) -> None:
        kind, t = item[0], item[1]
        if kind == "peer":
            _, _, agent_id, alive = item
            (self.alive.add if alive else self.alive.discard)(agent_id)
            self.liveliness.append(dict(t=t - self.t0, agent=agent_id, alive=alive))
            self.rec.event("peer", agent=agent_id, alive=alive)
            self._tell("peer", agent=agent_id, alive=alive)
            if not alive:
                for f in self.faults:
                    if f.fired_t is not None and agent_id in f.agents and agent_id not in f.detected_s:
                        f.detected_s[agent_id] = t - f.fired_t
            return
        _, _, key, data = item
        try:
            msg = self.codec.decode(data)
        except self.codec.DecodeError as exc:
            reason = str(getattr(exc, "reason", type(exc).__name__))
            self.rejected[reason] = self.rejected.get(reason, 0) + 1
            return
        sender, rnd = sender_of(msg), round_of(msg)
        if sender is None or rnd is None:
            return
        env = getattr(msg, "env", None)
        if sender not in self.ids or (env is not None and getattr(env, "swarm", self.swarm) != self.swarm):
            # a forged or foreign Metrics must not move max_round() and fire faults early
            self.rejected["foreign-sender"] = self.rejected.get("foreign-sender", 0) + 1
            return
        self.rounds[sender] = max(rnd, self.rounds.get(sender, -1))
        values = getattr(msg, "values", None)
        if values is not None:
            self.last_metrics[sender] = values
        self.history.append(dict(t=t - self.t0, agent=sender, round=rnd, key=key, type=type(msg).__name__,
                                 values=to_jsonable(values)))
        if isinstance(msg, Metrics):
            self.rec.metric("agent", values, agent=sender, round=rnd)
            self._tell("metric", agent=sender, round=rnd, values=values)

    def _sample_memory(self) -> None:
        now = time.monotonic()
        if now - self._memory_t < self.memory_every:
            return
        self._memory_t = now
        pss = now - self._pss_t >= self.pss_every
        if pss:
            self._pss_t = now
        log = self.memory_log_every is not None and now - self._memory_log_t >= self.memory_log_every
        if log:
            self._memory_log_t = now
        for p in self.procs.values():
            if p.exit_code is None:
                m = proc_memory(p.pid, pss=pss)
                for k, v in (m or {}).items():
                    if k != "hwm_kb" and v > p.memory.get(k, 0):
                        p.memory[k] = v
                if m and "hwm_kb" in m:
                    p.memory["hwm_kb"] = max(m["hwm_kb"], p.memory.get("hwm_kb", 0))
                if log and m and "rss_kb" in m:
                    self.rec.event("rss", agent=p.agent_id, pid=p.pid, rss_kb=m["rss_kb"], **_rss_parts(p.pid))

    def _tell(self, kind: str, **fields) -> None:
        for listener in list(self.listeners):
            try:
                listener(kind, **fields)
            except Exception as exc:  # a watcher's bug must not stop the swarm
                self.listeners.remove(listener)
                self.rec.event("listener_dropped", listener=repr(listener), error=repr(exc))

    def max_round(self) -> int:
        return max(self.rounds.values(), default=-1)

    def _arm_kill_faults(self) -> None:
        """Tell each live kill victim to park at the start of round at_iteration (protocol
        Command fault/kill), so a lockstep failure lands exactly where poricov.runtime.sim.simulate puts it;
        the SIGKILL follows once it parked. With another codec (test cores): SIGKILL on rounds alone."""
        if self.codec is not protocol_codec or self.link is None:
            return
        for f in self.faults:
            if f.kind != "kill" or f.fired_t is not None:
                continue
            for a in f.agents:
                if a in self.alive and a not in f.armed:
                    cmd = Command(envelope(self.swarm, 0), action="fault", kind="kill",
                                  params={"at_round": f.at_iteration})
                    self.link.put(cmd_key(self.swarm, a), self.codec.encode(cmd))
                    f.armed.add(a)

    def _due(self, f: FaultRecord, r: int) -> bool:
        if f.armed:
            parked = all("parked_round" in (self.last_metrics.get(a) or {}) for a in f.armed)
            return parked or r >= f.at_iteration + 1
        return r >= f.at_iteration

    def _fire_due_faults(self) -> None:
        self._arm_kill_faults()
        r = self.max_round()
        for f in self.faults:
            if f.fired_t is None and self._due(f, r):
                f.fired_round, f.fired_t = r, time.monotonic()
                for a in f.agents:
                    self.signal(a, f.kind)
                self.rec.event("fault", fault=f.kind, agents=f.agents, at_iteration=f.at_iteration, round=r)
                self._tell("fault", fault=f.kind, agents=f.agents, at_iteration=f.at_iteration, round=r)

    def signal(self, agent_id: int, kind: str) -> None:
        """Send the fault `kind` (kill | pause | resume | term) to one agent's process group."""
        p = self.procs.get(agent_id)
        if p is None or p.exit_code is not None:
            return
        try:
            os.killpg(p.pid, SIGNALS[kind])
        except ProcessLookupError:
            return
        p.signals.append((time.monotonic() - self.t0, kind))

    def wait(self, timeout: float | None = None, until: Callable[["Supervisor"], bool] | None = None) -> str:
        """Watch until every agent exited ("exited"), until(self) ("condition"), a stop request
        ("stopped") or the timeout ("timeout"). Faults fire from here."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            try:
                self._handle(self.events.get(timeout=self.POLL_S))
                while True:  # drain what is there before deciding
                    self._handle(self.events.get_nowait())
            except queue.Empty:
                pass
            self._drain_data()
            self._fire_due_faults()
            self._sample_memory()
            self._tell("tick")
            if self._stop_requested:
                return "stopped"
            if until is not None and until(self):
                return "condition"
            if not self.running():
                return "exited"
            if deadline is not None and time.monotonic() > deadline:
                return "timeout"

    def metric_history(self) -> list[dict]:
        """history with every agent's round rows: the live ones are a sample (poricov.runtime.node.telemetry),
        so for each agent launched here whose run directory holds rows, those replace its live
        rows. Call once the agents are done (a running agent is still writing)."""
        from poricov.runtime.node.telemetry import agent_rows_in, with_agent_rows

        ids = {p.agent_id for p in (*self.past, *self.procs.values())}
        return with_agent_rows(self.history, agent_rows_in(self.out, ids, t0=self.t0_wall))

    def _drain_data(self) -> None:
        data = self.data
        while data:
            self._handle(data.popleft())

    def wait_alive(self, ids: Sequence[int] | None = None, timeout: float = 20.0) -> bool:
        """True once every agent in ids (default all) has a liveliness token."""
        want = set(self.ids if ids is None else ids)
        return self.wait(timeout, until=lambda s: want <= s.alive) == "condition"

    # -- stop --------------------------------------------------------------------------------
    def stop(self) -> None:
        """SIGTERM every agent group, SIGKILL what is left after stop_timeout, reap all, close."""
        if self._stopped:
            return
        self._stopped = True
        live = [p for p in self.procs.values() if p.popen.poll() is None]
        for p in live:
            try:
                os.killpg(p.pid, signal.SIGCONT)  # a paused agent cannot act on SIGTERM
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + self.stop_timeout
        for p in live:
            try:
                p.popen.wait(timeout=max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                self.rec.event("stop_kill", agent=p.agent_id, pid=p.pid)
                try:
                    os.killpg(p.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                p.popen.wait()
        self._reap()
        for p in self.procs.values():  # a group may outlive its leader (a child of an agent)
            try:
                os.killpg(p.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        try:
            while True:
                self._handle(self.events.get_nowait())
        except queue.Empty:
            pass
        self._drain_data()
        if self.link is not None:
            self.link.close()
        self.rec.event("stopped", exit_codes={i: p.exit_code for i, p in self.procs.items()})

    def __enter__(self) -> "Supervisor":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()
        self.rec.close()

    # -- report ------------------------------------------------------------------------------
    def agent_summaries(self) -> dict[int, dict]:
        out = {}
        for i, p in self.procs.items():
            path = p.out / "agent.json"
            out[i] = json.loads(path.read_text()) if path.exists() else None
        return out

    def report(self) -> dict:
        """Runtime part of the run report: processes, messages, bytes, faults, liveliness."""
        summaries = self.agent_summaries()
        msgs = sum(s["transport"]["published"] for s in summaries.values() if s and "transport" in s)
        nbytes = sum(s["transport"]["published_bytes"] for s in summaries.values() if s and "transport" in s)
        sup = self.link.statistics() if self.link is not None else None
        return dict(
            swarm=self.swarm,
            wall_s=time.monotonic() - self.t0,
            processes=[dict(agent=i, pid=p.pid, exit_code=p.exit_code, signals=p.signals,
                            seconds=None if p.exited is None else p.exited - p.started,
                            memory=self._memory_of(i, summaries.get(i)))
                       for i, p in sorted(self.procs.items())],
            memory=self._memory_summary(summaries),
            # messages/bytes published by agents that exited cleanly (a SIGKILLed agent leaves no
            # counters); the supervisor's own received count is a lower bound for the rest
            messages=msgs,
            bytes=nbytes,
            supervisor_received=None if sup is None else dict(messages=sup.received, bytes=sup.received_bytes),
            rejected=dict(self.rejected),
            rounds={i: r for i, r in sorted(self.rounds.items())},
            faults=[dict(at_iteration=f.at_iteration, kind=f.kind, agents=list(f.agents), fired_round=f.fired_round,
                         detected_s=f.detected_s) for f in self.faults],
            liveliness=self.liveliness,
            agents={i: s for i, s in summaries.items()},
        )


    def _memory_of(self, agent_id: int, summary: dict | None) -> dict:
        """Peak memory of one agent: the supervisor's /proc samples (RSS every memory_every s, PSS
        every pss_every s), and the agent's own VmHWM and PSS at exit when it exited cleanly (a
        SIGKILLed agent has samples only)."""
        m = dict(self.procs[agent_id].memory)
        own = (summary or {}).get("memory") or {}
        for k in ("hwm_kb", "pss_kb"):
            if k in own:
                m[k] = max(m.get(k, 0), own[k])
        return m

    def _memory_summary(self, summaries: dict) -> dict:
        per = [self._memory_of(i, summaries.get(i)) for i in sorted(self.procs)]
        hwm = [m["hwm_kb"] for m in per if "hwm_kb" in m]
        pss = [m["pss_kb"] for m in per if "pss_kb" in m]
        return dict(
            agents=len(per),
            peak_rss_mb_mean=None if not hwm else sum(hwm) / len(hwm) / 1024,
            peak_rss_mb_max=None if not hwm else max(hwm) / 1024,
            peak_pss_mb_mean=None if not pss else sum(pss) / len(pss) / 1024,
            peak_pss_mb_max=None if not pss else max(pss) / 1024,
            peak_pss_mb_sum=None if not pss else sum(pss) / 1024,
            note="RSS counts shared pages (the memory-mapped distance table, libraries) in every "
                 "process; PSS shares them out, so the PSS sum is the swarm's own footprint.",
        )


def run_swarm(*, swarm: str, out: str | Path, n_agents: int, scenario_path: str | None = None,
              zenoh_config: str | None = None, base_port: int | None = None, faults: Sequence[Any] = (),
              timeout: float | None = None, machine: str = DEFAULT_MACHINE, options: dict | None = None,
              codec=None, report_builder: Callable[[Supervisor, dict], dict] | None = None,
              listeners: Sequence[Callable[..., None]] = (),
              agent_options: Callable[[int], dict[str, str]] | None = None) -> dict:
    """`poricov run`'s engine: start the swarm, watch it to the end (or Ctrl-C/SIGTERM/timeout),
    stop it cleanly, write <out>/report.json and return the report.

    report_builder(supervisor, runtime_report) → the full report (the simulate-shaped JSON built
    from the agents' Metrics); without it the runtime report alone is written. listeners: see
    Supervisor.listeners. agent_options: see Supervisor.
    """
    sup = Supervisor(swarm=swarm, out=out, n_agents=n_agents, scenario_path=scenario_path,
                     zenoh_config=zenoh_config, base_port=base_port, faults=faults, machine=machine,
                     options=options, codec=codec, agent_options=agent_options)
    sup.listeners.extend(listeners)
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, sup.request_stop)
    try:
        with sup:
            outcome = sup.wait(timeout)
            sup.rec.event("outcome", outcome=outcome)
        report = sup.report()
        report["outcome"] = outcome
        if report_builder is not None:
            report = report_builder(sup, report)
        sup.rec.write_report(report)
        return report
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
