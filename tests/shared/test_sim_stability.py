"""``shared.sim.check_stable``: every way a simulation blows up is caught and named
(its fast path checks a max and one ``isfinite``; a wrong shortcut would let a NaN by)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from shared.sim import _BAD_WARNINGS, _MAX_ABS_QVEL, Blowup, HandSim, check_stable


@pytest.fixture
def data() -> mujoco.MjData:
    sim = HandSim()
    sim.step(10)
    return sim.data


def test_a_settled_hand_is_stable(data):
    assert check_stable(data, 0) == 0


@pytest.mark.parametrize(
    ("array", "index", "value", "message"),
    [
        ("qpos", 3, np.nan, "non-finite state"),
        ("qpos", 0, np.inf, "non-finite state"),
        ("qvel", 5, np.nan, "non-finite state"),
        ("qvel", 0, -np.inf, "non-finite state"),
        ("qvel", 2, -2 * _MAX_ABS_QVEL, "joint velocity beyond"),
        ("qvel", 1, 2 * _MAX_ABS_QVEL, "joint velocity beyond"),
    ],
)
def test_each_blowup_is_named(data, array, index, value, message):
    getattr(data, array)[index] = value
    with pytest.raises(Blowup, match=message):
        check_stable(data, 0)


def test_a_non_finite_posture_is_named_before_a_fast_joint(data):
    data.qvel[0] = 2 * _MAX_ABS_QVEL
    data.qpos[0] = np.nan
    with pytest.raises(Blowup, match="non-finite state"):
        check_stable(data, 0)


def test_a_new_instability_warning_is_a_blowup(data):
    data.warning.number[_BAD_WARNINGS[1]] += 1
    with pytest.raises(Blowup, match="MuJoCo reported an instability"):
        check_stable(data, 0)
    assert check_stable(data, 1) == 1  # the count seen so far is not a new one
