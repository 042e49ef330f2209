"""Round trip between two processes: raw Zenoh vs. the runtime's driver, measured in one run.

    python -m poricov.runtime.bench.zenoh [--rounds 2000] [--size 200] [--json]

Process B (spawned) serves both paths on one session: a raw pong (z_pong style: the callback
re-publishes) and an agent (Transport → queue → Driver → EchoMachine → codec → put). Process A
(this one) first measures raw ping→pong (z_ping style: put, then recv on a FIFO handler), then
the driver path: its own Driver running PingMachine, so a round includes both ends' callback →
handle → encode → put (inline dispatch, as the agents run while covering: poricov.runtime.node.driver). Prints medians, p90 and the ratio driver/raw
(goal: ≤ 2).
"""
from __future__ import annotations

import os


import argparse  # noqa: E402
import json  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

from poricov.agent.events import CommandReceived  # noqa: E402
from poricov.runtime.bench.echo_core import BlockDone, EchoMachine, Ping, PingMachine, TinyCodec  # noqa: E402
from poricov.runtime.node.driver import Driver  # noqa: E402
from poricov.runtime.node.session import LOOPBACK_CONFIG, ZenohLink, load_config, loopback_endpoint  # noqa: E402
from poricov.runtime.node.transport import Transport  # noqa: E402


def _link(port: int, peer: int) -> ZenohLink:
    return ZenohLink(load_config(LOOPBACK_CONFIG, listen=[loopback_endpoint(port)],
                                 connect=[loopback_endpoint(peer)], multicast=False))


def _agent(link: ZenohLink, machine, swarm: str, agent_id: int) -> tuple[Driver, Transport]:
    tr = Transport(link, TinyCodec, None, swarm=swarm, agent_id=agent_id)
    d = Driver(machine, tr, clock=time.perf_counter, inline=True)  # as the agents cover
    tr.sink = d.offer
    d.bootstrap()
    tr.watch_peers()
    tr.announce()
    return d.start(), tr


def serve(port: int, peer: int, swarm: str, size: int) -> int:
    """Process B: raw pong on <swarm>/raw/ping → raw/pong, and an echo agent (id 1)."""
    link = _link(port, peer)
    try:
        s = link.session
        pong = s.declare_publisher(f"poricov/{swarm}/raw/pong")
        s.declare_subscriber(f"poricov/{swarm}/raw/ping", lambda sample: pong.put(sample.payload))
        driver, _ = _agent(link, EchoMachine(swarm, 1, pad=size), swarm, 1)  # --size is the pad here
        sys.stdout.write("ready\n")
        sys.stdout.flush()
        sys.stdin.readline()  # parent closes stdin (or dies) → we stop
        driver.stop()
    finally:
        link.close()
    return 0


def _summary(rtts: list[float]) -> dict:
    s = sorted(rtts)
    return dict(n=len(s), median_us=1e6 * statistics.median(s), p90_us=1e6 * s[int(0.9 * len(s))],
                min_us=1e6 * s[0], mean_us=1e6 * statistics.fmean(s))


def _pad_for(size: int) -> int:
    """Filler length so that an encoded Ping is `size` bytes."""
    pad = size
    while pad > 0 and len(TinyCodec.encode(Ping(2, 10**6, bytes(pad)))) > size:
        pad -= 1
    return pad


def measure(rounds: int = 2000, size: int = 200, block: int = 100, port: int | None = None,
            interval: float = 0.0, raw_only: bool = False) -> dict:
    """Both measurements against a fresh process B, interleaved in blocks of `block` round trips
    (raw, driver, raw, …) so a loaded machine slows both alike; returns the figures.
    interval: seconds of sleep after each raw round trip (a light probe that can run beside a
    swarm, seeing its load); raw_only: skip the driver path."""
    import threading

    import zenoh

    from poricov.runtime.swarm.supervisor import free_base_port

    base = port if port is not None else free_base_port(2)
    swarm = f"bench{os.getpid()}"
    pad = _pad_for(size)
    child = subprocess.Popen([sys.executable, "-m", "poricov.runtime.bench.zenoh", "--serve", "--port", str(base + 1),
                              "--peer", str(base), "--swarm", swarm, "--size", str(pad)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                             env={**os.environ, "OPENBLAS_NUM_THREADS": "1"}, start_new_session=True)
    try:
        if child.stdout.readline().strip() != "ready":
            raise RuntimeError("bench server did not start")
        link = _link(base, base + 1)
        try:
            payload = TinyCodec.encode(Ping(2, 0, bytes(pad)))
            sub = link.session.declare_subscriber(f"poricov/{swarm}/raw/pong", zenoh.handlers.FifoChannel(1024))
            pub = link.session.declare_publisher(f"poricov/{swarm}/raw/ping")
            deadline = time.monotonic() + 10
            while sub.try_recv() is None:  # until the raw pong path is wired both ways
                if time.monotonic() > deadline:
                    raise RuntimeError("no raw pong within 10 s")
                pub.put(payload)
                time.sleep(0.01)
            time.sleep(0.05)
            while sub.try_recv() is not None:
                pass
            ping = PingMachine(swarm, 2, target=1, pad=pad, auto=False)
            done = threading.Event()
            transport = Transport(link, TinyCodec, None, swarm=swarm, agent_id=2)
            driver = Driver(ping, transport, clock=time.perf_counter, inline=True,
                            action_handlers={BlockDone: lambda _a: done.set()})
            transport.sink = driver.offer
            driver.bootstrap()
            driver.start()

            def driver_block(n: int) -> None:
                done.clear()
                driver.post(CommandReceived(("run", n)))
                if not done.wait(30):
                    raise RuntimeError("driver block did not finish within 30 s")

            def raw_block(n: int, out: list) -> None:
                for _ in range(n):
                    t0 = time.perf_counter()
                    pub.put(payload)
                    sub.recv()
                    out.append(time.perf_counter() - t0)
                    if interval:
                        time.sleep(interval)

            raw: list[float] = []
            if raw_only:
                raw_block(min(block, 20), [])
                raw_block(rounds, raw)
                driver.stop()
                r = _summary(raw)
                return dict(payload_bytes=len(payload), raw=r, interval_s=interval)
            raw_block(block, [])  # warm-up, both paths
            driver_block(block)
            ping.rtts.clear()
            ratios = []
            for _ in range(max(1, rounds // block)):
                r0, d0 = len(raw), len(ping.rtts)
                raw_block(block, raw)
                driver_block(block)
                ratios.append(statistics.median(ping.rtts[d0:]) / statistics.median(raw[r0:]))
            driver.stop()
            stats = driver.statistics()
        finally:
            link.close()
    finally:
        child.stdin.close()
        try:
            child.wait(timeout=10)
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
    r, d = _summary(raw), _summary(ping.rtts)
    return dict(payload_bytes=len(payload), block=block, raw=r, driver=d,
                ratio_median=d["median_us"] / r["median_us"], ratio_blocks_median=statistics.median(ratios),
                overhead_median_us=d["median_us"] - r["median_us"],
                overhead_over_raw=(d["median_us"] - r["median_us"]) / r["median_us"],
                core_handle_us_per_event=1e6 * stats.handle_seconds / max(1, stats.events))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="bench_zenoh", description=__doc__.splitlines()[0])
    p.add_argument("--rounds", type=int, default=2000)
    p.add_argument("--size", type=int, default=200)
    p.add_argument("--json", action="store_true")
    p.add_argument("--interval", type=float, default=0.0, help="sleep after each raw round trip (s)")
    p.add_argument("--raw-only", action="store_true", help="only the raw Zenoh round trips")
    p.add_argument("--serve", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--port", type=int)
    p.add_argument("--peer", type=int)
    p.add_argument("--swarm", default="bench")
    a = p.parse_args(argv)
    if a.serve:
        return serve(a.port, a.peer, a.swarm, a.size)
    res = measure(a.rounds, a.size, port=a.port, interval=a.interval, raw_only=a.raw_only)
    if a.json or a.raw_only:
        print(json.dumps(res))
    else:
        r, d = res["raw"], res["driver"]
        print(f"payload {res['payload_bytes']} B, {r['n']} round trips each, interleaved, two processes on loopback")
        print(f"raw Zenoh   median {r['median_us']:7.1f} µs  p90 {r['p90_us']:7.1f} µs  min {r['min_us']:6.1f} µs")
        print(f"driver      median {d['median_us']:7.1f} µs  p90 {d['p90_us']:7.1f} µs  min {d['min_us']:6.1f} µs")
        print(f"driver/raw  {res['ratio_median']:.2f}× (medians), {res['ratio_blocks_median']:.2f}× (median of "
              f"per-block ratios, blocks of {res['block']})")
        print(f"overhead    {res['overhead_median_us']:.1f} µs per round trip (both ends) = "
              f"{res['overhead_over_raw']:.2f}× raw (goal ≤ 2×); core handle() {res['core_handle_us_per_event']:.1f} µs/event")
    return 0


if __name__ == "__main__":
    sys.exit(main())
