"""What the ROS 2 bridge does with each message (no transport here).

Out: a ``HandState`` (JSON from ``mm/hand/<hand>/state``) becomes two CDR payloads,
``sensor_msgs/msg/JointState`` of the hand (Shadow names and signs, positions, velocities
from consecutive states, header stamp = simulation time) and of the cap (joint ``cap``),
and, for nodes that run with ``use_sim_time``, ``rosgraph_msgs/msg/Clock``.

In: ``std_msgs/msg/Float64MultiArray`` (24 values in Shadow's joint order and signs, the
``SHADOW_JOINT_NAMES`` order of docs/messages.md) or ``trajectory_msgs/msg/JointTrajectory``
with one point (``joint_names`` by Shadow's names, any order and any subset: the joints it
does not name keep the hand's current angle) becomes a validated (24,) target in our
convention for ``mm/hand/<hand>/target``. Anything else raises :class:`CommandError`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from shared import hand_model as hm
from shared import rmw_zenoh as rz
from shared import ros2_msgs as rm
from shared.errors import InputError
from shared.messages import HandState


class CommandError(InputError):
    """A ROS 2 command that is not a usable hand target (the message says why)."""


@dataclass
class Bridge:
    velocity: rm.VelocityEstimator = field(default_factory=rm.VelocityEstimator)
    latest_q: np.ndarray | None = None

    def clock_payload(self, state: HandState) -> bytes:
        """CDR of ``/clock`` (rosgraph_msgs/msg/Clock) at the state's simulation time."""
        return rz.serialize(rz.clock_message(state.t), rm.CLOCK)

    def state_payloads(self, state: HandState) -> tuple[bytes, bytes | None]:
        """CDR of the hand's and the cap's JointState for one hand state (no cap: None).

        Raises CommandError for a state that is not the Shadow hand's 24 joints (another
        task's robot, e.g. the door task's arm + hand: not served).
        """
        q = np.asarray(state.q, dtype=np.float64)
        if q.shape != (hm.N_JOINTS,):
            raise CommandError(
                f"the bridge serves the Shadow hand's {hm.N_JOINTS} joints (cap turning); "
                f"this state has {q.size}",
                "q",
            )
        self.latest_q = q
        velocity = self.velocity.update(state)
        hand = rz.serialize(
            rz.joint_state_message(rm.joint_state(state.t, q, velocity)), rm.JOINT_STATE
        )
        if state.cap_angle is None:
            return hand, None
        cap_v = state.cap_velocity if state.cap_velocity is not None else 0.0
        cap = rz.joint_state_message(rm.cap_state(state.t, state.cap_angle, cap_v))
        return hand, rz.serialize(cap, rm.JOINT_STATE)

    def command(self, type_name: str, payload: bytes) -> np.ndarray:
        """A validated (24,) target [rad, our order and signs] from a command's CDR."""
        try:
            msg = rz.deserialize(payload, type_name)
        except ValueError as exc:
            raise CommandError(str(exc), "payload") from None
        if type_name == rm.FLOAT64_MULTI_ARRAY:
            shadow = self._array(msg)
        elif type_name == rm.JOINT_TRAJECTORY:
            shadow = self._trajectory(msg)
        else:
            raise CommandError(f"no command of type {type_name}", "type")
        q = hm.from_shadow(shadow)
        try:
            return hm.check_target(q)
        except ValueError as exc:
            raise CommandError(f"{type_name}: {exc}", "positions") from None

    def _array(self, msg: Any) -> np.ndarray:
        data = np.asarray(msg.data, dtype=np.float64)
        if data.shape != (hm.N_JOINTS,):
            raise CommandError(
                f"Float64MultiArray: data must hold {hm.N_JOINTS} values in the order "
                f"{' '.join(hm.SHADOW_JOINT_NAMES)}, got {data.size}",
                "data",
            )
        return data

    def _trajectory(self, msg: Any) -> np.ndarray:
        if len(msg.points) != 1:
            raise CommandError(
                f"JointTrajectory: only one point is executed, got {len(msg.points)}", "points"
            )
        names = list(msg.joint_names)
        positions = np.asarray(msg.points[0].positions, dtype=np.float64)
        if len(names) != len(positions):
            raise CommandError(
                f"JointTrajectory: {len(names)} joint_names but {len(positions)} positions",
                "points.0.positions",
            )
        current = None if self.latest_q is None else hm.to_shadow(self.latest_q)
        out = np.full(hm.N_JOINTS, np.nan) if current is None else current.copy()
        seen: set[int] = set()
        for name, value in zip(names, positions, strict=True):
            try:
                i = hm.JOINT_NAMES.index(hm.from_shadow_name(str(name)))
            except ValueError as exc:
                raise CommandError(f"JointTrajectory: {exc}", "joint_names") from None
            if i in seen:
                raise CommandError(f"JointTrajectory: joint {name} is named twice", "joint_names")
            seen.add(i)
            out[i] = value
        if current is None and len(seen) < hm.N_JOINTS:
            missing = [hm.SHADOW_JOINT_NAMES[i] for i in range(hm.N_JOINTS) if i not in seen]
            raise CommandError(
                "JointTrajectory: no hand state yet to take the joints it does not name from "
                f"({', '.join(missing)})",
                "joint_names",
            )
        return out
