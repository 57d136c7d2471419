"""The fingertip-goal IK cap-turning cycle."""

from __future__ import annotations

import numpy as np
import pytest

from shared import hand_model as hm
from shared.capturn import CapTurnCycle, _ik, _nominal_posture


def test_cycle_shape_and_loop() -> None:
    t, q = CapTurnCycle(cap_radius_cm=2.0).postures(rate_hz=100, n_cycles=2)
    assert q.shape == (440, 24)
    np.testing.assert_allclose(t[1] - t[0], 0.01)
    np.testing.assert_allclose(q[0], q[220], atol=1e-9)  # cycles repeat
    assert np.all(q >= hm.JOINT_RANGES[:, 0] - 1e-9)
    assert np.all(q <= hm.JOINT_RANGES[:, 1] + 1e-9)
    np.testing.assert_allclose(q, hm.couple_distal(q), atol=1e-9)  # reachable: J0 = k J1


def test_ik_reaches_the_grasp_goals() -> None:
    cycle = CapTurnCycle(cap_radius_cm=2.5)
    goals = cycle.goals(0.40)
    tips = _ik().tip_positions(cycle.posture_at(0.40))
    for tip in ("mf", "rf", "th"):
        assert np.linalg.norm(goals[tip] - tips[tip]) < 0.005


def test_bigger_caps_open_the_hand() -> None:
    small = CapTurnCycle(cap_radius_cm=1.5).posture_at(0.4)
    big = CapTurnCycle(cap_radius_cm=3.5).posture_at(0.4)
    flex = [hm.joint_index(n) for n in ("FFJ2", "MFJ2", "RFJ2")]
    assert big[flex].sum() < small[flex].sum()


def test_radius_is_validated() -> None:
    with pytest.raises(ValueError, match="cap_radius_cm"):
        CapTurnCycle(cap_radius_cm=5.0)


def _reference_solve(ik, goals, q0, iterations, damping=1e-3, tol=1e-4):
    """The IK as first written, one variable at a time: the oracle the vectorised solve
    must match bit for bit (the recorded datasets are built on it)."""
    import mujoco

    from shared.capturn import FINGERS

    scene, m, d = ik.scene, ik.model, mujoco.MjData(ik.model)
    variables = {}
    for tip in FINGERS:
        prefix = tip.upper()
        variables[tip] = []
        for name in (n for n in hm.JOINT_NAMES if n.startswith(prefix)):
            if name.endswith("J0") and tip != "th":
                continue
            moves = [(hm.joint_index(name), 1.0)]
            if name.endswith("J1") and tip != "th":
                moves.append((hm.joint_index(f"{prefix}J0"), hm.DISTAL_COUPLING))
            variables[tip].append(moves)
    q, jac, nominal = hm.couple_distal(q0), np.zeros((3, m.nv)), _nominal_posture()
    for _ in range(iterations):
        d.qpos[scene.joint_qpos] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_comPos(m, d)
        worst = 0.0
        for tip, goal in goals.items():
            site = scene.tip_sites[tip]
            err = goal - d.site_xpos[site]
            worst = max(worst, float(np.linalg.norm(err)))
            mujoco.mj_jacSite(m, d, jac, None, site)
            cols = np.stack(
                [sum(w * jac[:, scene.joint_dof[i]] for i, w in mv) for mv in variables[tip]],
                axis=1,
            )
            jjt = cols @ cols.T + damping**2 * np.eye(3)
            dx = cols.T @ np.linalg.solve(jjt, err)
            null = np.eye(len(cols.T)) - cols.T @ np.linalg.solve(jjt, np.eye(3)) @ cols
            pull = np.array([nominal[mv[0][0]] - q[mv[0][0]] for mv in variables[tip]])
            for mv, delta in zip(variables[tip], np.clip(dx + 0.05 * null @ pull, -0.2, 0.2),
                                 strict=True):  # fmt: skip
                for i, w in mv:
                    q[i] += w * delta
        q = hm.couple_distal(q)
        if worst < tol:
            break
    return q


@pytest.mark.parametrize("radius", [1.4, 2.5, 3.6])
def test_ik_is_bit_identical_to_the_per_variable_solve(radius) -> None:
    cycle, ik = CapTurnCycle(cap_radius_cm=radius), _ik()
    q_fast = q_ref = _nominal_posture()
    for i, phase in enumerate(np.linspace(0.0, 1.0, 12)):
        iterations = 200 if i == 0 else 40
        q_fast = ik.solve(cycle.goals(phase), q_fast, iterations=iterations)
        q_ref = _reference_solve(ik, cycle.goals(phase), q_ref, iterations)
        np.testing.assert_array_equal(q_fast, q_ref)
