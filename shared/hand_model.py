"""The Shadow Dexterous Hand as the rest of the system sees it.

One source of truth for the joint order of every 24-D posture that travels on
the bus, is stored in a dataset or lives in a manifold. The order is the one of
the Shadow hand model shipped with gymnasium-robotics (robot0:* joints).
"""

from __future__ import annotations

import numpy as np

MODEL_PREFIX = "robot0:"

JOINT_NAMES: tuple[str, ...] = (
    "WRJ1", "WRJ0",
    "FFJ3", "FFJ2", "FFJ1", "FFJ0",
    "MFJ3", "MFJ2", "MFJ1", "MFJ0",
    "RFJ3", "RFJ2", "RFJ1", "RFJ0",
    "LFJ4", "LFJ3", "LFJ2", "LFJ1", "LFJ0",
    "THJ4", "THJ3", "THJ2", "THJ1", "THJ0",
)  # fmt: skip
N_JOINTS = len(JOINT_NAMES)

# Joint ranges [rad] as in the model's robot.xml (a test checks them against the
# compiled MuJoCo model).
JOINT_RANGES = np.array(
    [
        (-0.489, 0.14), (-0.698, 0.489),
        (-0.349, 0.349), (0.0, 1.571), (0.0, 1.571), (0.0, 1.571),
        (-0.349, 0.349), (0.0, 1.571), (0.0, 1.571), (0.0, 1.571),
        (-0.349, 0.349), (0.0, 1.571), (0.0, 1.571), (0.0, 1.571),
        (0.0, 0.785), (-0.349, 0.349), (0.0, 1.571), (0.0, 1.571), (0.0, 1.571),
        (-1.047, 1.047), (0.0, 1.222), (-0.209, 0.209), (-0.524, 0.524), (-1.571, 0.0),
    ],
    dtype=np.float64,
)  # fmt: skip
JOINT_RANGES.setflags(write=False)

FINGERTIPS: tuple[str, ...] = ("ff", "mf", "rf", "lf", "th")


def joint_index(name: str) -> int:
    """Index of a joint in the 24-D posture; accepts ``FFJ3`` or ``robot0:FFJ3``."""
    short = name.removeprefix(MODEL_PREFIX)
    try:
        return JOINT_NAMES.index(short)
    except ValueError:
        raise ValueError(
            f"unknown joint {name!r}; valid joints: {', '.join(JOINT_NAMES)}"
        ) from None


def clamp_to_ranges(q: np.ndarray) -> np.ndarray:
    """Clip a (..., 24) posture array to the joint ranges."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != N_JOINTS:
        raise ValueError(
            f"posture must have {N_JOINTS} joints in its last axis, got shape {q.shape}"
        )
    return np.clip(q, JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])


# --- actuation -------------------------------------------------------------------
# The distal joints J0 of FF/MF/RF/LF have no actuator: a tendon in the model
# (robot0:T_FFJ1c, 0.00705 * J0 - 0.00805 * J1 within +-1 mm) couples them to
# the middle joints J1, so J0 ~= DISTAL_COUPLING * J1.
DISTAL_COUPLING = 0.00805 / 0.00705

# (middle joint J1, coupled distal joint J0) per finger.
COUPLED_JOINTS: tuple[tuple[str, str], ...] = tuple(
    (f"{f}J1", f"{f}J0") for f in ("FF", "MF", "RF", "LF")
)

# The joint each of the model's 20 position actuators drives, in actuator order
# (robot0:A_<joint>): every joint except the coupled distal ones.
ACTUATED_JOINTS: tuple[str, ...] = tuple(
    name for name in JOINT_NAMES if name not in {j0 for _, j0 in COUPLED_JOINTS}
)
N_ACTUATORS = len(ACTUATED_JOINTS)


def _actuation_matrix() -> np.ndarray:
    """(20, 24) linear map from a posture to actuator controls.

    An actuated, uncoupled joint copies its angle. A coupled pair (J1, J0)
    is projected onto the coupling line J0 = k * J1 in the least-squares sense:
    ``c = (J1 + k * J0) / (1 + k^2)``; a posture that already obeys the
    coupling maps to its own J1 exactly.
    """
    k = DISTAL_COUPLING
    coupled = dict(COUPLED_JOINTS)
    mat = np.zeros((N_ACTUATORS, N_JOINTS))
    for row, name in enumerate(ACTUATED_JOINTS):
        col = JOINT_NAMES.index(name)
        if name in coupled:
            mat[row, col] = 1.0 / (1.0 + k * k)
            mat[row, JOINT_NAMES.index(coupled[name])] = k / (1.0 + k * k)
        else:
            mat[row, col] = 1.0
    mat.setflags(write=False)
    return mat


ACTUATION_MATRIX = _actuation_matrix()
ACTUATOR_RANGES = JOINT_RANGES[[JOINT_NAMES.index(n) for n in ACTUATED_JOINTS]]
ACTUATOR_RANGES.setflags(write=False)


def posture_to_controls(q: np.ndarray) -> np.ndarray:
    """Map a (..., 24) posture [rad] to the (..., 20) actuator controls [rad].

    The posture is clamped to the joint ranges first; the coupled distal
    joints are folded into their middle joint's control (see
    :data:`ACTUATION_MATRIX`), and the result is clamped to the actuator
    control ranges.
    """
    q = clamp_to_ranges(q)
    ctrl = q @ ACTUATION_MATRIX.T
    return np.clip(ctrl, ACTUATOR_RANGES[:, 0], ACTUATOR_RANGES[:, 1])


def controls_to_posture(ctrl: np.ndarray) -> np.ndarray:
    """Inverse view: (..., 20) controls -> the (..., 24) posture the coupling implies."""
    ctrl = np.asarray(ctrl, dtype=np.float64)
    if ctrl.shape[-1] != N_ACTUATORS:
        raise ValueError(
            f"controls must have {N_ACTUATORS} values in their last axis, got shape {ctrl.shape}"
        )
    q = np.zeros((*ctrl.shape[:-1], N_JOINTS))
    for row, name in enumerate(ACTUATED_JOINTS):
        q[..., JOINT_NAMES.index(name)] = ctrl[..., row]
    return couple_distal(q)


def couple_distal(q: np.ndarray) -> np.ndarray:
    """A copy of the (..., 24) posture with each J0 set to ``DISTAL_COUPLING * J1``.

    This is the posture the simulated hand can actually reach; clamped to ranges.
    """
    q = np.array(q, dtype=np.float64, copy=True)
    if q.shape[-1] != N_JOINTS:
        raise ValueError(
            f"posture must have {N_JOINTS} joints in its last axis, got shape {q.shape}"
        )
    for j1, j0 in COUPLED_JOINTS:
        q[..., JOINT_NAMES.index(j0)] = DISTAL_COUPLING * q[..., JOINT_NAMES.index(j1)]
    return clamp_to_ranges(q)


def model_name(joint: str) -> str:
    """``FFJ3`` -> ``robot0:FFJ3`` (the name in the MuJoCo model); validates the name."""
    return MODEL_PREFIX + JOINT_NAMES[joint_index(joint)]


def actuator_name(joint: str) -> str:
    """Model name of the actuator that drives ``joint`` (ValueError for a coupled J0)."""
    short = JOINT_NAMES[joint_index(joint)]
    if short not in ACTUATED_JOINTS:
        raise ValueError(
            f"joint {short} has no actuator (coupled to J1); actuated: {', '.join(ACTUATED_JOINTS)}"
        )
    return f"{MODEL_PREFIX}A_{short}"


# Model names of the fingertip sites and of the distal collision geoms.
FINGERTIP_SITES: dict[str, str] = {tip: f"{MODEL_PREFIX}S_{tip}tip" for tip in FINGERTIPS}
FINGERTIP_GEOMS: dict[str, str] = {tip: f"{MODEL_PREFIX}C_{tip}distal" for tip in FINGERTIPS}


def validate_posture(q: object) -> np.ndarray:
    """A finite (24,) float64 posture or ValueError with the reason."""
    arr = np.asarray(q, dtype=np.float64)
    if arr.shape != (N_JOINTS,):
        raise ValueError(f"posture must have shape ({N_JOINTS},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError("posture contains NaN or infinity")
    return arr


# A target may overshoot a joint range a little (it is clamped); beyond this it is
# treated as garbage and refused (e.g. random bytes that happen to be 192 long).
TARGET_RANGE_TOLERANCE = 0.5  # [rad]


def check_target(q: object, tolerance: float = TARGET_RANGE_TOLERANCE) -> np.ndarray:
    """A validated (24,) target: finite and within the ranges +- ``tolerance`` [rad].

    Raises ValueError naming the first offending joint.
    """
    arr = validate_posture(q)
    lo = JOINT_RANGES[:, 0] - tolerance
    hi = JOINT_RANGES[:, 1] + tolerance
    bad = np.flatnonzero((arr < lo) | (arr > hi))
    if bad.size:
        i = int(bad[0])
        raise ValueError(
            f"{JOINT_NAMES[i]} = {arr[i]:.6g} rad is outside its range "
            f"[{JOINT_RANGES[i, 0]:g}, {JOINT_RANGES[i, 1]:g}] by more than {tolerance:g} rad"
        )
    return arr
