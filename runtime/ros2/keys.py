"""rmw_zenoh's key expressions: topic keys, liveliness tokens and their compact QoS, and the
plain keys of zenoh-bridge-ros2dds — strings only, no session.

From rmw_zenoh's docs/design.md ("Topic and Service name mapping to Zenoh key expressions",
"Graph Cache") and liveliness_utils.cpp:

  topic     <domain_id>/<fully qualified name without the leading '/'>/<dds type name>/<type hash>
            0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45…8d2a
  node      @ros2_lv/<domain_id>/<session id>/<node id>/<node id>/NN/<enclave>/<namespace>/<node name>
  pub, sub  @ros2_lv/<domain_id>/<session id>/<node id>/<entity id>/MP|MS/<enclave>/<namespace>/<node name>/
            <topic>/<dds type name>/<type hash>/<qos>

where enclave, namespace and topic are mangled ('/' → '%', the empty name '%'), the session id
is the Zenoh id in lowercase hex, and <qos> lists only what differs from rmw_zenoh's default
profile (reliable, volatile, keep-last 42, infinite deadline, lifespan and lease, automatic
liveliness): a keep-last-10 reliable topic is "::,10:,:,:,,". Humble's rmw_zenoh puts
"TypeHashNotSupported" where the hash goes. The bridge maps a ROS name to the key without the
leading '/' (robot1/cmd_vel): no domain, type or hash.
"""
from __future__ import annotations

from dataclasses import dataclass

ADMIN_SPACE = "@ros2_lv"
NODE, PUBLISHER, SUBSCRIPTION = "NN", "MP", "MS"
HUMBLE_TYPE_HASH = "TypeHashNotSupported"

# rmw_qos_*_policy_e values (rmw/types.h), and rmw_zenoh's defaults the compact QoS omits.
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2
DEFAULT_DEPTH = 42


def fully_qualified_name(namespace: str, name: str) -> str:
    """The ROS fully qualified name: /<namespace>/<name> for a relative name, the name itself when
    it is absolute ("/cmd_vel"). ("robot1", "cmd_vel") → "/robot1/cmd_vel"; ("", "odom") → "/odom"."""
    if not name or name.strip("/") == "":
        raise ValueError(f"a ROS topic name must not be empty, got {name!r}")
    if name.startswith("/"):
        return "/" + name.strip("/")
    ns = namespace.strip("/")
    return f"/{ns}/{name.strip('/')}" if ns else f"/{name.strip('/')}"


def mangle(name: str) -> str:
    """'/' → '%' (a key chunk may not hold '/'); the empty name (or "/") is "%"."""
    return name.replace("/", "%") if name.strip("/") else "%"


def dds_type_name(msgtype: str) -> str:
    """"geometry_msgs/msg/Twist" → "geometry_msgs::msg::dds_::Twist_" (the CDR type name)."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise ValueError(f"a ROS message type is package/msg/Name, got {msgtype!r}")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def qos_keyexpr(reliability: int = RELIABLE, durability: int = VOLATILE, history: int = KEEP_LAST,
                depth: int = 10) -> str:
    """rmw_zenoh's qos_to_keyexpr for a profile with default deadline, lifespan and liveliness:
    <reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<s>,<ns>,
    each field empty when it is the default."""
    def field(value: int, default: int) -> str:
        return "" if value == default else str(int(value))

    return (f"{field(reliability, RELIABLE)}:{field(durability, VOLATILE)}:"
            f"{field(history, KEEP_LAST)},{field(depth, DEFAULT_DEPTH)}:,:,:,,")


def topic_key(domain: int, namespace: str, topic: str, msgtype: str, type_hash: str) -> str:
    """The rmw_zenoh data key of a topic."""
    fqn = fully_qualified_name(namespace, topic)
    return f"{int(domain)}/{fqn.lstrip('/')}/{dds_type_name(msgtype)}/{type_hash}"


def bridge_key(namespace: str, topic: str) -> str:
    """The zenoh-bridge-ros2dds key of a topic: its fully qualified name without the leading '/'."""
    return fully_qualified_name(namespace, topic).lstrip("/")


def node_token(domain: int, session_id: str, node_id: int, namespace: str, node_name: str, enclave: str = "") -> str:
    """The liveliness token that makes a node visible to `ros2 node list`."""
    return "/".join([ADMIN_SPACE, str(int(domain)), session_id, str(node_id), str(node_id), NODE,
                     mangle(enclave), mangle(_ns(namespace)), node_name])


def entity_token(domain: int, session_id: str, node_id: int, entity_id: int, kind: str, namespace: str,
                 node_name: str, topic: str, msgtype: str, type_hash: str, qos: str, enclave: str = "") -> str:
    """The liveliness token of a publisher (kind "MP") or subscription ("MS") on `topic` (relative
    to the node's namespace, or absolute): what `ros2 topic list` shows."""
    if kind not in (PUBLISHER, SUBSCRIPTION):
        raise ValueError(f"entity kind {kind!r}: use {PUBLISHER!r} (publisher) or {SUBSCRIPTION!r} (subscription)")
    return "/".join([ADMIN_SPACE, str(int(domain)), session_id, str(node_id), str(entity_id), kind,
                     mangle(enclave), mangle(_ns(namespace)), node_name,
                     mangle(fully_qualified_name(namespace, topic)), dds_type_name(msgtype), type_hash, qos])


def _ns(namespace: str) -> str:
    ns = namespace.strip("/")
    return f"/{ns}" if ns else ""


@dataclass(frozen=True)
class Endpoint:
    """One topic as a profile puts it on Zenoh: the data key and, for rmw_zenoh, whether samples
    carry the 33-byte attachment (the bridge's do not)."""

    key: str
    attachment: bool
