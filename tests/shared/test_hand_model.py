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


# Each joint's axis in MuJoCo Menagerie's shadow_hand/right_hand.xml, expressed in the
# frame of the body it sits in as that body is placed in our model (the two models'
# palm frames coincide). rh_THJ1's body is turned -90 deg about z: its axis 1 0 0 reads
# 0 -1 0 here. Ordered as JOINT_NAMES.
MENAGERIE_AXES = {
    "rh_WRJ2": (0, 1, 0), "rh_WRJ1": (1, 0, 0),
    "rh_FFJ4": (0, -1, 0), "rh_FFJ3": (1, 0, 0), "rh_FFJ2": (1, 0, 0), "rh_FFJ1": (1, 0, 0),
    "rh_MFJ4": (0, -1, 0), "rh_MFJ3": (1, 0, 0), "rh_MFJ2": (1, 0, 0), "rh_MFJ1": (1, 0, 0),
    "rh_RFJ4": (0, 1, 0), "rh_RFJ3": (1, 0, 0), "rh_RFJ2": (1, 0, 0), "rh_RFJ1": (1, 0, 0),
    "rh_LFJ5": (0.573576, 0, 0.819152), "rh_LFJ4": (0, 1, 0), "rh_LFJ3": (1, 0, 0),
    "rh_LFJ2": (1, 0, 0), "rh_LFJ1": (1, 0, 0),
    "rh_THJ5": (0, 0, -1), "rh_THJ4": (1, 0, 0), "rh_THJ3": (1, 0, 0), "rh_THJ2": (0, -1, 0),
    "rh_THJ1": (0, -1, 0),
}  # fmt: skip


def test_shadow_names_cover_all_24_joints_with_the_index_shift() -> None:
    assert len(hm.SHADOW_JOINT_NAMES) == len(set(hm.SHADOW_JOINT_NAMES)) == 24
    assert list(MENAGERIE_AXES) == list(hm.SHADOW_JOINT_NAMES)
    for i, ours in enumerate(hm.JOINT_NAMES):
        shadow = hm.SHADOW_JOINT_NAMES[i]
        assert shadow == f"rh_{ours[:3]}{int(ours[3:]) + 1}"  # FFJ3 -> rh_FFJ4: index + 1
        assert hm.shadow_name(ours) == shadow == hm.shadow_name(hm.model_name(ours))
        assert hm.from_shadow_name(shadow) == ours
        assert hm.from_shadow_name(shadow.replace("rh_", "lh_")) == ours
    assert hm.shadow_joint_names("lh")[0] == "lh_WRJ2"


def test_shadow_signs_follow_the_axes_of_both_models(scene: sc.Scene) -> None:
    m = scene.model
    for i, ours in enumerate(hm.JOINT_NAMES):
        axis = m.jnt_axis[m.joint(hm.model_name(ours)).id]
        theirs = np.array(MENAGERIE_AXES[hm.SHADOW_JOINT_NAMES[i]], dtype=float)
        dot = float(axis @ theirs / np.linalg.norm(theirs))
        assert abs(abs(dot) - 1.0) < 1e-2, ours  # parallel axes
        assert np.sign(dot) == hm.SHADOW_SIGNS[i], ours


def test_shadow_ranges_contain_ours_with_the_sign_applied(scene: sc.Scene) -> None:
    m = scene.model
    for i, ours in enumerate(hm.JOINT_NAMES):
        lo, hi = sorted(hm.SHADOW_SIGNS[i] * m.jnt_range[m.joint(hm.model_name(ours)).id])
        assert hm.SHADOW_RANGES[i, 0] - 1e-3 <= lo < hi <= hm.SHADOW_RANGES[i, 1] + 1e-3, ours
    # the thumb's distal joint: ours closes negative, Shadow's positive
    th = hm.joint_index("THJ0")
    assert hm.to_shadow(hm.JOINT_RANGES[:, 0])[th] == pytest.approx(1.571)


def test_to_and_from_shadow_round_trip_and_reorder() -> None:
    rng = np.random.default_rng(1)
    q = rng.uniform(hm.JOINT_RANGES[:, 0], hm.JOINT_RANGES[:, 1], size=(5, 24))
    np.testing.assert_array_equal(hm.from_shadow(hm.to_shadow(q)), q)
    perm = rng.permutation(24)
    names = [hm.SHADOW_JOINT_NAMES[j] for j in perm] + ["rh_FFJ0"]
    values = np.append(hm.to_shadow(q[0])[perm], 99.0)
    np.testing.assert_array_equal(hm.from_shadow(values[hm.shadow_order(names)]), q[0])


def test_shadow_order_names_the_missing_and_repeated_joints() -> None:
    with pytest.raises(ValueError, match="missing Shadow joints: rh_THJ1"):
        hm.shadow_order(list(hm.SHADOW_JOINT_NAMES[:-1]))
    with pytest.raises(ValueError, match="named twice"):
        hm.shadow_order([*hm.SHADOW_JOINT_NAMES, "rh_WRJ2"])
    with pytest.raises(ValueError, match="valid joints: rh_WRJ2"):
        hm.from_shadow_name("rh_FFJ9")


def test_four_shadow_axes_are_reversed() -> None:
    reversed_ = [hm.SHADOW_JOINT_NAMES[i] for i in np.flatnonzero(hm.SHADOW_SIGNS < 0)]
    assert reversed_ == ["rh_FFJ4", "rh_MFJ4", "rh_THJ2", "rh_THJ1"]


def test_finger_joints_cover_every_finger_joint_once() -> None:
    joints = [j for tip in hm.FINGERTIPS for j in hm.finger_joints(tip)]
    assert len(joints) == len(set(joints))
    assert {hm.JOINT_NAMES[j][:2] for j in joints} == {t.upper() for t in hm.FINGERTIPS}
    assert set(joints) == {j for j, n in enumerate(hm.JOINT_NAMES) if not n.startswith("WR")}
    # the wrist's are the rest
    assert [hm.JOINT_NAMES[j] for j in hm.wrist_joints()] == ["WRJ1", "WRJ0"]
    assert sorted(joints + hm.wrist_joints()) == list(range(len(hm.JOINT_NAMES)))
    with pytest.raises(ValueError, match="unknown finger"):
        hm.finger_joints("xx")


def test_the_clamps_are_np_clip_value_for_value() -> None:
    """The hand model clips with two ufuncs instead of np.clip (its dispatch costs more
    than the clip on 24 values): the same bits, signed zeros and NaN included."""
    rng = np.random.default_rng(0)
    q = rng.normal(0.0, 1.0, (2000, hm.N_JOINTS))
    q[0, :] = -0.0
    q[1, 3] = np.nan
    lo, hi = hm.JOINT_RANGES[:, 0], hm.JOINT_RANGES[:, 1]
    assert np.array_equal(hm.clamp_to_ranges(q).view(np.int64), np.clip(q, lo, hi).view(np.int64))
    ctrl = np.clip(np.clip(q, lo, hi) @ hm.ACTUATION_MATRIX.T, *hm.ACTUATOR_RANGES.T)
    assert np.array_equal(hm.posture_to_controls(q).view(np.int64), ctrl.view(np.int64))
