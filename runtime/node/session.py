"""Zenoh sessions for Poricov: configs from deploy/zenoh/*.json5, liveliness keys, one link object.

The only module (with its users in runtime/) that touches zenoh. Facts it relies on (DESIGN §4):
values given to Config.insert_json5 are JSON5 strings; callbacks run on Zenoh threads and never
declare or undeclare (they enqueue, or put — poricov.runtime.node.driver's inline dispatch); subscribers are
declared before the liveliness token; a session is never
opened before fork (agents are started with subprocess) and is always closed.
"""
from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterable, Sequence

from poricov.deploy import deploy_file
from poricov.protocol.keys import alive_key, alive_wildcard
from poricov.runtime.node.thread_state import THREAD_STATES

DEPLOY_ZENOH = deploy_file("zenoh")
PEER_CONFIG = DEPLOY_ZENOH / "peer.json5"  # one host, multicast scouting
LOOPBACK_CONFIG = DEPLOY_ZENOH / "loopback.json5"  # explicit tcp/127.0.0.1:<port>, multicast off
DEFAULT_BASE_PORT = 17447


def agent_id_of_alive_key(key: str) -> int | None:
    """The id in poricov/<swarm>/alive/<id>, or None for any other key (e.g. the supervisor's)."""
    tail = str(key).rsplit("/", 1)[-1]
    return int(tail) if tail.isdigit() else None


def loopback_endpoint(port: int) -> str:
    return f"tcp/127.0.0.1:{int(port)}"


def load_config(path: str | Path | None = None, *, mode: str | None = None,
                listen: Sequence[str] | None = None, connect: Sequence[str] | None = None,
                multicast: bool | None = None, lease_ms: int | None = None,
                extra: dict | None = None):
    """A zenoh.Config from a JSON5 file (default deploy/zenoh/peer.json5) plus overrides.

    `extra` maps config paths ("transport/link/tx/lease") to Python values; like every other
    override they are passed to insert_json5 as JSON text.
    """
    import zenoh

    conf = zenoh.Config.from_file(str(path if path is not None else PEER_CONFIG))
    items: dict[str, object] = {}
    if mode is not None:
        items["mode"] = mode
    if listen is not None:
        items["listen/endpoints"] = list(listen)
    if connect is not None:
        items["connect/endpoints"] = list(connect)
    if multicast is not None:
        items["scouting/multicast/enabled"] = bool(multicast)
    if lease_ms is not None:
        items["transport/link/tx/lease"] = int(lease_ms)
    items.update(extra or {})
    for key, value in items.items():
        conf.insert_json5(key, json.dumps(value))
    return conf


def config_lease_ms(path: str | Path) -> int:
    """The link lease (transport/link/tx/lease) of a Zenoh config file, in ms."""
    import zenoh

    return int(json.loads(zenoh.Config.from_file(str(path)).get_json("transport/link/tx/lease")))


AGENTS_PER_CORE_AT_BASE_LEASE = 6
"""Agent processes a core carries within the template's link lease (3 s: measured up to 12 agents
on 2 cores through the map phase); loopback_lease_ms scales the lease beyond."""


def loopback_lease_ms(n_agents: int, base_ms: int, cores: int | None = None) -> int:
    """The link lease for a loopback swarm of n_agents processes on this host's cores: base_ms
    while there are at most AGENTS_PER_CORE_AT_BASE_LEASE agents a core, growing in proportion
    beyond. Liveliness is the failure detector; on a host with more busy processes than cores
    a process waits its turn for the CPU, and a lease shorter than that wait declares live peers
    gone — every lapse restarts discovery or the map phase, whose traffic and work starve the
    links further. A SIGKILLed peer is still seen at once (its sockets close); only a stopped or
    cut-off one is told by the lease, later by the same factor."""
    cores = cores or os.cpu_count() or 1
    factor = max(1.0, float(n_agents) / (AGENTS_PER_CORE_AT_BASE_LEASE * cores))
    return int(round(base_ms * factor))


def loopback_crowded(n_agents: int, cores: int | None = None) -> bool:
    """Whether a loopback swarm has more agents than AGENTS_PER_CORE_AT_BASE_LEASE a core. A
    crowded host's processes wait long for the CPU, and two things then break live links
    (measured with 48 agents on 2 cores: links down for a median 9 s, p90 30 s, every agent
    seeing most of the others leave and come back):
      * a receiving thread that calls into Python waits for the GIL behind whatever the agent
        computes (its share of the map or the World) and reads none of its links meanwhile,
        their keep-alives included — so its agents' subscribers are fed through a channel
        (ZenohLink direct_callbacks=False);
      * gossip makes every re-established link known to all, and each peer dials what it
        hears of: a pair can then be dialled from both sides, and Zenoh may keep one side's
        transport while the other closes it — the one-sided dial order (loopback_config_dict)
        exists to avoid that, and a lost link is re-dialled from its connect endpoint — so its
        gossip spreads locators and dials nobody (GOSSIP_DIALS_NOBODY)."""
    cores = cores or os.cpu_count() or 1
    return n_agents > AGENTS_PER_CORE_AT_BASE_LEASE * cores


GOSSIP_DIALS_NOBODY = {"router": [], "peer": []}
"""scouting/gossip/autoconnect of a crowded loopback swarm (loopback_crowded)."""


def loopback_ports(base_port: int, agent_ids: Iterable[int], supervisor: bool = True) -> dict[int, int]:
    """Port of every participant: agent i on base + i, the supervisor (id 0) on base."""
    ports = {int(i): base_port + int(i) for i in agent_ids}
    if supervisor:
        ports[0] = base_port
    return ports


def loopback_config_dict(me: int, ports: dict[int, int], template: str | Path = LOOPBACK_CONFIG,
                         order: Sequence[int] | None = None) -> dict:
    """Overrides for participant `me` of a loopback swarm: listen on its port, dial the
    participants that come before it in `order`, the order they arrive (default: the supervisor 0,
    then the agents by id).

    Each pair of participants is dialled from ONE side. When both dial each other — the pair
    whose link a SIGSTOP let lapse, both re-dialling as the stopped one resumes — Zenoh (1.10,
    max_links 1) can keep one side's transport while the other side closes it: one side holds
    the other's liveliness token and routes, the other never gets them back (measured with five
    plain Zenoh peers, one stopped 5 s: 4 of 24 trials with both sides dialling, 0 of 36 with
    one). A participant that comes later (a new id) dials everyone before it; one that restarts
    keeps its place, and those after it re-dial its port (Zenoh retries a lost connect
    endpoint).
    """
    order = list(order) if order is not None else sorted(ports)
    if me not in order:
        order.append(me)
    before = order[:order.index(me)]
    return dict(listen=[loopback_endpoint(ports[me])],
                connect=[loopback_endpoint(ports[i]) for i in before if i in ports and i != me],
                multicast=False)


def write_loopback_config(path: str | Path, me: int, ports: dict[int, int],
                          template: str | Path = LOOPBACK_CONFIG, order: Sequence[int] | None = None,
                          lease_ms: int | None = None, gossip_dials: bool = True) -> Path:
    """Write a complete JSON config for participant `me` (the supervisor hands one to each agent).

    Built from the template's own JSON (via zenoh.Config.get_json, so the template's JSON5
    comments and syntax are parsed by Zenoh itself), with this participant's endpoints and, if
    given, lease_ms as its link lease; gossip_dials=False: gossip dials nobody (loopback_crowded).
    """
    import zenoh

    base = zenoh.Config.from_file(str(template))
    o = loopback_config_dict(me, ports, template, order)
    doc = {
        "mode": "peer",
        "listen": {"endpoints": o["listen"]},
        "connect": {**_defined(json.loads(base.get_json("connect"))), "endpoints": o["connect"]},
        "scouting": {"multicast": {"enabled": False},
                     "gossip": _defined(json.loads(base.get_json("scouting/gossip")))},
        "transport": {"link": {"tx": _defined(json.loads(base.get_json("transport/link/tx")))}},
    }
    if lease_ms is not None:
        doc["transport"]["link"]["tx"]["lease"] = int(lease_ms)
    if not gossip_dials:
        doc["scouting"]["gossip"]["autoconnect"] = dict(GOSSIP_DIALS_NOBODY)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    return path


def _defined(d):
    """A config section without its null (unset) entries, recursively."""
    if isinstance(d, dict):
        return {k: _defined(v) for k, v in d.items() if v is not None}
    return d


TAG_PREFIX = b"poricov.chaos:"
"""Attachment prefix of the samples a fault injector sends (the chaos garbage, the nemesis'
adversary): <prefix><expected counter>. A receiving link counts them per key and tag — what it
*received* of them — and nothing else looks at the attachment: a tagged sample is handled like
any other, so the counters it lands in can be checked against what arrived."""
MAX_TAGGED = 4096
"""Distinct (key, tag) pairs a link counts; more are counted under the tag "overflow"."""


@dataclass(frozen=True)
class LinkStatistics:
    """Counters of one ZenohLink (bytes are payload bytes, not wire bytes). tagged: key → tag →
    samples received with a TAG_PREFIX attachment (the prefix stripped)."""

    published: int
    published_bytes: int
    received: int
    received_bytes: int
    tagged: dict | None = None


class ZenohLink:
    """One Zenoh session of one participant: raw bytes out, raw bytes in, liveliness.

    Callbacks given to `subscribe` and `watch_peers` run on Zenoh threads: they may put (the
    z_pong pattern; poricov.runtime.node.driver's inline dispatch does) but never declare, undeclare or
    close anything, and they hold that Zenoh thread while they run.

    reopen() closes the session and opens it again with every subscriber, liveliness watch and
    token re-declared — a re-dial of every link. watch_for_stops() does it when the process was
    stopped long enough for its peers' leases on it to run out (SIGSTOP/SIGCONT): a peer that
    closed its side then may never hear from us again, while our side of the link looks alive
    (measured: 1 resumed agent in 6 stayed unheard by the lowest id — the admitting coordinator —
    for the rest of the run); a fresh session re-dials every endpoint and re-declares our token.
    """

    MAX_PUBLISHERS = 1024  # keys beyond this many are put without a cached publisher
    LOCAL_ECHO = False
    DIRECT_CALLBACKS = True

    def __init__(self, config, *, local_echo: bool | None = None, direct_callbacks: bool | None = None):
        import zenoh

        if os.environ.get("RUST_LOG"):  # Zenoh's own log to stderr, at the levels RUST_LOG names
            zenoh.init_log_from_env_or("error")
        self._zenoh = zenoh
        # local_echo=False: subscribers hear only other sessions (Locality.REMOTE) — a participant
        # never decodes its own publications (an agent subscribed to agent/*/… would, twice a round).
        self.local_echo = self.LOCAL_ECHO if local_echo is None else bool(local_echo)
        # direct_callbacks: run `subscribe` listeners on Zenoh's receiving thread (Callback
        # indirect=False) instead of a Python thread fed by a channel — one thread hand-off less;
        # each such thread keeps its Python thread state (poricov.runtime.node.thread_state: no per-message
        # create/delete, whose munmap interrupted the other core)
        self.direct_callbacks = self.DIRECT_CALLBACKS if direct_callbacks is None else bool(direct_callbacks)
        self._config = config
        self.session = zenoh.open(config)
        self._subs: dict[str, object] = {}
        self._sub_specs: dict[str, tuple] = {}  # key_expr → (on_bytes, max_bytes, on_oversize)
        self._publishers: dict[str, object] = {}
        self._liveliness_subs: list[object] = []
        self._watch_specs: list[tuple[str, Callable[[int, bool], None], int | None]] = []
        self._token = None
        self._token_key: str | None = None
        self._lock = threading.Lock()
        self._reopen_lock = threading.Lock()
        self._published = self._published_bytes = 0
        self._received = self._received_bytes = 0
        self._tagged: dict[str, dict[str, int]] = {}
        self._n_tagged = 0
        self._closed = False
        self.reopened = 0  # sessions opened again (reopen)
        self.put_failures = 0  # puts that met a session being closed (dropped)
        self._stop_watch: threading.Thread | None = None

    # -- data ------------------------------------------------------------------------------
    def put(self, key: str, payload: bytes) -> None:
        # A declared Publisher keeps its routes; session.put(str) re-resolves the key on every
        # call, which costs more than the rest of a driver round (measured: ~10 µs of ~17).
        pubs = self._publishers
        pub = pubs.get(key)
        try:
            if pub is None:
                if len(pubs) >= self.MAX_PUBLISHERS:
                    self.session.put(key, payload)
                    pub = False
                else:
                    pub = pubs[key] = self.session.declare_publisher(key)
            if pub is not False:
                pub.put(payload)
        except Exception:  # noqa: BLE001 — the session is being re-opened or closed under us: dropped
            with self._lock:
                self.put_failures += 1
            pubs.pop(key, None)
            if self._closed or self._reopen_lock.locked() or self._publishers is not pubs:
                return
            raise
        with self._lock:
            self._published += 1
            self._published_bytes += len(payload)

    def subscribe(self, key_expr: str, on_bytes: Callable[[str, bytes], None], *, max_bytes: int | None = None,
                  on_oversize: Callable[[str, int], None] | None = None) -> None:
        """Deliver every sample on key_expr as on_bytes(key, payload). Idempotent per key_expr.
        max_bytes: a larger payload is never copied out of Zenoh — on_oversize(key, size) instead
        (counted as received): a hostile sender's megabyte payloads cost no Python allocation
        (the copy and its release left glibc's heaps holding several MB per receiving thread)."""
        if key_expr in self._subs:
            return
        spec = (on_bytes, max_bytes, on_oversize)
        self._sub_specs[key_expr] = spec
        self._subs[key_expr] = self._declare_subscriber(key_expr, *spec)

    def _declare_subscriber(self, key_expr: str, on_bytes: Callable[[str, bytes], None], max_bytes: int | None = None,
                            on_oversize: Callable[[str, int], None] | None = None):
        keep = THREAD_STATES.keep if self.direct_callbacks else (lambda: None)
        limit = None if max_bytes is None or on_oversize is None else int(max_bytes)

        def listener(sample) -> None:
            keep()  # a Zenoh thread's Python state survives the callback (poricov.runtime.node.thread_state)
            payload = sample.payload
            size = len(payload)
            data = payload.to_bytes() if limit is None or size <= limit else None
            key = str(sample.key_expr)
            att = sample.attachment
            with self._lock:
                self._received += 1
                self._received_bytes += size
                if att is not None:
                    self._count_tag(key, att.to_bytes())
            if data is None:
                on_oversize(key, size)
            else:
                on_bytes(key, data)

        z = self._zenoh
        handler = z.handlers.Callback(listener, indirect=False) if self.direct_callbacks else listener
        origin = z.Locality.ANY if self.local_echo else z.Locality.REMOTE
        return self.session.declare_subscriber(key_expr, handler, allowed_origin=origin)

    def _count_tag(self, key: str, att: bytes) -> None:  # under self._lock
        if not att.startswith(TAG_PREFIX):
            return
        tag = att[len(TAG_PREFIX):len(TAG_PREFIX) + 64].decode("utf-8", "replace")
        per = self._tagged.get(key)
        if per is None or tag not in per:
            if self._n_tagged >= MAX_TAGGED:
                key, tag = "*", "overflow"
                per = self._tagged.setdefault(key, {})
            else:
                self._n_tagged += 1
                per = self._tagged.setdefault(key, {})
        per[tag] = per.get(tag, 0) + 1

    def unsubscribe(self, key_expr: str) -> None:
        self._sub_specs.pop(key_expr, None)
        sub = self._subs.pop(key_expr, None)
        if sub is not None:
            sub.undeclare()

    # -- liveliness -------------------------------------------------------------------------
    def watch_peers(self, swarm: str, on_change: Callable[[int, bool], None], exclude: int | None = None) -> None:
        """on_change(agent_id, alive) for every token under poricov/<swarm>/alive/*, present
        ones included (history=True)."""
        self._watch_specs.append((swarm, on_change, exclude))
        self._liveliness_subs.append(self._declare_watch(swarm, on_change, exclude))

    def _declare_watch(self, swarm: str, on_change: Callable[[int, bool], None], exclude: int | None):
        kind_put = self._zenoh.SampleKind.PUT

        def listener(sample) -> None:
            agent_id = agent_id_of_alive_key(sample.key_expr)
            if agent_id is None or agent_id == exclude:
                return
            on_change(agent_id, sample.kind == kind_put)

        return self.session.liveliness().declare_subscriber(alive_wildcard(swarm), listener, history=True)

    def declare_alive(self, swarm: str, agent_id: int) -> None:
        """Declare our token — after every subscriber, so peers that see us can reach us."""
        self._token_key = alive_key(swarm, agent_id)
        self._token = self.session.liveliness().declare_token(self._token_key)

    def alive_peers(self, swarm: str, timeout: float = 1.0) -> set[int]:
        """Ids whose token exists now (a liveliness query; blocking, never call in a callback)."""
        ids = set()
        for reply in self.session.liveliness().get(alive_wildcard(swarm), timeout=timeout):
            if reply.ok is not None:
                i = agent_id_of_alive_key(reply.ok.key_expr)
                if i is not None:
                    ids.add(i)
        return ids

    # -- re-dialling ------------------------------------------------------------------------
    def lease_s(self, default: float = 10.0) -> float:
        """The link lease of our config (transport/link/tx/lease), in seconds."""
        try:
            return float(json.loads(self._config.get_json("transport/link/tx/lease"))) / 1000.0
        except Exception:  # noqa: BLE001 — unset or unreadable: Zenoh's default
            return default

    def reopen(self, attempts: int = 50) -> None:
        """Close the session and open it again from the same config (the same listen port: it
        is free once closed), re-declaring every subscriber, liveliness watch and our token, in
        that order (DESIGN §4). Never call it from a Zenoh callback."""
        with self._reopen_lock:
            if self._closed:
                return
            old = self.session
            self._undeclare_all()
            try:
                old.close()
            except Exception:  # noqa: BLE001 — it is going anyway
                pass
            for i in range(attempts):
                try:
                    self.session = self._zenoh.open(self._config)
                    break
                except Exception:  # noqa: BLE001 — the port not free yet: try again
                    if i == attempts - 1:
                        raise
                    time.sleep(0.05 * (i + 1))
            self._publishers = {}
            self._subs = {k: self._declare_subscriber(k, *spec) for k, spec in self._sub_specs.items()}
            self._liveliness_subs = [self._declare_watch(*spec) for spec in self._watch_specs]
            if self._token_key is not None:
                self._token = self.session.liveliness().declare_token(self._token_key)
            self.reopened += 1

    def watch_for_stops(self, on_reopen: Callable[[], None] | None = None, gap_s: float | None = None,
                        period_s: float = 0.1) -> None:
        """A thread that re-opens the session (reopen, then on_reopen()) when it finds it did not
        run for gap_s seconds (default 3/4 of the lease: our peers may have let us go) — the
        process was stopped (SIGSTOP … SIGCONT)."""
        if self._stop_watch is not None:
            return
        gap = 0.75 * self.lease_s() if gap_s is None else float(gap_s)

        def run() -> None:
            last = time.monotonic()
            while not self._closed:
                time.sleep(period_s)
                now = time.monotonic()
                if now - last > gap and not self._closed:
                    try:
                        self.reopen()
                    except Exception:  # noqa: BLE001 — closing under us
                        return
                    if on_reopen is not None:
                        on_reopen()
                    now = time.monotonic()
                last = now

        self._stop_watch = threading.Thread(target=run, name="poricov-stop-watch", daemon=True)
        self._stop_watch.start()

    def received_totals(self) -> tuple[int, int]:
        """(samples, payload bytes) received so far: statistics()' two counters alone, cheap
        enough to read every round (poricov.runtime.node.telemetry.CoverWindow)."""
        with self._lock:
            return self._received, self._received_bytes

    def statistics(self) -> LinkStatistics:
        with self._lock:
            return LinkStatistics(self._published, self._published_bytes, self._received, self._received_bytes,
                                  {k: dict(v) for k, v in self._tagged.items()})

    def _undeclare_all(self) -> None:
        """Withdraw the token first (peers see a clean PeerLeft at once), then the rest."""
        if self._token is not None:
            try:
                self._token.undeclare()
            except Exception:
                pass
            self._token = None
        for sub in list(self._subs.values()) + self._liveliness_subs + list(self._publishers.values()):
            try:
                sub.undeclare()
            except Exception:
                pass
        self._subs, self._liveliness_subs, self._publishers = {}, [], {}

    def close(self) -> None:
        """Withdraw the token first (peers see a clean PeerLeft at once), then close."""
        with self._reopen_lock:
            if self._closed:
                return
            self._closed = True
            self._undeclare_all()
            self.session.close()

    def __enter__(self) -> "ZenohLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
