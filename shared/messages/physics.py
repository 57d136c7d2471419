"""Physics messages: hand state, scene reset, info, render, lockstep step and events.

Units: angles [rad], times [s], forces [N], torques [N m], lengths as named
(``*_cm`` in centimetres, otherwise metres). docs/messages.md has the key table.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field, field_validator

from shared.hand_model import FINGERTIPS
from shared.messages.core import FiniteFloat, Joints, KeyChunk, Message, Posture, Request
from shared.tasks.cap_turning import (
    CAP_HEIGHT_CM_RANGE,
    CAP_RADIUS_CM_RANGE,
    DAMPING_RANGE,
    FRICTION_TORQUE_RANGE,
)
from shared.tasks.door_opening import DOOR_POS_BOX, DOOR_POS_NAMES

MAX_STEP_TARGETS = 5000
MAX_STEPS_PER_TARGET = 5000

Tip = Literal["ff", "mf", "rf", "lf", "th"]


# --- state ----------------------------------------------------------------------------
class FingertipContact(Message):
    touching: bool
    force: FiniteFloat = Field(ge=0.0, description="normal force on the cap [N]")


class DoorState(Message):
    """The door of the door-opening task, as physics sees it."""

    hinge: FiniteFloat = Field(description="door hinge angle [rad] (open at 1.35)")
    latch: FiniteFloat = Field(description="latch (handle) angle [rad]")
    handle: list[FiniteFloat] = Field(min_length=3, max_length=3, description="handle site [m]")
    palm: list[FiniteFloat] = Field(min_length=3, max_length=3, description="grasp site [m]")


class HandState(Message):
    """Published on ``mm/hand/<hand>/state`` (JSON) at the state rate.

    ``q`` has the task's posture dimension (``info.task.posture_dim``); the object
    fields are those of the task: the cap's angle and the fingertip contacts
    (cap turning) or the door (door opening).
    """

    t: FiniteFloat = Field(description="simulation time [s]")
    q: Posture = Field(description="joint angles [rad], the task's joint order (info)")
    cap_angle: FiniteFloat | None = Field(default=None, description="cap angle [rad], unwrapped")
    cap_velocity: FiniteFloat | None = Field(
        default=None, description="cap angular velocity [rad/s]"
    )
    contacts: dict[Tip, FingertipContact] = Field(default_factory=dict)
    door: DoorState | None = None

    def touching(self) -> dict[str, bool]:
        return {tip: self.contacts[tip].touching for tip in FINGERTIPS if tip in self.contacts}

    def progress(self, path: str) -> float:
        """The task's progress measure, by its attribute path (``Task.progress_name``:
        ``cap_angle``, ``door.hinge``)."""
        value: Any = self
        for name in path.split("."):
            value = getattr(value, name, None)
        if value is None:
            raise ValueError(f"this state carries no {path}")
        return float(value)


# --- reset ------------------------------------------------------------------------------
class ResetRequest(Request):
    """``mm/physics/<hand>/reset`` request: a new scene (omitted fields take defaults)."""

    cap_radius_cm: Annotated[
        FiniteFloat, Field(ge=CAP_RADIUS_CM_RANGE[0], le=CAP_RADIUS_CM_RANGE[1])
    ] = 2.5
    cap_height_cm: Annotated[
        FiniteFloat, Field(ge=CAP_HEIGHT_CM_RANGE[0], le=CAP_HEIGHT_CM_RANGE[1])
    ] = 1.5
    friction_torque: Annotated[
        FiniteFloat,
        Field(ge=FRICTION_TORQUE_RANGE[0], le=FRICTION_TORQUE_RANGE[1], description="[N m]"),
    ] = 0.01
    damping: Annotated[
        FiniteFloat,
        Field(ge=DAMPING_RANGE[0], le=DAMPING_RANGE[1], description="[N m s/rad]"),
    ] = 0.002
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] | None = None
    q: Joints | None = Field(
        default=None, description="initial posture [rad] (default: the open posture)"
    )


class DoorResetRequest(Request):
    """``mm/physics/<hand>/reset`` request of the door-opening task.

    ``seed`` draws the door position as the gymnasium env does at reset (uniform in
    its box, the same numbers for the same seed); ``door_pos`` sets it instead.
    """

    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] | None = None
    door_pos: (
        Annotated[
            list[FiniteFloat],
            Field(min_length=3, max_length=3, description="door body position [m]"),
        ]
        | None
    ) = None
    q: Posture | None = Field(default=None, description="initial posture [rad] (28)")

    @field_validator("door_pos")
    @classmethod
    def _in_box(cls, value: list[float] | None) -> list[float] | None:
        if value is not None:
            for name, v, (lo, hi) in zip(DOOR_POS_NAMES, value, DOOR_POS_BOX, strict=True):
                if not lo <= v <= hi:
                    raise ValueError(f"{name} must be within {lo:g}-{hi:g} m, got {v:g}")
        return value


class DoorScene(Message):
    """Reply of a door-opening ``reset`` (and part of ``info``)."""

    door_pos: list[FiniteFloat] = Field(description="door body position [m]")
    seed: int | None
    timestep: FiniteFloat = Field(description="[s]")
    cameras: list[str]
    t: FiniteFloat = Field(description="simulation time after the reset [s] (0)")


class SceneDescription(Message):
    """Reply of ``reset`` (and part of ``info``): the scene as built."""

    cap_radius_cm: FiniteFloat
    cap_height_cm: FiniteFloat
    friction_torque: FiniteFloat
    damping: FiniteFloat
    seed: int | None
    timestep: FiniteFloat = Field(description="[s]")
    cap_centre: list[FiniteFloat] = Field(description="world position of the cap centre [m]")
    neck_radius: FiniteFloat = Field(description="[m]")
    palm_position: list[FiniteFloat] = Field(description="palm origin [m]")
    cameras: list[str]
    t: FiniteFloat = Field(description="simulation time after the reset [s] (0)")


# what a reset request's reply is
ResetRequest.reply = SceneDescription  # type: ignore[attr-defined]
DoorResetRequest.reply = DoorScene  # type: ignore[attr-defined]


# --- info ---------------------------------------------------------------------------------
class ClockStats(Message):
    clock: Literal["realtime", "lockstep"]
    speed: FiniteFloat = Field(description="requested speed factor (sim s per wall s)")
    achieved_speed: FiniteFloat | None = Field(description="measured over the last report window")
    state_rate_hz: FiniteFloat = Field(description="state publish rate [1/s of sim time]")
    achieved_state_rate_hz: FiniteFloat | None = Field(description="[1/s of wall time]")
    overruns: int = Field(description="times the loop fell behind and re-anchored its clock")
    steps: int = Field(description="simulation steps since start")


class PhysicsInfo(Message):
    """Reply of ``mm/physics/<hand>/info``."""

    hand: str
    task: dict[str, Any] = Field(
        description="the task simulated (shared.tasks: name, "
        "posture_dim, parameters, progress, success)"
    )
    joint_names: list[str]
    shadow_joint_names: list[str] = Field(
        default_factory=list,
        description="the same joints by Shadow Robot's names (rh_FFJ4 ...), docs/messages.md",
    )
    shadow_joint_signs: list[FiniteFloat] = Field(
        default_factory=list, description="Shadow angle = sign * our angle, per joint"
    )
    joint_ranges: list[list[FiniteFloat]] = Field(description="[[lo, hi] rad] per joint")
    actuated_joints: list[str]
    fingertips: list[str]
    timestep: FiniteFloat = Field(description="[s]")
    control_steps: int = Field(description="simulation steps per state period")
    watchdog_s: FiniteFloat = Field(description="hold posture after this long without targets")
    clock: ClockStats
    scene: SceneDescription | DoorScene
    target: Posture = Field(description="the target in force [rad] (clamped to ranges)")
    rejected_targets: int = Field(description="target payloads refused since start")
    blowups: int = Field(description="numerical blow-ups recovered from since start")


# --- render ---------------------------------------------------------------------------------
class RenderRequest(Request):
    """``mm/physics/<hand>/render`` request; the reply is a PNG (``image/png``)."""

    camera: KeyChunk | None = Field(
        default=None, description="one of info.scene.cameras (default: the task's first)"
    )
    width: Annotated[int, Field(ge=16, le=1280)] = 640
    height: Annotated[int, Field(ge=16, le=960)] = 480


# --- lockstep -------------------------------------------------------------------------------
class StepRequest(Request):
    """``mm/physics/<hand>/step``: advance under the given targets and reply with states.

    Each target in ``targets`` is applied in turn and held for ``n_steps``
    simulation steps; one state is returned per target. With no targets the
    last target is held for ``n_steps`` and one state is returned.
    """

    max_bytes = 8 << 20  # MAX_STEP_TARGETS door postures of 28 (~3.5 MB) with room to spare

    targets: Annotated[list[Posture], Field(max_length=MAX_STEP_TARGETS)] = Field(
        default_factory=list
    )
    n_steps: Annotated[int, Field(ge=0, le=MAX_STEPS_PER_TARGET)] = Field(
        default=2, description="steps per target; 0 with no targets: the current state"
    )


class StepReply(Message):
    max_bytes = 64 << 20  # one HandState (~2 kB) per target, up to MAX_STEP_TARGETS

    states: list[HandState]
    blowup: bool = Field(
        default=False, description="a numerical blow-up reset the scene during this request"
    )


# --- events ---------------------------------------------------------------------------------
class PhysicsEvent(Message):
    """Published on ``mm/physics/<hand>/events`` (JSON)."""

    event: Literal["ready", "reset", "blowup", "watchdog", "resumed", "overrun"]
    t: FiniteFloat = Field(description="simulation time [s]")
    message: str
    detail: dict[str, Any] = Field(default_factory=dict)
