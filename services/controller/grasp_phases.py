"""Where in the movement the hand closes on the cap, read off the manifold itself.

The controller knows its own hand and where the bottle stands (the scene's
cap axis), not the cap's radius. Forward kinematics of the manifold's
postures along one cycle gives the mean distance of the fingertips from the
cap axis; the demonstrated grasp is where that distance comes down to its
minimum (the squeeze), and the pre-grasp is where the closing starts.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import mujoco
import numpy as np

from shared import scene as sc

_TIPS = ("ff", "mf", "rf", "th")


@dataclass(frozen=True)
class GraspPhases:
    pre: float  # phase of the pre-grasp posture (0..1)
    contact: float  # phase where the demonstrated squeeze begins (0..1)
    distance_cm: tuple[float, float]  # min / max mean fingertip distance from the cap axis


@lru_cache(maxsize=1)
def _kinematics() -> tuple[sc.Scene, mujoco.MjData]:
    scene = sc.build_scene(sc.SceneParams())
    return scene, mujoco.MjData(scene.model)


def fingertip_axis_distance(postures: np.ndarray) -> np.ndarray:
    """Mean horizontal distance [m] of FF/MF/RF/TH tips from the cap axis, per posture (n,)."""
    scene, data = _kinematics()
    out = np.empty(len(postures))
    sites = [scene.tip_sites[t] for t in _TIPS]
    for i, q in enumerate(postures):  # n is ~100: FK per posture is microseconds
        data.qpos[scene.joint_qpos] = q
        mujoco.mj_kinematics(scene.model, data)
        xy = data.site_xpos[sites, :2] - sc.CAP_CENTRE[:2]
        out[i] = np.linalg.norm(xy, axis=1).mean()
    return out


def radius_at_phase(manifold, posture: np.ndarray, phase: float, step_cm: float = 0.01) -> float:
    """The radius whose manifold posture at ``phase`` is nearest to ``posture`` [cm].

    A dense 1-D search over the trained radius range (a few hundred points,
    one batch evaluation): at a known phase of the grasp, the radius is the one
    coordinate left, and the search cannot trade it against time.
    """
    lo, hi = manifold.radius_range
    radii = np.arange(lo, hi + step_cm / 2, step_cm)
    F = manifold.evaluate(np.full(len(radii), phase), radii)
    return float(radii[int(np.argmin(((F - posture) ** 2).sum(axis=1)))])


def find_grasp_phases(manifold, steps: int = 100, lead: float = 0.15) -> GraspPhases:
    """Pre-grasp and contact phases of ``manifold`` (a ``shared.manifold.Manifold``).

    The profile is taken at the smallest trained radius, where the closing is
    deepest. The squeeze is the stretch of phases, walking forward from the most
    open posture, within 15 % of the profile's range from its minimum; contact is
    a third into that stretch (the fingers are settled on the rim there), and the
    pre-grasp is ``lead`` of a cycle before it.
    """
    r_min, _ = manifold.radius_range
    phases = np.arange(steps) / steps
    d = fingertip_axis_distance(manifold.evaluate(phases, np.full(steps, r_min)))
    lo, hi = float(d.min()), float(d.max())
    start = int(np.argmax(d))
    order = (start + np.arange(steps)) % steps
    inside = d[order] <= lo + 0.15 * (hi - lo)
    first = int(np.argmax(inside))
    last = first + int(np.argmin(inside[first:])) - 1 if not inside[first:].all() else steps - 1
    contact = float(phases[order[first + (last - first) // 3]])
    pre = (contact - lead) % 1.0 if manifold.is_periodic else max(0.0, contact - lead)
    return GraspPhases(pre=pre, contact=contact, distance_cm=(lo * 100, hi * 100))
