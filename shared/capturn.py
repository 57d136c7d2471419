"""A scripted cap-turning demonstrator: fingertip goals on the cap rim solved by IK.

For a cap radius ``r`` the cycle places the fingertips of FF/MF/RF on the far
side of the cap and the thumb opposite (170 deg around), squeezes a few
millimetres inside the rim, twists all goals about the cap axis (positive =
counter-clockwise seen from above, the unscrewing direction), releases
outwards and upwards, and swings back. Fingertip goals are turned into 24-D
postures by damped least-squares IK on the scene's kinematics, with the
coupled distal joints moving together (J0 = k J1), so every posture is one
the simulated hand can reach.

This is the core of the datasource's scripted demonstrator (issue 5) and of
the physics tests' grasp and twist.

Example:
    >>> cycle = CapTurnCycle(cap_radius_cm=2.5)
    >>> t, q = cycle.postures(rate_hz=50)
    >>> q.shape[1]
    24
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np
from scipy.linalg import lapack

from shared import hand_model as hm
from shared import scene as sc
from shared.tasks.cap_turning import CYCLE_S

FINGERS = ("ff", "mf", "rf", "th")  # the little finger stays out of the way


@dataclass(frozen=True)
class CapTurnCycle:
    """One turning cycle for a cap radius.

    Args:
        cap_radius_cm: cap radius [cm] (1.0-4.0).
        twist_deg: commanded twist of the fingertip goals per cycle [deg].
        squeeze_mm: how far inside the rim the goals lie [mm].
        finger_arc_cm: arc length between neighbouring finger goals [cm];
            default ``min(2.1, 0.8 r)`` (wider grips push small caps backwards).
        thumb_angle_deg: thumb goal angle around the cap, from the middle finger [deg].
        release_out_mm / release_up_mm: release offset outwards / upwards [mm].
        duration_s: cycle duration [s].
        start_angle_deg: angle of the middle finger goal at the cycle start
            (0 = +x, the side away from the palm) [deg].
    """

    cap_radius_cm: float = 2.5
    twist_deg: float = 30.0
    squeeze_mm: float = 3.0
    finger_arc_cm: float | None = None
    thumb_angle_deg: float = 170.0
    release_out_mm: float = 12.0
    release_up_mm: float = 25.0
    duration_s: float = CYCLE_S
    start_angle_deg: float = -15.0

    # Keyframes as fractions of the cycle: (phase, radial offset, lift, twist fraction)
    # radial offset: "out" (released), "pre" (at the rim), "in" (squeezing).
    _KEYS = (
        (0.00, "out", 1.0, 0.0),
        (0.20, "pre", 0.0, 0.0),
        (0.32, "in", 0.0, 0.0),
        (0.40, "in", 0.0, 0.0),
        (0.68, "in", 0.0, 1.0),
        (0.82, "out", 1.0, 1.0),
        (1.00, "out", 1.0, 0.0),
    )

    def __post_init__(self) -> None:
        sc.SceneParams(cap_radius_cm=self.cap_radius_cm)  # validates the radius
        if not 0 < self.duration_s <= 60:
            raise ValueError(f"duration_s must be within (0, 60] s, got {self.duration_s}")

    # --- fingertip goals ---------------------------------------------------------------
    def goal_angles(self) -> dict[str, float]:
        """Goal angle of each fingertip around the cap axis at twist 0 [rad]."""
        r = self.cap_radius_cm / 100.0
        arc_cm = self.finger_arc_cm
        if arc_cm is None:
            arc_cm = min(2.1, 0.8 * self.cap_radius_cm)
        arc = arc_cm / 100.0 / r  # [rad] between neighbours
        base = math.radians(self.start_angle_deg)
        return {
            "ff": base + arc,  # index on the thumb side (+y)
            "mf": base,
            "rf": base - arc,
            "th": base + math.radians(self.thumb_angle_deg),
        }

    def goals(self, phase: float) -> dict[str, np.ndarray]:
        """World positions [m] of the fingertip goals at cycle phase 0..1."""
        phase = float(phase) % 1.0
        keys = self._KEYS
        for (p0, rad0, up0, tw0), (p1, rad1, up1, tw1) in zip(keys, keys[1:], strict=False):
            if p0 <= phase <= p1:
                s = _smooth((phase - p0) / (p1 - p0))
                radial = (1 - s) * self._radial(rad0) + s * self._radial(rad1)
                lift = (1 - s) * up0 + s * up1
                twist = (1 - s) * tw0 + s * tw1
                break
        else:  # pragma: no cover - keys cover [0, 1]
            raise AssertionError(phase)
        r = self.cap_radius_cm / 100.0 + radial
        z = sc.CAP_CENTRE[2] + lift * self.release_up_mm / 1000.0
        turn = twist * math.radians(self.twist_deg)
        out = {}
        for tip, ang in self.goal_angles().items():
            a = ang + turn
            out[tip] = sc.CAP_CENTRE + np.array([r * math.cos(a), r * math.sin(a), 0.0])
            out[tip][2] = z
        return out

    def _radial(self, key: str) -> float:
        return {
            "out": self.release_out_mm / 1000.0,
            "pre": 0.004,
            "in": -self.squeeze_mm / 1000.0,
        }[key]

    # --- postures ----------------------------------------------------------------------
    def postures(self, rate_hz: float = 250.0, n_cycles: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Joint targets over ``n_cycles`` cycles.

        Returns:
            ``(t, q)``: times (n,) [s] from 0 and postures (n, 24) [rad] at ``rate_hz``.
        """
        if rate_hz <= 0 or n_cycles < 1:
            raise ValueError("rate_hz must be > 0 and n_cycles >= 1")
        n = max(2, round(self.duration_s * rate_hz))
        t = np.arange(n * n_cycles) / rate_hz
        return t, self.postures_at(t / self.duration_s)

    def posture_at(self, phase: float) -> np.ndarray:
        """The (24,) posture at a cycle phase 0..1 [rad]."""
        return self.postures_at(np.array([phase]))[0]

    def postures_at(self, phases: np.ndarray) -> np.ndarray:
        """(n, 24) postures at cycle phases (wrapped to 0..1) [rad]."""
        one = self._cycle_keyposes()
        key_phase = np.linspace(0.0, 1.0, len(one))
        p = np.asarray(phases, dtype=np.float64) % 1.0
        return np.stack([np.interp(p, key_phase, one[:, j]) for j in range(hm.N_JOINTS)], axis=1)

    def closing_grasp(self, rate_hz: float = 250.0, duration_s: float = 1.0) -> np.ndarray:
        """(n, 24) targets from the released posture to the squeezing grasp (phase 0 -> 0.40)."""
        n = max(2, round(duration_s * rate_hz))
        return self.postures_at(np.linspace(0.0, 0.40, n))

    def twist(self, rate_hz: float = 250.0, duration_s: float = 1.0) -> np.ndarray:
        """(n, 24) targets of the twisting phase only (phase 0.40 -> 0.68)."""
        n = max(2, round(duration_s * rate_hz))
        return self.postures_at(np.linspace(0.40, 0.68, n))

    def _cycle_keyposes(self) -> np.ndarray:
        return _solve_cycle(self)


@lru_cache(maxsize=64)
def _solve_cycle(cycle: CapTurnCycle, n_samples: int = 111) -> np.ndarray:
    """IK solutions at ``n_samples`` evenly spaced phases (warm-started along the cycle)."""
    ik = _ik()
    q = _nominal_posture()
    # Converge on the first sample from the nominal posture, then warm-start.
    out = np.empty((n_samples, hm.N_JOINTS))
    for i, phase in enumerate(np.linspace(0.0, 1.0, n_samples)):
        q = ik.solve(cycle.goals(phase), q, iterations=200 if i == 0 else 40)
        out[i] = q
    out[-1] = out[0]  # close the loop exactly
    return out


def _smooth(s: float) -> float:
    """Minimum-jerk style easing 0..1 -> 0..1."""
    s = min(max(s, 0.0), 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _nominal_posture() -> np.ndarray:
    """A half-closed posture the IK starts from and is regularised towards."""
    q = np.zeros(hm.N_JOINTS)
    for f in ("FF", "MF", "RF"):
        q[hm.joint_index(f"{f}J2")] = 0.8
        q[hm.joint_index(f"{f}J1")] = 0.5
    q[hm.joint_index("LFJ2")] = 0.2
    q[hm.joint_index("THJ4")] = 0.9
    q[hm.joint_index("THJ3")] = 1.0
    q[hm.joint_index("THJ1")] = 0.2
    q[hm.joint_index("THJ0")] = -0.3
    return hm.couple_distal(q)


class FingertipIK:
    """Damped least-squares IK for fingertip sites on the scene's kinematics.

    Each finger is solved with its own joints; a coupled pair (J1, J0) is one
    variable moving both joints (J0 = k J1). The wrist and the little finger
    keep the values of the start posture.
    """

    def __init__(self, scene: sc.Scene) -> None:
        self.scene = scene
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self._fingers = {tip: _FingerVariables.of(scene, tip) for tip in FINGERS}

    def tip_positions(self, q: np.ndarray) -> dict[str, np.ndarray]:
        self.data.qpos[self.scene.joint_qpos] = q
        mujoco.mj_kinematics(self.model, self.data)
        return {t: self.data.site_xpos[s].copy() for t, s in self.scene.tip_sites.items()}

    def solve(
        self,
        goals: dict[str, np.ndarray],
        q0: np.ndarray,
        iterations: int = 50,
        damping: float = 1e-3,
        tol: float = 1e-4,
    ) -> np.ndarray:
        """A posture (24,) putting each fingertip in ``goals`` as closely as the joints allow."""
        # The arithmetic is the per-variable loop's, operation for operation (the same BLAS
        # and LAPACK calls on the same memory layouts), so the postures, and the recorded
        # datasets built on them, stay bit-identical; only the Python overhead went.
        q = hm.couple_distal(q0)
        m, d = self.model, self.data
        jac = np.zeros((3, m.nv))
        nominal = _nominal_posture()
        regulariser = damping**2 * np.eye(3)
        k = hm.DISTAL_COUPLING
        # (each finger's joints and Jacobian columns as slices where they are contiguous, its
        # coupled pairs as scalars: views instead of fancy-index copies, the same values)
        fingers = [(goal, f, nominal[f.jsel]) for goal, f in
                   ((goal, self._fingers[tip]) for tip, goal in goals.items())]  # fmt: skip
        for _ in range(iterations):
            d.qpos[self.scene.joint_qpos] = q
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            worst = 0.0
            for goal, f, f_nominal in fingers:
                err = goal - d.site_xpos[f.site]
                worst = max(worst, math.sqrt(err @ err))
                mujoco.mj_jacSite(m, d, jac, None, f.site)
                cols = np.ascontiguousarray(jac[:, f.dsel])
                for v, _, dof in f.pairs:
                    cols[:, v] += k * jac[:, dof]
                # DLS step plus a weak pull towards the nominal posture in the null space.
                jjt = cols @ cols.T + regulariser
                dx = cols.T @ lapack.dgesv(jjt, err)[2]
                pinv = cols.T @ lapack.dgesv(jjt, _EYE3)[2]
                null = f.eye - pinv @ cols
                pull = f_nominal - q[f.jsel]
                dx = dx + 0.05 * null @ pull
                step = np.minimum(np.maximum(dx, -0.2), 0.2)
                q[f.jsel] += step
                for v, j0, _ in f.pairs:
                    q[j0] += k * step[v]
            q = hm.couple_distal(q)
            if worst < tol:
                break
        return q


_EYE3 = np.eye(3)


@dataclass(frozen=True, eq=False)
class _FingerVariables:
    """One finger's IK variables: its joints (the wrist's and the little finger's are not
    among them) with a coupled pair (J1, J0) as one variable moving both (J0 = k J1)."""

    site: int
    jsel: slice | np.ndarray  # the joint each variable moves (J1 for a pair); a slice if contiguous
    dsel: slice | np.ndarray  # their columns in the Jacobian
    pairs: tuple[tuple[int, int, int], ...]  # (variable, its J0, the J0's dof) per pair
    eye: np.ndarray

    @classmethod
    def of(cls, scene: sc.Scene, tip: str) -> _FingerVariables:
        coupled_pair = tip != "th"  # the thumb's J0 is a variable of its own
        joints = [
            j for j in hm.finger_joints(tip)
            if not (coupled_pair and hm.JOINT_NAMES[j].endswith("J0"))
        ]  # fmt: skip
        j0 = hm.joint_index(f"{tip.upper()}J0")
        pairs = tuple(
            (v, j0, int(scene.joint_dof[j0]))
            for v, j in enumerate(joints)
            if coupled_pair and hm.JOINT_NAMES[j].endswith("J1")
        )
        return cls(
            site=scene.tip_sites[tip],
            jsel=_as_slice(joints),
            dsel=_as_slice([scene.joint_dof[j] for j in joints]),
            pairs=pairs,
            eye=np.eye(len(joints)),
        )


def _as_slice(index: list[int]) -> slice | np.ndarray:
    """``index`` as the slice it spans if it is a contiguous increasing run, else an array."""
    a = np.asarray(index, dtype=int)
    if a.size and np.array_equal(a, np.arange(a[0], a[0] + a.size)):
        return slice(int(a[0]), int(a[0]) + a.size)
    return a


@lru_cache(maxsize=1)
def _ik() -> FingertipIK:
    # The hand's kinematics do not depend on the cap; one scene serves every radius.
    return FingertipIK(sc.build_scene(sc.SceneParams()))
