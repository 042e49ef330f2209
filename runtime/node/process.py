"""One agent as one OS process: Zenoh link → transport → driver → agent core, until stopped.

    python -m poricov.runtime.node.process --scenario FILE --swarm ID --id I [--zenoh-config FILE]
                                    [--out DIR] [--listen EP]... [--connect EP]...
                                    [--machine MODULE:FACTORY] [--option KEY=VALUE]...

Start-up order matters: the core's first subscriptions, then the liveliness subscriber, then
our own token (peers that see us can already reach us). SIGTERM/SIGINT stop it cleanly: the
token is withdrawn (peers get PeerLeft at once), the session closed, agent.json written. The
run directory (--out) gets events.jsonl as the agent runs, so a SIGKILL loses only the end.
"""
from __future__ import annotations

import os


import argparse  # noqa: E402
import importlib  # noqa: E402
import signal  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import traceback  # noqa: E402
from dataclasses import asdict, dataclass, field  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any, Callable, Sequence  # noqa: E402

from poricov.agent.events import Crash, DriveBody, Publish, Reconnect  # noqa: E402
from poricov.protocol.messages import Metrics, PartitionState, Position  # noqa: E402

DEFAULT_MACHINE = "poricov.runtime.node.process:core_machine"


@dataclass
class AgentContext:
    """What a machine factory gets: who the agent is and where it writes."""

    scenario_path: str | None
    swarm: str
    agent_id: int
    out: Path
    options: dict[str, str] = field(default_factory=dict)
    recorder: Any = None
    cmap: Any = None  # the agent's ConformalMap once its map phase built it (a ROS 2 robot's map frame needs τ)


def core_machine(ctx: AgentContext):
    """The real agent core (poricov.agent.machine.AgentMachine): the product path of `poricov run/agent`.

    Options: lockstep=1|0 (default 1), round_period=S (async), wait_for_start=0|1, join=0|1 (join a
    covering swarm: a restart or a new id, poricov.agent.machine's join phase), and the map:
      map_source=patches   (the default unless map=PATH is given) the agents compute τ between
                           them by the patch pipeline (poricov.agent.patch_map_phase.PatchMapPhase);
                           the World of the agreed τ is built once per swarm in cache=DIR
                           (default <out>/world-cache; poricov.runtime.setup.prepare.world_cache), its
                           distance table's rows divided between the agents (world_share=0:
                           the first agent builds it alone), and memory-mapped by every agent;
                           map_resend=S the re-send period;
      map_source=reference (or map=PATH) the reference map:
      map=PATH world=PATH  the reference map and World that `poricov run` prepared once for the
                           whole swarm (poricov.runtime.setup.prepare.prepare_run); loaded in the map phase
                           (the distance table memory-mapped, shared by every agent);
      map=PATH alone       the map is loaded, the World built here;
      neither              (an agent started by hand) the agent maps the surface and builds the
                           World itself (poricov.runtime.setup.prepare.prepare), ~10–60 s;
      resolution=default|coarse|q,g,l  the World's resolution when it is built here (a world
                           file carries its own and is refused for another scenario).
    Every reference way yields the same World for the same scenario; the patches way yields
    the World of run_pipeline's τ (`poricov simulate --map-source patches`).
    ros2=NAMESPACE (and the ros2_* options of poricov.runtime.ros2.agent_body.ros2_body_from_options):
    the agent's body is that ROS 2 robot (config.external_body).
    """
    from poricov.agent.machine import AgentConfig, AgentMachine
    from poricov.agent.map_phase import MapResult
    from poricov.runtime.setup.scenario_file import load_scenario

    o = ctx.options

    def build_map(scenario):
        from poricov.mapper.inverse import InverseMap
        from poricov.runtime.setup.prepare import load_prepared, prepare, resolution_from_option

        t0 = time.monotonic()
        resolution = resolution_from_option(o.get("resolution"))
        if o.get("map"):
            cmap, world = load_prepared(scenario, o["map"], o.get("world") or None, resolution=resolution)
            how = "loaded" if o.get("world") else "map loaded, world built"
        else:
            cmap, world = prepare(scenario, resolution=resolution)
            how = "built"
        ctx.cmap = cmap
        if ctx.recorder is not None:
            ctx.recorder.event("map_ready", how=how, seconds=time.monotonic() - t0, map=o.get("map"),
                               world=o.get("world"))
        return MapResult(world, InverseMap(cmap.mesh, cmap.W).to_surface)

    source = o.get("map_source") or ("reference" if o.get("map") else "patches")
    if source not in ("patches", "reference"):
        raise ValueError(f"map_source={source!r}: use patches or reference.")
    map_kw = dict(map_builder=build_map) if source == "reference" else dict(map_phase=_patch_map_phase(ctx))
    config = AgentConfig(agent_id=ctx.agent_id, swarm=ctx.swarm, scenario=load_scenario(ctx.scenario_path),
                         **map_kw, lockstep=o.get("lockstep", "1") not in ("0", "false"),
                         round_period=float(o.get("round_period", 0.05)),
                         wait_for_start=o.get("wait_for_start", "0") in ("1", "true"),
                         join=o.get("join", "0") in ("1", "true"),
                         external_body=bool(o.get("ros2")) or o.get("external_body", "0") in ("1", "true"))
    return AgentMachine(config)


def published_round(actions) -> int | None:
    """The round of the PartitionState among `actions` (the driver times those events: the core's
    round computation and its publishing, per round — bench-runtime reads them from agent.json)."""
    for a in actions:
        m = getattr(a, "message", None)
        if isinstance(m, PartitionState):
            return getattr(getattr(m, "env", None), "round", None)
    return None


def _patch_map_phase(ctx: AgentContext):
    """PatchMapPhase with the runtime's I/O: the scenario's mesh, and the World of the agreed τ
    from the swarm's content-addressed cache (poricov.runtime.setup.prepare.world_cache). Records map_ready
    with the map phase's figures (rounds, messages, payload bytes, seconds)."""
    from poricov.agent.map_phase import MapResult
    from poricov.agent.patch_map_phase import PatchMapPhase
    from poricov.mapper.inverse import InverseMap
    from poricov.runtime.setup.prepare import resolution_from_option, scenario_mesh, world_cache

    o = ctx.options
    t: dict[str, float] = {}

    def load_mesh(scenario):
        t["begin"] = time.monotonic()
        return scenario_mesh(scenario)

    def build(scenario, cmap, stats):
        t_tau = time.monotonic()
        cache = o.get("cache") or str(ctx.out / "world-cache")
        share = None if o.get("world_share", "1") in ("0", "false") else (ctx.agent_id - 1, scenario.agents)
        world, info = world_cache(scenario, cmap, cache, resolution_from_option(o.get("resolution")), share=share)
        ctx.cmap = cmap
        if ctx.recorder is not None:
            ctx.recorder.event("map_ready", how="patches", map_source="patches", seconds=time.monotonic() - t["begin"],
                               map_s=t_tau - t["begin"], world_s=time.monotonic() - t_tau, rounds=stats.rounds,
                               messages=stats.messages, bytes=stats.bytes, resends=stats.resends, replies=stats.replies,
                               restarts=stats.restarts, attempt=stats.attempt, adopted_final=stats.adopted_final,
                               digest=info["digest"], world_dir=info["path"], world_how=info["how"],
                               world_rows=info["rows"])
        return MapResult(world, InverseMap(cmap.mesh, cmap.W).to_surface)

    return PatchMapPhase(load_mesh, build, resend_period=float(o.get("map_resend", 0.5)))


class InjectedCrash(RuntimeError):
    """A "crash" fault: the core asked to fail (poricov.agent.events.Crash); raised in the driver."""


def _crash(action) -> None:
    raise InjectedCrash(getattr(action, "reason", "injected crash"))


def is_metrics(action) -> bool:
    """A Publish of Metrics: only the supervisor/recorder reads it, so the driver sends the
    round's PartitionState/Position (what peers wait for) first."""
    return isinstance(getattr(action, "message", None), Metrics)


def is_round_data(action) -> bool:
    """A Publish of a round's PartitionState or Position: what the peers wait for. It may go
    ahead of a Metrics right before it — nothing else is reordered (a departure notice after a
    round's Metrics still follows it: the supervisor kills a parked agent on the others' rounds)."""
    return isinstance(getattr(action, "message", None), (PartitionState, Position))


def inline_while_covering(core) -> Callable[[Any], bool]:
    """The driver's inline predicate: only while the core covers (its per-event work is one round,
    ~1 ms), never in the map phase, whose World build (seconds) must not hold a Zenoh thread —
    that thread also reads the link's keep-alives. A core without phases never goes inline."""
    return lambda _event: getattr(core, "state", None) == "cover"


def resolve_factory(spec: str) -> Callable[[AgentContext], Any]:
    mod, _, name = spec.partition(":")
    if not name:
        raise ValueError(f"--machine wants MODULE:FACTORY, got {spec!r}")
    return getattr(importlib.import_module(mod), name)


def run_agent(*, swarm: str, agent_id: int, scenario_path: str | None = None,
              zenoh_config: str | None = None, out: str | Path | None = None,
              listen: Sequence[str] | None = None, connect: Sequence[str] | None = None,
              machine: str = DEFAULT_MACHINE, options: dict[str, str] | None = None,
              tick_interval: float | None = None, install_signals: bool = True) -> int:
    """Run one agent until its core stops it, SIGTERM/SIGINT, or a crash. Returns an exit code
    (0 clean, 1 core crashed). This is `poricov agent`.

    options go to the machine factory, and inline_dispatch=0|1 (default 1: while the core covers,
    an event that finds the driver idle is handled on the Zenoh thread that delivered it;
    poricov.runtime.node.driver, inline_while_covering), metrics_live=S: publish a round's Metrics row live at
    most every S seconds (default 0.02; every row goes to <out>/rows.msgpack; 0: every row live —
    for a supervisor that cannot read <out>; poricov.runtime.node.telemetry), direct_callbacks=0|1
    (default 1: subscribers run on Zenoh's receiving threads; poricov.runtime.node.session.ZenohLink,
    loopback_crowded)."""
    from poricov.protocol import codec as protocol_codec
    from poricov.runtime.node.driver import Driver
    from poricov.runtime.node.recorder import Recorder
    from poricov.runtime.node.telemetry import LIVE_PERIOD_DEFAULT, ROWS_FILE, CoverWindow, RowLog, RowPublisher
    from poricov.runtime.node.transport import Transport
    from poricov.runtime.node.session import ZenohLink, load_config

    out = Path(out if out is not None else f"runs/agent-{swarm}-{agent_id}")
    rec = Recorder(out, source=f"agent-{agent_id}")
    rec.event("starting", pid=os.getpid(), swarm=swarm, agent_id=agent_id, machine=machine,
              scenario=scenario_path, zenoh_config=zenoh_config)
    ctx = AgentContext(scenario_path, swarm, agent_id, out, dict(options or {}), rec)
    core = resolve_factory(machine)(ctx)
    codec = getattr(core, "codec", None) or protocol_codec

    direct = ctx.options.get("direct_callbacks")
    link = ZenohLink(load_config(zenoh_config, listen=listen, connect=connect),
                     direct_callbacks=None if direct is None else direct not in ("0", "false"))
    driver: Driver | None = None
    transport = None
    robot = None
    rows = None
    code = 0
    t_start = time.monotonic()
    try:
        transport = Transport(link, codec, None, swarm=swarm, agent_id=agent_id)
        driver = Driver(core, transport, recorder=rec, tick_interval=tick_interval,
                        action_handlers={Crash: _crash, Reconnect: transport.reconnect}, round_of=published_round,
                        defer=is_metrics, overtake=is_round_data,
                        inline=inline_while_covering(core) if ctx.options.get("inline_dispatch", "1") not in ("0", "false") else False)
        transport.sink = driver.offer  # Zenoh callbacks → the core when it is idle, else the driver's queue
        rows = RowPublisher(transport.publish, RowLog(out / ROWS_FILE), agent_id,
                            float(ctx.options.get("metrics_live", LIVE_PERIOD_DEFAULT)),
                            window=CoverWindow(transport.received_counters))
        driver.set_handler(Publish, rows)  # round rows to our run directory (poricov.runtime.node.telemetry)
        if ctx.options.get("ros2"):  # the body is a ROS 2 robot: its poses in, each round's command out
            from poricov.runtime.ros2.agent_body import ros2_body_from_options

            robot = ros2_body_from_options(ctx.options, driver.post, lambda: ctx.cmap,
                                           getattr(getattr(core, "scenario", None), "body", None))
            driver.set_handler(DriveBody, robot.drive)
            rec.event("ros2_robot", namespace=ctx.options["ros2"], pose_key=robot.link.pose_key,
                      cmd_key=robot.link.cmd_key, frame=robot.frame.name, time_scale=robot.time_scale)
        if install_signals:
            def on_signal(signum, _frame):
                rec.event("signal", signum=signum)
                driver.stop(timeout=0)
            signal.signal(signal.SIGTERM, on_signal)
            signal.signal(signal.SIGINT, on_signal)
        driver.bootstrap()  # core's subscriptions first …
        transport.listen_for_fault_settings()
        transport.watch_peers()  # … then peers (history: the ones already there) …
        transport.announce()  # … then our own token.
        rec.event("alive", seconds=time.monotonic() - t_start)
        driver.start()
        if robot is not None:
            robot.start()
        while driver.running:  # the main thread stays free for signal handlers
            driver._thread.join(0.2)
        driver.join()
    except Exception as exc:  # noqa: BLE001 — a crash is recorded, then reported by the exit code
        code = 1
        rec.event("crash", error=repr(exc), traceback=traceback.format_exc())
        traceback.print_exc(file=sys.stderr)
    finally:
        from poricov.runtime.node.procmem import proc_memory

        summary = dict(agent_id=agent_id, pid=os.getpid(), exit_code=code, seconds=time.monotonic() - t_start,
                       memory=proc_memory())
        if transport is not None:
            summary["transport"] = asdict(transport.statistics())
            transport.close()
        else:
            link.close()
        if driver is not None:
            summary["driver"] = asdict(driver.statistics())
        if robot is not None:
            summary["robot"] = robot.statistics()
            try:
                robot.close()
            except Exception as exc:  # noqa: BLE001 - the agent's report is written whatever the robot's session does
                summary["robot_close_error"] = repr(exc)
        if rows is not None:
            rows.log.close()
            summary["rows"] = dict(recorded=rows.rows, live=rows.live_rows)
            summary["cover"] = rows.window.summary()  # the cover phase's traffic, CPU and wall per round
        report = getattr(core, "report", None)
        if callable(report):
            try:
                summary["core"] = report()
            except Exception as exc:  # noqa: BLE001
                summary["core_error"] = repr(exc)
        rec.write_report(summary, "agent.json")
        rec.event("stopped", exit_code=code)
        rec.close()
    return code


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="poricov-agent", description="one Poricov agent process")
    p.add_argument("--scenario", help="scenario TOML (the same file for every agent)")
    p.add_argument("--swarm", required=True, help="swarm id: namespaces every key (poricov/<swarm>/…)")
    p.add_argument("--id", type=int, required=True, dest="agent_id", help="agent id, 1-based as in the paper")
    p.add_argument("--zenoh-config", help="Zenoh JSON5 config (default deploy/zenoh/peer.json5)")
    p.add_argument("--out", help="this agent's run directory (events.jsonl, agent.json)")
    p.add_argument("--listen", action="append", metavar="ENDPOINT", help="override listen endpoints")
    p.add_argument("--connect", action="append", metavar="ENDPOINT", help="override connect endpoints")
    p.add_argument("--machine", default=DEFAULT_MACHINE, help="agent core factory MODULE:FACTORY")
    p.add_argument("--option", action="append", default=[], metavar="KEY=VALUE", help="option for the factory")
    p.add_argument("--tick", type=float, default=None, help="Tick event period in seconds (default none)")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    a = build_parser().parse_args(argv)
    options = dict(o.split("=", 1) for o in a.option)
    return run_agent(swarm=a.swarm, agent_id=a.agent_id, scenario_path=a.scenario, zenoh_config=a.zenoh_config,
                     out=a.out, listen=a.listen, connect=a.connect, machine=a.machine, options=options,
                     tick_interval=a.tick)


if __name__ == "__main__":
    sys.exit(main())
