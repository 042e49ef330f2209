"""A virtual network of K "hosts" in Linux network namespaces, for multi-host tests and real
network faults. Only runtime/ knows about it.

    from poricov.runtime.chaos.netns import VirtualNetwork, capability
    cap = capability()
    if not cap.ok: print(cap.reason)            # exactly why it cannot run here
    with VirtualNetwork(3) as net:               # namespaces pcv<pid>x<n>-h1 … -h3 and -hub
        net.run(1, ["ip", "-br", "addr"])        # a command inside host 1
        p = net.popen(2, [sys.executable, …])    # a process inside host 2
        net.cut(3); …; net.restore(3)            # host 3's cable pulled (link down) and back
        net.partition([[1, 2], [3]]); net.heal() # hosts in different groups cannot talk
        net.rate_limit(2, "1mbit")               # tc tbf on both directions of host 2's link

Layout: one namespace per host with `lo` up and `eth0` = 10.231.0.<h>/24; a hub namespace with a
bridge `br0`; host h's link is a veth pair eth0 (host side) ↔ `h<h>` (hub side, a port of br0).
Every run has its own namespaces (the name carries our pid and a counter), so the same
addresses are reused by every run without collision and nothing touches the root namespace's
interfaces. Partition = the hub-side ports of each group moved onto a bridge of their own (a
real L2 split, not a filter); cut = the hub-side port set down (the host sees NO-CARRIER).

Teardown (context exit, atexit, or teardown()) kills every process still inside our namespaces
and deletes them (deleting the hub deletes every veth pair). Namespaces left by an aborted run
(prefix `pcv`, owner pid dead) are removed by cleanup_stale(), which every new network calls.

Measured on the development machine: veth, bridge, `tc … tbf` work; `tc … netem` does not
(the kernel lacks CONFIG_NET_SCH_NETEM: "Specified qdisc kind is unknown") — capability()
reports it in netem_reason and netem() raises NetemUnavailable with that reason, never a fake.
"""
from __future__ import annotations

import atexit
import itertools
import os
import re
import shutil
import signal
import subprocess
import threading
import time
from dataclasses import dataclass
from typing import Iterable, Sequence

from poricov.runtime.node.procmem import pid_alive

PREFIX = "pcv"
SUBNET = "10.231.0"  # host h is SUBNET.h/24; namespace-local, never routed outside the hub
_NAME_RE = re.compile(rf"^{PREFIX}(\d+)x(\d+)-")
_counter = itertools.count(1)
_live: "set[VirtualNetwork]" = set()
_live_lock = threading.Lock()


class NetnsUnavailable(RuntimeError):
    """Namespaces cannot be made here; str(exc) says exactly why."""


class NetemUnavailable(RuntimeError):
    """`tc … netem` is missing on this kernel (delay/loss cannot be emulated); str(exc) says why."""


@dataclass(frozen=True)
class Capability:
    ok: bool  # namespaces + veth + bridge can be built
    reason: str | None  # why not, when not ok
    tbf: bool = False  # tc tbf rate limiting works
    tbf_reason: str | None = None
    netem: bool = False  # tc netem (delay, loss) works
    netem_reason: str | None = None


def _ip() -> str | None:
    return shutil.which("ip") or next((p for p in ("/usr/sbin/ip", "/sbin/ip") if os.path.exists(p)), None)


def _tc() -> str | None:
    return shutil.which("tc") or next((p for p in ("/usr/sbin/tc", "/sbin/tc") if os.path.exists(p)), None)


def _sh(args: Sequence[str], check: bool = True, timeout: float = 20.0) -> subprocess.CompletedProcess:
    r = subprocess.run(list(args), stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=timeout)
    if check and r.returncode != 0:
        raise RuntimeError(f"`{' '.join(args)}` failed ({r.returncode}): {(r.stderr or r.stdout).strip()}")
    return r


_cap: Capability | None = None
_cap_lock = threading.Lock()


def capability(refresh: bool = False) -> Capability:
    """Probe (once per process) whether a VirtualNetwork can be built, and which tc qdiscs work.

    Builds a throw-away pair of namespaces joined by a veth through a bridge, tries tbf and netem
    on it, and deletes it. Never raises: a failure is described in .reason / .tbf_reason /
    .netem_reason (the first line of the tool's error)."""
    global _cap
    with _cap_lock:
        if _cap is not None and not refresh:
            return _cap
        _cap = _probe()
        return _cap


def _probe() -> Capability:
    if os.name != "posix" or not os.path.exists("/proc/self/ns/net"):
        return Capability(False, "not Linux: network namespaces need /proc/self/ns/net")
    if os.geteuid() != 0:
        return Capability(False, f"not root (euid {os.geteuid()}): `ip netns add` needs CAP_SYS_ADMIN")
    ip, tc = _ip(), _tc()
    if ip is None:
        return Capability(False, "no `ip` binary (iproute2) on PATH")
    tag = f"{PREFIX}{os.getpid()}x0"
    a, b = f"{tag}-probe1", f"{tag}-probe2"
    try:
        for ns in (a, b):
            r = _sh([ip, "netns", "add", ns], check=False)
            if r.returncode != 0:
                return Capability(False, f"`ip netns add` failed: {(r.stderr or r.stdout).strip().splitlines()[0]}")
        steps = [
            [ip, "link", "add", "v0", "netns", a, "type", "veth", "peer", "name", "v1", "netns", b],
            [ip, "-n", b, "link", "add", "br0", "type", "bridge"],
            [ip, "-n", b, "link", "set", "v1", "master", "br0"],
            [ip, "-n", a, "link", "set", "v0", "up"],
        ]
        for s in steps:
            r = _sh(s, check=False)
            if r.returncode != 0:
                what = "veth pair" if "veth" in s else "bridge"
                return Capability(False, f"cannot make a {what}: `{' '.join(s[1:])}`: "
                                         f"{(r.stderr or r.stdout).strip().splitlines()[0]}")
        tbf = netem = False
        tbf_reason = netem_reason = "no `tc` binary (iproute2) on PATH"
        if tc is not None:
            r = _sh([ip, "netns", "exec", a, tc, "qdisc", "add", "dev", "v0", "root", "tbf", "rate", "1mbit",
                     "burst", "32kbit", "latency", "50ms"], check=False)
            tbf, tbf_reason = r.returncode == 0, None if r.returncode == 0 else _first(r)
            _sh([ip, "netns", "exec", a, tc, "qdisc", "del", "dev", "v0", "root"], check=False)
            r = _sh([ip, "netns", "exec", a, tc, "qdisc", "add", "dev", "v0", "root", "netem", "delay", "1ms"],
                    check=False)
            netem = r.returncode == 0
            netem_reason = None if netem else (
                f"tc netem is not available: {_first(r)!r} — the kernel lacks sch_netem "
                f"(CONFIG_NET_SCH_NETEM), so delay/loss cannot be emulated on this machine")
        return Capability(True, None, tbf, tbf_reason, netem, netem_reason)
    finally:
        for ns in (a, b):
            _sh([ip, "netns", "del", ns], check=False)


def _first(r: subprocess.CompletedProcess) -> str:
    lines = (r.stderr or r.stdout or "").strip().splitlines()
    return lines[0] if lines else f"exit {r.returncode}"


def require() -> Capability:
    """capability(), raising NetnsUnavailable with the reason when namespaces cannot be made."""
    cap = capability()
    if not cap.ok:
        raise NetnsUnavailable(cap.reason)
    return cap


# -- namespaces of this prefix -------------------------------------------------------------------
def our_namespaces() -> list[str]:
    """Every namespace named with our prefix (any run, live or stale)."""
    ip = _ip()
    if ip is None:
        return []
    r = _sh([ip, "netns", "list"], check=False)
    names = [line.split()[0] for line in r.stdout.splitlines() if line.strip()]
    return [n for n in names if _NAME_RE.match(n)]


def ns_pids(ns: str) -> list[int]:
    r = _sh([_ip() or "ip", "netns", "pids", ns], check=False)
    return [int(x) for x in r.stdout.split() if x.isdigit()]


def delete_namespace(ns: str, kill_timeout: float = 3.0) -> None:
    """SIGKILL every process inside `ns` (a process keeps a namespace alive), then delete it."""
    deadline = time.monotonic() + kill_timeout
    while True:
        pids = [p for p in ns_pids(ns) if p != os.getpid()]
        if not pids or time.monotonic() > deadline:
            break
        for p in pids:
            try:
                os.kill(p, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.05)
    _sh([_ip() or "ip", "netns", "del", ns], check=False)


def cleanup_stale() -> list[str]:
    """Delete namespaces of our prefix whose owning process (the pid in the name) is gone —
    leftovers of an aborted run. Returns the names deleted."""
    gone = []
    for ns in our_namespaces():
        m = _NAME_RE.match(ns)
        if m and not pid_alive(int(m.group(1))):
            delete_namespace(ns)
            gone.append(ns)
    return gone


@atexit.register
def _teardown_all() -> None:
    with _live_lock:
        nets = list(_live)
    for n in nets:
        n.teardown()


# -- the network --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Host:
    index: int  # 1-based
    ns: str  # namespace name
    address: str  # eth0's IPv4 address
    port: str  # the hub-side veth (a port of the hub's bridge)


class VirtualNetwork:
    """K hosts in namespaces joined by veth links to a bridge in a hub namespace (module docstring).

    Hosts are numbered 1 … K; methods take a host number. Use as a context manager (or call
    build()/teardown()); teardown is idempotent and also runs at interpreter exit."""

    def __init__(self, hosts: int, *, subnet: str = SUBNET, tag: str | None = None):
        if not 1 <= int(hosts) <= 200:
            raise ValueError(f"hosts must be 1 … 200, got {hosts}")
        self.k = int(hosts)
        self.subnet = subnet
        self.tag = tag or f"{PREFIX}{os.getpid()}x{next(_counter)}"
        if not _NAME_RE.match(self.tag + "-"):
            raise ValueError(f"tag must look like {PREFIX}<pid>x<n>, got {self.tag!r}")
        self.hub = f"{self.tag}-hub"
        self.hosts = {h: Host(h, f"{self.tag}-h{h}", f"{subnet}.{h}", f"h{h}") for h in range(1, self.k + 1)}
        self.built = False
        self._torn = False
        self._groups = 0
        self._ip = _ip() or "ip"
        self._tc = _tc() or "tc"

    # -- build / teardown -----------------------------------------------------------------------
    def build(self) -> "VirtualNetwork":
        require()
        cleanup_stale()
        with _live_lock:
            _live.add(self)
        ip = self._ip
        try:
            _sh([ip, "netns", "add", self.hub])
            self.built = True
            _sh([ip, "-n", self.hub, "link", "set", "lo", "up"])
            _sh([ip, "-n", self.hub, "link", "add", "br0", "type", "bridge"])
            _sh([ip, "-n", self.hub, "link", "set", "br0", "up"])
            for h in self.hosts.values():
                _sh([ip, "netns", "add", h.ns])
                _sh([ip, "-n", h.ns, "link", "set", "lo", "up"])
                _sh([ip, "link", "add", "eth0", "netns", h.ns, "type", "veth", "peer", "name", h.port,
                     "netns", self.hub])
                _sh([ip, "-n", self.hub, "link", "set", h.port, "master", "br0"])
                _sh([ip, "-n", self.hub, "link", "set", h.port, "up"])
                _sh([ip, "-n", h.ns, "addr", "add", f"{h.address}/24", "dev", "eth0"])
                _sh([ip, "-n", h.ns, "link", "set", "eth0", "up"])
        except BaseException:
            self.teardown()
            raise
        return self

    def teardown(self) -> None:
        """Kill what runs inside our namespaces and delete them. Idempotent."""
        if self._torn:
            return
        self._torn = True
        with _live_lock:
            _live.discard(self)
        for h in self.hosts.values():
            delete_namespace(h.ns)
        delete_namespace(self.hub)

    def __enter__(self) -> "VirtualNetwork":
        return self.build()

    def __exit__(self, *exc) -> None:
        self.teardown()

    def namespaces(self) -> list[str]:
        return [self.hub] + [h.ns for h in self.hosts.values()]

    # -- running things inside a host -----------------------------------------------------------
    def host(self, h: int) -> Host:
        try:
            return self.hosts[int(h)]
        except KeyError:
            raise ValueError(f"no host {h}: hosts are 1 … {self.k}") from None

    def prefix(self, h: int) -> list[str]:
        """The command prefix that runs a program inside host h: ip netns exec <ns>."""
        return [self._ip, "netns", "exec", self.host(h).ns]

    def run(self, h: int, cmd: Sequence[str], check: bool = True, timeout: float = 30.0) -> subprocess.CompletedProcess:
        """Run cmd inside host h to completion (text output captured)."""
        return _sh(self.prefix(h) + list(cmd), check=check, timeout=timeout)

    def popen(self, h: int, cmd: Sequence[str], **kw) -> subprocess.Popen:
        """Start cmd inside host h (ip netns exec execs it: the Popen pid is the program's)."""
        kw.setdefault("stdin", subprocess.DEVNULL)
        return subprocess.Popen(self.prefix(h) + list(cmd), **kw)

    def address(self, h: int) -> str:
        return self.host(h).address

    # -- faults --------------------------------------------------------------------------------
    def cut(self, h: int) -> None:
        """Pull host h's cable: its hub-side port down (the host's eth0 loses carrier)."""
        _sh([self._ip, "-n", self.hub, "link", "set", self.host(h).port, "down"])

    def restore(self, h: int) -> None:
        """Plug host h's cable back in."""
        _sh([self._ip, "-n", self.hub, "link", "set", self.host(h).port, "up"])

    def link_up(self, h: int) -> bool:
        r = _sh([self._ip, "-n", self.hub, "-o", "link", "show", self.host(h).port])
        return "state UP" in r.stdout or ",UP" in r.stdout.split(">")[0]

    def partition(self, groups: Iterable[Iterable[int]]) -> None:
        """Split the network: each group's hub ports on a bridge of its own, so a host reaches only
        the hosts of its group. Hosts in no group keep br0 (together, apart from every group)."""
        groups = [[self.host(h).index for h in g] for g in groups]
        seen = [h for g in groups for h in g]
        if len(seen) != len(set(seen)):
            raise ValueError(f"a host is in two groups: {groups}")
        self.heal()
        for gi, g in enumerate(groups, start=1):
            br = f"brg{gi}"
            if gi > self._groups:
                _sh([self._ip, "-n", self.hub, "link", "add", br, "type", "bridge"])
                _sh([self._ip, "-n", self.hub, "link", "set", br, "up"])
                self._groups = gi
            for h in g:
                _sh([self._ip, "-n", self.hub, "link", "set", self.host(h).port, "master", br])

    def heal(self) -> None:
        """Undo partition(): every hub port back on br0."""
        for h in self.hosts.values():
            _sh([self._ip, "-n", self.hub, "link", "set", h.port, "master", "br0"])

    def bridge_of(self, h: int) -> str | None:
        r = _sh([self._ip, "-n", self.hub, "-o", "link", "show", self.host(h).port])
        m = re.search(r" master (\S+)", r.stdout)
        return m.group(1) if m else None

    def rate_limit(self, h: int, rate: str = "1mbit", burst: str = "32kbit", latency: str = "50ms") -> None:
        """tc tbf on host h's link, both directions (host eth0 egress, hub port egress)."""
        cap = capability()
        if not cap.tbf:
            raise RuntimeError(f"tc tbf is not available: {cap.tbf_reason}")
        if tc_bytes(burst) < MTU_FRAME:
            # measured: a bucket smaller than one frame drops every full-size packet for good
            raise ValueError(f"tbf burst {burst!r} = {tc_bytes(burst):.0f} bytes cannot hold one {MTU_FRAME}-byte "
                             f"frame: every full-size packet would be dropped; use ≥ 16kbit")
        args = ["tbf", "rate", rate, "burst", burst, "latency", latency]
        self._qdisc(h, args)

    def netem(self, h: int, *, delay_ms: float = 0.0, jitter_ms: float = 0.0, loss_pct: float = 0.0) -> None:
        """tc netem (delay ± jitter, loss) on host h's link, both directions. Raises
        NetemUnavailable (with the kernel's reason) where netem is missing — never emulated."""
        cap = capability()
        if not cap.netem:
            raise NetemUnavailable(cap.netem_reason or "tc netem is not available")
        args = ["netem"]
        if delay_ms or jitter_ms:
            args += ["delay", f"{delay_ms}ms"] + ([f"{jitter_ms}ms"] if jitter_ms else [])
        if loss_pct:
            args += ["loss", f"{loss_pct}%"]
        self._qdisc(h, args)

    def clear_qdisc(self, h: int) -> None:
        """Remove tbf/netem from host h's link (both directions)."""
        host = self.host(h)
        _sh(self.prefix(h) + [self._tc, "qdisc", "del", "dev", "eth0", "root"], check=False)
        _sh([self._ip, "netns", "exec", self.hub, self._tc, "qdisc", "del", "dev", host.port, "root"], check=False)

    def qdisc(self, h: int) -> str:
        """`tc qdisc show dev eth0` inside host h (what is applied on its egress)."""
        return _sh(self.prefix(h) + [self._tc, "qdisc", "show", "dev", "eth0"]).stdout

    def qdisc_stats(self, h: int) -> dict[str, dict]:
        """Counters of the root qdisc on host h's link: {"egress": host eth0, "ingress": hub port}
        each {kind, sent_bytes, packets, dropped, overlimits} (from `tc -s qdisc show`)."""
        host = self.host(h)
        out = {}
        for side, cmd in (("egress", self.prefix(h) + [self._tc, "-s", "qdisc", "show", "dev", "eth0"]),
                          ("ingress", [self._ip, "netns", "exec", self.hub, self._tc, "-s", "qdisc", "show", "dev",
                                       host.port])):
            text = _sh(cmd).stdout
            m = re.search(r"qdisc (\S+) .*?Sent (\d+) bytes (\d+) pkt \(dropped (\d+), overlimits (\d+)", text, re.S)
            out[side] = {} if m is None else dict(kind=m.group(1), sent_bytes=int(m.group(2)), packets=int(m.group(3)),
                                                  dropped=int(m.group(4)), overlimits=int(m.group(5)))
        return out

    def _qdisc(self, h: int, args: list[str]) -> None:
        host = self.host(h)
        _sh(self.prefix(h) + [self._tc, "qdisc", "replace", "dev", "eth0", "root"] + args)
        _sh([self._ip, "netns", "exec", self.hub, self._tc, "qdisc", "replace", "dev", host.port, "root"] + args)


MTU_FRAME = 1514  # bytes of a full-size Ethernet frame on the veth links (MTU 1500 + header)
_TC_UNITS = {"": 1, "b": 1, "k": 1024, "kb": 1024, "kbit": 128, "m": 1 << 20, "mb": 1 << 20, "mbit": 1 << 17,
             "g": 1 << 30, "gb": 1 << 30, "gbit": 1 << 27, "bit": 1 / 8}


def tc_bytes(size: str) -> float:
    """A tc size ("32kbit", "4kb", "1500") in bytes (tc's units: k = 1024, …bit = /8)."""
    m = re.fullmatch(r"\s*([0-9.]+)\s*([a-zA-Z]*)\s*", str(size))
    if m is None or m.group(2).lower() not in _TC_UNITS:
        raise ValueError(f"not a tc size: {size!r}")
    return float(m.group(1)) * _TC_UNITS[m.group(2).lower()]


def skip_reason() -> str | None:
    """None when a VirtualNetwork can be built here, else the reason (for pytest.skip)."""
    cap = capability()
    return None if cap.ok else f"network namespaces unavailable: {cap.reason}"
