"""The baseline of bench-runtime: the same lockstep rounds over bare Zenoh — no driver, no state
machine, no codec, no Metrics, no supervisor.

    python -m poricov.runtime.bench.raw_lockstep --out DIR --map PATH --world PATH --index I --agents N
                                   --base-port P --rounds R [--timeout S] [--ready-file PATH]

Each of the N processes loads the World the swarm's agents load (the files poricov.runtime.setup.prepare wrote
into DIR), starts from poricov.runtime.sim.simulate's round-0 state (planned_start), and per round t:
  1. publishes (t, ψ_i^t, p̂_i^t) as 36 raw bytes on poricov/raw<P>/<i>;
  2. takes the other agents' round-t values from a Zenoh FIFO channel, received on this thread
     (no Python callback, no queue hand-off);
  3. computes its share of round t with the pure functions AgentMachine._compute_round calls
     (sector workloads, sector labels, agent_motion, partition_step) and goes on to t + 1.
So a round here costs what a round of any lockstep swarm on this machine must cost: the compute,
woken from a wait as the agents' is, plus one bare Zenoh hop. bench-runtime runs this beside the
real swarm; the difference of the two round periods is the runtime's overhead per round.

Start-up is a barrier on the same key: every process repeats a hello carrying how many peers it
has heard from until every peer's hello says it has heard from all (then every route is up).
Prints one JSON line: {"index", "starts": [perf_counter when each round's compute began],
"cpu": [process CPU seconds (every thread) then], "compute": [its thread-CPU seconds], "psi", "p":
the state after the last round}.
"""
from __future__ import annotations

import os


import argparse  # noqa: E402
import json  # noqa: E402
import struct  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

_WIRE = struct.Struct("<iiiddd")  # kind (0 hello, 1 data), sender, round (hello: peers heard), ψ, x, y
HELLO, DATA = 0, 1
HELLO_PERIOD = 0.02


def key_prefix(base_port: int) -> str:
    return f"poricov/raw{int(base_port)}"


def _session(index: int, n: int, base_port: int):
    """The runtime's loopback configuration (deploy/zenoh/loopback.json5): the same transport
    settings as the real swarm; process i listens on base + i and dials the ones before it."""
    import zenoh

    from poricov.runtime.node.session import LOOPBACK_CONFIG, load_config, loopback_config_dict

    o = loopback_config_dict(index, {j: base_port + j for j in range(n)})
    return zenoh.open(load_config(LOOPBACK_CONFIG, **o))


def run(out: str, map_path: str, world_path: str, index: int, n: int, base_port: int, rounds: int,
        timeout: float = 120.0, ready_file: str | None = None) -> dict:
    from poricov.agent.swarm import agent_round
    from poricov.agent.world import COARSE
    from poricov.runtime.setup.prepare import load_prepared
    from poricov.runtime.setup.scenario_file import load_scenario
    from poricov.runtime.sim.simulate import gains_of, planned_start

    # a wedged baseline must not outlive its bench
    threading.Timer(timeout, lambda: os._exit(3)).start()
    scenario = load_scenario(os.path.join(out, "scenario.json"))
    _, world = load_prepared(scenario, map_path, world_path, resolution=COARSE)
    g = gains_of(scenario)
    state, anchor, steps, _ = planned_start(scenario, world)
    if len(state.ids) != n:
        raise SystemExit(f"raw_lockstep: the scenario has {len(state.ids)} agents, --agents says {n}")
    psi_own, p_own = float(state.psi[index]), state.p[index].copy()

    session = _session(index, n, base_port)
    prefix = key_prefix(base_port)
    import zenoh

    # default handler: a FIFO channel; only other sessions' samples (never our own publications)
    sub = session.declare_subscriber(f"{prefix}/*", allowed_origin=zenoh.Locality.REMOTE)
    pub = session.declare_publisher(f"{prefix}/{index}")
    heard: dict[int, int] = {}  # peer → how many peers it has heard from
    inbox: dict[int, dict[int, tuple[float, float, float]]] = {}

    def take(sample) -> None:
        kind, sender, r, psi, x, y = _WIRE.unpack(sample.payload.to_bytes())
        if sender == index:
            return
        if kind == HELLO:
            heard[sender] = max(r, heard.get(sender, 0))
        else:
            inbox.setdefault(r, {})[sender] = (psi, x, y)

    last_hello = 0.0
    while len(heard) < n - 1 or min(heard.values()) < n - 1:
        now = time.monotonic()
        if now - last_hello >= HELLO_PERIOD:
            pub.put(_WIRE.pack(HELLO, index, len(heard), 0.0, 0.0, 0.0))
            last_hello = now
        sample = sub.try_recv()
        if sample is None:
            time.sleep(0.002)
        else:
            take(sample)
    for _ in range(3):  # peers still in the barrier must see that we heard everyone
        pub.put(_WIRE.pack(HELLO, index, n - 1, 0.0, 0.0, 0.0))
    if ready_file:  # bench-runtime waits for it before it alternates the swarms (poricov.runtime.bench.interleave)
        with open(ready_file, "w") as f:
            f.write(str(os.getpid()))

    starts, cpu, compute = [], [], []  # per round: when its compute began, this process's CPU seconds
    # then, and the compute's thread-CPU seconds
    past: tuple = (None, None)
    for t in range(rounds):
        pub.put(_WIRE.pack(DATA, index, t, psi_own, float(p_own[0]), float(p_own[1])))
        box = inbox.setdefault(t, {})
        while len(box) < n - 1:
            take(sub.recv())
        starts.append(time.perf_counter())
        cpu.append(time.process_time())
        c0 = time.thread_time()
        psi = np.array([psi_own if j == index else box[j][0] for j in range(n)])
        p = np.array([p_own if j == index else box[j][1:] for j in range(n)])
        # the momentum update's past: the ring's ψ^{t−1}, m^{t−1} of the round before (none at t = 0)
        mt, new_p, _, _, new_psi = agent_round(world, index, psi, p, g, anchor=anchor if t < steps else None,
                                               psi_prev=past[0], m_prev=past[1])
        past = (psi, np.asarray(mt))
        psi_own, p_own = float(new_psi[index]), np.asarray(new_p, dtype=float)
        compute.append(time.thread_time() - c0)
        del inbox[t]
    pub.put(_WIRE.pack(DATA, index, rounds, psi_own, float(p_own[0]), float(p_own[1])))  # the peers' last round
    time.sleep(0.2)
    session.close()
    return dict(index=index, starts=starts, cpu=cpu, compute=compute, psi=psi_own, p=p_own.tolist())


def write_all(fd: int, data: bytes) -> None:
    """Every byte of data to fd. A pipe holds 64 KiB, and bench-runtime SIGSTOPs/SIGCONTs us
    (poricov.runtime.bench.interleave): a write(2) blocked on a full pipe then returns short, and
    sys.stdout.flush() followed by os._exit lost the rest (a 1,500-round result was cut at 64 KiB)."""
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view):]


def main(argv=None) -> int:
    a = argparse.ArgumentParser(prog="raw_lockstep", description=__doc__.splitlines()[0])
    a.add_argument("--out", required=True)
    a.add_argument("--map", required=True)
    a.add_argument("--world", required=True)
    a.add_argument("--index", type=int, required=True, help="ring index, 0-based")
    a.add_argument("--agents", type=int, required=True)
    a.add_argument("--base-port", type=int, required=True)
    a.add_argument("--rounds", type=int, required=True)
    a.add_argument("--timeout", type=float, default=120.0, help="exit (code 3) after this many seconds whatever happens")
    a.add_argument("--ready-file", default=None, help="write this file once every peer is heard (the rounds begin)")
    o = a.parse_args(argv)
    if not 0 <= o.index < o.agents or o.agents < 2:
        print(f"raw_lockstep: needs --agents ≥ 2 and 0 ≤ --index < --agents (got {o.index}, {o.agents})", file=sys.stderr)
        return 2
    r = run(o.out, o.map, o.world, o.index, o.agents, o.base_port, o.rounds, o.timeout, o.ready_file)
    write_all(1, (json.dumps(r) + "\n").encode())
    os._exit(0)  # the watchdog timer thread must not keep us


if __name__ == "__main__":
    sys.exit(main())
