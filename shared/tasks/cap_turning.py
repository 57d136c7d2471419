"""The cap-turning task: its name, parameters and their bounds, without MuJoCo.

The one definition of what a reset may choose (:class:`SceneParams` validates it, the
physics messages take their field bounds from here, :mod:`shared.scene` builds the
MuJoCo model from it) and of the task's constants: the demonstrated radii and pace.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from shared import hand_model as hm
from shared.errors import InputError
from shared.tasks import Parameter, Task

TASK = "cap-turning"

#: the radii the paper recorded and the datasource records by default [cm]
DEFAULT_RADII_CM = (1.5, 2.0, 2.5, 3.0, 3.5)
#: the untrained radii between them that the paper's Fig. 4 shows [cm]
INTERMEDIATE_RADII_CM = (1.75, 2.25, 2.75, 3.25)
#: both: the nine radii a turn is judged at [cm]
TURN_RADII_CM = tuple(sorted(DEFAULT_RADII_CM + INTERMEDIATE_RADII_CM))
#: the radii the scripted demonstrator turns (tested) [cm]
DEMONSTRATOR_RADIUS_RANGE_CM = (1.5, 4.0)
#: the scripted demonstrator; recorded datasets carry it
DEMONSTRATOR_VERSION = "scripted-1"
#: duration of one demonstrated cycle [s]: the demonstrations' pace, the controller's
#: nominal cycle and the open-loop playback's
CYCLE_S = 2.2
#: a cycle turned the cap when it gained more than this [deg]
TURNED_DEG = 0.5

CAP_RADIUS_CM_RANGE = (1.0, 4.0)
CAP_HEIGHT_CM_RANGE = (0.5, 4.0)
FRICTION_TORQUE_RANGE = (0.0, 0.5)  # [N m]
DAMPING_RANGE = (0.0, 0.5)  # [N m s / rad]
# Perturbations a reset may set (issue 15): what a real bottle and hand vary in.
BOTTLE_OFFSET_MM_RANGE = (-5.0, 5.0)  # bottle x / y off its nominal place [mm]
CAP_FRICTION_SCALE_RANGE = (0.5, 2.0)  # x the cap's sliding friction coefficient (1.0)
RESISTANCE_SCALE_RANGE = (0.5, 3.0)  # x the hinge's friction torque and damping
JOINT_NOISE_DEG_RANGE = (0.0, 5.0)  # std of the noise on the reported joint angles [deg]
LATENCY_MS_RANGE = (0.0, 200.0)  # a target takes effect this long after it arrives [ms]

#: the randomised trials of ``manifolds evaluate --task cap-turning --perturb LEVEL``:
#: each scene parameter drawn uniformly from its (lo, hi) (the bottle offset's x and y
#: independently); what is not named keeps its default
PERTURBATION_LEVELS: dict[str, dict[str, tuple[float, float]]] = {
    "none": {"cap_radius_cm": (1.4, 3.6)},
    "default": {
        "cap_radius_cm": (1.4, 3.6),
        "bottle_x_mm": (-3.0, 3.0),
        "bottle_y_mm": (-3.0, 3.0),
        "cap_friction_scale": (0.7, 1.5),
        "resistance_scale": (0.7, 2.0),
        "joint_noise_deg": (0.0, 0.5),
        "latency_ms": (0.0, 10.0),
    },
    "hard": {
        "cap_radius_cm": (1.4, 3.6),
        "bottle_x_mm": BOTTLE_OFFSET_MM_RANGE,
        "bottle_y_mm": BOTTLE_OFFSET_MM_RANGE,
        "cap_friction_scale": CAP_FRICTION_SCALE_RANGE,
        "resistance_scale": RESISTANCE_SCALE_RANGE,
        "joint_noise_deg": (0.0, 1.0),
        "latency_ms": (0.0, 20.0),
    },
}


def draw_perturbation(seed: int, level: str) -> dict[str, float | int]:
    """The scene of trial ``seed`` at ``level`` (ResetRequest fields; ``seed`` included,
    so the start jitter and the joint noise are the trial's too). Deterministic."""
    try:
        ranges = PERTURBATION_LEVELS[level]
    except KeyError:
        raise SceneError(
            "perturb", f"must be one of {', '.join(PERTURBATION_LEVELS)}, got {level!r}"
        ) from None
    rng = np.random.default_rng([seed, 1015])
    scene: dict[str, float | int] = {"seed": seed}
    for name, (lo, hi) in ranges.items():
        scene[name] = round(float(rng.uniform(lo, hi)), 4)
    SceneParams(**scene)  # in range, or a SceneError naming the field
    return scene


CAMERAS: tuple[str, ...] = ("front", "side", "top", "closeup", "thumb")


class SceneError(InputError):
    """An invalid scene parameter; ``field`` names it."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}", field)


@dataclass(frozen=True)
class SceneParams:
    """What a scene reset can choose.

    Args:
        cap_radius_cm: cap radius [cm], 1.0-4.0 (the paper uses 1.5-3.5).
        cap_height_cm: cap height [cm].
        friction_torque: dry friction torque of the cap hinge [N m].
        damping: viscous damping of the cap hinge [N m s / rad].
        seed: if given, the hand starts from the open posture plus a small
            seeded joint jitter (std 0.01 rad); ``None`` starts exactly open. It also
            seeds the joint-state noise.
        bottle_x_mm, bottle_y_mm: the bottle (and cap) off its nominal place [mm];
            the controller is not told.
        cap_friction_scale: factor on the cap's sliding friction coefficient.
        resistance_scale: factor on the hinge's friction torque and damping (how hard
            the cap turns).
        joint_noise_deg: std of Gaussian noise on the joint angles a state reports [deg]
            (the simulation itself is not disturbed).
        latency_ms: a joint target takes effect this long (sim time) after it is set [ms].
    """

    cap_radius_cm: float = 2.5
    cap_height_cm: float = 1.5
    friction_torque: float = 0.01
    damping: float = 0.002
    seed: int | None = None
    bottle_x_mm: float = 0.0
    bottle_y_mm: float = 0.0
    cap_friction_scale: float = 1.0
    resistance_scale: float = 1.0
    joint_noise_deg: float = 0.0
    latency_ms: float = 0.0

    def __post_init__(self) -> None:
        _check("cap_radius_cm", self.cap_radius_cm, CAP_RADIUS_CM_RANGE, "cm")
        _check("cap_height_cm", self.cap_height_cm, CAP_HEIGHT_CM_RANGE, "cm")
        _check("friction_torque", self.friction_torque, FRICTION_TORQUE_RANGE, "N m")
        _check("damping", self.damping, DAMPING_RANGE, "N m s/rad")
        _check("bottle_x_mm", self.bottle_x_mm, BOTTLE_OFFSET_MM_RANGE, "mm")
        _check("bottle_y_mm", self.bottle_y_mm, BOTTLE_OFFSET_MM_RANGE, "mm")
        _check("cap_friction_scale", self.cap_friction_scale, CAP_FRICTION_SCALE_RANGE, "")
        _check("resistance_scale", self.resistance_scale, RESISTANCE_SCALE_RANGE, "")
        _check("joint_noise_deg", self.joint_noise_deg, JOINT_NOISE_DEG_RANGE, "deg")
        _check("latency_ms", self.latency_ms, LATENCY_MS_RANGE, "ms")
        if self.seed is not None and (
            isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0
        ):
            raise SceneError("seed", f"must be a non-negative integer or None, got {self.seed!r}")

    @property
    def cap_radius(self) -> float:
        """Cap radius [m]."""
        return self.cap_radius_cm / 100.0

    @property
    def cap_height(self) -> float:
        """Cap height [m]."""
        return self.cap_height_cm / 100.0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_request(cls, request: Any) -> SceneParams:
        """The scene a physics ``ResetRequest`` asks for (SceneError names a bad field)."""
        return cls(**{name: getattr(request, name) for name in cls.__dataclass_fields__})


def _check(name: str, value: Any, bounds: tuple[float, float], unit: str) -> None:
    lo, hi = bounds
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise SceneError(name, f"must be a number, got {value!r}")
    if not math.isfinite(value) or not lo <= value <= hi:
        raise SceneError(
            name, f"must be within {lo}-{hi}{' ' + unit if unit else ''}, got {value!r}"
        )


#: the task as the services see it (shared.tasks.get("cap-turning"))
SPEC = Task(
    name=TASK,
    title="turn a bottle cap (Shadow hand, 24 joints)",
    joint_names=tuple(hm.JOINT_NAMES),
    joint_ranges=hm.JOINT_RANGES,
    parameters=(Parameter("radius_cm", "cm", *CAP_RADIUS_CM_RANGE, "cap radius"),),
    progress_name="cap_angle",
    progress_unit="rad",
    success_rule=f"every cycle turns the cap forward by more than {TURNED_DEG} deg",
    success_progress=math.radians(TURNED_DEG),
    cyclic=True,
    state_rate_hz=250.0,
    sim="shared.sim:HandSim",
    reset_request="shared.messages.physics:ResetRequest",
    cameras=("closeup", *(c for c in CAMERAS if c != "closeup")),  # the default first
)

__all__ = [
    "CAMERAS",
    "SPEC",
    "CYCLE_S",
    "DEFAULT_RADII_CM",
    "DEMONSTRATOR_RADIUS_RANGE_CM",
    "DEMONSTRATOR_VERSION",
    "INTERMEDIATE_RADII_CM",
    "TASK",
    "TURN_RADII_CM",
    "TURNED_DEG",
    "CAP_HEIGHT_CM_RANGE",
    "CAP_RADIUS_CM_RANGE",
    "DAMPING_RANGE",
    "FRICTION_TORQUE_RANGE",
    "BOTTLE_OFFSET_MM_RANGE",
    "CAP_FRICTION_SCALE_RANGE",
    "RESISTANCE_SCALE_RANGE",
    "JOINT_NOISE_DEG_RANGE",
    "LATENCY_MS_RANGE",
    "PERTURBATION_LEVELS",
    "SceneError",
    "SceneParams",
    "draw_perturbation",
]
