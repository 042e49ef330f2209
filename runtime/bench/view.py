"""`poricov bench-view`: what the live view costs the swarm — `poricov run` of a scenario (the
default one unless given) with `--view` and without, side by side in the same invocation,
alternating (A B B A …) so a drift in the machine's load falls on both; prints each run's swarm
wall time (start to stop, report.json wall_s), cover-phase time, CPU time (the run process and its
agents) and the supervisor's own CPU time (where the view runs: the least noisy measure of what it
takes from the swarm), and the ratios view / none.

With --viewer (the default) a stand-in viewer connects to the live view and subscribes to every
channel, as Foxglove does, so the server really encodes and sends every scene; it counts what it
receives. Each run is a fresh `poricov run` process (--no-mcap: the recording is the same work
for both and not the live view's). Progress on stderr (poricov.runtime.progress; none with
--json): one step per run, the ETA, each run's figures as it ends.
"""
from __future__ import annotations

import argparse
import base64
import json
import os
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

FOXGLOVE_SUBPROTOCOLS = "foxglove.sdk.v1, foxglove.websocket.v1"


class Viewer(threading.Thread):
    """A minimal Foxglove WebSocket client: connects (retrying until the server is up), subscribes
    to every channel advertised, counts messages and bytes per topic until the server goes."""

    def __init__(self, host: str, port: int, connect_timeout: float = 120.0):
        super().__init__(daemon=True, name="viewer")
        self.host, self.port, self.connect_timeout = host, port, connect_timeout
        self.messages: dict[str, int] = {}
        self.bytes = 0
        self.connected = threading.Event()
        self._halt = threading.Event()
        self._topics: dict[int, str] = {}  # subscription id → topic
        self._next_sub = 1

    def stop(self) -> None:
        self._halt.set()

    def run(self) -> None:
        deadline = time.monotonic() + self.connect_timeout
        while not self._halt.is_set() and time.monotonic() < deadline:
            try:
                sock = socket.create_connection((self.host, self.port), timeout=1.0)
            except OSError:
                time.sleep(0.2)
                continue
            try:
                self._session(sock)
            except OSError:
                pass
            finally:
                sock.close()
            return

    def _session(self, sock: socket.socket) -> None:
        key = base64.b64encode(os.urandom(16)).decode()
        sock.sendall((f"GET / HTTP/1.1\r\nHost: {self.host}:{self.port}\r\nUpgrade: websocket\r\n"
                      f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                      f"Sec-WebSocket-Protocol: {FOXGLOVE_SUBPROTOCOLS}\r\n\r\n").encode())
        buf = b""
        while b"\r\n\r\n" not in buf:
            chunk = sock.recv(4096)
            if not chunk:
                return
            buf += chunk
        head, buf = buf.split(b"\r\n\r\n", 1)
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            return
        self.connected.set()
        sock.settimeout(0.5)
        reader = _Frames(sock, buf)
        kind, message = None, b""
        while not self._halt.is_set():
            frame = reader.next()
            if frame is None:
                continue
            if frame is False:
                return
            fin, opcode, payload = frame
            if opcode == 0x8:
                return
            if opcode == 0x9:
                _send(sock, 0xA, payload)
                continue
            if opcode in (0x1, 0x2):
                kind, message = opcode, payload
            elif opcode == 0x0:
                message += payload
            if not fin:
                continue
            if kind == 0x1:
                self._control(sock, json.loads(message))
            elif message[:1] == b"\x01" and len(message) >= 13:
                sub = struct.unpack_from("<I", message, 1)[0]
                topic = self._topics.get(sub, "?")
                self.messages[topic] = self.messages.get(topic, 0) + 1
                self.bytes += len(message)

    def _control(self, sock: socket.socket, msg: dict) -> None:
        if msg.get("op") == "advertise":
            subs = []
            for ch in msg.get("channels", []):
                self._topics[self._next_sub] = ch["topic"]
                subs.append({"id": self._next_sub, "channelId": ch["id"]})
                self._next_sub += 1
            if subs:
                _send(sock, 0x1, json.dumps({"op": "subscribe", "subscriptions": subs}).encode())


class _Frames:
    """Server → client WebSocket frames (unmasked) from a socket with a read timeout."""

    def __init__(self, sock: socket.socket, buf: bytes):
        self.sock, self.buf = sock, buf

    def _need(self, n: int) -> bool:
        while len(self.buf) < n:
            try:
                chunk = self.sock.recv(1 << 16)
            except socket.timeout:
                return False
            if not chunk:
                raise OSError("closed")
            self.buf += chunk
        return True

    def next(self):
        """(fin, opcode, payload), None on a timeout, False once the connection is gone."""
        try:
            if not self._need(2):
                return None
            b0, b1 = self.buf[0], self.buf[1]
            n, head = b1 & 0x7F, 2
            if n == 126:
                while not self._need(4):
                    pass
                n, head = struct.unpack_from(">H", self.buf, 2)[0], 4
            elif n == 127:
                while not self._need(10):
                    pass
                n, head = struct.unpack_from(">Q", self.buf, 2)[0], 10
            while not self._need(head + n):
                pass
        except OSError:
            return False
        payload, self.buf = self.buf[head:head + n], self.buf[head + n:]
        return bool(b0 & 0x80), b0 & 0x0F, payload


def _send(sock: socket.socket, opcode: int, payload: bytes) -> None:
    mask = os.urandom(4)
    n = len(payload)
    head = bytes([0x80 | opcode])
    head += bytes([0x80 | n]) if n < 126 else bytes([0x80 | 126]) + struct.pack(">H", n) if n < 1 << 16 \
        else bytes([0x80 | 127]) + struct.pack(">Q", n)
    sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))


class OwnCpu(threading.Thread):
    """Samples a process's own CPU time (utime + stime of /proc/<pid>/stat, its children not
    counted) every `every` seconds until it is gone: the supervisor's share, where the view runs."""

    def __init__(self, pid: int, every: float = 0.2):
        super().__init__(daemon=True, name="own-cpu")
        self.pid, self.every, self.seconds = pid, every, 0.0
        self.tick = os.sysconf("SC_CLK_TCK")

    def run(self) -> None:
        while True:
            try:
                with open(f"/proc/{self.pid}/stat") as fh:
                    fields = fh.read().rsplit(")", 1)[1].split()
            except OSError:
                return
            if fields[0] == "Z":  # exited, not yet reaped: its last sample stands
                return
            self.seconds = (int(fields[11]) + int(fields[12])) / self.tick
            time.sleep(self.every)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def one_run(out: Path, view: bool, extra: list[str], viewer: bool) -> dict:
    """One `poricov run` process; its swarm and cover-phase wall times (and what a viewer got)."""
    from poricov.runtime.view.history import load_history

    cmd = [sys.executable, "-m", "poricov.runtime.cli", "run", "--out", str(out), "--no-mcap", "--json", *extra]
    client = None
    if view:
        port = _free_port()
        cmd += ["--view", "--view-at", f"127.0.0.1:{port}"]
        if viewer:
            client = Viewer("127.0.0.1", port)
            client.start()
    out.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with open(out.parent / f"{out.name}.stdout", "w+") as so, open(out.parent / f"{out.name}.stderr", "w+") as se:
        p = subprocess.Popen(cmd, stdout=so, stderr=se)
        own = OwnCpu(p.pid)
        own.start()
        _, status, usage = os.wait4(p.pid, 0)  # CPU of the run process and of the agents it reaped
        own.join(1.0)
        wall = time.monotonic() - t0
        p.returncode = os.waitstatus_to_exitcode(status)
        so.seek(0)
        se.seek(0)
        stdout, stderr = so.read(), se.read()
    if client is not None:
        client.stop()
        client.join(5.0)
    if p.returncode != 0 or not stdout.strip():
        raise RuntimeError(f"poricov run {'--view ' if view else ''}failed ({p.returncode}): {stderr[-1500:]}")
    report = json.loads(stdout.strip().splitlines()[-1])
    h = load_history(out, with_world=False)
    row = dict(view=view, process_s=wall, swarm_s=float(report["wall_s"]), cover_s=h.round_t[-1] - h.round_t[0],
               cpu_s=usage.ru_utime + usage.ru_stime, supervisor_cpu_s=own.seconds, rounds=h.rounds,
               outcome=report.get("outcome"))
    if client is not None:
        row.update(viewer_connected=client.connected.is_set(), viewer_messages=sum(client.messages.values()),
                   viewer_scenes=client.messages.get("/S/swarm", 0), viewer_mb=client.bytes / 1e6)
    return row


def main(pairs: int, out: Path, extra: list[str], viewer: bool, as_json: bool) -> int:
    from poricov.runtime.progress import Progress, Steps

    progress = None if as_json else Progress()
    steps = None if progress is None else Steps(progress, "bench-view", 2 * pairs)
    rows = []
    for k in range(pairs):
        for view in ((False, True) if k % 2 == 0 else (True, False)):
            if steps is not None:
                steps.start(f"poricov run {'--view' if view else '(no view)'}, pair {k + 1}/{pairs}",
                            "a viewer on every channel" if view and viewer else "")
            try:
                row = one_run(out / f"{'view' if view else 'none'}-{k}", view, extra, viewer)
            except Exception as exc:
                if steps is not None:
                    steps.end(failure=str(exc))
                raise
            rows.append(row)
            if steps is not None:
                got = (f", viewer got {row['viewer_scenes']} scenes / {row['viewer_messages']} messages "
                       f"({row['viewer_mb']:.1f} MB)") if "viewer_messages" in row else ""
                steps.end(f"swarm {row['swarm_s']:.1f} s, cover {row['cover_s']:.2f} s ({row['rounds']} rounds), "
                          f"process {row['process_s']:.1f} s, CPU {row['cpu_s']:.1f} s "
                          f"(supervisor {row['supervisor_cpu_s']:.2f} s){got}")
    if progress is not None:
        progress.done()

    def mean(view: bool, key: str) -> float:
        v = [r[key] for r in rows if r["view"] is view]
        return sum(v) / len(v)

    summary = {key: dict(none=mean(False, key), view=mean(True, key), ratio=mean(True, key) / mean(False, key))
               for key in ("swarm_s", "cover_s", "process_s", "cpu_s", "supervisor_cpu_s")}
    if as_json:
        print(json.dumps(dict(runs=rows, summary=summary)))
        return 0
    print(f"{'':<16}{'none':>10}{'--view':>10}{'ratio':>9}")
    for key, label in (("swarm_s", "swarm wall s"), ("cover_s", "cover phase s"), ("process_s", "process s"),
                       ("cpu_s", "CPU s (all)"), ("supervisor_cpu_s", "supervisor CPU s")):
        s = summary[key]
        print(f"{label:<16}{s['none']:>10.2f}{s['view']:>10.2f}{s['ratio']:>9.3f}")
    print(f"{pairs} pair(s), alternating; viewer {'connected to every channel' if viewer else 'none'}")
    return 0


def _command(args: argparse.Namespace) -> int:
    extra = [] if args.scenario is None else [args.scenario]
    for o in args.set or []:
        extra += ["--set", o]
    out = Path(args.out) if args.out else Path(os.environ.get("TMPDIR", "/tmp")) / f"poricov-bench-view-{os.getpid()}"
    return main(args.pairs, out, extra, not args.no_viewer, args.json)


def register(sub) -> None:
    """`poricov bench-view`."""
    b = sub.add_parser("bench-view", help="the live view's cost: poricov run with --view and without, side by side")
    b.add_argument("scenario", nargs="?", default=None, help="scenario TOML (default: the paper's)")
    b.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario key (repeatable)")
    b.add_argument("--pairs", type=int, default=2, help="runs with and without the view (alternating)")
    b.add_argument("--no-viewer", action="store_true", help="no client connected to the live view")
    b.add_argument("--out", help="folder of the runs (default: a new one under $TMPDIR)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=_command)
