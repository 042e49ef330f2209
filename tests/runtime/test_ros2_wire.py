"""The ROS 2 wire format against published constants, not against our own encoder: rmw_zenoh's
key and token strings (its docs/design.md examples), the Jazzy type hashes as `ros2 topic info
--verbose` prints them, the 33-byte attachment as zenoh-ext serializes it, CDR bytes packed by hand."""
from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from poricov.runtime.ros2 import keys
from poricov.runtime.ros2.attachment import ATTACHMENT_SIZE, decode_attachment, encode_attachment, gid_of
from poricov.runtime.ros2.frames import Registration, SurfaceChart
from poricov.runtime.ros2.messages import (ODOMETRY, POSE_COV_STAMPED, POSE_STAMPED, TWIST, TWIST_STAMPED, decode_pose, decode_twist,
                                           encode_pose, encode_twist, quaternion_of_axes, quaternion_of_yaw, type_hash,
                                           yaw_of)
from poricov.runtime.ros2.node import Profile
from poricov.runtime.ros2.robot_link import surface_unicycle_command

TWIST_HASH = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
POSE_STAMPED_HASH = "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8"
ODOMETRY_HASH = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"


# -- type hashes ---------------------------------------------------------------------------------
def test_jazzy_type_hashes_are_the_published_ones_and_humble_has_none():
    assert type_hash(TWIST) == TWIST_HASH
    assert type_hash(POSE_STAMPED) == POSE_STAMPED_HASH
    assert type_hash(ODOMETRY) == ODOMETRY_HASH
    assert type_hash(POSE_COV_STAMPED) == "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e"
    assert type_hash("std_msgs/msg/String") == STRING_HASH  # rmw_zenoh design.md's chatter example
    assert type_hash(TWIST, "humble") == "TypeHashNotSupported"
    with pytest.raises(ValueError, match="distro"):
        type_hash(TWIST, "rolling-ish")


# -- keys and liveliness tokens ------------------------------------------------------------------
def test_topic_keys_are_rmw_zenohs():
    # design.md: "chatter topic, using /robot1 as a namespace"
    assert keys.topic_key(0, "robot1", "chatter", "std_msgs/msg/String", STRING_HASH) == \
        "0/robot1/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    assert keys.topic_key(0, "", "chatter", "std_msgs/msg/String", STRING_HASH) == \
        "0/chatter/std_msgs::msg::dds_::String_/" + STRING_HASH
    assert Profile("robot1").key("cmd_vel", TWIST) == "0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/" + TWIST_HASH
    assert Profile("/robot1/", domain=3, distro="humble").key("/odom", ODOMETRY) == \
        "3/odom/nav_msgs::msg::dds_::Odometry_/TypeHashNotSupported"          # absolute name: no namespace
    assert Profile("robot1", bridge=True).key("cmd_vel", TWIST) == "robot1/cmd_vel"
    with pytest.raises(ValueError):
        keys.dds_type_name("Twist")


def test_liveliness_tokens_are_rmw_zenohs():
    zid = "aac3178e146ba6f1fc6e6a4085e77f21"
    # design.md's listener node and its subscription (domain 2, keep-last 10)
    assert keys.node_token(2, zid, 0, "", "listener") == f"@ros2_lv/2/{zid}/0/0/NN/%/%/listener"
    assert keys.entity_token(2, zid, 0, 10, "MS", "", "listener", "chatter", "std_msgs/msg/String", STRING_HASH,
                             keys.qos_keyexpr(depth=10)) == \
        f"@ros2_lv/2/{zid}/0/10/MS/%/%/listener/%chatter/std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
    # in a namespace: the namespace and the topic are mangled
    assert keys.entity_token(0, zid, 0, 3, "MP", "robot1", "poricov_agent", "cmd_vel", TWIST, TWIST_HASH,
                             keys.qos_keyexpr()) == \
        f"@ros2_lv/0/{zid}/0/3/MP/%/%robot1/poricov_agent/%robot1%cmd_vel/geometry_msgs::msg::dds_::Twist_/{TWIST_HASH}/::,10:,:,:,,"
    assert keys.qos_keyexpr(reliability=keys.BEST_EFFORT, depth=5) == "2::,5:,:,:,,"
    assert keys.qos_keyexpr(depth=42) == "::,:,:,:,,"   # all defaults: every field empty


# -- attachment ------------------------------------------------------------------------------------
def test_attachment_layout_is_33_bytes_le():
    gid = bytes(range(16))
    a = encode_attachment(5, 1_700_000_000_123_456_789, gid)
    assert len(a) == ATTACHMENT_SIZE == 33
    assert a[:8] == (5).to_bytes(8, "little") and a[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert a[16] == 16 and a[17:] == gid
    back = decode_attachment(a)
    assert (back.sequence, back.timestamp_ns, back.gid) == (5, 1_700_000_000_123_456_789, gid)
    for bad in (a[:-1], a[:16] + b"\x10" + gid + b"x", a[:16] + b"\x08" + gid):
        with pytest.raises(ValueError):
            decode_attachment(bad)
    assert len(gid_of("@ros2_lv/0/x")) == 16 and gid_of("a") != gid_of("b")


def test_attachment_is_what_zenoh_ext_serializes():
    import zenoh.ext as ze

    gid = bytes(range(100, 116))
    ref = ze.z_serialize((ze.Int64(7), ze.Int64(-3), gid)).to_bytes()  # rmw_zenoh's zenoh::ext::Serializer
    assert encode_attachment(7, -3, gid) == ref


# -- CDR -----------------------------------------------------------------------------------------------
def test_twist_cdr_bytes_by_hand():
    b = encode_twist(0.25, -0.5)
    assert b == b"\x00\x01\x00\x00" + struct.pack("<6d", 0.25, 0, 0, 0, 0, -0.5)
    lin, ang = decode_twist(b)
    assert lin.tolist() == [0.25, 0, 0] and ang.tolist() == [0, 0, -0.5]


def test_twist_stamped_and_pose_stamped_cdr_bytes_by_hand():
    stamp = 12 * 10**9 + 345
    # header: int32 sec, uint32 nanosec, string (uint32 length incl. NUL, bytes, NUL), padding to 8
    frame = b"map\x00"
    header = struct.pack("<iiI", 12, 345, len(frame)) + frame          # 16 bytes after the encapsulation
    ts = encode_twist(0.1, 0.2, TWIST_STAMPED, stamp_ns=stamp, frame_id="map")
    assert ts == b"\x00\x01\x00\x00" + header + struct.pack("<6d", 0.1, 0, 0, 0, 0, 0.2)
    q = quaternion_of_yaw(0.3)
    ps = encode_pose([1.0, -2.0, 0.5], q, stamp, "map")
    assert ps == b"\x00\x01\x00\x00" + header + struct.pack("<7d", 1.0, -2.0, 0.5, *q)
    pose = decode_pose(ps)
    assert pose.position.tolist() == [1.0, -2.0, 0.5] and pose.stamp_ns == stamp and pose.frame_id == "map"
    assert pose.yaw == pytest.approx(0.3, abs=1e-15)


@pytest.mark.parametrize("msgtype", [ODOMETRY, POSE_COV_STAMPED])
def test_odometry_and_amcl_pose_carry_the_pose(msgtype):
    q = quaternion_of_yaw(-1.2)
    od = encode_pose([0.3, 0.4, 0.0], q, 5, "odom", msgtype)
    p = decode_pose(od, msgtype)
    assert p.position.tolist() == [0.3, 0.4, 0.0] and p.frame_id == "odom" and p.yaw == pytest.approx(-1.2)
    assert struct.pack("<7d", 0.3, 0.4, 0.0, *q) in od           # the pose's 7 doubles, then 36 of covariance
    assert od.endswith(struct.pack("<36d", *[0.0] * 36) if msgtype == POSE_COV_STAMPED else b"")


# -- frames ----------------------------------------------------------------------------------------
def test_orientation_helpers():
    for yaw in (-3.0, -1.0, 0.0, 0.5, 2.9):
        assert yaw_of(quaternion_of_yaw(yaw)) == pytest.approx(yaw, abs=1e-12)
        q = quaternion_of_axes([math.cos(yaw), math.sin(yaw), 0.0], [0, 0, 1])
        assert yaw_of(q) == pytest.approx(yaw, abs=1e-12) and np.linalg.norm(q) == pytest.approx(1.0)


def test_registration_fit_recovers_a_similarity():
    reg = Registration(offset=(1.0, -2.0, 0.1), yaw=0.7, scale=0.5)
    pts = np.array([[0, 0, 0], [2, 0, 0], [0, 3, 0], [1, 1, 0]], float)
    fit = Registration.fit(pts, np.array([reg.to_mesh(p) for p in pts]))
    assert fit.yaw == pytest.approx(0.7) and fit.scale == pytest.approx(0.5)
    assert np.allclose(fit.offset, reg.offset)


def test_surface_chart_projects_then_maps():
    # two triangles of the plane z = 0 over [0, 1]², mapped by W = 0.5 · (x, y)
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    chart = SurfaceChart(V, F, 0.5 * V[:, :2])
    assert np.allclose(chart.to_xi([0.4, 0.2, 0.3]), [0.2, 0.1])     # 0.3 above S: projected down
    assert np.allclose(chart.to_xi([1.5, 0.5, 0.0]), [0.5, 0.25])    # off the edge: nearest point of S
    assert np.allclose(chart.tangent_to_xi([0.5, 0.5, 0], [1.0, 0.0, 0.0]), [0.5, 0.0])


def test_surface_unicycle_command_on_a_tilted_plane():
    up = np.array([0.0, -math.sin(0.4), math.cos(0.4)])          # a floor tilted about x
    fwd = np.array([1.0, 0.0, 0.0])
    left = np.cross(up, fwd)
    assert surface_unicycle_command(fwd, up, 0.1 * fwd, 0.2, 1.0) == pytest.approx((0.1, 0.0))
    v, w = surface_unicycle_command(fwd, up, 0.1 * left, 0.2, 1.0)
    assert abs(v) < 1e-12 and w == 1.0                                # to its left: turn left in place
    v, w = surface_unicycle_command(fwd, up, 0.1 * (fwd + left) + 0.3 * up, 0.2, 1.0)
    assert v == pytest.approx(0.1 * math.sqrt(2) * math.cos(math.pi / 4)) and w == 1.0   # normal part ignored
