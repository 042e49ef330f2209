"""Where a ZenohLink runs its subscribers: on Zenoh's receiving threads (direct) for swarms the
cores carry, through a channel beyond (poricov.runtime.node.session.loopback_crowded),
so a receiving thread never waits for the GIL behind an agent's computation. Two real sessions
in this process on loopback (ports 17650, 17651)."""
from __future__ import annotations

import random
import threading
import time
from pathlib import Path

from poricov.runtime.node.session import (AGENTS_PER_CORE_AT_BASE_LEASE, LOOPBACK_CONFIG, ZenohLink, load_config,
                                          loopback_crowded, loopback_endpoint)
from tests.runtime.test_zenoh_helpers import time_limit, wait_for


def test_a_host_is_crowded_beyond_the_agents_its_cores_carry():
    per_core = AGENTS_PER_CORE_AT_BASE_LEASE
    assert not loopback_crowded(2 * per_core, cores=2)
    assert loopback_crowded(2 * per_core + 1, cores=2)
    assert not loopback_crowded(48, cores=8) and loopback_crowded(48, cores=2)


def test_the_supervisor_tells_a_crowded_loopback_swarm_to_use_channels_and_dial_by_order(tmp_path):
    from poricov.runtime.swarm.supervisor import Supervisor

    big = 1 + AGENTS_PER_CORE_AT_BASE_LEASE * 64
    import json

    sup = Supervisor(swarm="cb", out=tmp_path / "big", n_agents=big, base_port=30000)
    assert sup.options.get("direct_callbacks") == "0"
    conf = json.loads(Path(sup._agent_config(1)).read_text())
    assert conf["scouting"]["gossip"]["autoconnect"] == {"router": [], "peer": []}  # gossip dials nobody
    small = Supervisor(swarm="cb", out=tmp_path / "small", n_agents=2, base_port=30000)
    assert "direct_callbacks" not in small.options
    assert "autoconnect" not in json.loads(Path(small._agent_config(1)).read_text())["scouting"]["gossip"]
    own = Supervisor(swarm="cb", out=tmp_path / "own", n_agents=big, base_port=30000, zenoh_config=str(LOOPBACK_CONFIG))
    assert "direct_callbacks" not in own.options  # a config of the user's: its links are theirs


def test_a_channel_fed_subscriber_hears_every_sample_while_the_gil_is_held():
    """Samples that arrive while this process holds the GIL in one long C call (list.sort) are
    all delivered afterwards, on a Python thread that is not Zenoh's."""
    with time_limit(60):
        a = ZenohLink(load_config(LOOPBACK_CONFIG, listen=[loopback_endpoint(17650)], multicast=False))
        b = ZenohLink(load_config(LOOPBACK_CONFIG, listen=[loopback_endpoint(17651)],
                                  connect=[loopback_endpoint(17650)], multicast=False), direct_callbacks=False)
        try:
            got: list[tuple[int, bytes]] = []
            b.subscribe("poricov/cb/x", lambda _k, data: got.append((threading.get_ident(), data)))
            wait_for(lambda: a.put("poricov/cb/x", b"warm") or got, 20, "a first sample")
            sender = threading.Thread(target=lambda: [a.put("poricov/cb/x", k.to_bytes(4, "little")) or time.sleep(0.002)
                                                      for k in range(200)])
            xs = [random.random() for _ in range(2_000_000)]
            sender.start()
            xs.sort()  # one C call: the GIL stays with this thread until it returns
            sender.join()

            def sent():
                return [int.from_bytes(d, "little") for _, d in got if d != b"warm"]  # (late warm-ups aside)

            wait_for(lambda: len(sent()) >= 200, 20, "every sample sent while the GIL was busy")
            assert sent() == list(range(200))
            assert threading.get_ident() not in {i for i, _ in got}
        finally:
            b.close()
            a.close()
