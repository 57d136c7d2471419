"""rmw_zenoh's wire format, byte for byte against its specification.

Vectors: ros2/rmw_zenoh ``docs/design.md`` (the ``chatter`` key expressions and the
``talker`` / ``listener`` liveliness tokens, verbatim), the JointState hash checked with
rosbags 0.11.9 (docs/messages.md), zenoh's own serializer (the attachment is what
zenoh-cpp's ``ext::Serializer`` writes for ``(int64, int64, std::array<uint8_t, 16>)``, and
zenoh-python's ``z_serialize`` is the same format) and two CDR implementations (rosbags
and mcap-ros2-support's decoder).
"""

from __future__ import annotations

import struct

import numpy as np
import pytest
import xxhash
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from zenoh.ext import Int64, UInt8, z_serialize

from shared import hand_model as hm
from shared import keys
from shared import rmw_zenoh as rz
from shared import ros2_msgs as rm

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"


def test_type_hashes_are_rihs01_of_the_definitions() -> None:
    assert rm.type_hash("std_msgs/msg/String") == STRING_HASH  # design.md
    assert rm.type_hash(rm.JOINT_STATE) == JOINT_STATE_HASH
    for t in (rm.FLOAT64_MULTI_ARRAY, rm.JOINT_TRAJECTORY):
        assert rm.type_hash(t).startswith("RIHS01_") and len(rm.type_hash(t)) == 7 + 64


def test_topic_key_expressions_match_the_design_document() -> None:
    assert (
        keys.ros2_topic(0, "/chatter", "std_msgs/msg/String", STRING_HASH)
        == f"0/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert (
        keys.ros2_topic(0, "/robot1/chatter", "std_msgs/msg/String", STRING_HASH)
        == f"0/robot1/chatter/std_msgs::msg::dds_::String_/{STRING_HASH}"
    )
    assert (
        keys.ros2_topic(0, "/rh/joint_states", rm.JOINT_STATE, JOINT_STATE_HASH)
        == "0/rh/joint_states/sensor_msgs::msg::dds_::JointState_/" + JOINT_STATE_HASH
    )
    assert keys.ros2_topic(0, "/a", "std_msgs/msg/String", "TypeHashNotSupported").endswith(
        "/TypeHashNotSupported"
    )  # Humble
    for bad in ("rh/joint_states", "/rh/", "/rh//x", "/rh/*", "/1x"):
        with pytest.raises(ValueError, match="fully qualified"):
            keys.ros2_topic(0, bad, rm.JOINT_STATE, JOINT_STATE_HASH)
    with pytest.raises(ValueError, match="ROS_DOMAIN_ID"):
        keys.ros2_topic(233, "/a", rm.JOINT_STATE, JOINT_STATE_HASH)


def test_liveliness_tokens_match_the_design_document() -> None:
    assert (
        keys.ros2_node_token(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, "/", "listener")
        == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    )
    listener = keys.ros2_entity_token(
        2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "MS", "/", "listener", "/chatter",
        "std_msgs/msg/String", STRING_HASH, keys.ros2_qos(depth=10),
    )  # fmt: skip
    assert listener == (
        "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,10:,:,:,,"
    )
    talker = keys.ros2_entity_token(
        2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "MP", "/", "talker", "/chatter",
        "std_msgs/msg/String", STRING_HASH, keys.ros2_qos(depth=7),
    )  # fmt: skip
    assert talker == (
        "@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
        f"std_msgs::msg::dds_::String_/{STRING_HASH}/::,7:,:,:,,"
    )
    # the bridge's: a nested topic keeps its inner slashes mangled
    ours = keys.ros2_entity_token(
        0, "1f", 0, 1, "MP", "/", "mm_bridge", "/rh/joint_states", rm.JOINT_STATE,
        JOINT_STATE_HASH, keys.ros2_qos(),
    )  # fmt: skip
    assert "/mm_bridge/%rh%joint_states/sensor_msgs::msg::dds_::JointState_/" in ours
    assert keys.ros2_qos(depth=42) == keys.ros2_qos(depth=0) == "::,:,:,:,,"
    assert keys.ros2_qos(depth=5, best_effort=True, transient_local=True) == "2:1:,5:,:,:,,"
    with pytest.raises(ValueError, match="entity kind"):
        keys.ros2_entity_token(
            0, "1f", 0, 1, "XX", "/", "n", "/t", rm.JOINT_STATE, JOINT_STATE_HASH, ""
        )


def test_attachment_is_33_bytes_as_zenohs_serializer_writes_it() -> None:
    gid = bytes(range(100, 116))
    att = rz.attachment(42, gid, timestamp_ns=1_700_000_000_123_456_789)
    assert len(att) == rz.ATTACHMENT_SIZE == 33
    assert att[:8] == struct.pack("<q", 42)
    assert att[8:16] == struct.pack("<q", 1_700_000_000_123_456_789)
    assert att[16] == 0x10 and att[17:] == gid
    reference = z_serialize((Int64(42), Int64(1_700_000_000_123_456_789), [UInt8(b) for b in gid]))
    assert att == reference.to_bytes()
    assert rz.parse_attachment(att) == (42, 1_700_000_000_123_456_789, gid)
    for bad in (None, att[:32], att + b"\x00", att[:16] + b"\x08" + att[17:]):
        with pytest.raises(ValueError):
            rz.parse_attachment(bad)


def test_gid_is_xxh3_128_of_the_token_low_then_high() -> None:
    token = "@ros2_lv/0/1f/0/1/MP/%/%/mm_bridge/%rh%joint_states/x/y/::,10:,:,:,,"
    h = xxhash.xxh3_128(token.encode()).intdigest()
    gid = rz.entity_gid(token)
    assert gid == (h & (2**64 - 1)).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")
    assert len(gid) == 16


def test_joint_state_cdr_has_the_header_and_decodes_with_an_independent_decoder() -> None:
    q = np.linspace(-0.2, 0.3, 24)
    d = rm.joint_state(12.25, q, velocity=np.ones(24))
    cdr = rz.serialize(rz.joint_state_message(d), rm.JOINT_STATE)
    assert cdr[:4] == rz.CDR_LE_HEADER == b"\x00\x01\x00\x00"
    # mcap-ros2-support's own CDR reader, from the .msg text alone
    schema = Schema(
        id=1, name=rm.JOINT_STATE, encoding="ros2msg", data=rm.msgdef(rm.JOINT_STATE).encode()
    )
    decoded = DecoderFactory().decoder_for("cdr", schema)(cdr)
    assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == (12, 250_000_000)
    assert list(decoded.name) == list(hm.SHADOW_JOINT_NAMES)
    np.testing.assert_array_equal(hm.from_shadow(np.array(decoded.position)), q)
    np.testing.assert_array_equal(np.array(decoded.velocity), hm.SHADOW_SIGNS)
    # the header stamp's two fields sit right after the encapsulation header
    assert struct.unpack_from("<iI", cdr, 4) == (12, 250_000_000)
    with pytest.raises(ValueError, match="not CDR"):
        rz.deserialize(b"{json}", rm.JOINT_STATE)
