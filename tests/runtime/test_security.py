"""Secure mode and swarm isolation with real processes on loopback (fixed ports 18911–18929).

A router (poricov.runtime.swarm.router, a subprocess) with the config deploy/certs.sh writes for swarm "sec1":
mutual TLS with the swarm's CA, access control allowing poricov/sec1/** only to the
agent/router certificates. Checked: a peer without the swarm's certificate cannot connect; a
peer with a certificate of the swarm's CA whose name is not in the ACL ("guest") cannot publish
into the swarm's keys; a real agent of swarm A ignores a real agent of swarm B on the same
(plain) network; a forged message of valid format with a wrong sender reaches a real agent in
secure mode and is rejected and counted (poricov.agent.machine counters sender_mismatch, unknown_sender).
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from tests.paths import REPO
from tests.runtime.test_zenoh_helpers import LOOPBACK, Procs, time_limit, wait_for

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is needed to make certificates")

SWARM = "sec1"
ROUTER_PORT = 18911
ROUTER_EP = f"tls/127.0.0.1:{ROUTER_PORT}"


def make_certs(swarm: str, out: Path, *names: str, listen: str = ROUTER_EP) -> Path:
    env = {**os.environ, "PORICOV_ROUTER_LISTEN": listen}
    subprocess.run(["bash", str(REPO / "deploy" / "certs.sh"), swarm, str(out), *names], check=True, env=env,
                   stdout=subprocess.DEVNULL, timeout=60)
    return out


def start_router(ps: Procs, config: Path, out: Path) -> subprocess.Popen:
    ready = out / "router-ready.json"
    p = ps.popen([sys.executable, "-m", "poricov.runtime.swarm.router", "--config", str(config), "--ready-file", str(ready)],
                 stdout=open(out / "router.out", "wb"), stderr=subprocess.STDOUT)
    wait_for(lambda: ready.exists() or p.poll() is not None, 30, "the router's ready file")
    assert p.poll() is None, (out / "router.out").read_text()
    return p


@pytest.fixture(scope="module")
def secure(tmp_path_factory):
    """certs of sec1 (+ guest) and of another swarm; a running secure router; stopped at the end."""
    base = tmp_path_factory.mktemp("secure")
    certs = make_certs(SWARM, base / SWARM, "guest")
    other = make_certs("sec2", base / "sec2")
    ps = Procs()
    try:
        router = start_router(ps, certs / "router.json5", base)
        yield dict(certs=certs, other=other, base=base)
        os.killpg(router.pid, signal.SIGTERM)
        assert router.wait(timeout=15) == 0, (base / "router.out").read_text()
    finally:
        ps.cleanup()


def open_session(config: Path, **extra):
    import zenoh

    from poricov.runtime.node.session import load_config

    return zenoh.open(load_config(config, extra=extra or None))


def test_a_peer_without_the_swarms_certificate_cannot_connect(secure):
    import zenoh

    certs, other = secure["certs"], secure["other"]
    fast = {"connect/timeout_ms": 2000}
    refused = {
        # a certificate of another swarm's CA (and trusting that CA)
        "other swarm's certificate": (other / "agent.json5", fast),
        # the swarm's CA trusted, but no client certificate (mutual TLS wants one)
        "no client certificate": (certs / "agent.json5", {**fast, "transport/link/tls/connect_certificate": None,
                                                            "transport/link/tls/connect_private_key": None}),
        # our own certificate, but the router's is not trusted (another CA as root)
        "router not trusted": (certs / "agent.json5", {**fast, "transport/link/tls/root_ca_certificate":
                                                       str(other / "ca.pem")}),
        # plain TCP to the TLS port
        "plain tcp": (REPO / "deploy" / "zenoh" / "client.json5",
                      {**fast, "connect/endpoints": [f"tcp/127.0.0.1:{ROUTER_PORT}"]}),
    }
    with time_limit(60):
        for what, (config, extra) in refused.items():
            with pytest.raises(zenoh.ZError):
                s = open_session(config, **extra)
                s.close()  # pragma: no cover — only reached if the router let it in
                pytest.fail(f"{what}: the secure router accepted the session")
        with open_session(certs / "agent.json5") as s:  # the swarm's own certificate: accepted
            assert len(list(s.info.routers_zid())) == 1


def test_a_peer_not_in_the_acl_cannot_publish_into_the_swarms_keys(secure):
    """guest: signed by the swarm's CA (TLS accepts it) but not in access_control — its puts,
    its subscriber and its liveliness token never reach the swarm; a member's do (control)."""
    certs = secure["certs"]
    key_member, key_guest = f"poricov/{SWARM}/agent/2/position", f"poricov/{SWARM}/agent/3/position"
    with time_limit(60):
        with open_session(certs / "agent.json5") as member_rx, open_session(certs / "agent.json5") as member_tx, \
                open_session(certs / "guest.json5") as guest:
            got: list[bytes] = []
            lock = threading.Lock()

            def on_member(sample):
                with lock:
                    got.append(sample.payload.to_bytes())

            guest_heard: list[bytes] = []
            sub = member_rx.declare_subscriber(f"poricov/{SWARM}/agent/*/position", on_member)
            gsub = guest.declare_subscriber(f"poricov/{SWARM}/**", lambda s: guest_heard.append(s.payload.to_bytes()))
            gtoken = guest.liveliness().declare_token(f"poricov/{SWARM}/alive/9")
            mtoken = member_tx.liveliness().declare_token(f"poricov/{SWARM}/alive/2")

            def member_count():
                with lock:
                    return sum(1 for x in got if x == b"member")

            i = 0
            deadline = time.monotonic() + 30
            while member_count() < 50 and time.monotonic() < deadline:  # keep both talking
                guest.put(key_guest, b"guest")
                guest.put(key_member, b"guest")  # even on a member's key
                member_tx.put(key_member, b"member")
                i += 1
                time.sleep(0.01)
            assert member_count() >= 50, "the member's own puts did not arrive (router down?)"
            for _ in range(20):  # and some more guest puts after the member's, then let them drain
                guest.put(key_guest, b"guest")
            time.sleep(1.0)
            with lock:
                assert b"guest" not in got, f"{got.count(b'guest')} guest puts reached the swarm"
            assert b"member" not in guest_heard  # the guest's subscriber is denied too
            alive = {str(r.ok.key_expr) for r in member_rx.liveliness().get(f"poricov/{SWARM}/alive/*", timeout=2)
                     if r.ok is not None}
            assert alive == {f"poricov/{SWARM}/alive/2"}  # the guest's token is not seen
            for x in (sub, gsub, gtoken, mtoken):
                x.undeclare()


def _scenario(tmp: Path, agents: int) -> Path:
    p = tmp / f"agents{agents}.toml"
    p.write_text(f"agents = {agents}\nfaults = []\n")
    return p


def _agent_report(proc: subprocess.Popen, out: Path) -> dict:
    os.killpg(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=20) == 0, (out / "stderr.log").read_text()
    return json.loads((out / "agent.json").read_text())


def _start_agent(ps: Procs, out: Path, swarm: str, agent_id: int, scenario: Path, zenoh_args: list[str]):
    out.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "poricov.runtime.node.process", "--swarm", swarm, "--id", str(agent_id),
           "--scenario", str(scenario), "--out", str(out), *zenoh_args]
    return ps.popen(cmd, stdout=subprocess.DEVNULL, stderr=open(out / "stderr.log", "wb"))


def _hello_counter(session, swarm: str, agent_id: int):
    from poricov.protocol.codec import decode

    seen: list[float] = []

    def on(sample):
        try:
            msg = decode(sample.payload.to_bytes())
        except ValueError:
            return
        if msg.env.sender == agent_id:
            seen.append(time.monotonic())

    sub = session.declare_subscriber(f"poricov/{swarm}/agent/{agent_id}/hello", on)
    return seen, sub


def test_agents_of_another_swarm_on_the_same_network_are_ignored(tmp_path, procs):
    """Two real agents on one plain loopback network, A/1 and B/2, each waiting for a 2-agent
    swarm: neither hears the other (both still discovering), and a message carrying swarm B in
    its envelope on one of A's keys is dropped and counted as foreign_swarm."""
    import zenoh

    from poricov.protocol.codec import encode
    from poricov.protocol.messages import Hello, envelope
    from poricov.runtime.node.session import load_config

    sc = _scenario(tmp_path, 2)
    ports = {"A": 18921, "B": 18922, "test": 18923}

    def peer_args(me):
        others = [p for k, p in ports.items() if k != me]
        return ["--zenoh-config", LOOPBACK, "--listen", f"tcp/127.0.0.1:{ports[me]}",
                *sum((["--connect", f"tcp/127.0.0.1:{p}"] for p in others), [])]

    with time_limit(90):
        a = _start_agent(procs, tmp_path / "A", "swA", 1, sc, peer_args("A"))
        b = _start_agent(procs, tmp_path / "B", "swB", 2, sc, peer_args("B"))
        conf = load_config(LOOPBACK, listen=[f"tcp/127.0.0.1:{ports['test']}"],
                           connect=[f"tcp/127.0.0.1:{ports['A']}", f"tcp/127.0.0.1:{ports['B']}"], multicast=False)
        with zenoh.open(conf) as s:
            a_hellos, sa = _hello_counter(s, "swA", 1)
            b_hellos, sb = _hello_counter(s, "swB", 2)
            wait_for(lambda: len(a_hellos) >= 3 and len(b_hellos) >= 3, 40, "both agents' Hellos on the network")
            # B's agent 2 speaking on A's key space with its own swarm in the envelope
            forged = encode(Hello(envelope("swB", 2), role="agent", capabilities=("lockstep",)))
            pub = s.declare_publisher("poricov/swA/agent/2/hello")
            n0 = len(a_hellos)
            for _ in range(5):
                pub.put(forged)
                time.sleep(0.05)
            # a few more of A's periodic Hellos (0.5 s apart): the forged ones are long handled
            wait_for(lambda: len(a_hellos) >= n0 + 3, 20, "agent A still announcing")
            for x in (sa, sb, pub):
                x.undeclare()
        ra, rb = _agent_report(a, tmp_path / "A"), _agent_report(b, tmp_path / "B")
    assert ra["core"]["phase"] == "discover" and rb["core"]["phase"] == "discover"
    assert ra["core"]["counters"].get("foreign_swarm") == 5
    assert "foreign_swarm" not in rb["core"]["counters"]  # B never even received A's keys


def test_a_forged_sender_is_rejected_and_counted_in_secure_mode(secure, tmp_path, procs):
    """A swarm member (valid certificate, ACL-allowed) forges: a Hello on agent/2's key whose
    envelope says sender 3, and a Hello from sender 7 of a 3-agent swarm. A real agent in secure
    mode (client of the router) drops both and counts sender_mismatch and unknown_sender; a
    genuine Hello from 2 is accepted (agent 1 answers it)."""
    from poricov.protocol.codec import encode
    from poricov.protocol.messages import Hello, envelope

    certs = secure["certs"]
    sc = _scenario(tmp_path, 3)
    with time_limit(90):
        a = _start_agent(procs, tmp_path / "A", SWARM, 1, sc, ["--zenoh-config", str(certs / "agent.json5")])
        with open_session(certs / "agent.json5") as s:
            hellos, sub = _hello_counter(s, SWARM, 1)
            wait_for(lambda: len(hellos) >= 2, 40, "agent 1's Hellos through the secure router")
            s.put(f"poricov/{SWARM}/agent/2/hello", encode(Hello(envelope(SWARM, 3), role="agent")))
            s.put(f"poricov/{SWARM}/agent/7/hello", encode(Hello(envelope(SWARM, 7), role="agent")))
            t_valid = time.monotonic()
            s.put(f"poricov/{SWARM}/agent/2/hello", encode(Hello(envelope(SWARM, 2), role="agent")))
            wait_for(lambda: any(t > t_valid for t in hellos), 20, "agent 1's answer to the genuine Hello")
            time.sleep(1.0)  # the forged ones were queued before the genuine one: long handled
            sub.undeclare()
        r = _agent_report(a, tmp_path / "A")
    counters = r["core"]["counters"]
    assert counters.get("sender_mismatch") == 1, counters
    assert counters.get("unknown_sender") == 1, counters
    assert r["core"]["phase"] == "discover"


# -- per-agent certificates (deploy/certs.sh --agents N) ------------------------------------------

PER_SWARM = "sec3"
PER_PORT = 19411  # this helper's range (19000–19499)


@pytest.fixture(scope="module")
def per_agent(tmp_path_factory):
    """certs of sec3 with --agents 3 and a secure router with their per-agent ACL."""
    base = tmp_path_factory.mktemp("per-agent")
    certs = make_certs(PER_SWARM, base / PER_SWARM, "--agents", "3", listen=f"tls/127.0.0.1:{PER_PORT}")
    ps = Procs()
    try:
        router = start_router(ps, certs / "router.json5", base)
        yield certs
        os.killpg(router.pid, signal.SIGTERM)
        assert router.wait(timeout=15) == 0, (base / "router.out").read_text()
    finally:
        ps.cleanup()


def test_each_agent_id_gets_its_own_certificate_signed_by_the_swarm_ca(per_agent):
    certs = per_agent
    for name in ("agent-1", "agent-2", "agent-3", "supervisor"):
        subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"), str(certs / f"{name}.pem")],
                       check=True, stdout=subprocess.DEVNULL, timeout=30)
        subject = subprocess.run(["openssl", "x509", "-in", str(certs / f"{name}.pem"), "-noout", "-subject"],
                                 check=True, capture_output=True, text=True, timeout=30).stdout
        assert f"CN = {name}.{PER_SWARM}.poricov" in subject.replace("CN=", "CN = ")
        assert (certs / f"{name}.json5").exists() and oct((certs / f"{name}.key").stat().st_mode & 0o777) == "0o600"
    acl = (certs / "router.json5").read_text()
    assert f'"agent-2.{PER_SWARM}.poricov"' in acl and f'"poricov/{PER_SWARM}/agent/2/**"' in acl
    # re-running keeps the keys (and adds agents)
    before = (certs / "agent-2.key").read_bytes()
    make_certs(PER_SWARM, certs, "--agents", "4", listen=f"tls/127.0.0.1:{PER_PORT}")
    assert (certs / "agent-2.key").read_bytes() == before and (certs / "agent-4.pem").exists()
    bad = subprocess.run(["bash", str(REPO / "deploy" / "certs.sh"), PER_SWARM, str(certs), "--agents", "x"],
                         capture_output=True, text=True, timeout=30)
    assert bad.returncode == 2 and "--agents" in bad.stderr


def test_an_agent_certificate_writes_only_its_own_keys(per_agent):
    """agent-2's puts on agent/2/…, metrics/2 and the shared ring key reach a reader (agent-1);
    its puts on agent 3's keys, and its liveliness token for id 3, never do. The supervisor's
    certificate may command every agent."""
    certs = per_agent
    pre = f"poricov/{PER_SWARM}"
    allowed = [f"{pre}/agent/2/position", f"{pre}/metrics/2", f"{pre}/ring"]
    denied = [f"{pre}/agent/3/position", f"{pre}/metrics/3", f"{pre}/agent/1/hello"]
    with time_limit(60):
        with open_session(certs / "agent-1.json5") as reader, open_session(certs / "agent-2.json5") as a2, \
                open_session(certs / "supervisor.json5") as sup:
            got: dict[str, int] = {}
            lock = threading.Lock()

            def on(sample):
                with lock:
                    k = str(sample.key_expr)
                    got[k] = got.get(k, 0) + 1

            sub = reader.declare_subscriber(f"{pre}/**", on)
            t2 = a2.liveliness().declare_token(f"{pre}/alive/2")
            t3 = a2.liveliness().declare_token(f"{pre}/alive/3")  # impersonating agent 3's token
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                for k in allowed + denied:
                    a2.put(k, b"x")
                sup.put(f"{pre}/cmd/all", b"stop")
                with lock:
                    if all(got.get(k, 0) >= 20 for k in allowed + [f"{pre}/cmd/all"]):
                        break
                time.sleep(0.01)
            for _ in range(20):
                for k in denied:
                    a2.put(k, b"x")
            time.sleep(1.0)
            with lock:
                assert all(got.get(k, 0) >= 20 for k in allowed + [f"{pre}/cmd/all"]), got
                assert not any(k in got for k in denied), got
            alive = {str(r.ok.key_expr) for r in reader.liveliness().get(f"{pre}/alive/*", timeout=2)
                     if r.ok is not None}
            assert alive == {f"{pre}/alive/2"}
            for x in (sub, t2, t3):
                x.undeclare()


def test_a_lockstep_swarm_runs_to_the_end_in_secure_mode_with_per_agent_certificates(tmp_path):
    """Three agents and the supervisor, each with its own certificate (certs.sh --agents 3),
    through the secure router: the per-agent ACL lets through everything a whole run needs —
    every round completes and every agent exits 0 (poricov.runtime.bench.secure's secure deployment)."""
    from poricov.agent.world import COARSE
    from poricov.runtime.bench.secure import make_certs as bench_certs, run_once
    from poricov.runtime.setup.prepare import prepare_run
    from poricov.runtime.setup.scenario_file import load_scenario

    scenario = load_scenario(None, ["agents=3", "iterations=30", "faults=[]", "gains.K_star=1", "gains.T_eps=2",
                                    "surface.generator.vertices=1000"])
    with time_limit(240):
        _, _, options = prepare_run(scenario, tmp_path, resolution=COARSE, workers=1)
        (tmp_path / "scenario.json").write_text(json.dumps(scenario.to_dict()))
        certs = bench_certs("sec4", tmp_path / "sec4", scenario.agents, "tls/127.0.0.1:19431")
        r = run_once("secure", scenario, tmp_path / "secure", options, certs, 19431, timeout=180)
    assert r["outcome"] == "exited" and r["rounds"] == 30, r
    for i in (1, 2, 3):
        summary = json.loads((tmp_path / "secure" / "agents" / str(i) / "agent.json").read_text())
        assert summary["exit_code"] == 0 and summary["core"]["phase"] == "converged", summary.get("core")
