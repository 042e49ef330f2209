"""The nemesis: a seeded random schedule of overlapping faults over a long run, checked against
invariants (poricov.runtime.chaos.checker) — `poricov nemesis`.

A schedule alternates quiet periods and bursts on the wall clock, from the moment the
supervisor sees the swarm's first cover round: a first quiet period (the memory baseline), then
bursts of 1–4 overlapping faults at random offsets, each burst followed by a quiet period. It is
written to <out>/schedule.json before anything runs, so `--replay DIR` runs the same one again.
Fault kinds (NEMESIS_KINDS): kill (SIGKILL), crash (an exception in the core), pause (SIGSTOP
for 1–8 s: either side of the 3 s link lease), restart (a dead id spawned again), join (a new id,
into a free place of the ring), partition (two groups), loss and delay (the inbound fault layer),
garbage (the corpus and the adversary's mutations of live traffic, paced), supervisor (the
supervisor's own session closed for a few seconds). The generator keeps the schedule one the
protocol is meant to survive: at least `floor` agents alive, joins only into a free place (the
World has N bars), no restart or join while a partition is on (a newcomer would be in neither
group), and no fault that needs the supervisor's session while it is closed.

Lockstep has no retransmission: one lost round message stalls the ring for good (docs/faults.md),
so `loss` is left out of the lockstep default (name it in --faults to run it anyway).
"""
from __future__ import annotations

import json
import random
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

NEMESIS_KINDS = ("kill", "crash", "pause", "restart", "join", "partition", "loss", "delay", "garbage", "supervisor")
LOCKSTEP_DEFAULT = tuple(k for k in NEMESIS_KINDS if k != "loss")
NEMESIS_OVERRIDES = ["surface.generator.vertices=1000", "gains.K_star=2", "gains.T_eps=5", "faults=[]"]
"""The chaos suite's small scenario (1000-vertex surface, K* = 2, T_ε = 5), run until stopped."""
ROUNDS_PER_S_MAX = 400
"""iterations = duration × this + 10,000: more rounds than the swarm plays in the run (so it runs
until stopped), few enough that an agent racing through them alone ends, and is reported."""

FIRST_QUIET_S = 25.0
BURST_S = (12.0, 25.0)
QUIET_S = (25.0, 40.0)
SETTLE_S = 4.0  # a (re)started process gets this long to come up before the quiet period
SCHEDULE_FILE = "schedule.json"


@dataclass
class NemesisFault:
    """One fault of a schedule: kind (NEMESIS_KINDS), at_s (seconds after covering started),
    duration_s (pause, partition, loss, delay, garbage, supervisor), agents (victims; the id
    to (re)start), groups (partition), and the kind's own numbers."""

    kind: str
    at_s: float
    burst: int
    duration_s: float | None = None
    agents: list[int] = field(default_factory=list)
    groups: list[list[int]] = field(default_factory=list)
    loss: float = 0.0
    delay_s: float = 0.0
    jitter_s: float = 0.0
    rate: float = 0.0


@dataclass
class Schedule:
    seed: int
    agents: int
    duration_s: float
    lockstep: bool
    kinds: list[str]
    faults: list[NemesisFault]
    bursts: list[list[float]]  # [start_s, end_s] of each burst
    quiet: list[list[float]]  # [start_s, end_s] of each quiet period (the first one: before any fault)

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=1)

    @classmethod
    def from_json(cls, text: str) -> "Schedule":
        d = json.loads(text)
        d["faults"] = [NemesisFault(**f) for f in d["faults"]]
        return cls(**d)


def parse_kinds(text: str | None, lockstep: bool) -> list[str]:
    """--faults kill,crash,…: the kinds (refusing unknown ones by name); None: the mode's default."""
    if text is None:
        return list(LOCKSTEP_DEFAULT if lockstep else NEMESIS_KINDS)
    kinds = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in kinds if k not in NEMESIS_KINDS]
    if bad or not kinds:
        raise ValueError(f"--faults {text!r}: unknown kinds {bad}; known: {', '.join(NEMESIS_KINDS)}")
    return kinds


def make_schedule(seed: int, agents: int, duration_s: float, kinds=None, lockstep: bool = True,
                  floor: int | None = None) -> Schedule:
    """The seeded schedule (module docstring): the same arguments, the same schedule."""
    if agents < 3:
        raise ValueError("the nemesis needs at least 3 agents")
    kinds = list(kinds if kinds is not None else (LOCKSTEP_DEFAULT if lockstep else NEMESIS_KINDS))
    rng = random.Random(seed)
    floor = max(2, agents // 2) if floor is None else floor
    live, dead, next_id = set(range(1, agents + 1)), [], agents + 1
    coming: list[tuple[float, int]] = []  # (time, id) of restarts and joins not yet due
    faults: list[NemesisFault] = []
    bursts, quiet = [], []
    t = min(FIRST_QUIET_S, duration_s / 3)
    quiet.append([0.0, t])
    b = 0
    while t + BURST_S[0] + QUIET_S[0] <= duration_s:
        length = min(rng.uniform(*BURST_S), duration_s - t - QUIET_S[0])
        start, end = t, t
        plan = sorted(rng.uniform(0, 0.6 * length) for _ in range(rng.randint(1, 4)))
        paused: dict[int, float] = {}  # agent → resume time
        partition: list[float] | None = None  # [start, end] of this burst's partition
        link_down: list[float] | None = None
        needs_link = False
        spawns: list[float] = []  # when this burst (re)starts a process
        for off in plan:
            at = start + off
            room = start + length - at
            for x in [x for x in coming if x[0] <= at]:  # (re)started processes up by now
                coming.remove(x)
                live.add(x[1])
            live_now = sorted(live)
            free = [a for a in live_now if paused.get(a, -1.0) < at]
            places = agents - len(live) - len(coming)  # free places of the World's N bars
            options = []
            for k in kinds:
                if k in ("kill", "crash") and len(live) > floor and free:
                    options.append(k)
                elif k == "pause" and free and room >= 2.0:
                    options.append(k)
                elif k == "restart" and dead and places > 0 \
                        and not (partition and partition[0] - SETTLE_S <= at <= partition[1]):
                    options.append(k)
                elif k == "join" and places > 0 and not (partition and partition[0] - SETTLE_S <= at <= partition[1]):
                    options.append(k)
                elif k == "partition" and partition is None and len(live_now) >= 2 and room >= 4.0 \
                        and not any(at - SETTLE_S <= x for x in spawns):
                    options.append(k)
                elif k in ("loss", "delay", "garbage") and room >= 4.0:
                    options.append(k)
                elif k == "supervisor" and link_down is None and not needs_link and room >= 3.0:
                    options.append(k)
            if link_down is not None:  # the supervisor's session is closed: nothing that needs it
                options = [k for k in options if k in ("kill", "pause", "restart", "join")]
            if not options:
                continue
            k = rng.choice(options)
            f = NemesisFault(k, round(at, 3), b)
            if k in ("kill", "crash"):
                a = rng.choice(free)
                f.agents = [a]
                live.discard(a)
                dead.append(a)
                back = round(at + rng.uniform(1.0, 4.0), 3)
                if k == "kill" and "restart" in kinds and rng.random() < 0.5 and room > 6.0 \
                        and not (partition and partition[0] - SETTLE_S <= back <= partition[1]):
                    faults.append(f)
                    f = NemesisFault("restart", back, b, agents=[a])
                    spawns.append(f.at_s)
                    coming.append((back, a))
                    dead.remove(a)
                    end = max(end, f.at_s + SETTLE_S)
                needs_link |= k == "crash"
            elif k == "pause":
                a = rng.choice(free)
                f.agents, f.duration_s = [a], round(rng.uniform(1.0, min(8.0, room)), 3)
                paused[a] = at + f.duration_s
            elif k == "restart":
                a = dead.pop(rng.randrange(len(dead)))
                f.agents = [a]
                live.add(a)
                spawns.append(at)
                end = max(end, at + SETTLE_S)
            elif k == "join":
                f.agents = [next_id]
                live.add(next_id)
                spawns.append(at)
                next_id += 1
                end = max(end, at + SETTLE_S)
            elif k == "partition":
                ids = list(live_now)
                rng.shuffle(ids)
                cut = rng.randint(1, len(ids) - 1)
                f.groups = [sorted(ids[:cut]), sorted(ids[cut:])]
                f.duration_s = round(rng.uniform(3.0, min(12.0, room)), 3)
                partition = [at, at + f.duration_s]
                needs_link = True
            elif k in ("loss", "delay"):
                f.agents = sorted(rng.sample(live_now, rng.randint(1, len(live_now))))
                f.duration_s = round(rng.uniform(3.0, min(10.0, room)), 3)
                if k == "loss":
                    f.loss = round(rng.uniform(0.05, 0.3), 3)
                else:
                    f.delay_s = round(rng.uniform(0.005, 0.05), 4)
                    f.jitter_s = round(rng.uniform(0.0, f.delay_s / 2), 4)
                needs_link = True
            elif k == "garbage":
                f.duration_s = round(rng.uniform(3.0, min(8.0, room)), 3)
                f.rate = float(rng.choice((500, 1000, 2000)))
                needs_link = True
            elif k == "supervisor":
                f.duration_s = round(rng.uniform(2.0, min(6.0, room)), 3)
                link_down = [at, at + f.duration_s]
            faults.append(f)
            end = max(end, at + (f.duration_s or 0.0))
        if end > start:
            end = min(end, duration_s - QUIET_S[0])
            bursts.append([round(start, 3), round(end, 3)])
            q = min(rng.uniform(*QUIET_S), duration_s - end)
            quiet.append([round(end, 3), round(end + q, 3)])
            t = end + q
            b += 1
        else:
            t += 1.0
    if quiet[-1][1] < duration_s:
        quiet[-1][1] = duration_s
    return Schedule(seed, agents, duration_s, lockstep, kinds, sorted(faults, key=lambda f: f.at_s), bursts, quiet)


def chaos_faults(schedule: Schedule):
    """The schedule as poricov.runtime.chaos.faults.ChaosFault (at_s triggers)."""
    from poricov.runtime.chaos.faults import ChaosFault
    from poricov.runtime.node.transport import FaultSettings

    out = []
    for i, f in enumerate(schedule.faults):
        common = dict(at_s=f.at_s, seed=schedule.seed * 1000 + i)
        if f.kind == "kill":
            out.append(ChaosFault("sigkill", agents=tuple(f.agents), **common))
        elif f.kind in ("crash", "restart", "join"):
            out.append(ChaosFault(f.kind, agents=tuple(f.agents), **common))
        elif f.kind == "pause":
            out.append(ChaosFault("pause", agents=tuple(f.agents), duration_s=f.duration_s, **common))
        elif f.kind == "partition":
            out.append(ChaosFault("partition", groups=tuple(tuple(g) for g in f.groups), duration_s=f.duration_s,
                                  **common))
        elif f.kind in ("loss", "delay"):
            settings = FaultSettings(loss=f.loss, delay_s=f.delay_s, jitter_s=f.jitter_s, seed=common["seed"])
            out.append(ChaosFault("net", agents=tuple(f.agents), settings=settings, duration_s=f.duration_s, **common))
        elif f.kind == "garbage":
            out.append(ChaosFault("garbage", duration_s=f.duration_s, rate=f.rate, live=True, **common))
        elif f.kind == "supervisor":
            out.append(ChaosFault("supervisor", duration_s=f.duration_s, **common))
    return out


# -- running one ----------------------------------------------------------------------------------
def prepare_nemesis(out: Path, agents: int, duration_s: float, progress=None):
    """The scenario (NEMESIS_OVERRIDES with N agents and ROUNDS_PER_S_MAX), its COARSE map and World prepared once into
    <out>/prepared (every agent, restarted ones too, loads them). Before any Zenoh session.
    progress: prepare_run's (stage, frac) callback."""
    from poricov.agent.world import COARSE
    from poricov.runtime.setup.prepare import prepare_run
    from poricov.runtime.setup.scenario_file import load_scenario

    iterations = int(duration_s * ROUNDS_PER_S_MAX) + 10_000
    scenario = load_scenario(None, [*NEMESIS_OVERRIDES, f"agents={agents}", f"iterations={iterations}"])
    _, _, options = prepare_run(scenario, out / "prepared", resolution=COARSE, workers=2, progress=progress)
    path = out / "scenario.json"
    path.write_text(json.dumps(scenario.to_dict(), indent=2))
    return scenario, str(path), options


def nemesis_watch(progress, sup, schedule: Schedule):
    """The nemesis' progress line (a listener of its ChaosSupervisor): starting, then the seconds
    of the schedule gone (ETA), the round, agents alive and faults fired; a note for each fault as
    it fires and is undone, each agent failed, back or joined (poricov.runtime.progress.FaultProgress)."""
    from poricov.runtime.progress import FaultProgress

    def draw(w) -> None:
        if sup.cover_t0 is None:
            progress.update("nemesis: starting", f"{len(w.alive)}/{schedule.agents} agents alive")
            return
        spent = time.monotonic() - sup.cover_t0
        progress.update("nemesis: faults and quiet periods",
                        f"{spent:.0f}/{schedule.duration_s:.0f} s, round {w.round}, {len(w.alive)} alive, "
                        f"{w.fired}/{len(w.faults)} faults fired", frac=min(1.0, spent / max(schedule.duration_s, 1e-9)))

    return FaultProgress(progress, sup.chaos, schedule.agents, 0, draw)


def run_nemesis(schedule: Schedule, out: str | Path, *, base_port: int | None = None, swarm: str | None = None,
                startup_timeout: float = 240.0, progress=None) -> dict:
    """Run `schedule` on real agent processes (loopback), then check the run directory. Returns
    {"seed", "agents", "duration_s", "schedule", "invariants", "crashes", "exit_codes", …}.
    progress: a poricov.runtime.progress.Progress (None: quiet)."""
    import os

    from poricov.runtime.chaos.adversary import Adversary
    from poricov.runtime.chaos.checker import check_run
    from poricov.runtime.chaos.faults import ChaosSupervisor
    from poricov.runtime.node.recorder import to_jsonable

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / SCHEDULE_FILE).write_text(schedule.to_json() + "\n")  # first: any run can be replayed
    say = (lambda _phase: None) if progress is None else progress.update
    say(f"nemesis: preparing the scenario ({schedule.agents} agents)")
    scenario, scenario_path, prepared = prepare_nemesis(out, schedule.agents, schedule.duration_s, progress=progress)
    swarm = swarm or f"nemesis{os.getpid()}"
    options = dict(prepared, lockstep="1" if schedule.lockstep else "0", round_period="0.05")
    sup = ChaosSupervisor(swarm=swarm, out=out, n_agents=schedule.agents, scenario_path=scenario_path,
                          base_port=base_port, options=options, chaos=chaos_faults(schedule), adversary=Adversary(swarm))
    sup.memory_log_every = 2.0
    if progress is not None:
        sup.listeners.append(nemesis_watch(progress, sup, schedule))
    t0 = time.monotonic()
    with sup:
        sup.rec.event("nemesis", seed=schedule.seed, agents=schedule.agents, duration_s=schedule.duration_s)
        if sup.wait(startup_timeout, until=lambda s: s.cover_t0 is not None) != "condition":
            sup.rec.event("nemesis_no_cover")
            if progress is not None:
                progress.note(f"the swarm did not cover within {startup_timeout:.0f} s")
        else:
            sup.wait(max(0.0, schedule.duration_s - (time.monotonic() - sup.cover_t0)))
        sup.garbage_done(10.0)
        cover_wall = None if sup.cover_t0 is None else sup.t0_wall + (sup.cover_t0 - sup.t0)
        sup.rec.event("nemesis_stop", cover_wall=cover_wall)
    report = sup.report()
    fired = sup.chaos_report()
    (out / "nemesis-run.json").write_text(json.dumps(to_jsonable(dict(
        swarm=swarm, cover_wall=cover_wall, stop_wall=time.time(), fired=fired, wall_s=time.monotonic() - t0,
        processes=report["processes"], adversary=dict(captured=sup.adversary.captured, made=sup.adversary.made))),
        indent=1) + "\n")
    say("nemesis: checking the invariants")
    result = check_run(out)
    if progress is not None:
        progress.done()
    (out / "nemesis.json").write_text(json.dumps(to_jsonable(result), indent=1) + "\n")
    return result


def main(*, agents: int = 8, duration_s: float = 600.0, seed: int = 0, faults: str | None = None,
         lockstep: bool = True, as_json: bool = False, out: str | Path | None = None,
         replay: str | Path | None = None, base_port: int | None = None) -> int:
    """`poricov nemesis`: exit 0 when every invariant held, 1 otherwise (the broken ones on stderr)."""
    import tempfile

    if replay is not None:
        schedule = Schedule.from_json((Path(replay) / SCHEDULE_FILE).read_text())
    else:
        schedule = make_schedule(seed, agents, duration_s, parse_kinds(faults, lockstep), lockstep)
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="poricov-nemesis-"))
    from poricov.runtime.progress import Progress

    progress = None if as_json else Progress()
    result = run_nemesis(schedule, out, base_port=base_port, progress=progress)
    if as_json:
        print(json.dumps(result))
    else:
        print(format_result(result))
        print(f"wrote {out}/nemesis.json (schedule: {out}/{SCHEDULE_FILE})")
    broken = {k: v for k, v in result["invariants"].items() if not v["held"]}
    for name, v in broken.items():
        print(f"poricov nemesis: invariant {name} broken at round {v['first_broken_round']}: {v['detail']}",
              file=sys.stderr)
    return 1 if broken else 0


def format_result(result: dict) -> str:
    lines = [f"nemesis seed {result['seed']}: {result['agents']} agents, {result['duration_s']:.0f} s, "
             f"{len(result['schedule'])} faults, {result.get('rounds', 0)} rounds"]
    for name, v in result["invariants"].items():
        mark = "held" if v["held"] else f"BROKEN at round {v['first_broken_round']}"
        lines.append(f"  {name:<22} {mark:<24} {v['detail']}")
    return "\n".join(lines)
