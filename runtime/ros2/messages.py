"""The ROS 2 messages a robot link speaks — Twist (and TwistStamped) out, PoseStamped, Odometry or
PoseWithCovarianceStamped (AMCL's amcl_pose) in — as CDR bytes, and their RIHS01 type hashes, through rosbags' message definitions.

Payloads are plain ROS 2 CDR, little-endian (encapsulation header 00 01 00 00), byte-identical
to what rmw_zenoh and the bridge carry. Hashes: rosbags' hash_rihs01 over the Jazzy definitions,
checked at import against the published Jazzy hashes below; Humble has none (its rmw_zenoh puts
"TypeHashNotSupported" in the key).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from poricov.runtime.ros2.keys import HUMBLE_TYPE_HASH

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
COMMAND_TYPES = (TWIST, TWIST_STAMPED)
POSE_TYPES = (POSE_STAMPED, ODOMETRY, POSE_COV_STAMPED)
DISTROS = ("jazzy", "humble")

JAZZY_HASHES = {
    # As `ros2 topic info --verbose` prints them on Jazzy (and rmw_zenoh puts them in its keys).
    TWIST: "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    TWIST_STAMPED: "RIHS01_5f0fcd4f81d5d06ad9b4c4c63e3ea51b82d6ae4d0558f1d475229b1121db6f64",
    POSE_STAMPED: "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    ODOMETRY: "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    POSE_COV_STAMPED: "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e",
}


@lru_cache(maxsize=None)
def typestore(distro: str = "jazzy"):
    """rosbags' type store of that distro's standard messages."""
    from rosbags.typesys import Stores, get_typestore

    stores = {"jazzy": Stores.ROS2_JAZZY, "humble": Stores.ROS2_HUMBLE}
    if distro not in stores:
        raise ValueError(f"ROS 2 distro {distro!r}: use one of {', '.join(DISTROS)}")
    return get_typestore(stores[distro])


def type_hash(msgtype: str, distro: str = "jazzy") -> str:
    """The type hash that goes in an rmw_zenoh key: RIHS01_<64 hex> (Jazzy), TypeHashNotSupported (Humble)."""
    if distro == "humble":
        typestore(distro).types[msgtype]  # an unknown type is an error here too
        return HUMBLE_TYPE_HASH
    h = typestore(distro).hash_rihs01(msgtype)
    known = JAZZY_HASHES.get(msgtype)
    if known is not None and h != known:
        raise RuntimeError(f"rosbags computes {h} for {msgtype}, the published Jazzy hash is {known}")
    return h


@dataclass(frozen=True)
class Pose:
    """A robot's pose in the frame `frame_id`: position (3,), orientation quaternion (x, y, z, w),
    stamp_ns (header stamp, ns)."""

    position: np.ndarray
    orientation: np.ndarray
    stamp_ns: int
    frame_id: str

    @property
    def yaw(self) -> float:
        """Rotation about z (rad): the heading of a robot driving on a horizontal floor."""
        return yaw_of(self.orientation)

    @property
    def axes(self) -> tuple[np.ndarray, np.ndarray]:
        """(forward, up) unit vectors of the robot: its x and z axes in the frame (REP-103)."""
        R = rotation_of(self.orientation)
        return R[:, 0], R[:, 2]


def yaw_of(q) -> float:
    x, y, z, w = (float(c) for c in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_of_yaw(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)])


def rotation_of(q) -> np.ndarray:
    """(3, 3) rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = (float(c) for c in q)
    n = math.sqrt(x * x + y * y + z * z + w * w) or 1.0
    x, y, z, w = x / n, y / n, z / n, w / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def quaternion_of_axes(forward, up) -> np.ndarray:
    """The unit quaternion whose rotation takes x to `forward` and z to `up` (orthonormalised)."""
    f = np.asarray(forward, dtype=float)
    f = f / np.linalg.norm(f)
    z = np.asarray(up, dtype=float)
    z = z - (z @ f) * f
    z = z / np.linalg.norm(z)
    R = np.column_stack([f, np.cross(z, f), z])
    t = np.trace(R)
    if t > 0:
        s = 2.0 * math.sqrt(t + 1.0)
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(1.0 + R[i, i] - R[j, j] - R[k, k])
        q = [0.0, 0.0, 0.0, (R[k, j] - R[j, k]) / s]
        q[i], q[j], q[k] = 0.25 * s, (R[j, i] + R[i, j]) / s, (R[k, i] + R[i, k]) / s
    return np.array(q)


def _stamp(ts, stamp_ns: int):
    Time = ts.types["builtin_interfaces/msg/Time"]
    return Time(sec=int(stamp_ns // 1_000_000_000), nanosec=int(stamp_ns % 1_000_000_000))


def encode_twist(v: float, omega: float, msgtype: str = TWIST, distro: str = "jazzy", stamp_ns: int = 0,
                 frame_id: str = "") -> bytes:
    """CDR of a Twist (or TwistStamped) with linear.x = v, angular.z = ω, the rest 0."""
    ts = typestore(distro)
    V = ts.types["geometry_msgs/msg/Vector3"]
    twist = ts.types[TWIST](linear=V(x=float(v), y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=float(omega)))
    if msgtype == TWIST:
        return bytes(ts.serialize_cdr(twist, TWIST))
    if msgtype == TWIST_STAMPED:
        H = ts.types["std_msgs/msg/Header"]
        msg = ts.types[TWIST_STAMPED](header=H(stamp=_stamp(ts, stamp_ns), frame_id=frame_id), twist=twist)
        return bytes(ts.serialize_cdr(msg, TWIST_STAMPED))
    raise ValueError(f"command type {msgtype!r}: use one of {', '.join(COMMAND_TYPES)}")


def decode_twist(data: bytes, msgtype: str = TWIST, distro: str = "jazzy") -> tuple[np.ndarray, np.ndarray]:
    """(linear (3,), angular (3,)) of a Twist or TwistStamped."""
    msg = typestore(distro).deserialize_cdr(bytes(data), msgtype)
    t = msg.twist if msgtype == TWIST_STAMPED else msg
    return (np.array([t.linear.x, t.linear.y, t.linear.z]), np.array([t.angular.x, t.angular.y, t.angular.z]))


def encode_pose(position, orientation, stamp_ns: int, frame_id: str, msgtype: str = POSE_STAMPED,
                distro: str = "jazzy", child_frame_id: str = "base_link") -> bytes:
    """CDR of a PoseStamped (or an Odometry with this pose and zero twist, or a
    PoseWithCovarianceStamped; covariances zero)."""
    ts = typestore(distro)
    P, Q = ts.types["geometry_msgs/msg/Point"], ts.types["geometry_msgs/msg/Quaternion"]
    px, py, pz = (float(c) for c in position)
    qx, qy, qz, qw = (float(c) for c in orientation)
    pose = ts.types["geometry_msgs/msg/Pose"](position=P(x=px, y=py, z=pz), orientation=Q(x=qx, y=qy, z=qz, w=qw))
    header = ts.types["std_msgs/msg/Header"](stamp=_stamp(ts, stamp_ns), frame_id=frame_id)
    if msgtype == POSE_STAMPED:
        return bytes(ts.serialize_cdr(ts.types[POSE_STAMPED](header=header, pose=pose), POSE_STAMPED))
    if msgtype == POSE_COV_STAMPED:
        cov = ts.types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36))
        return bytes(ts.serialize_cdr(ts.types[POSE_COV_STAMPED](header=header, pose=cov), POSE_COV_STAMPED))
    if msgtype == ODOMETRY:
        V = ts.types["geometry_msgs/msg/Vector3"]
        twist = ts.types[TWIST](linear=V(x=0.0, y=0.0, z=0.0), angular=V(x=0.0, y=0.0, z=0.0))
        msg = ts.types[ODOMETRY](
            header=header, child_frame_id=child_frame_id,
            pose=ts.types["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=ts.types["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)))
        return bytes(ts.serialize_cdr(msg, ODOMETRY))
    raise ValueError(f"pose type {msgtype!r}: use one of {', '.join(POSE_TYPES)}")


def decode_pose(data: bytes, msgtype: str = POSE_STAMPED, distro: str = "jazzy") -> Pose:
    """The Pose in a PoseStamped, an Odometry or a PoseWithCovarianceStamped (their pose.pose)."""
    msg = typestore(distro).deserialize_cdr(bytes(data), msgtype)
    if msgtype in (ODOMETRY, POSE_COV_STAMPED):
        pose = msg.pose.pose
    elif msgtype == POSE_STAMPED:
        pose = msg.pose
    else:
        raise ValueError(f"pose type {msgtype!r}: use one of {', '.join(POSE_TYPES)}")
    st = msg.header.stamp
    p, q = pose.position, pose.orientation
    return Pose(np.array([p.x, p.y, p.z]), np.array([q.x, q.y, q.z, q.w]),
                int(st.sec) * 1_000_000_000 + int(st.nanosec), str(msg.header.frame_id))
