"""ROS 2 messages of the hand, as plain dicts, and their definitions (no ROS install).

The MCAP logs (:mod:`shared.mcap_log`) and the ROS 2 bridge (``services/ros2``) speak
the same messages; this module builds them from the system's own schemas:

* ``sensor_msgs/msg/JointState`` of the hand: Shadow Robot's joint names and signs
  (``shared.hand_model``: ``rh_FFJ4`` ... ; angle = sign * ours), ``position`` [rad],
  ``velocity`` [rad/s] (from consecutive states when known, else empty), the header
  stamp from the **simulation** clock;
* ``sensor_msgs/msg/JointState`` of the cap: one joint ``cap`` with its angle and
  velocity;
* ``std_msgs/msg/String``: JSON text of control messages (events, progress).

Definitions and RIHS01 type hashes come from ``rosbags``' Jazzy typestore, so the
``.msg`` text written into an MCAP file is the one ROS 2 itself uses.
"""

from __future__ import annotations

import math
from functools import lru_cache
from typing import Any

import numpy as np

from shared import hand_model as hm
from shared.messages import HandState

JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
FLOAT64_MULTI_ARRAY = "std_msgs/msg/Float64MultiArray"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
CLOCK = "rosgraph_msgs/msg/Clock"
CAP_JOINT = "cap"


@lru_cache(maxsize=1)
def typestore() -> Any:
    """rosbags' typestore of ROS 2 Jazzy (message classes, CDR, definitions, hashes)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


@lru_cache(maxsize=32)
def msgdef(type_name: str) -> str:
    """The ``.msg`` text of ``type_name`` with its dependencies appended (MCAP ``ros2msg``)."""
    text, _ = typestore().generate_msgdef(type_name, ros_version=2)
    return text


@lru_cache(maxsize=32)
def type_hash(type_name: str) -> str:
    """``RIHS01_<64 hex>``: the type hash ROS 2 (Iron and later) uses for ``type_name``."""
    return typestore().hash_rihs01(type_name)


def stamp(t: float) -> dict[str, int]:
    """``builtin_interfaces/Time`` of ``t`` [s] (rounded to the nanosecond)."""
    ns = time_ns(t)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def time_ns(t: float) -> int:
    if not math.isfinite(t) or t < 0:
        raise ValueError(f"a ROS time must be finite and >= 0, got {t}")
    return round(t * 1e9)


def stamp_seconds(header_stamp: Any) -> float:
    """Seconds of a decoded ``builtin_interfaces/Time`` (attribute or dict access)."""
    if isinstance(header_stamp, dict):
        return header_stamp["sec"] + header_stamp["nanosec"] * 1e-9
    return header_stamp.sec + header_stamp.nanosec * 1e-9


def joint_state(
    t: float,
    q: np.ndarray,
    velocity: np.ndarray | None = None,
    frame_id: str = "",
    names: tuple[str, ...] | list[str] | None = None,
) -> dict[str, Any]:
    """A JointState dict of a posture [rad].

    Without ``names``: a (24,) posture of the Shadow hand in our convention, written with
    Shadow's names and signs. With ``names`` (another task's joints, e.g. the door task's
    arm + hand): the values as they are, under those names.
    """
    if names is None:
        names = hm.SHADOW_JOINT_NAMES
        position = hm.to_shadow(hm.validate_posture(q))
        vel = [] if velocity is None else [float(v) for v in hm.to_shadow(velocity)]
    else:
        position = np.asarray(q, dtype=np.float64)
        if position.shape != (len(names),) or not np.all(np.isfinite(position)):
            raise ValueError(f"{len(names)} joint names but a posture of shape {position.shape}")
        vel = [] if velocity is None else [float(v) for v in velocity]
    return {
        "header": {"stamp": stamp(t), "frame_id": frame_id},
        "name": list(names),
        "position": [float(v) for v in position],
        "velocity": vel,
        "effort": [],
    }


def cap_state(t: float, angle: float, velocity: float) -> dict[str, Any]:
    return {
        "header": {"stamp": stamp(t), "frame_id": ""},
        "name": [CAP_JOINT],
        "position": [float(angle)],
        "velocity": [float(velocity)],
        "effort": [],
    }


class VelocityEstimator:
    """Joint velocities from consecutive hand states (finite differences, sim time)."""

    def __init__(self) -> None:
        self._last: tuple[float, np.ndarray] | None = None

    def update(self, state: HandState) -> np.ndarray | None:
        q = np.asarray(state.q, dtype=np.float64)
        last, self._last = self._last, (state.t, q)
        if last is None or state.t <= last[0]:
            return None
        return (q - last[1]) / (state.t - last[0])


def positions_in_our_order(names: list[str], position: list[float] | np.ndarray) -> np.ndarray:
    """A JointState's (Shadow-named, Shadow-signed) positions -> our (24,) posture.

    ValueError names missing or repeated joints and a length mismatch.
    """
    position = np.asarray(position, dtype=np.float64)
    if len(names) != len(position):
        raise ValueError(f"{len(names)} joint names but {len(position)} positions")
    return hm.from_shadow(position[hm.shadow_order(list(names))])
