"""Physics messages: hand state, scene reset, info, render, lockstep step and events.

Units: angles [rad], times [s], forces [N], torques [N m], lengths as named
(``*_cm`` in centimetres, otherwise metres). docs/messages.md has the key table.
"""

from __future__ import annotations

import json
import struct
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator

from shared.hand_model import FINGERTIPS
from shared.messages.core import (
    FiniteFloat,
    Joints,
    KeyChunk,
    Message,
    MessageError,
    Posture,
    Request,
    RequestError,
)
from shared.tasks.cap_turning import (
    BOTTLE_OFFSET_MM_RANGE,
    CAP_FRICTION_SCALE_RANGE,
    CAP_HEIGHT_CM_RANGE,
    CAP_RADIUS_CM_RANGE,
    DAMPING_RANGE,
    FRICTION_TORQUE_RANGE,
    JOINT_NOISE_DEG_RANGE,
    LATENCY_MS_RANGE,
    RESISTANCE_SCALE_RANGE,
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
def _Bounded(bounds: tuple[float, float], description: str) -> Any:  # noqa: N802 - a type
    return Annotated[FiniteFloat, Field(ge=bounds[0], le=bounds[1], description=description)]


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
    # perturbations (shared.tasks.cap_turning.SceneParams says what each does)
    bottle_x_mm: _Bounded(BOTTLE_OFFSET_MM_RANGE, "bottle x offset [mm]") = 0.0
    bottle_y_mm: _Bounded(BOTTLE_OFFSET_MM_RANGE, "bottle y offset [mm]") = 0.0
    cap_friction_scale: _Bounded(CAP_FRICTION_SCALE_RANGE, "x cap sliding friction") = 1.0
    resistance_scale: _Bounded(RESISTANCE_SCALE_RANGE, "x hinge friction and damping") = 1.0
    joint_noise_deg: _Bounded(JOINT_NOISE_DEG_RANGE, "joint-state noise std [deg]") = 0.0
    latency_ms: _Bounded(LATENCY_MS_RANGE, "command latency [ms of sim time]") = 0.0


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
    bottle_x_mm: FiniteFloat = 0.0
    bottle_y_mm: FiniteFloat = 0.0
    cap_friction_scale: FiniteFloat = 1.0
    resistance_scale: FiniteFloat = 1.0
    joint_noise_deg: FiniteFloat = 0.0
    latency_ms: FiniteFloat = 0.0
    timestep: FiniteFloat = Field(description="[s]")
    cap_centre: list[FiniteFloat] = Field(description="world position of the cap centre [m]")
    neck_radius: FiniteFloat = Field(description="[m]")
    palm_position: list[FiniteFloat] = Field(description="palm origin [m]")
    cameras: list[str]
    t: FiniteFloat = Field(description="simulation time after the reset [s] (0)")


# what a reset request's reply is
ResetRequest.reply = SceneDescription  # type: ignore[attr-defined]
DoorResetRequest.reply = DoorScene  # type: ignore[attr-defined]


# --- the lease ------------------------------------------------------------------------------
MAX_LEASE_TTL_S = 600.0
#: the Zenoh attachment of a reset/step query or a target put that carries a lease token
LEASE_ATTACHMENT = "lease"


def encode_attachment(lease: str | None = None, seq: int | None = None) -> bytes | None:
    """The Zenoh attachment of a query or put: ``lease=<token>&seq=<n>`` (both optional).

    ``lease`` proves the sender holds the hand; ``seq`` numbers a target, and the state
    published after physics applied it carries ``seq=<n>`` back (round-trip timing).
    """
    parts = [f"{k}={v}" for k, v in (("lease", lease), ("seq", seq)) if v is not None]
    return "&".join(parts).encode() if parts else None


def decode_attachment(raw: bytes | None) -> tuple[str | None, int | None]:
    """(lease token, seq) of an attachment; anything unreadable counts as absent."""
    if not raw or len(raw) > 256:
        return None, None
    lease = seq = None
    for part in raw.decode(errors="replace").split("&"):
        name, _, value = part.partition("=")
        if name == "lease" and value:
            lease = value
        elif name == "seq" and value.isdigit():
            seq = int(value)
    return lease, seq


class LeaseRequest(Request):
    """``mm/physics/<hand>/lease``: take, renew or give back the hand.

    ``acquire`` grants an exclusive lease unless another client holds one (then the
    error reply says "hand busy, held by <holder>"); while it is held, reset, step and
    targets are accepted only with its ``token`` (the query's or put's Zenoh attachment).
    Every accepted request renews it; it expires ``ttl_s`` after the last one.
    ``lockstep`` also stops the real-time clock while the lease is held: time then
    advances only on the holder's ``step`` requests (reproducible recording).
    """

    op: Literal["acquire", "renew", "release"]
    holder: KeyChunk = Field(description="who asks (a service name), shown to others")
    token: str | None = Field(
        default=None, max_length=64, description="the lease to renew or release"
    )
    ttl_s: Annotated[FiniteFloat, Field(gt=0.0, le=MAX_LEASE_TTL_S)] = 10.0
    lockstep: bool = False

    @model_validator(mode="after")
    def _token_when_held(self) -> LeaseRequest:
        if self.op != "acquire" and not self.token:
            raise ValueError(f"token: {self.op} needs the token acquire returned")
        return self


class LeaseInfo(Message):
    """Reply of ``lease`` (and ``info.lease``)."""

    holder: str
    token: str | None = Field(description="only in the reply to the holder")
    lockstep: bool
    ttl_s: FiniteFloat
    expires_in_s: FiniteFloat
    released: bool = False


# --- info ---------------------------------------------------------------------------------
#: how a physics service's time moves: paced to the wall clock, or only on ``step`` requests
Clock = Literal["realtime", "lockstep"]


class ClockStats(Message):
    clock: Clock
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
    lease: LeaseInfo | None = Field(
        default=None, description="who holds the hand now (none: anyone may drive it)"
    )
    foreign_targets: int = Field(
        default=0, description="targets dropped because another client held the lease"
    )
    refused_requests: int = Field(
        default=0, description="reset/step requests refused because another client held the lease"
    )
    busy_renders: int = Field(default=0, description="render requests refused: queue full")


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
    sample: (
        Annotated[list[Annotated[int, Field(ge=0)]], Field(max_length=MAX_STEP_TARGETS)] | None
    ) = Field(
        default=None,
        description="reply only the states after these targets (indices, increasing); "
        "default: after every target",
    )
    encoding: Literal["json", "binary"] = Field(
        default="json", description="binary: the reply is a state frame (docs/messages.md)"
    )

    @field_validator("sample")
    @classmethod
    def _increasing(cls, value: list[int] | None) -> list[int] | None:
        # (that the indices are below the number of targets is checked with the targets:
        # a binary request carries them outside the JSON header)
        if value is not None and any(b <= a for a, b in zip(value, value[1:], strict=False)):
            raise ValueError("indices must be strictly increasing")
        return value


class StepReply(Message):
    max_bytes = 64 << 20  # one HandState (~2 kB) per target, up to MAX_STEP_TARGETS

    states: list[HandState]
    blowup: bool = Field(
        default=False, description="a numerical blow-up reset the scene during this request"
    )
    index: list[int] | None = Field(
        default=None, description="the target index of each state (when `sample` was given)"
    )


# --- the binary fast path ---------------------------------------------------------------------
# One frame layout for a binary step request and a binary step reply:
#   b"MMF1" | uint32 LE header length | UTF-8 JSON header | float64 LE rows x cols
# A request's header is the StepRequest without its targets (plus "rows", "cols");
# its rows are the targets. A reply's header is {"rows", "cols", "index", "blowup",
# "layout"}; each row is one state laid out as STATE_LAYOUT names.
FRAME_MAGIC = b"MMF1"
_FRAME_HEAD = struct.Struct("<4sI")
MAX_FRAME_HEADER = 1 << 20


def pack_frame(header: dict[str, Any], rows: np.ndarray) -> bytes:
    rows = np.ascontiguousarray(rows, dtype="<f8")
    if rows.ndim != 2:
        raise ValueError(f"frame rows must be 2-D, got shape {rows.shape}")
    head = json.dumps({**header, "rows": rows.shape[0], "cols": rows.shape[1]}).encode()
    return _FRAME_HEAD.pack(FRAME_MAGIC, len(head)) + head + rows.tobytes()


def is_frame(payload: bytes | None) -> bool:
    return payload is not None and payload[:4] == FRAME_MAGIC


def unpack_frame(payload: bytes) -> tuple[dict[str, Any], np.ndarray]:
    """(header, rows) of a frame; MessageError naming what is wrong."""
    if len(payload) < _FRAME_HEAD.size or payload[:4] != FRAME_MAGIC:
        raise MessageError("frame: does not start with MMF1")
    _, n = _FRAME_HEAD.unpack_from(payload)
    if n > MAX_FRAME_HEADER or _FRAME_HEAD.size + n > len(payload):
        raise MessageError(f"frame: header length {n} does not fit the payload")
    try:
        header = json.loads(payload[_FRAME_HEAD.size : _FRAME_HEAD.size + n])
    except (ValueError, RecursionError) as exc:
        raise MessageError(f"frame: header is not JSON ({exc})") from None
    if not isinstance(header, dict):
        raise MessageError("frame: header must be a JSON object")
    rows, cols = header.get("rows"), header.get("cols")
    if not (isinstance(rows, int) and isinstance(cols, int) and rows >= 0 and cols >= 0):
        raise MessageError("frame: rows and cols must be non-negative integers")
    body = memoryview(payload)[_FRAME_HEAD.size + n :]
    if len(body) != 8 * rows * cols:
        raise MessageError(f"frame: {len(body)} body bytes, expected 8 x {rows} x {cols}")
    return header, np.frombuffer(body, dtype="<f8").reshape(rows, cols)


def encode_step_request(targets: np.ndarray, **fields: Any) -> bytes:
    """A binary step request: ``targets`` (n, dim) [rad] plus StepRequest's other fields."""
    # the service validates the header (decode_step_request) as it does a JSON request.
    # targets=[]: left out, pydantic's model_construct calls the field's default factory
    # after inspecting its signature, ~0.15 ms per request (most of a one-target step's cost)
    header = StepRequest.model_construct(**{"targets": [], **fields}).model_dump(
        exclude={"targets"}, exclude_none=True
    )
    rows = np.asarray(targets, dtype=np.float64)
    rows = rows.reshape(len(rows), -1) if rows.size else np.zeros((0, 0))
    return pack_frame(header, rows)


def decode_step_request(payload: bytes, dim: int) -> tuple[StepRequest, np.ndarray]:
    """(request without targets, targets (n, dim)); RequestError naming the field."""
    try:
        header, rows = unpack_frame(payload)
    except MessageError as exc:
        raise RequestError(str(exc), "frame") from None
    if rows.shape[0] and rows.shape[1] != dim:
        raise RequestError(f"targets: rows must have {dim} values, got {rows.shape[1]}", "targets")
    if rows.shape[0] > MAX_STEP_TARGETS:
        raise RequestError(f"targets: at most {MAX_STEP_TARGETS} rows", "targets")
    if not np.all(np.isfinite(rows)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(rows), axis=1))[0])
        raise RequestError(f"targets.{bad}: posture contains NaN or infinity", f"targets.{bad}")
    header = {k: v for k, v in header.items() if k not in ("rows", "cols")}
    return StepRequest.parse(json.dumps(header).encode()), rows


#: the columns of a state row after t and q (in this order, those the state has)
STATE_LAYOUT = ("cap", "contacts", "door")


def encode_states(states: list[HandState], index: list[int] | None, blowup: bool) -> bytes:
    """A binary step reply: one float64 row per state (docs/messages.md)."""
    layout: list[str] = []
    if states:
        s0 = states[0]
        layout = [name for name, present in (
            ("cap", s0.cap_angle is not None),
            ("contacts", bool(s0.contacts)),
            ("door", s0.door is not None),
        ) if present]  # fmt: skip
    rows = [_state_row(s, layout) for s in states]
    width = len(rows[0]) if rows else 0
    return pack_frame(
        {
            "index": index,
            "blowup": blowup,
            "layout": layout,
            "dim": len(states[0].q) if states else 0,
        },
        np.array(rows, dtype=np.float64).reshape(len(rows), width),
    )


def _state_row(s: HandState, layout: list[str]) -> list[float]:
    row = [s.t, *s.q]
    if "cap" in layout:
        row += [s.cap_angle, s.cap_velocity]
    if "contacts" in layout:
        row += [float(s.contacts[t].touching) for t in FINGERTIPS]
        row += [s.contacts[t].force for t in FINGERTIPS]
    if "door" in layout:
        d = s.door
        row += [d.hinge, d.latch, *d.handle, *d.palm]
    return row


def decode_states(payload: bytes) -> StepReply:
    """A binary step reply as a :class:`StepReply` (MessageError if malformed)."""
    header, rows = unpack_frame(payload)
    layout, dim = header.get("layout", []), header.get("dim", 0)
    if not isinstance(layout, list) or any(x not in STATE_LAYOUT for x in layout):
        raise MessageError(f"frame: layout must name some of {STATE_LAYOUT}")
    width = 1 + dim + 2 * ("cap" in layout) + 10 * ("contacts" in layout) + 8 * ("door" in layout)
    if rows.shape[0] and rows.shape[1] != width:
        raise MessageError(f"frame: rows of {rows.shape[1]} values, layout needs {width}")
    if not np.all(np.isfinite(rows)):
        raise MessageError("frame: a state holds NaN or infinity")
    states = []
    for r in rows.tolist():
        # model_construct: checked above (finite, the layout's width)
        fields: dict[str, Any] = {"t": r[0], "q": r[1 : 1 + dim], "contacts": {}}
        i = 1 + dim
        if "cap" in layout:
            fields["cap_angle"], fields["cap_velocity"] = r[i], r[i + 1]
            i += 2
        if "contacts" in layout:
            fields["contacts"] = {
                tip: FingertipContact.model_construct(touching=r[i + k] > 0.5, force=r[i + 5 + k])
                for k, tip in enumerate(FINGERTIPS)
            }
            i += 10
        if "door" in layout:
            fields["door"] = DoorState.model_construct(
                hinge=r[i], latch=r[i + 1], handle=r[i + 2 : i + 5], palm=r[i + 5 : i + 8]
            )
        states.append(
            HandState.model_construct(
                **{"cap_angle": None, "cap_velocity": None, "door": None, **fields}
            )
        )
    index = header.get("index")
    if index is not None and (not isinstance(index, list) or len(index) != len(states)):
        raise MessageError("frame: index must list one target index per state")
    return StepReply.model_construct(states=states, blowup=bool(header.get("blowup")), index=index)


# --- events ---------------------------------------------------------------------------------
class PhysicsEvent(Message):
    """Published on ``mm/physics/<hand>/events`` (JSON)."""

    event: Literal["ready", "reset", "blowup", "watchdog", "resumed", "overrun", "lease"]
    t: FiniteFloat = Field(description="simulation time [s]")
    message: str
    detail: dict[str, Any] = Field(default_factory=dict)
