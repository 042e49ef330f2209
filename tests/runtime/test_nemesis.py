"""The nemesis: its schedule generator (seeded, replayable, within the rules the protocol is meant
to survive) and its checker on synthetic histories — a clean one holds every invariant, and each
invariant broken once is reported with the round that broke it."""
from __future__ import annotations

import json
import signal

import numpy as np
import pytest

from poricov.runtime.chaos import checker
from poricov.runtime.chaos.checker import History, Incarnation, Span, check
from poricov.runtime.chaos.nemesis import (LOCKSTEP_DEFAULT, NEMESIS_KINDS, Schedule, chaos_faults, make_schedule,
                                           parse_kinds)

# -- the schedule ---------------------------------------------------------------------------------


def test_the_same_seed_gives_the_same_schedule_and_a_replay_is_equal():
    a, b = make_schedule(7, 8, 600), make_schedule(7, 8, 600)
    assert a.to_json() == b.to_json()
    assert Schedule.from_json(a.to_json()).to_json() == a.to_json()
    assert make_schedule(8, 8, 600).to_json() != a.to_json()
    assert len(a.faults) > 10
    every = {f.kind for seed in range(5) for f in make_schedule(seed, 8, 600, kinds=NEMESIS_KINDS, lockstep=False).faults}
    assert every == set(NEMESIS_KINDS)


def test_kinds_are_checked_and_lockstep_leaves_loss_out():
    assert "loss" not in parse_kinds(None, lockstep=True) and "loss" in parse_kinds(None, lockstep=False)
    assert parse_kinds("kill,pause", True) == ["kill", "pause"]
    with pytest.raises(ValueError, match="unknown kinds \\['nuke'\\]"):
        parse_kinds("kill,nuke", True)
    assert {f.kind for s in range(5) for f in make_schedule(s, 6, 400, lockstep=True).faults} <= set(LOCKSTEP_DEFAULT)


def _live_over_time(s: Schedule):
    live, events = set(range(1, s.agents + 1)), []
    for f in s.faults:
        if f.kind in ("kill", "crash"):
            live -= set(f.agents)
        elif f.kind in ("restart", "join"):
            live |= set(f.agents)
        events.append((f.at_s, len(live)))
    return events


@pytest.mark.parametrize("seed", range(12))
def test_a_schedule_keeps_the_rules_the_protocol_is_meant_to_survive(seed):
    s = make_schedule(seed, 8, 900)
    floor = 8 // 2
    assert all(n >= floor for _, n in _live_over_time(s))  # never fewer than the floor alive
    assert all(n <= 8 for _, n in _live_over_time(s))  # joins only into a free place of the World's N bars
    for f in s.faults:  # every fault inside a burst, after the first quiet period
        assert any(b0 <= f.at_s <= b1 for b0, b1 in s.bursts), f
        assert f.at_s >= s.quiet[0][1]
        end = f.at_s + (f.duration_s or 0.0)
        assert any(b0 <= end <= b1 + 1e-6 for b0, b1 in s.bursts), f
    parts = [(f.at_s, f.at_s + f.duration_s) for f in s.faults if f.kind == "partition"]
    downs = [(f.at_s, f.at_s + f.duration_s) for f in s.faults if f.kind == "supervisor"]
    for f in s.faults:
        if f.kind in ("restart", "join"):  # a newcomer would be in neither group
            assert not any(a - 4.0 <= f.at_s <= b for a, b in parts), f
        if f.kind in ("partition", "loss", "delay", "garbage", "crash"):  # they need the supervisor's session
            assert not any(a <= f.at_s <= b for a, b in downs), f
    # quiet periods and bursts alternate and fill the run
    spans = sorted([tuple(q) + ("q",) for q in s.quiet] + [tuple(b) + ("b",) for b in s.bursts])
    assert spans[0][0] == 0.0 and spans[-1][1] == 900 and spans[-1][2] == "q"
    assert all(abs(x[1] - y[0]) < 1e-6 and x[2] != y[2] for x, y in zip(spans, spans[1:]))


def test_the_schedule_becomes_chaos_faults_with_wall_time_triggers():
    s = make_schedule(3, 8, 600, kinds=list(NEMESIS_KINDS), lockstep=False)
    cf = chaos_faults(s)
    assert len(cf) == len(s.faults) and all(c.at_s == f.at_s for c, f in zip(cf, s.faults))
    kinds = {f.kind: c.kind for f, c in zip(s.faults, cf)}
    assert kinds.get("kill", "sigkill") == "sigkill" and kinds.get("loss", "net") == "net"
    assert all(c.live and c.rate for c in cf if c.kind == "garbage")


# -- the checker on synthetic histories -----------------------------------------------------------
RATE = 100.0  # rounds per second
T0 = 1000.0
N_ROUNDS = 2000  # 20 s


def _workload(psi):
    """m_i = the angle of sector i (ψ_i to ψ_{i+1}): what the synthetic rows carry."""
    return np.mod(np.diff(np.r_[psi, psi[0]]), 2 * np.pi)


def _rows(n, rounds=N_ROUNDS):
    out = {}
    psi = np.array([0.1 + 2 * np.pi * k / n for k in range(n)])
    m = _workload(psi)
    for i, a in enumerate(range(1, n + 1)):
        r = np.arange(rounds)
        t = T0 + r / RATE + 0.001 * i
        ang = 2 * np.pi * i / n
        out[a] = dict(t=t, round=r.astype(np.int64), psi=np.full(rounds, psi[i]), m=np.full(rounds, m[i]),
                      u=np.full(rounds, 1e-4), x=np.full(rounds, 0.5 * np.cos(ang)), y=np.full(rounds, 0.5 * np.sin(ang)),
                      agents=np.full(rounds, float(n)), imbalance=np.full(rounds, m.max() / m.min()),
                      max_age=np.full(rounds, np.nan))
    return out


def _history(n=3):
    rows = _rows(n)
    ring = tuple(range(1, n + 1))
    return History(
        rows=rows, views={a: [(T0 - 1.0, ring)] for a in ring},
        incarnations=[Incarnation(a, 100 + a, T0 - 5.0, alive=T0 - 4.0, exited=T0 + 20.5, exit_code=0) for a in ring],
        faults=[], quiet=[(T0, T0 + 8.0), (T0 + 12.0, T0 + 20.0)], stop=T0 + 20.0, lockstep=True,
        rss=[(T0 + k, a, 100 + a, {"rss_kb": 100_000, "anon_kb": 50_000}) for k in range(0, 20, 2) for a in ring],
        live_rows=[(T0 + r / RATE, a, r, float(rows[a]["psi"][r])) for a in ring for r in range(0, N_ROUNDS, 50)],
        r_a=0.02, workload=_workload)


def _broken(result):
    return {k for k, v in result.items() if not v["held"]}


def test_a_clean_history_holds_every_invariant():
    got = check(_history())
    assert _broken(got) == set(), {k: v["detail"] for k, v in got.items() if not v["held"]}
    assert set(got) == {"no_unscheduled_death", "rings_merge", "quiet_convergence", "bars_ordered",
                        "positions_safe", "accepted_values", "memory_flat", "rows_durable"}
    assert all(v["first_broken_round"] is None for v in got.values())


def _round_at(t):
    return int((t - T0) * RATE)


def test_an_unscheduled_death_is_reported_at_its_round_and_a_scheduled_one_is_not():
    h = _history()
    h.incarnations[1].exited, h.incarnations[1].exit_code = T0 + 5.0, -signal.SIGKILL
    got = check(h)
    assert _broken(got) >= {"no_unscheduled_death"}
    assert abs(got["no_unscheduled_death"]["first_broken_round"] - _round_at(T0 + 5.0)) <= 1
    h.faults = [Span("kill", T0 + 4.99, agents=(2,))]
    assert check(h)["no_unscheduled_death"]["held"]
    h.incarnations[2].exited, h.incarnations[2].exit_code, h.incarnations[2].reason = T0 + 7.0, 1, "RuntimeError('x')"
    got = check(h)["no_unscheduled_death"]
    assert not got["held"] and "RuntimeError('x')" in got["detail"]


def test_two_rings_that_stay_apart_after_the_heal_are_reported():
    h = _history()
    # agent 3 alone from t+2 s on, agents 1, 2 without it — and no partition to explain it
    h.views[3].append((T0 + 2.0, (3,)))
    for a in (1, 2):
        h.views[a].append((T0 + 2.0, (1, 2)))
    got = check(h)
    r = got["rings_merge"]["first_broken_round"]
    assert not got["rings_merge"]["held"] and abs(r - _round_at(T0 + 2.0 + 2 * checker.LEASE_S)) <= 30, r
    # the same, while a partition separates them and for 6 s after it heals: held
    h.faults = [Span("partition", T0 + 1.9, T0 + 14.5, groups=((1, 2), (3,)))]
    h.stop = T0 + 20.0
    assert check(h)["rings_merge"]["held"]
    h.faults = [Span("partition", T0 + 1.9, T0 + 10.0, groups=((1, 2), (3,)))]
    r = check(h)["rings_merge"]["first_broken_round"]
    assert abs(r - _round_at(T0 + 10.0 + 2 * checker.LEASE_S)) <= 30, r


def test_a_quiet_period_that_does_not_converge_is_reported_from_its_first_round():
    h = _history()
    c = h.rows[2]
    late = c["t"] >= T0 + 12.0
    c["u"] = np.where(late & (c["t"] < T0 + 14.0), 0.01, c["u"])  # 200 rounds still moving (|u| > 1e-3)
    got = check(h)
    assert _broken(got) == {"quiet_convergence"}, _broken(got)
    assert abs(got["quiet_convergence"]["first_broken_round"] - _round_at(T0 + 12.0)) <= 1
    c["u"] = np.where(late & (c["t"] < T0 + 12.5), 0.01, np.where(late, 1e-4, c["u"]))  # 50 rounds
    assert check(h)["quiet_convergence"]["held"]


def test_a_quiet_period_starts_when_its_burst_is_over_as_it_happened():
    """A pause undone a poll later than planned: the quiet period counts from the resume, with
    the resumed agent live (it is not left out of the ring the others must form with it)."""
    h = _history()
    h.faults = [Span("pause", T0 + 9.0, T0 + 12.3, agents=(3,))]  # planned to end at T0 + 12.0
    got = check(h)["quiet_convergence"]
    assert got["held"], got["detail"]
    h.rows[3]["u"] = np.where(h.rows[3]["t"] >= T0 + 12.3, 0.01, h.rows[3]["u"])  # and it is checked
    got = check(h)["quiet_convergence"]
    assert not got["held"] and abs(got["first_broken_round"] - _round_at(T0 + 12.3)) <= 1


def test_crossed_bars_are_reported_at_their_round():
    h = _history()
    r = 777
    h.rows[1]["psi"][r], h.rows[2]["psi"][r] = h.rows[2]["psi"][r], h.rows[1]["psi"][r]
    got = check(h)
    assert not got["bars_ordered"]["held"] and got["bars_ordered"]["first_broken_round"] == r


def test_an_agent_off_s_or_too_near_another_is_reported_at_its_round():
    h = _history()
    h.rows[3]["x"][900], h.rows[3]["y"][900] = 1.2, 0.0
    got = check(h)
    assert not got["positions_safe"]["held"] and got["positions_safe"]["first_broken_round"] == 900
    h = _history()
    h.holes = (np.array([[0.0, 0.5]]), np.array([0.1]))  # agent 1 sits at (0.5, 0): clear of it …
    assert check(h)["positions_safe"]["held"]
    h.rows[1]["x"][300:], h.rows[1]["y"][300:] = 0.0, 0.45  # … until it enters the hole
    assert check(h)["positions_safe"]["first_broken_round"] == 300
    h = _history()
    h.rows[2]["x"][400], h.rows[2]["y"][400] = h.rows[1]["x"][400] + 0.03, h.rows[1]["y"][400]  # < 2 r_a
    got = check(h)["positions_safe"]
    assert not got["held"] and got["first_broken_round"] == 400


def test_a_value_no_member_published_is_reported_at_its_round():
    h = _history()
    h.rows[2]["m"][1234] += 1e-6  # agent 2 computed with a ψ that is not what its ring-mates sent
    got = check(h)
    assert _broken(got) == {"accepted_values"} and got["accepted_values"]["first_broken_round"] == 1234
    h = _history()
    h.lockstep = False
    h.round_window = 100
    for a in h.rows:
        h.rows[a]["max_age"] = np.full(N_ROUNDS, 3.0)
    h.rows[1]["max_age"][555] = 150.0
    got = check(h)["accepted_values"]
    assert not got["held"] and got["first_broken_round"] == 555


def test_memory_that_grows_after_the_first_quiet_period_is_reported():
    h = _history()
    h.rss = [(T0 + k, a, 100 + a, {"rss_kb": 100_000, "anon_kb": 50_000 + (9000 * (k - 8) if a == 2 and k > 8 else 0)})
             for k in range(0, 20, 2) for a in (1, 2, 3)]
    got = check(h)
    assert _broken(got) == {"memory_flat"}
    assert got["memory_flat"]["first_broken_round"] == _round_at(T0 + 10)  # +18 % at t+10 s


def test_a_one_time_step_at_the_first_garbage_burst_is_not_a_leak_but_growth_before_or_after_it_is():
    """The baseline moves past an agent's first garbage burst (the native pools its first big
    payloads set up once); what grows before that burst, or after the new baseline, still counts."""
    def history(anon):
        h = _history()
        h.faults = [Span("garbage", T0 + 10.5, T0 + 11.5)]  # in the burst between the quiet periods
        h.rss = [(T0 + k, a, 100 + a, {"rss_kb": 100_000, "anon_kb": anon(a, k)}) for k in range(0, 20) for a in (1, 2, 3)]
        return h

    step = lambda a, k: 50_000 + (8_000 if k >= 11 else 0)  # noqa: E731 — +16 % once, in the burst
    got = check(history(step))["memory_flat"]
    assert got["held"], got["detail"]
    assert "48.8→48.8 MB (RSS ≤ 98 MB), after its first garbage burst 56.6→56.6 MB" in got["detail"]
    later = lambda a, k: step(a, k) + (7_000 if a == 3 and k >= 17 else 0)  # noqa: E731 — +12 % after the new baseline
    got = check(history(later))["memory_flat"]
    assert not got["held"] and got["first_broken_round"] == _round_at(T0 + 17)
    before = lambda a, k: step(a, k) + (6_000 if a == 1 and k == 9 else 0)  # noqa: E731
    got = check(history(before))["memory_flat"]  # +12 % before any garbage was heard
    assert not got["held"] and got["first_broken_round"] == _round_at(T0 + 9)


def test_a_row_heard_live_but_missing_from_the_log_is_reported():
    h = _history()
    keep = h.rows[3]["round"] < 1500  # the log lost rounds 1500 on (the live ones heard are not all there)
    h.rows[3] = {k: v[keep] for k, v in h.rows[3].items()}
    got = check(h)
    assert not got["rows_durable"]["held"] and got["rows_durable"]["first_broken_round"] == 1500


def test_row_columns_read_back_what_the_row_log_wrote(tmp_path):
    from poricov.runtime.node.telemetry import RowLog

    log = RowLog(tmp_path / "rows.msgpack")
    for r in range(5):
        log.write(3, r, dict(psi=0.1 * r, m=1.0, u=0.0, x=0.1, y=0.2, agents=2, imbalance=1.0, J=0.5))
    log.write(3, 9, dict(parked_round=9))  # not a round row
    log.close()
    with open(tmp_path / "rows.msgpack", "ab") as fh:
        fh.write(b"\x94\xcb")  # a record cut by a kill
    c = checker.read_row_columns(tmp_path / "rows.msgpack")
    assert c["round"].tolist() == [0, 1, 2, 3, 4] and c["psi"][3] == pytest.approx(0.3)
    assert json.dumps(c["agents"].tolist()) == "[2.0, 2.0, 2.0, 2.0, 2.0]"


# -- one short nemesis on real processes -----------------------------------------------------------
KNOWN_BROKEN: dict[str, str] = {}
"""Invariants this short run breaks for a known reason not yet fixed (invariant → why); an entry
goes when its cause is fixed."""
SHORT_KINDS = "kill,crash,pause,restart,join,delay,garbage,supervisor"
"""Every kind but partition (the run with a partition: below) and loss (lockstep has no
retransmission)."""


def _short_run(tmp_path, schedule: Schedule, base_port: int, swarm: str) -> dict:
    """Run `schedule` on real processes; every invariant holds (but KNOWN_BROKEN) and the result is
    the nemesis' JSON, also in <run>/nemesis.json."""
    from poricov.runtime.chaos.nemesis import SCHEDULE_FILE, run_nemesis
    from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit

    with time_limit(300):
        result = run_nemesis(schedule, tmp_path, base_port=base_port, swarm=swarm)
    assert swarm_processes(swarm) == []
    assert Schedule.from_json((tmp_path / SCHEDULE_FILE).read_text()).to_json() == schedule.to_json()
    assert set(result) >= {"seed", "agents", "duration_s", "schedule", "invariants", "crashes", "exit_codes"}
    assert (result["seed"], result["agents"], result["duration_s"]) == (schedule.seed, schedule.agents, schedule.duration_s)
    assert [f["kind"] for f in result["schedule"]] == [f.kind for f in schedule.faults]
    for name, v in result["invariants"].items():
        assert set(v) == {"held", "first_broken_round", "detail"}
        assert v["held"] or name in KNOWN_BROKEN, (name, v["detail"])
        assert v["held"] == (v["first_broken_round"] is None)
    assert result["crashes"] == sum(1 for f in schedule.faults if f.kind == "crash")
    assert result["rounds"] > 500
    assert json.loads((tmp_path / "nemesis.json").read_text())["invariants"] == json.loads(json.dumps(result["invariants"]))
    return result


def test_a_short_nemesis_run_holds_every_invariant(tmp_path):
    schedule = make_schedule(5, 4, 60, kinds=parse_kinds(SHORT_KINDS, True), lockstep=True)
    assert len(schedule.faults) >= 2
    _short_run(tmp_path, schedule, 19760, "nemshort")


def test_a_short_nemesis_run_with_a_partition_splits_the_ring_heals_it_and_holds_every_invariant(tmp_path):
    """Seed 11 of the lockstep default kinds: a 2–2 partition for 4.3 s, a garbage burst (2,000/s)
    as it heals, a kill, a join."""
    schedule = make_schedule(11, 4, 60, kinds=list(LOCKSTEP_DEFAULT), lockstep=True)
    part = [f for f in schedule.faults if f.kind == "partition"]
    assert len(part) == 1 and sorted(map(len, part[0].groups)) == [2, 2]
    assert {f.kind for f in schedule.faults} >= {"partition", "garbage", "kill", "join"}
    _short_run(tmp_path, schedule, 19820, "nempart")
    h = checker.load_history(tmp_path)
    span = next(f for f in h.faults if f.kind == "partition")
    assert span.end is not None and span.end - span.start >= part[0].duration_s - 0.5
    for group in span.groups:  # each side went on as a ring of its own while it lasted
        for a in group:
            seen = {v for t, v in h.views[a] if span.start <= t <= span.end and v is not None}
            assert set(group) in [set(v) for v in seen], (a, seen)


def _rss_steps(run, agent: int, spans) -> list[int]:
    """RssAnon (kB) of `agent` across each (fired, undone) wall span: the first sample 2 s after the
    span minus the last one before it (the supervisor samples every 2 s)."""
    events = [json.loads(line) for line in (run / "events.jsonl").read_text().splitlines() if line.strip()]
    rss = [(e["t"], e["anon_kb"]) for e in events if e.get("kind") == "rss" and e.get("agent") == agent]
    steps = []
    for fired, undone in spans:
        before = [v for t, v in rss if t <= fired]
        after = [v for t, v in rss if t >= undone + 2.0]
        steps.append(after[0] - before[-1])
    return steps


def test_a_second_and_third_garbage_burst_do_not_grow_an_agents_memory(tmp_path):
    """Three garbage bursts, quiet periods between them: the first payloads that come through Zenoh's
    shared memory set up its reader once (docs/faults.md, the nemesis' memory baseline); the second
    and third bursts add nothing to any agent's private memory, and memory_flat holds."""
    from poricov.runtime.chaos.nemesis import NemesisFault, run_nemesis
    from tests.runtime.test_zenoh_helpers import swarm_processes, time_limit

    bursts = [(20.0, 23.0), (38.0, 41.0), (56.0, 59.0)]
    schedule = Schedule(seed=11, agents=3, duration_s=74.0, lockstep=True, kinds=["garbage"],
                        faults=[NemesisFault("garbage", a, i, duration_s=b - a, rate=1000.0)
                                for i, (a, b) in enumerate(bursts)],
                        bursts=[list(b) for b in bursts], quiet=[[0.0, 20.0], [23.0, 38.0], [41.0, 56.0], [59.0, 74.0]])
    with time_limit(300):
        result = run_nemesis(schedule, tmp_path, base_port=19790, swarm="nemgarbage")
    assert swarm_processes("nemgarbage") == []
    broken = {k: v["detail"] for k, v in result["invariants"].items() if not v["held"]}
    assert broken == {}, broken
    fired = json.loads((tmp_path / "nemesis-run.json").read_text())["fired"]
    spans = [(f["fired_wall"], f["undone_wall"]) for f in fired]
    assert len(spans) == 3 and all(f["sent"] for f in fired)
    for a in (1, 2, 3):
        tagged = json.loads((tmp_path / "agents" / str(a) / "agent.json").read_text())["transport"]["tagged"]
        assert sum(n for per in tagged.values() for n in per.values()) > 1000  # the bursts reached it
        first, second, third = _rss_steps(tmp_path, a, spans)
        assert second <= 1024 and third <= 1024, (a, first, second, third)
