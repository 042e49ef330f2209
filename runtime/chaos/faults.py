"""Fault schedules and injection helpers for the chaos suite, on top of the Supervisor.

    sup = ChaosSupervisor(swarm=..., out=..., n_agents=4, ..., chaos=[
        ChaosFault("sigkill", at_iteration=30, agents=(3, 4)),              # unannounced SIGKILL
        ChaosFault("pause", at_iteration=20, agents=(4,), duration_s=5.0),  # SIGSTOP, SIGCONT after 5 s
        ChaosFault("net", at_iteration=0, agents=(1, 2, 3, 4),
                   settings=FaultSettings(loss=0.2, delay_s=0.05, jitter_s=0.02)),
        ChaosFault("partition", at_iteration=10, groups=((1, 2), (3, 4)), duration_s=5.0),
        ChaosFault("garbage", at_iteration=5, count=200),                   # 200 on every key of the swarm
        ChaosFault("crash", at_iteration=30, agents=(4,)),        # an exception inside agent 4
        ChaosFault("restart", at_iteration=50, agents=(4,)),      # relaunch it, same id
        ChaosFault("join", at_iteration=60, agents=(5,)),         # a new id mid-run
        ChaosFault("net", from_start=True, settings=...),         # active from discovery on
    ])

crash: a Command fault/"crash" to the victim; its core emits poricov.agent.events.Crash, which
poricov.runtime.node.process raises in the driver — the process dies with a traceback in its log and
exit code 1 (a crash, counted). restart: the victim must have exited; it is spawned again with
its id (postponed until it has). join: a new id is spawned with option join=1 (poricov.agent.machine's
join phase). net with from_start: the FaultSettings go into the agent's environment
(poricov.runtime.node.transport.FAULTS_ENV), so they hold from the first Hello on. load_chaos(path) reads a
chaos TOML ([[fault]] tables with these fields; see its docstring).

A ChaosFault fires when the swarm's highest round (Metrics/PartitionState seen by the
supervisor) reaches at_iteration; with duration_s it is undone that many seconds later (SIGCONT,
FaultSettings() / heal). Everything fired is recorded with its wall-clock time (time.time(), the
clock of every events.jsonl) so detection latencies can be read off the agents' own logs.

ChaosSupervisor is a subclass of poricov.runtime.swarm.supervisor.Supervisor and changes two things only:
  * _fire_due_faults also fires the chaos schedule (the base schedule — lockstep "kill" with a
    park Command — still works alongside);
  * _handle ignores round messages whose sender is not one of its agents or whose swarm is not
    ours: a forged Metrics with round 10**6 must not move max_round() (which times every fault).
    (Hook for the base class: the same check belongs in Supervisor._handle — `if sender not in
    self.ids or msg.env.swarm != self.swarm: count "foreign" and return`.)

The garbage corpus (garbage_corpus) covers every key the swarm uses, each with the counter it
must land in: the codec's DecodeError reasons (malformed, oversize, version, type, schema,
nonfinite, range) in the agent's transport, or the agent machine's drop counters (foreign_swarm,
sender_mismatch, future_round, unknown_sender, bad_key, unsupported_fault) for valid messages
with a wrong swarm, sender or round.
"""
from __future__ import annotations

import random
import threading
import time
from dataclasses import dataclass, field
from typing import Iterator, Sequence

import msgpack
import numpy as np

from poricov.runtime.node.session import TAG_PREFIX
from poricov.runtime.swarm.supervisor import Supervisor
from poricov.runtime.node.transport import FAULTS_ENV, FaultSettings, fault_control_key, round_of, sender_of
from poricov.runtime.node.transport import _check_settings as _check_fault_settings

FUTURE_ROUND = 10 ** 8
"""Round of the forged "future" PartitionState/Position: outside every agent's round window
(poricov.agent.machine: lockstep t … t+2, async ± round_window) whenever it arrives, so always counted
(future_round) — and above the supervisor's guard (10**7), so it cannot time the faults."""

CHAOS_KINDS = ("sigkill", "pause", "net", "partition", "garbage", "crash", "restart", "join", "supervisor")

# machine counters (poricov.agent.machine AgentMachine.counters) that only garbage can raise
GARBAGE_MACHINE_COUNTERS = ("foreign_swarm", "sender_mismatch", "future_round", "unknown_sender", "bad_key",
                            "wrong_type", "unsupported_fault", "bad_command", "early_final")


@dataclass
class ChaosFault:
    """One scheduled fault. kind: sigkill | pause | net | partition | garbage | crash | restart | join.

    agents: victims (sigkill, pause, crash), the ids to (re)launch (restart, join) or the agents
    whose inbound FaultSettings are set (net; () = all). from_start (net): from the first Hello.
    groups: partition groups (every agent of a group hears only its group).
    duration_s: undo after this long (pause → SIGCONT, net → pass-through, partition → heal).
    settings: FaultSettings for net. count: garbage payloads per key (every key of the swarm).
    until_round (garbage): the flood stops when the swarm's highest round reaches it, sent or not
    — so it is over before the run is, whatever the machine's speed (the accounting is on what
    each agent received, poricov.runtime.chaos.suite). at_s: a wall-time trigger instead of the
    round one — seconds after the supervisor saw the first cover round (the nemesis' schedule).
    garbage with rate: paced, for duration_s seconds (or count per key), and with live also the
    adversary's mutations of the swarm's own traffic (poricov.runtime.chaos.adversary).
    supervisor: the supervisor's own Zenoh session is closed for duration_s, then opened again
    (the agents lose it and must re-dial it; they do not need it to go on).
    """

    kind: str
    at_iteration: int = 0
    agents: tuple[int, ...] = ()
    duration_s: float | None = None
    settings: FaultSettings | None = None
    groups: tuple[tuple[int, ...], ...] = ()
    count: int = 1
    seed: int = 0
    from_start: bool = False
    until_round: int | None = None  # garbage: stop sending once the swarm reaches this round
    at_s: float | None = None  # fire this many seconds after the swarm started covering (not at_iteration)
    rate: float | None = None  # garbage: payloads per second, paced (None: as fast as the links take them)
    live: bool = False  # garbage: mix in the adversary's mutations of captured live traffic
    # filled in when it fires
    fired_round: int | None = None
    fired_wall: float | None = None
    undone_wall: float | None = None
    sent: dict[str, int] = field(default_factory=dict)  # garbage: per expected counter
    sent_by_key: dict[tuple[str, str], int] = field(default_factory=dict)  # garbage: (key, counter) → n
    garbage_started: float | None = None  # garbage: monotonic start of the flood
    garbage_s: float | None = None  # garbage: seconds the flood took to send
    garbage_done_round: int | None = None  # garbage: the swarm's highest round when the last one was sent

    def __post_init__(self):
        if self.kind not in CHAOS_KINDS:
            raise ValueError(f"chaos fault kind {self.kind!r}; known: {', '.join(CHAOS_KINDS)}")
        self.agents = tuple(int(a) for a in self.agents)
        self.groups = tuple(tuple(int(a) for a in g) for g in self.groups)
        if self.kind in ("sigkill", "pause", "crash", "restart", "join") and not self.agents:
            raise ValueError(f"chaos fault {self.kind!r} needs agents")
        if self.from_start and self.kind != "net":
            raise ValueError("from_start is for net faults only")
        if self.kind in ("supervisor",) and not self.duration_s:
            raise ValueError("a supervisor fault needs duration_s")


class ChaosSupervisor(Supervisor):
    """A Supervisor that also fires a chaos schedule (module docstring)."""

    def __init__(self, *args, chaos: Sequence[ChaosFault] = (), adversary=None, **kw):
        super().__init__(*args, **kw)
        self.chaos = sorted(chaos, key=lambda f: (f.at_s if f.at_s is not None else -1.0, f.at_iteration))
        self._undo: list[tuple[float, ChaosFault]] = []  # (monotonic due, fault)
        self._garbage_threads: list[threading.Thread] = []
        self.ignored_rounds = 0
        self._pending: list[ChaosFault] = []  # restarts waiting for their victim to exit
        self._layers: dict[int, dict[int, FaultSettings]] = {}  # agent → id(fault) → its inbound settings
        self.cover_t0: float | None = None  # monotonic: the first cover round seen (at_s triggers)
        self.adversary = adversary  # poricov.runtime.chaos.adversary.Adversary for garbage with live
        self.n_initial = max(self.ids)  # the scenario's N: ids beyond it exist only by a join
        for f in self.chaos:
            if f.from_start:
                f.fired_round, f.fired_wall = -1, time.time()
                for a in f.agents or self.ids:
                    self._layers.setdefault(a, {})[id(f)] = f.settings or FaultSettings()

    def spawn(self, agent_id: int, options=None, env=None):
        """An agent under net faults (from the start, or active when it is (re)started) carries
        their FaultSettings in its environment, so they hold from its first Hello on."""
        env = dict(env or {})
        layers = self._layers.get(agent_id)
        if layers:
            env[FAULTS_ENV] = combine_settings(layers.values()).to_json().decode()
        return super().spawn(agent_id, options=options, env=env)

    def _open_link(self) -> None:
        super()._open_link()
        if self.adversary is not None and self.link is not None:
            from poricov.protocol.keys import swarm_wildcard

            self.link.subscribe(swarm_wildcard(self.swarm), self.adversary.capture)

    # -- guard ---------------------------------------------------------------------------
    def _handle(self, item) -> None:
        if item[0] == "data":
            try:
                msg = self.codec.decode(item[3])
            except Exception:  # noqa: BLE001 — the base class counts it per reason
                msg = None
            if msg is not None:
                env = getattr(msg, "env", None)
                sender = sender_of(msg)
                if sender not in self.ids or (env is not None and getattr(env, "swarm", self.swarm) != self.swarm) \
                        or (round_of(msg) or 0) > 10 ** 7:
                    self.ignored_rounds += 1
                    return
        super()._handle(item)

    # -- firing --------------------------------------------------------------------------
    def _fire_due_faults(self) -> None:
        super()._fire_due_faults()
        now = time.monotonic()
        for due, f in list(self._undo):
            if now >= due:
                self._undo.remove((due, f))
                self._undo_fault(f)
        for f in list(self._pending):
            self._restart(f)
        r = self.max_round()
        if self.cover_t0 is None and any("psi" in (v or {}) for v in self.last_metrics.values()):
            self.cover_t0 = now
            self.rec.event("covering", round=r)
        for f in self.chaos:
            if f.fired_wall is not None:
                continue
            due = (self.cover_t0 is not None and now - self.cover_t0 >= f.at_s) if f.at_s is not None \
                else r >= f.at_iteration
            if due:
                f.fired_round, f.fired_wall = r, time.time()
                self._fire(f)
                self.rec.event("chaos", fault=f.kind, agents=f.agents, groups=f.groups, round=r,
                               duration_s=f.duration_s, at_s=f.at_s)
                if f.duration_s is not None and not (f.kind == "garbage" and f.rate):
                    self._undo.append((now + f.duration_s, f))

    def _fire(self, f: ChaosFault) -> None:
        if f.kind == "sigkill":
            for a in f.agents:
                self.signal(a, "kill")
        elif f.kind == "pause":
            for a in f.agents:
                self.signal(a, "pause")
        elif f.kind == "net":
            for a in f.agents or self.ids:
                self._net_layer(a, f, f.settings or FaultSettings())
        elif f.kind == "partition":
            for g in f.groups:
                for a in g:
                    self._net_layer(a, f, FaultSettings(group=frozenset(g)))
        elif f.kind == "garbage":
            target = self._paced_garbage if f.rate else self._garbage
            t = threading.Thread(target=target, args=(f,), name="chaos-garbage", daemon=True)
            t.start()
            self._garbage_threads.append(t)
        elif f.kind == "supervisor":
            self._close_link()
        elif f.kind == "crash":
            for a in f.agents:
                self.command(a, "crash")
        elif f.kind == "restart":
            self._restart(f)
        elif f.kind == "join":
            for a in f.agents:
                self.spawn(a, options={"join": "1"})

    def _restart(self, f: ChaosFault) -> None:
        """Relaunch every victim that has exited (same id); wait for the others."""
        self._reap()
        waiting = [a for a in f.agents if a in self.procs and self.procs[a].exit_code is None]
        for a in f.agents:
            if a not in waiting and str(a) not in f.sent:
                # an id beyond the scenario's N came by a join: it comes back the same way
                self.spawn(a, options={"join": "1"} if a > self.n_initial else None)
                f.sent[str(a)] = 1
                self.rec.event("chaos_restart", agent=a)
        if waiting and f not in self._pending:
            self._pending.append(f)
        elif not waiting and f in self._pending:
            self._pending.remove(f)

    def command(self, agent_id: int, kind: str, **params) -> None:
        """A protocol fault Command (kind, params) to one agent."""
        from poricov.protocol import codec
        from poricov.protocol.keys import cmd_key
        from poricov.protocol.messages import Command, envelope

        if self.link is not None:
            cmd = Command(envelope(self.swarm, 0), action="fault", kind=kind, params=dict(params))
            self.link.put(cmd_key(self.swarm, agent_id), codec.encode(cmd))

    def _undo_fault(self, f: ChaosFault) -> None:
        f.undone_wall = time.time()
        if f.kind == "pause":
            for a in f.agents:
                self.signal(a, "resume")
        elif f.kind == "net":
            for a in f.agents or self.ids:
                self._net_layer(a, f, None)
        elif f.kind == "partition":
            for g in f.groups:
                for a in g:
                    self._net_layer(a, f, None)
        elif f.kind == "supervisor":
            self._open_link()
            self.alive.clear()  # liveliness changes while we were away: the history refills it
            self.rec.event("link_reopened")
        self.rec.event("chaos_undone", fault=f.kind, agents=f.agents, groups=f.groups)

    def _net_layer(self, agent_id: int, f: ChaosFault, settings: FaultSettings | None) -> None:
        """Add (settings) or remove (None) fault f's inbound settings of one agent and send it
        what all its active faults make together (combine_settings): overlapping faults on one
        agent compose, and undoing one leaves the others in force."""
        layers = self._layers.setdefault(agent_id, {})
        if settings is None:
            layers.pop(id(f), None)
        else:
            layers[id(f)] = settings
        self.set_net(agent_id, combine_settings(layers.values()))

    def set_net(self, agent_id: int, settings: FaultSettings) -> None:
        """Set one agent's inbound fault layer (poricov.runtime.node.transport) over Zenoh."""
        if self.link is not None:
            self.link.put(fault_control_key(self.swarm, agent_id), settings.to_json())

    GARBAGE_THREADS = 2  # sender threads (Publisher.put leaves the GIL while Zenoh queues)

    def _garbage(self, f: ChaosFault) -> None:
        """Send the garbage corpus, lossless: one Publisher per key with congestion control BLOCK
        (a full transmit queue waits instead of dropping: the default DROP loses thousands of a
        flood) at priority DATA_LOW (its own queue: the supervisor's commands and fault settings,
        DATA, never wait behind the flood). GARBAGE_THREADS threads, each its share of the keys.
        Each payload carries its expected counter as a tag (poricov.runtime.node.session.TAG_PREFIX),
        so every agent's link counts what it received of them; until_round ends the flood early."""
        import zenoh

        if self.link is None:
            return
        corpus = list(garbage_corpus(self.swarm, self.ids, random.Random(f.seed), f.count))
        keys_in_order = list(dict.fromkeys(k for k, _, _ in corpus))
        try:
            pubs = {k: self.link.session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK,
                                                           priority=zenoh.Priority.DATA_LOW)
                    for k in keys_in_order}
        except Exception:  # noqa: BLE001 — session closing under us
            return
        thread_of = {k: i % self.GARBAGE_THREADS for i, k in enumerate(keys_in_order)}
        shares: list[list] = [[] for _ in range(self.GARBAGE_THREADS)]
        for item in corpus:
            shares[thread_of[item[0]]].append(item)
        del corpus
        counts: list[dict] = [{} for _ in shares]
        f.garbage_started = time.monotonic()

        until = f.until_round

        def send(share: list, sent_by_key: dict) -> None:
            for n, (key, payload, reason) in enumerate(share):
                if self._stopped or (until is not None and n % 64 == 0 and self.max_round() >= until):
                    return
                try:
                    pubs[key].put(payload, attachment=TAG_PREFIX + reason.encode())
                except Exception:  # noqa: BLE001 — session closing under us
                    return
                sent_by_key[(key, reason)] = sent_by_key.get((key, reason), 0) + 1

        threads = [threading.Thread(target=send, args=(sh, c), name=f"chaos-garbage-{i}", daemon=True)
                   for i, (sh, c) in enumerate(zip(shares, counts))]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        f.garbage_s = time.monotonic() - f.garbage_started
        f.garbage_done_round = self.max_round()
        for c in counts:
            for (key, reason), v in c.items():
                f.sent_by_key[(key, reason)] = f.sent_by_key.get((key, reason), 0) + v
                f.sent[reason] = f.sent.get(reason, 0) + v
        for pub in pubs.values():
            try:
                pub.undeclare()
            except Exception:  # noqa: BLE001
                pass

    def _paced_garbage(self, f: ChaosFault) -> None:
        """Garbage at f.rate payloads a second for f.duration_s seconds (or until count per key
        went out): the corpus (garbage_corpus, cycled) and, with f.live, the adversary's
        mutations of the swarm's own traffic, one for one. Each tagged with its expected counter
        or mutation (TAG_PREFIX). Plain puts (congestion control DROP): a paced flood that the
        links cannot take is thinned, not queued."""
        from itertools import cycle

        rng = random.Random(f.seed)
        corpus = cycle(list(garbage_corpus(self.swarm, self.ids, random.Random(f.seed), 1)))
        live = self.adversary.mutations(rng, self.ids) if (f.live and self.adversary is not None) else None
        f.garbage_started = t0 = time.monotonic()
        end = t0 + (f.duration_s or 1e9)
        limit = None if f.duration_s else f.count * len(garbage_keys(self.swarm, self.ids))
        n = 0
        while not self._stopped and time.monotonic() < end and (limit is None or n < limit):
            due = t0 + n / f.rate
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(min(wait, 0.05))
                continue
            key, payload, reason = next(corpus)
            if live is not None and n % 2:
                k2, p2, r2 = next(live)
                if k2:
                    key, payload, reason = k2, p2, r2
            link = self.link
            if link is None:  # our session is down (a supervisor fault): nothing to send with
                n += 1
                continue
            try:
                link.session.put(key, payload, attachment=TAG_PREFIX + reason.encode())
            except Exception:  # noqa: BLE001 — session closing under us
                break
            f.sent[reason] = f.sent.get(reason, 0) + 1
            f.sent_by_key[(key, reason)] = f.sent_by_key.get((key, reason), 0) + 1
            n += 1
        f.garbage_s = time.monotonic() - t0
        f.garbage_done_round = self.max_round()
        f.undone_wall = time.time()
        self.rec.event("chaos_undone", fault=f.kind, agents=f.agents, groups=f.groups, sent=sum(f.sent.values()))

    def garbage_done(self, timeout: float = 60.0) -> bool:
        for t in self._garbage_threads:
            t.join(timeout)
        return not any(t.is_alive() for t in self._garbage_threads)

    def chaos_report(self) -> list[dict]:
        return [dict(kind=f.kind, at_iteration=f.at_iteration, at_s=f.at_s, agents=list(f.agents),
                     groups=[list(g) for g in f.groups], duration_s=f.duration_s, fired_round=f.fired_round,
                     fired_wall=f.fired_wall, undone_wall=f.undone_wall, sent=dict(f.sent)) for f in self.chaos]


def combine_settings(layers) -> FaultSettings:
    """The inbound settings of several faults on one agent at once: losses compound
    (1 − Π(1 − p)), delays add, jitter / duplication / reordering take the largest, and a
    partition hears only the intersection of its groups."""
    loss_keep, delay, jitter, dup, reorder, reorder_s, group, seed = 1.0, 0.0, 0.0, 0.0, 0.0, 0.05, None, 0
    for s in layers:
        loss_keep *= 1.0 - s.loss
        delay += s.delay_s
        jitter, dup, reorder = max(jitter, s.jitter_s), max(dup, s.duplicate), max(reorder, s.reorder)
        reorder_s = max(reorder_s, s.reorder_s) if s.reorder else reorder_s
        if s.group is not None:
            group = s.group if group is None else group & s.group
        seed = seed or s.seed
    return FaultSettings(loss=min(1.0, max(0.0, 1.0 - loss_keep)), delay_s=min(delay, 60.0), jitter_s=jitter,
                         duplicate=dup, reorder=reorder, reorder_s=reorder_s, group=group, seed=seed)


# -- chaos TOML ------------------------------------------------------------------------------
_FAULT_FIELDS = {"kind", "at_iteration", "agents", "duration_s", "groups", "count", "seed", "from_start", "until_round",
                 "at_s", "rate", "live"}
_NET_FIELDS = {f for f in FaultSettings.__dataclass_fields__ if f != "group"}


def load_chaos(path) -> list[ChaosFault]:
    """A chaos schedule from TOML: one [[fault]] table per fault, the ChaosFault fields
    (kind, at_iteration, agents, duration_s, groups, count, seed, from_start, until_round, at_s, rate,
    live) and, for net, the
    FaultSettings fields (loss, delay_s, jitter_s, duplicate, reorder, reorder_s). E.g.

        [[fault]]
        kind = "crash"
        at_iteration = 30
        agents = [4]

        [[fault]]
        kind = "restart"
        at_iteration = 50
        agents = [4]

    Unknown keys are refused, naming the key."""
    import tomllib

    with open(path, "rb") as fh:
        doc = tomllib.load(fh)
    extra = set(doc) - {"fault"}
    if extra:
        raise ValueError(f"{path}: unknown top-level keys {sorted(extra)}; use [[fault]] tables")
    out = []
    for i, t in enumerate(doc.get("fault", [])):
        bad = set(t) - _FAULT_FIELDS - _NET_FIELDS
        if bad:
            raise ValueError(f"{path}: fault[{i}] has unknown keys {sorted(bad)}")
        net = {k: t[k] for k in _NET_FIELDS if k in t}
        if net and t.get("kind") != "net":
            raise ValueError(f"{path}: fault[{i}]: {sorted(net)} belong to kind = \"net\"")
        kw = {k: t[k] for k in _FAULT_FIELDS if k in t}
        kw["agents"] = tuple(kw.get("agents", ()))
        kw["groups"] = tuple(tuple(g) for g in kw.get("groups", ()))
        settings = FaultSettings(**net) if t.get("kind") == "net" else None
        if settings is not None:
            _check_fault_settings(settings)
        out.append(ChaosFault(settings=settings, **kw))
    return out


# -- the garbage corpus ------------------------------------------------------------------------
def _pack(tag: str, env: list, body: dict, version: int = 1) -> bytes:
    return msgpack.packb({"v": version, "t": tag, "e": env, "b": body}, use_bin_type=True)


def _arr(a) -> list:
    a = np.ascontiguousarray(np.asarray(a, dtype="<f8"))
    return ["<f8", list(a.shape), a.tobytes()]


def expected_by_reason(swarm: str, agent_id: int, sent_by_key: dict[tuple[str, str], int]) -> dict[str, int]:
    """How many of the garbage messages sent agent `agent_id` must count as rejected, per counter
    (named as counted_rejections names them; control.faults is the transport's fault_settings):
    those on keys it subscribes to (agent/*/…, ring, cmd/all, cmd/<id>, its fault-settings key),
    except the valid future-round forgeries on its OWN agent keys, which it drops silently as its
    own echo."""
    from poricov.protocol import keys
    from poricov.protocol.keys import key_matches

    exprs = [keys.agent_wildcard(swarm, k) for k in keys.AGENT_KINDS]
    exprs += [keys.ring_key(swarm), keys.cmd_key(swarm, "all"), keys.cmd_key(swarm, agent_id),
              fault_control_key(swarm, agent_id)]
    own = f"{keys.swarm_prefix(swarm)}/agent/{agent_id}/"
    out: dict[str, int] = {}
    for (key, reason), c in sent_by_key.items():
        if not any(key_matches(e, key) for e in exprs):
            continue
        if reason == "machine.future_round" and key.startswith(own):
            continue
        r = "transport.fault_settings" if reason == "control.faults" else reason
        out[r] = out.get(r, 0) + c
    return out


def counted_rejections(agent_summary: dict) -> dict[str, int]:
    """Per-reason rejections of one agent from its agent.json: the transport's DecodeError
    reasons, the fault-settings key's bad payloads, and the machine's garbage-only counters."""
    out: dict[str, int] = {}
    for k, v in ((agent_summary or {}).get("transport") or {}).get("rejected", {}).items():
        out[f"transport.{k}"] = int(v)
    counters = ((agent_summary or {}).get("core") or {}).get("counters", {})
    for k in GARBAGE_MACHINE_COUNTERS:
        if counters.get(k):
            out[f"machine.{k}"] = int(counters[k])
    return out


def _key_variants(swarm: str, key: str, kind: str, a: int | None, n: int) -> list:
    """The garbage variants of one key, in send order: (payload bytes | callable(rng) -> bytes,
    expected counter)."""
    env_ok = [swarm, a or 1, 0, 0]
    tag = {"cmd": "command"}.get(kind, kind)
    valid_psi = {"psi": 1.0, "m": None}
    truncated = _pack("partition", env_ok, valid_psi)
    v: list = [
        (lambda rng: rng.randbytes(rng.randint(1, 200)), "transport.any"),  # random bytes
        (lambda rng: truncated[: rng.randint(1, 20)], "transport.malformed"),
        (_pack(tag, env_ok, {}, version=2), "transport.version"),
        (_pack("no_such_type", env_ok, {}), "transport.type"),
        (_pack("partition", env_ok, {"psi": float("nan"), "m": None}), "transport.nonfinite"),
        (_pack("partition", env_ok, {"psi": 99.0, "m": None}), "transport.range"),
        (_pack("partition", env_ok, {"psi": "x", "m": None}), "transport.schema"),
    ]
    # valid messages, wrong envelope or key
    if kind == "partition":
        v += [(_pack("partition", ["other-swarm", a, 0, 0], valid_psi), "machine.foreign_swarm"),
              (_pack("partition", [swarm, a % n + 1, 0, 0], valid_psi), "machine.sender_mismatch"),
              (_pack("partition", [swarm, a, 0, FUTURE_ROUND], valid_psi), "machine.future_round")]
    elif kind == "position":
        v += [(_pack("position", [swarm, a, 0, FUTURE_ROUND], {"p_xi": _arr([0.1, 0.1]), "p_s": None}),
               "machine.future_round")]
    elif kind == "hello":
        v += [(_pack("hello", ["other-swarm", a, 0, 0], {"role": "agent", "capabilities": []}),
               "machine.foreign_swarm")]
    elif kind == "ring":
        v += [(_pack("ring", ["other-swarm", 1, 0, 0], {"ids": [1], "removed": [1]}), "machine.foreign_swarm"),
              (_pack("partition", [swarm, 1, 0, 0], valid_psi), "machine.wrong_type")]
    elif kind == "cmd":
        v += [(_pack("command", [swarm, 0, 0, 0], {"action": "fault", "kind": "no-such-fault", "params": {}}),
               "machine.unsupported_fault"),
              # refused by the transport itself (a command of another swarm never reaches the core)
              (_pack("command", ["other-swarm", 0, 0, 0], {"action": "stop", "kind": "", "params": {}}),
               "transport.foreign_swarm")]
    elif kind == "unknown":  # a sender no agent has, on its own key: valid, unknown
        v = [(_pack("partition", [swarm, a, 0, 0], valid_psi), "machine.unknown_sender")]
    elif kind == "unheard":
        v = [(lambda rng: rng.randbytes(rng.randint(1, 200)), "unheard")]
    elif kind == "metrics":
        v = [(lambda rng: rng.randbytes(rng.randint(1, 64)), "supervisor"),
             (_pack("metrics", [swarm, a, 0, 10 ** 9], {"values": {"x": 1}}), "supervisor")]
    elif kind == "faults":
        v = [(lambda rng: rng.randbytes(rng.randint(1, 64)), "control.faults"),
             (b'{"loss": "lots"}', "control.faults")]
    return v


def garbage_keys(swarm: str, ids: Sequence[int]) -> list[tuple[str, str, int | None]]:
    """Every key of the swarm the garbage goes to: (key, kind, agent id or None)."""
    from poricov.protocol import keys

    ids = list(ids)
    fake = max(ids) + 7  # an id no agent has
    out = [(keys.agent_key(swarm, a, kind), kind, a) for a in ids for kind in keys.AGENT_KINDS]
    out += [(keys.ring_key(swarm), "ring", None), (keys.cmd_key(swarm, "all"), "cmd", None)]
    out += [(keys.cmd_key(swarm, a), "cmd", a) for a in ids]
    out += [(keys.agent_key(swarm, fake, "partition"), "unknown", fake)]
    out += [(keys.patch_key(swarm, 0, "patch_assignment"), "unheard", None)]
    out += [(keys.metrics_key(swarm, a), "metrics", fake) for a in ids]
    out += [(fault_control_key(swarm, a), "faults", a) for a in ids]
    return out


def _resolve(payload: bytes, reason: str) -> str:
    """transport.any (random bytes) → the DecodeError reason the codec gives them."""
    if reason != "transport.any":
        return reason
    from poricov.protocol import codec

    try:
        codec.decode(payload)
    except codec.DecodeError as exc:
        return f"transport.{exc.reason}"
    return reason  # (never seen: random bytes that are a valid message)


def garbage_corpus(swarm: str, ids: Sequence[int], rng: random.Random, count: int = 1
                   ) -> Iterator[tuple[str, bytes, str]]:
    """(key, payload, expected counter): `count` payloads on EVERY key of the swarm (garbage_keys),
    keys interleaved (payload j of every key, then payload j+1 …), each key cycling through its
    variants (_key_variants); the first payload of an agent's partition key is a 1 MiB one
    (oversize, once per key: 10,000 of them would be 10 GB).

    Expected counters: transport.<DecodeError reason> (random bytes: the reason the codec gives
    them) or machine.<counter>; "control.faults" for the runtime's fault-settings key (the
    transport counts it as fault_settings); "supervisor" for metrics keys (only the supervisor
    and recorders listen there); "unheard" for the key no agent subscribes to (a patch assignment:
    the reference map phase has no subscriptions).
    """
    ids = list(ids)
    n = max(ids)
    plan = [(key, _key_variants(swarm, key, kind, a, n)) for key, kind, a in garbage_keys(swarm, ids)]
    big = b"\xc6" + (1 << 20).to_bytes(4, "big") + b"\0" * (1 << 20)  # bin32 of 1 MiB: > MAX_MESSAGE_BYTES
    for j in range(count):
        for key, variants in plan:
            if j == 0 and key.endswith("/partition") and "/agent/" in key and variants[0][1] == "transport.any":
                yield key, big, "transport.oversize"
                continue
            payload, reason = variants[j % len(variants)]
            if callable(payload):
                payload = payload(rng)
                reason = _resolve(payload, reason)
            yield key, payload, reason


__all__ = ["CHAOS_KINDS", "ChaosFault", "ChaosSupervisor", "combine_settings", "garbage_corpus", "FaultSettings"]
