"""The hand model helpers against the compiled MuJoCo model."""

from __future__ import annotations

import numpy as np
import pytest

from shared import hand_model as hm
from shared import scene as sc


@pytest.fixture(scope="module")
def scene() -> sc.Scene:
    return sc.build_scene()


def test_joint_order_and_ranges_match_the_model(scene: sc.Scene) -> None:
    m = scene.model
    for i, name in enumerate(hm.JOINT_NAMES):
        joint = m.joint(hm.model_name(name))
        assert scene.joint_qpos[i] == joint.qposadr[0]
        np.testing.assert_allclose(m.jnt_range[joint.id], hm.JOINT_RANGES[i], atol=1e-9)


def test_actuators_drive_the_actuated_joints(scene: sc.Scene) -> None:
    m = scene.model
    assert m.nu == hm.N_ACTUATORS == 20
    for row, name in enumerate(hm.ACTUATED_JOINTS):
        act = m.actuator(scene.actuator_ids[row])
        assert m.joint(int(act.trnid[0])).name == hm.model_name(name)
        np.testing.assert_allclose(act.ctrlrange, hm.ACTUATOR_RANGES[row], atol=1e-9)
    assert not set(hm.ACTUATED_JOINTS) & {j0 for _, j0 in hm.COUPLED_JOINTS}


def test_coupling_constant_matches_the_tendon(scene: sc.Scene) -> None:
    m = scene.model
    tendon = m.tendon("robot0:T_FFJ1c")
    adr, num = m.tendon_adr[tendon.id], m.tendon_num[tendon.id]
    coefs = {m.joint(int(m.wrap_objid[a])).name: m.wrap_prm[a] for a in range(adr, adr + num)}
    k = -coefs["robot0:FFJ1"] / coefs["robot0:FFJ0"]
    assert k == pytest.approx(hm.DISTAL_COUPLING)


def test_posture_to_controls_round_trips_a_coupled_posture() -> None:
    rng = np.random.default_rng(0)
    hi = hm.JOINT_RANGES[:, 1].copy()
    for j1, _ in hm.COUPLED_JOINTS:  # keep J0 = k J1 inside its range
        hi[hm.joint_index(j1)] = hm.JOINT_RANGES[hm.joint_index(j1), 1] / hm.DISTAL_COUPLING
    q = hm.couple_distal(rng.uniform(hm.JOINT_RANGES[:, 0], hi))
    ctrl = hm.posture_to_controls(q)
    assert ctrl.shape == (20,)
    back = hm.controls_to_posture(ctrl)
    np.testing.assert_allclose(back, q, atol=1e-9)


def test_posture_to_controls_clamps_and_batches() -> None:
    q = np.full((3, 24), 10.0)
    ctrl = hm.posture_to_controls(q)
    assert ctrl.shape == (3, 20)
    assert np.all(ctrl <= hm.ACTUATOR_RANGES[:, 1] + 1e-12)
    uncoupled = [i for i, n in enumerate(hm.ACTUATED_JOINTS) if not n.endswith("J1") or n == "THJ1"]
    np.testing.assert_allclose(ctrl[0, uncoupled], hm.ACTUATOR_RANGES[uncoupled, 1])
    with pytest.raises(ValueError, match="24 joints"):
        hm.posture_to_controls(np.zeros(23))


def test_check_target_refuses_absurd_values_and_names_the_joint() -> None:
    q = np.zeros(24)
    assert hm.check_target(q).shape == (24,)
    q[hm.joint_index("THJ0")] = 7.0
    with pytest.raises(ValueError, match="THJ0"):
        hm.check_target(q)
    with pytest.raises(ValueError, match="NaN"):
        hm.check_target(np.full(24, np.nan))


def test_unknown_joint_lists_the_valid_names() -> None:
    with pytest.raises(ValueError, match="FFJ3"):
        hm.joint_index("XXJ9")
    with pytest.raises(ValueError, match="no actuator"):
        hm.actuator_name("FFJ0")
