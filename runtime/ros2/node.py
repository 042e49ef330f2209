"""One ROS 2 node over a Zenoh session, as rmw_zenoh lays it out: a node liveliness token,
publishers that attach (sequence, timestamp, GID) to every sample and announce themselves with an
MP token, subscriptions that drop samples without that attachment (as rmw_zenoh does) and
announce themselves with an MS token. With the bridge profile (zenoh-bridge-ros2dds): plain keys,
no attachment, no tokens (the bridge announces the ROS side itself).

Profile says which robot and how to reach its topics; the agent's link
(poricov.runtime.ros2.robot_link) and the stand-in robot (poricov.runtime.ros2.standin_robot) are
both built on Ros2Node. Callbacks run on Zenoh threads and only decode and store.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

from poricov.runtime.ros2 import keys
from poricov.runtime.ros2.attachment import decode_attachment, encode_attachment, gid_of
from poricov.runtime.ros2.messages import COMMAND_TYPES, DISTROS, POSE_STAMPED, POSE_TYPES, TWIST, type_hash


@dataclass(frozen=True)
class Profile:
    """How one robot's topics are put on Zenoh.

    namespace   : the robot's ROS namespace ("robot1"; "" for none).
    domain      : ROS_DOMAIN_ID (rmw_zenoh puts it first in every key).
    distro      : "jazzy" (RIHS01 type hashes in the keys) or "humble" ("TypeHashNotSupported").
    bridge      : True for zenoh-bridge-ros2dds keys (<namespace>/<topic>, no attachment).
    pose_topic, pose_type : where the robot publishes its pose (PoseStamped or Odometry).
    cmd_topic, cmd_type   : where it takes velocity commands (Twist or TwistStamped).
    depth       : keep-last depth announced in the liveliness tokens' QoS.
    """

    namespace: str
    domain: int = 0
    distro: str = "jazzy"
    bridge: bool = False
    pose_topic: str = "pose"
    pose_type: str = POSE_STAMPED
    cmd_topic: str = "cmd_vel"
    cmd_type: str = TWIST
    depth: int = 10

    def __post_init__(self):
        if self.distro not in DISTROS:
            raise ValueError(f"ROS 2 distro {self.distro!r}: use one of {', '.join(DISTROS)}")
        if self.pose_type not in POSE_TYPES:
            raise ValueError(f"pose type {self.pose_type!r}: use one of {', '.join(POSE_TYPES)}")
        if self.cmd_type not in COMMAND_TYPES:
            raise ValueError(f"command type {self.cmd_type!r}: use one of {', '.join(COMMAND_TYPES)}")
        if self.domain < 0:
            raise ValueError(f"ROS domain id must be ≥ 0, got {self.domain}")

    def key(self, topic: str, msgtype: str) -> str:
        """The Zenoh key of `topic` (relative to the namespace, or absolute) carrying `msgtype`."""
        if self.bridge:
            return keys.bridge_key(self.namespace, topic)
        return keys.topic_key(self.domain, self.namespace, topic, msgtype, type_hash(msgtype, self.distro))


ROBOT_ROUTER = "tcp/127.0.0.1:7447"  # rmw_zenohd's default endpoint


class Publisher:
    """One topic's publisher: put(payload) sends the CDR bytes with the rmw_zenoh attachment."""

    def __init__(self, node: "Ros2Node", topic: str, msgtype: str, entity_id: int):
        p = node.profile
        self.key = p.key(topic, msgtype)
        self.token = node._entity_token(keys.PUBLISHER, entity_id, topic, msgtype)
        self.gid = gid_of(self.token)
        self._pub = node.session.declare_publisher(self.key)
        self._attach = not p.bridge
        self.sequence = 0

    def put(self, payload: bytes) -> None:
        self.sequence += 1
        if self._attach:
            att = encode_attachment(self.sequence, time.time_ns(), self.gid)
            self._pub.put(payload, attachment=att)
        else:
            self._pub.put(payload)


class Ros2Node:
    """A ROS 2 node named `node_name` in `profile.namespace` on an open Zenoh session."""

    def __init__(self, session, profile: Profile, node_name: str):
        self.session = session
        self.profile = profile
        self.node_name = node_name
        self.session_id = str(session.info.zid())
        self._tokens: list = []
        self._subs: list = []
        self._next_entity = 1
        self.counters = {"received": 0, "no_attachment": 0, "bad_attachment": 0}
        self._lock = threading.Lock()
        self.node_token = keys.node_token(profile.domain, self.session_id, 0, profile.namespace, node_name)
        self._declare_token(self.node_token)

    def _entity_token(self, kind: str, entity_id: int, topic: str, msgtype: str) -> str:
        p = self.profile
        return keys.entity_token(p.domain, self.session_id, 0, entity_id, kind, p.namespace, self.node_name, topic,
                                 msgtype, type_hash(msgtype, p.distro),
                                 keys.qos_keyexpr(depth=p.depth))

    def _declare_token(self, token: str) -> None:
        if not self.profile.bridge:
            self._tokens.append(self.session.liveliness().declare_token(token))

    def _entity(self) -> int:
        e, self._next_entity = self._next_entity, self._next_entity + 1
        return e

    def publisher(self, topic: str, msgtype: str) -> Publisher:
        pub = Publisher(self, topic, msgtype, self._entity())
        self._declare_token(pub.token)
        return pub

    def subscribe(self, topic: str, msgtype: str, on_payload: Callable[[bytes], None]) -> str:
        """Call on_payload(CDR bytes) for each sample on `topic` (rmw_zenoh: those with a valid
        attachment; others are counted and dropped). Returns the key."""
        key = self.profile.key(topic, msgtype)
        attach = not self.profile.bridge

        def listener(sample) -> None:
            if attach:
                a = sample.attachment
                if a is None:
                    self._count("no_attachment")
                    return
                try:
                    decode_attachment(a.to_bytes())
                except ValueError:
                    self._count("bad_attachment")
                    return
            self._count("received")
            on_payload(sample.payload.to_bytes())

        self._subs.append(self.session.declare_subscriber(key, listener))
        # declared after the subscriber, like every token here (a peer that sees it can send)
        self._declare_token(self._entity_token(keys.SUBSCRIPTION, self._entity(), topic, msgtype))
        return key

    def _count(self, what: str) -> None:
        with self._lock:
            self.counters[what] += 1

    def statistics(self) -> dict:
        with self._lock:
            return dict(self.counters)

    def close(self) -> None:
        """Withdraw the tokens (the topics leave `ros2 topic list`) and the subscriptions."""
        for t in self._tokens:
            t.undeclare()
        for s in self._subs:
            s.undeclare()
        self._tokens, self._subs = [], []


def session_config(mode: str = "client", connect: Sequence[str] = (), listen: Sequence[str] = (),
                   config_path: str | None = None):
    """A zenoh.Config for a ROS 2 robot's network: by default a client of the robot's rmw_zenohd
    (tcp/<robot>:7447; its router does not forward between peers), multicast scouting off."""
    from poricov.runtime.node.session import DEPLOY_ZENOH, load_config

    if mode not in ("client", "peer", "router"):
        raise ValueError(f"zenoh mode {mode!r}: use client, peer or router")
    path = config_path or str(DEPLOY_ZENOH / ("client.json5" if mode == "client" else "loopback.json5"))
    if mode == "client":
        return load_config(path, mode=mode, connect=list(connect) or [ROBOT_ROUTER], multicast=False)
    return load_config(path, mode=mode, connect=list(connect), listen=list(listen), multicast=False)
