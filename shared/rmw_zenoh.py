"""rmw_zenoh's wire format, apart from the key expressions (those are in ``shared.keys``).

ros2/rmw_zenoh ``docs/design.md`` is the specification:

* payload: the message in CDR (XCDR1, little endian) with its 4-byte encapsulation header
  ``00 01 00 00`` (rosbags' serializer, :func:`serialize`);
* attachment of every published sample, required (rmw_zenoh drops a sample without it):
  ``int64 LE sequence number | int64 LE source timestamp [ns since the epoch] | 0x10 |
  16-byte GID``, 33 bytes: what zenoh's own serializer writes for ``(int64, int64,
  std::array<uint8_t, 16>)`` (the array as a sequence, its length as one LEB128 byte);
* GID of an entity: XXH3-128 of its liveliness key expression, low 64 bits then high 64
  bits, each little endian (``liveliness_utils.cpp``, ``Entity::Entity``; rmw_zenoh's
  ``simplified_xxhash3.cpp`` is xxHash's portable XXH3-128 with the default secret and no
  seed, which the ``xxhash`` package computes).
"""

from __future__ import annotations

import struct
import time
from typing import Any

import numpy as np

from shared import ros2_msgs as rm

GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE
CDR_LE_HEADER = b"\x00\x01\x00\x00"
ENCODING = "application/cdr"
_ATTACHMENT = struct.Struct(f"<qqB{GID_SIZE}s")


def entity_gid(liveliness_key: str) -> bytes:
    """The 16-byte GID rmw_zenoh derives from an entity's liveliness key expression."""
    import xxhash

    h = xxhash.xxh3_128_intdigest(liveliness_key.encode())
    return struct.pack("<QQ", h & 0xFFFF_FFFF_FFFF_FFFF, h >> 64)


def attachment(sequence: int, gid: bytes, timestamp_ns: int | None = None) -> bytes:
    """The 33-byte attachment of sample ``sequence`` (source timestamp: now, unless given)."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, got {len(gid)}")
    ts = time.time_ns() if timestamp_ns is None else int(timestamp_ns)
    return _ATTACHMENT.pack(int(sequence), ts, GID_SIZE, bytes(gid))


def parse_attachment(data: bytes | None) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp [ns], GID) of an attachment; ValueError if malformed."""
    if data is None:
        raise ValueError("the sample has no attachment (rmw_zenoh always sends one)")
    if len(data) != ATTACHMENT_SIZE:
        raise ValueError(f"an attachment has {ATTACHMENT_SIZE} bytes, got {len(data)}")
    seq, ts, n, gid = _ATTACHMENT.unpack(data)
    if n != GID_SIZE:
        raise ValueError(f"the attachment's GID length byte is {n}, not {GID_SIZE}")
    return seq, ts, gid


# --- CDR ---------------------------------------------------------------------------------
def _types() -> Any:
    return rm.typestore().types


def _time(stamp: dict[str, int]) -> Any:
    return _types()["builtin_interfaces/msg/Time"](sec=stamp["sec"], nanosec=stamp["nanosec"])


def joint_state_message(d: dict[str, Any]) -> Any:
    """A rosbags JointState from the dict of :func:`shared.ros2_msgs.joint_state`."""
    t = _types()
    header = t["std_msgs/msg/Header"](
        stamp=_time(d["header"]["stamp"]), frame_id=d["header"]["frame_id"]
    )
    arr = lambda v: np.asarray(v, dtype=np.float64)  # noqa: E731
    return t[rm.JOINT_STATE](
        header=header,
        name=list(d["name"]),
        position=arr(d["position"]),
        velocity=arr(d["velocity"]),
        effort=arr(d["effort"]),
    )


def clock_message(t: float) -> Any:
    """``rosgraph_msgs/msg/Clock`` at simulation time ``t`` [s] (for ``use_sim_time``)."""
    return _types()[rm.CLOCK](clock=_time(rm.stamp(t)))


def serialize(message: Any, type_name: str) -> bytes:
    """CDR (little endian, with the encapsulation header) of a rosbags message."""
    return bytes(rm.typestore().serialize_cdr(message, type_name))


def deserialize(data: bytes, type_name: str) -> Any:
    """A rosbags message from CDR; ValueError (naming the type) for anything malformed."""
    if len(data) < 4 or data[:2] not in (b"\x00\x01", b"\x00\x00"):
        raise ValueError(
            f"not CDR: a {type_name} payload starts with 00 01 (little endian) or 00 00"
        )
    try:
        return rm.typestore().deserialize_cdr(bytes(data), type_name)
    except Exception as exc:  # noqa: BLE001 - rosbags raises assorted errors on garbage
        raise ValueError(f"not a valid {type_name} in CDR ({type(exc).__name__}: {exc})") from None
