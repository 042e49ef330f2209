"""A Zenoh router from zenoh-python: `poricov router [--config FILE]` (no zenohd binary needed).

    python -m poricov.runtime.swarm.router [--config FILE] [--listen EP]... [--connect EP]... [--ready-file F]

The config (default deploy/zenoh/router.json5: tcp/0.0.0.0:7447, multicast scouting on) is
opened with `mode` forced to "router". Routers link hosts: agents on a host are peers (or
clients) of their host's router, routers connect to each other (router ↔ router, connect
endpoints) — deploy/README.md has the layouts; secure mode (mutual TLS + access control) is a
config written by deploy/certs.sh. The router runs until SIGTERM/SIGINT, then closes its
session (exit 0); a config Zenoh refuses (a bad key, a certificate file missing, a listen port
in use) prints one `error: …` line and exits 2.

Once open it prints one line `router <zid> listening on <locators>` (flushed) and, with
--ready-file, writes the same as JSON {"zid", "locators", "pid"} — what tests and scripts wait on.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import threading
from pathlib import Path
from typing import Sequence

from poricov.runtime.node.session import DEPLOY_ZENOH

ROUTER_CONFIG = DEPLOY_ZENOH / "router.json5"
EXIT_BAD_CONFIG = 2


def router_config(config_path: str | Path | None = None, *, listen: Sequence[str] | None = None,
                  connect: Sequence[str] | None = None, extra: dict | None = None):
    """The zenoh.Config of a router: the file (default deploy/zenoh/router.json5), mode=router,
    endpoint overrides. Values go through Config.insert_json5 as JSON text (DESIGN §4)."""
    from poricov.runtime.node.session import load_config

    return load_config(config_path if config_path is not None else ROUTER_CONFIG, mode="router",
                       listen=listen, connect=connect, extra=extra)


def main(config_path: str | Path | None = None, *, listen: Sequence[str] | None = None,
         connect: Sequence[str] | None = None, ready_file: str | Path | None = None,
         stop: threading.Event | None = None) -> int:
    """Run a router until SIGTERM/SIGINT (or `stop` is set). Returns the exit code.

    Installs signal handlers only when called on the main thread. Never call it in a process
    that will fork afterwards (DESIGN §4: no session before fork).
    """
    import zenoh

    stop = stop if stop is not None else threading.Event()
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda _s, _f: stop.set())
    try:
        conf = router_config(config_path, listen=listen, connect=connect)
        session = zenoh.open(conf)
    except Exception as exc:  # noqa: BLE001 — zenoh raises ZError (config, TLS files, bind)
        print(f"error: cannot start the router from {config_path or ROUTER_CONFIG}: {exc}", file=sys.stderr)
        return EXIT_BAD_CONFIG
    try:
        info = session.info
        zid = str(info.zid())
        locators = [str(x) for x in json.loads(conf.get_json("listen/endpoints")) or []]
        print(f"router {zid} listening on {', '.join(locators)}", flush=True)
        if ready_file is not None:
            tmp = Path(str(ready_file) + ".tmp")
            tmp.write_text(json.dumps({"zid": zid, "locators": locators, "pid": os.getpid()}))
            tmp.replace(ready_file)  # atomic: a reader never sees half a file
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
    return 0


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default=None,
                   help="Zenoh JSON5 config (default deploy/zenoh/router.json5); mode is forced to router")
    p.add_argument("--listen", action="append", default=None, metavar="ENDPOINT", help="override listen endpoints")
    p.add_argument("--connect", action="append", default=None, metavar="ENDPOINT",
                   help="override connect endpoints (other routers)")
    p.add_argument("--ready-file", default=None, help="write {zid, locators, pid} as JSON here once listening")


def _command(a: argparse.Namespace) -> int:
    return main(a.config, listen=a.listen, connect=a.connect, ready_file=a.ready_file)


def register(sub) -> None:
    """`poricov router`."""
    p = sub.add_parser("router", help="a Zenoh router from zenoh-python (several hosts, secure mode: deploy/README.md)")
    _add_arguments(p)
    p.set_defaults(func=_command)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="poricov router", description="a Zenoh router (zenoh-python, no zenohd)")
    _add_arguments(p)
    return p


def cli(argv: Sequence[str] | None = None) -> int:
    return _command(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(cli())
