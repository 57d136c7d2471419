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
_JOINT_LO, _JOINT_HI = JOINT_RANGES[:, 0].copy(), JOINT_RANGES[:, 1].copy()


def _clip(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``np.clip(x, lo, hi)`` for ``lo <= hi``, value for value (it is these two ufuncs,
    NaN kept), without its dispatch, which on 24 values costs more than the clip (the
    control loop clips three times a tick)."""
    return np.minimum(np.maximum(x, lo), hi)


FINGERTIPS: tuple[str, ...] = ("ff", "mf", "rf", "lf", "th")


def finger_joints(tip: str) -> list[int]:
    """Indices of the joints of finger ``tip`` (one of FINGERTIPS), J4..J0 in posture order."""
    if tip not in FINGERTIPS:
        raise ValueError(f"unknown finger {tip!r}; one of {', '.join(FINGERTIPS)}")
    return [i for i, n in enumerate(JOINT_NAMES) if n.startswith(tip.upper())]


def wrist_joints() -> list[int]:
    """Indices of the wrist's joints in the 24-D posture."""
    return [i for i, n in enumerate(JOINT_NAMES) if n.startswith("WR")]


def joint_index(name: str) -> int:
    """Index of a joint in the 24-D posture; accepts ``FFJ3`` or ``robot0:FFJ3``.

    (Shadow's names, ``rh_FFJ4``, go through :func:`from_shadow_name`.)
    """
    short = name.removeprefix(MODEL_PREFIX)
    try:
        return JOINT_NAMES.index(short)
    except ValueError:
        raise ValueError(
            f"unknown joint {name!r}; valid joints: {', '.join(JOINT_NAMES)}"
        ) from None


def _postures(q: object) -> np.ndarray:
    """``q`` as a float array of postures in its last axis (ValueError otherwise)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != N_JOINTS:
        raise ValueError(
            f"posture must have {N_JOINTS} joints in its last axis, got shape {q.shape}"
        )
    return q


def clamp_to_ranges(q: np.ndarray) -> np.ndarray:
    """Clip a (..., 24) posture array to the joint ranges."""
    q = _postures(q)
    return _clip(q, _JOINT_LO, _JOINT_HI)


# --- actuation -------------------------------------------------------------------
# The distal joints J0 of FF/MF/RF/LF have no actuator: a tendon in the model
# (robot0:T_FFJ1c, 0.00705 * J0 - 0.00805 * J1 within +-1 mm) couples them to
# the middle joints J1, so J0 ~= DISTAL_COUPLING * J1.
DISTAL_COUPLING = 0.00805 / 0.00705

# (middle joint J1, coupled distal joint J0) per finger.
COUPLED_JOINTS: tuple[tuple[str, str], ...] = tuple(
    (f"{f}J1", f"{f}J0") for f in ("FF", "MF", "RF", "LF")
)
_COUPLED_J1 = np.array([JOINT_NAMES.index(j1) for j1, _ in COUPLED_JOINTS])
_COUPLED_J0 = np.array([JOINT_NAMES.index(j0) for _, j0 in COUPLED_JOINTS])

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
_ACTUATOR_LO, _ACTUATOR_HI = ACTUATOR_RANGES[:, 0].copy(), ACTUATOR_RANGES[:, 1].copy()


def posture_to_controls(q: np.ndarray) -> np.ndarray:
    """Map a (..., 24) posture [rad] to the (..., 20) actuator controls [rad].

    The posture is clamped to the joint ranges first; the coupled distal
    joints are folded into their middle joint's control (see
    :data:`ACTUATION_MATRIX`), and the result is clamped to the actuator
    control ranges.
    """
    q = clamp_to_ranges(q)
    ctrl = q @ ACTUATION_MATRIX.T
    return _clip(ctrl, _ACTUATOR_LO, _ACTUATOR_HI)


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
    # one gather-multiply-scatter for the four pairs (the same products as one pair at a
    # time: no J0 is another pair's J1); the demonstrator's IK calls this ~130k times
    q[..., _COUPLED_J0] = DISTAL_COUPLING * q[..., _COUPLED_J1]
    return _clip(q, _JOINT_LO, _JOINT_HI)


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
    if not np.isfinite(arr).all():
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


# --- Shadow Robot's joint names ------------------------------------------------------
# Shadow Robot's own stack (sr_common, the Shadow docs) and MuJoCo Menagerie's
# shadow_hand/right_hand.xml name the joints with the hand's prefix (``rh_``) and number
# them one higher than the gymnasium-robotics model used here: our WRJ1 is Shadow's
# rh_WRJ2, FFJ3 is rh_FFJ4, LFJ4 is rh_LFJ5, THJ0 is rh_THJ1. Checked joint by joint
# against Menagerie's right_hand.xml (the palm frames coincide: the FF/MF/RF knuckles
# sit at the same offsets in both models, the thumb base within 0.5 mm with the same
# 45 deg tilt; the little finger's metacarpal sits elsewhere, its axis is the same):
# - four axes point the other way: the first- and middle-finger knuckles (Menagerie
#   0 -1 0, ours 0 1 0; ring and little are 0 1 0 in both), the thumb's middle joint
#   (THJ2: 0 -1 0 vs our THJ1 0 1 0) and the thumb's distal joint (rh_THJ1's body is
#   turned -90 deg about z, so its axis 1 0 0 is 0 -1 0 in the parent frame, ours 0 1 0):
#   for these Shadow's angle is minus ours (our THJ0 -1.571..0 is rh_THJ1 0..1.571);
# - ranges differ for WRJ2 (-0.524..0.175 vs our -0.489..0.14), the proximal joints J3
#   (-0.262..1.571 vs 0..1.571) and THJ2 (+-0.698 vs our THJ1 +-0.524); every other
#   range is the same (to 0.0004 rad). Our range, sign applied, lies inside Shadow's.
SHADOW_PREFIX = "rh_"

# Per joint, in JOINT_NAMES order: (Shadow name without prefix, sign, Shadow range [rad]).
_SHADOW_TABLE: tuple[tuple[str, float, tuple[float, float]], ...] = (
    ("WRJ2", 1.0, (-0.523599, 0.174533)), ("WRJ1", 1.0, (-0.698132, 0.488692)),
    ("FFJ4", -1.0, (-0.349066, 0.349066)), ("FFJ3", 1.0, (-0.261799, 1.5708)),
    ("FFJ2", 1.0, (0.0, 1.5708)), ("FFJ1", 1.0, (0.0, 1.5708)),
    ("MFJ4", -1.0, (-0.349066, 0.349066)), ("MFJ3", 1.0, (-0.261799, 1.5708)),
    ("MFJ2", 1.0, (0.0, 1.5708)), ("MFJ1", 1.0, (0.0, 1.5708)),
    ("RFJ4", 1.0, (-0.349066, 0.349066)), ("RFJ3", 1.0, (-0.261799, 1.5708)),
    ("RFJ2", 1.0, (0.0, 1.5708)), ("RFJ1", 1.0, (0.0, 1.5708)),
    ("LFJ5", 1.0, (0.0, 0.785398)), ("LFJ4", 1.0, (-0.349066, 0.349066)),
    ("LFJ3", 1.0, (-0.261799, 1.5708)), ("LFJ2", 1.0, (0.0, 1.5708)), ("LFJ1", 1.0, (0.0, 1.5708)),
    ("THJ5", 1.0, (-1.0472, 1.0472)), ("THJ4", 1.0, (0.0, 1.22173)),
    ("THJ3", 1.0, (-0.20944, 0.20944)), ("THJ2", -1.0, (-0.698132, 0.698132)),
    ("THJ1", -1.0, (-0.261799, 1.5708)),
)  # fmt: skip

SHADOW_JOINTS: tuple[str, ...] = tuple(name for name, _, _ in _SHADOW_TABLE)
SHADOW_JOINT_NAMES: tuple[str, ...] = tuple(SHADOW_PREFIX + n for n in SHADOW_JOINTS)
# Shadow angle = SHADOW_SIGNS * our angle, joint by joint.
SHADOW_SIGNS = np.array([sign for _, sign, _ in _SHADOW_TABLE], dtype=np.float64)
SHADOW_SIGNS.setflags(write=False)
SHADOW_RANGES = np.array([rng for _, _, rng in _SHADOW_TABLE], dtype=np.float64)
SHADOW_RANGES.setflags(write=False)


def shadow_joint_names(hand: str = "rh") -> tuple[str, ...]:
    """The 24 Shadow names for ``hand`` (``rh`` or ``lh``), in JOINT_NAMES order."""
    if hand not in ("rh", "lh"):
        raise ValueError(f"hand must be 'rh' or 'lh', got {hand!r}")
    return tuple(f"{hand}_{n}" for n in SHADOW_JOINTS)


def shadow_name(joint: str, hand: str = "rh") -> str:
    """``FFJ3`` (or ``robot0:FFJ3``) -> ``rh_FFJ4``."""
    return f"{hand}_{SHADOW_JOINTS[joint_index(joint)]}"


def from_shadow_name(name: str) -> str:
    """``rh_FFJ4`` (or ``lh_FFJ4``, or bare ``FFJ4``) -> our ``FFJ3``.

    Raises ValueError listing the valid Shadow names.
    """
    short = name.removeprefix("rh_").removeprefix("lh_")
    try:
        return JOINT_NAMES[SHADOW_JOINTS.index(short)]
    except ValueError:
        raise ValueError(
            f"unknown Shadow joint {name!r}; valid joints: {', '.join(SHADOW_JOINT_NAMES)}"
        ) from None


def to_shadow(q: np.ndarray) -> np.ndarray:
    """(..., 24) postures in our convention -> Shadow's angles, same order [rad]."""
    q = _postures(q)
    return q * SHADOW_SIGNS


def from_shadow(q: np.ndarray) -> np.ndarray:
    """(..., 24) Shadow angles in JOINT_NAMES order -> our convention [rad]."""
    return to_shadow(q)  # every sign is +-1: the map is its own inverse


def shadow_order(names: list[str] | tuple[str, ...]) -> np.ndarray:
    """Indices that put values named by Shadow (``rh_FFJ4`` ...) into JOINT_NAMES order.

    ``values[shadow_order(names)]`` is the 24-vector in our order (Shadow's sign
    convention still; apply :func:`from_shadow`). Every one of the 24 joints must be named
    once; extra names (e.g. the tendon pseudo-joints ``rh_FFJ0``) are ignored.
    Raises ValueError naming what is missing or repeated.
    """
    where: dict[str, int] = {}
    for i, name in enumerate(names):
        short = str(name).removeprefix("rh_").removeprefix("lh_")
        if short not in SHADOW_JOINTS:
            continue
        if short in where:
            raise ValueError(f"joint {name!r} is named twice")
        where[short] = i
    missing = [SHADOW_PREFIX + n for n in SHADOW_JOINTS if n not in where]
    if missing:
        raise ValueError(f"missing Shadow joints: {', '.join(missing)}")
    return np.array([where[n] for n in SHADOW_JOINTS], dtype=np.intp)
