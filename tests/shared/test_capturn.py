"""The fingertip-goal IK cap-turning cycle."""

from __future__ import annotations

import numpy as np
import pytest

from shared import hand_model as hm
from shared.capturn import CapTurnCycle, _ik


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
