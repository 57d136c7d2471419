"""services.ros2.bridge and its settings, without transport."""

from __future__ import annotations

import numpy as np
import pytest

from services.ros2.bridge import Bridge, CommandError
from services.ros2.settings import Ros2Settings
from shared import hand_model as hm
from shared import rmw_zenoh as rz
from shared import ros2_msgs as rm
from shared.messages import HandState
from shared.settings import SettingsError, load

T = rm.typestore().types


def _state(t: float, q: np.ndarray) -> HandState:
    c = {"touching": False, "force": 0.0}
    return HandState(
        t=t, q=list(q), cap_angle=0.3, cap_velocity=0.0, contacts={k: c for k in hm.FINGERTIPS}
    )


def _trajectory(names: list[str], positions: list[float]) -> bytes:
    empty = np.array([], dtype=np.float64)
    d = T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
    point = T["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=np.array(positions), velocities=empty, accelerations=empty, effort=empty,
        time_from_start=d,
    )  # fmt: skip
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
    )
    msg = T[rm.JOINT_TRAJECTORY](header=header, joint_names=names, points=[point])
    return rz.serialize(msg, rm.JOINT_TRAJECTORY)


def test_state_payloads_carry_shadow_names_stamps_and_velocities() -> None:
    b = Bridge()
    q0 = np.zeros(24)
    q1 = np.full(24, 0.1)
    b.state_payloads(_state(1.0, q0))
    hand, cap = b.state_payloads(_state(1.004, q1))
    js = rz.deserialize(hand, rm.JOINT_STATE)
    assert (js.header.stamp.sec, js.header.stamp.nanosec) == (1, 4_000_000)
    np.testing.assert_allclose(js.velocity, hm.to_shadow(q1 / 0.004))
    assert list(rz.deserialize(cap, rm.JOINT_STATE).name) == ["cap"]


def test_a_partial_trajectory_needs_a_hand_state_first() -> None:
    b = Bridge()
    with pytest.raises(CommandError, match="no hand state yet"):
        b.command(rm.JOINT_TRAJECTORY, _trajectory(["rh_FFJ3"], [0.5]))
    full = b.command(rm.JOINT_TRAJECTORY, _trajectory(list(hm.SHADOW_JOINT_NAMES), [0.1] * 24))
    np.testing.assert_allclose(full, hm.from_shadow(np.full(24, 0.1)))
    b.state_payloads(_state(0.0, np.zeros(24)))
    q = b.command(rm.JOINT_TRAJECTORY, _trajectory(["rh_FFJ3"], [0.5]))
    assert q[hm.joint_index("FFJ2")] == 0.5 and np.count_nonzero(q) == 1


def test_commands_out_of_range_or_of_the_wrong_shape_are_refused() -> None:
    b = Bridge()
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    bad = np.zeros(24)
    bad[hm.joint_index("THJ0")] = 3.0  # Shadow's rh_THJ1 = 3 rad: far out of range
    msg = T[rm.FLOAT64_MULTI_ARRAY](layout=layout, data=bad)
    with pytest.raises(CommandError, match="THJ0 = -3 rad is outside its range"):
        b.command(rm.FLOAT64_MULTI_ARRAY, rz.serialize(msg, rm.FLOAT64_MULTI_ARRAY))
    with pytest.raises(CommandError, match="named twice"):
        b.command(rm.JOINT_TRAJECTORY, _trajectory(["rh_FFJ3", "rh_FFJ3"], [0.1, 0.2]))
    with pytest.raises(CommandError, match="not CDR"):
        b.command(rm.FLOAT64_MULTI_ARRAY, b"[1, 2, 3]")


def test_settings_default_topics_and_refuse_bad_names(monkeypatch: pytest.MonkeyPatch) -> None:
    topics = load(Ros2Settings).topics()
    assert topics["joint_states"] == "/rh/joint_states"
    assert topics["trajectory"] == "/rh_trajectory_controller/command"
    monkeypatch.setenv("MM_ROS2_JOINT_STATES_TOPIC", "joint_states")
    with pytest.raises(SettingsError, match="MM_ROS2_JOINT_STATES_TOPIC"):
        load(Ros2Settings)


def test_states_of_another_robot_are_refused_and_a_state_without_a_cap_has_no_cap() -> None:
    b = Bridge()
    with pytest.raises(CommandError, match="serves the Shadow hand's 24 joints"):
        b.state_payloads(HandState(t=0.0, q=[0.0] * 28))
    hand, cap = b.state_payloads(HandState(t=0.0, q=[0.0] * 24))
    assert cap is None and hand[:4] == rz.CDR_LE_HEADER
