"""poricov.runtime.swarm.router: a Zenoh router from zenoh-python as a real process (ports 18941–18945).

Two routers linked router ↔ router, one client on each: a put on one side arrives on the other
and liveliness crosses; SIGTERM stops a router with exit 0; a config Zenoh refuses exits 2."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

from tests.paths import REPO
from tests.runtime.test_zenoh_helpers import time_limit, wait_for

CLIENT = REPO / "deploy" / "zenoh" / "client.json5"


def _router(procs, tmp_path, name, listen, connect=()):
    ready = tmp_path / f"{name}.json"
    cmd = [sys.executable, "-m", "poricov.runtime.swarm.router", "--listen", listen, "--ready-file", str(ready)]
    for c in connect:
        cmd += ["--connect", c]
    p = procs.popen(cmd, stdout=open(tmp_path / f"{name}.out", "wb"), stderr=subprocess.STDOUT)
    wait_for(lambda: ready.exists() or p.poll() is not None, 30, f"router {name} ready")
    assert p.poll() is None, (tmp_path / f"{name}.out").read_text()
    return p


def test_two_routers_carry_puts_and_liveliness_between_their_clients(tmp_path, procs):
    import zenoh

    from poricov.runtime.node.session import load_config

    with time_limit(60):
        r1 = _router(procs, tmp_path, "r1", "tcp/127.0.0.1:18941")
        r2 = _router(procs, tmp_path, "r2", "tcp/127.0.0.1:18942", connect=["tcp/127.0.0.1:18941"])
        with zenoh.open(load_config(CLIENT, connect=["tcp/127.0.0.1:18941"])) as c1, \
                zenoh.open(load_config(CLIENT, connect=["tcp/127.0.0.1:18942"])) as c2:
            got, lock = [], threading.Lock()

            def on(sample):
                with lock:
                    got.append(sample.payload.to_bytes())

            sub = c2.declare_subscriber("poricov/rt/agent/*/position", on)
            token = c1.liveliness().declare_token("poricov/rt/alive/1")
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:  # until the routes between the routers exist
                c1.put("poricov/rt/agent/1/position", b"x")
                with lock:
                    if len(got) >= 5:
                        break
                time.sleep(0.05)
            assert len(got) >= 5
            alive = wait_for(lambda: {str(r.ok.key_expr) for r in c2.liveliness().get("poricov/rt/alive/*", timeout=1)
                                      if r.ok is not None}, 20, "the token across the routers")
            assert alive == {"poricov/rt/alive/1"}
            sub.undeclare()
            token.undeclare()
        for r in (r2, r1):
            os.killpg(r.pid, signal.SIGTERM)
            assert r.wait(timeout=15) == 0


def test_a_config_zenoh_refuses_exits_2(tmp_path, procs):
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "router", listen: { endpoints: ["tls/127.0.0.1:18945"] }, transport: { link: { tls: {'
                   f' listen_certificate: "{tmp_path}/missing.pem", listen_private_key: "{tmp_path}/missing.key" }} }} }}')
    with time_limit(60):
        p = procs.popen([sys.executable, "-m", "poricov.runtime.swarm.router", "--config", str(bad)],
                        stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        out, err = p.communicate(timeout=30)
    assert p.returncode == 2 and b"error:" in err
