"""Scene composition: the hand palm-down above a bottle whose cap is on a hinge."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from shared import hand_model as hm
from shared import scene as sc
from shared.messages import physics as pm
from shared.tasks import cap_turning as task


def test_scene_parameters_are_applied() -> None:
    params = sc.SceneParams(
        cap_radius_cm=3.0, cap_height_cm=2.0, friction_torque=0.05, damping=0.01
    )
    scene = sc.build_scene(params)
    m = scene.model
    cap = m.joint(sc.CAP_JOINT)
    assert cap.type[0] == mujoco.mjtJoint.mjJNT_HINGE
    np.testing.assert_allclose(m.jnt_axis[cap.id], [0, 0, 1])
    assert m.dof_frictionloss[scene.cap_dof] == pytest.approx(0.05)
    assert m.dof_damping[scene.cap_dof] == pytest.approx(0.01)
    geom = m.geom(sc.CAP_GEOM)
    assert geom.size[0] == pytest.approx(0.03)
    assert geom.size[1] == pytest.approx(0.01)  # half height
    # The cap is a child of the static bottle (so bottle-cap contacts are filtered).
    assert m.body(m.body(sc.CAP_BODY).parentid[0]).name == "bottle"
    assert m.body("bottle").parentid[0] == 0
    assert geom.conaffinity[0] == 1
    assert set(sc.CAMERAS) == {m.camera(i).name for i in range(m.ncam)}


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("cap_radius_cm", 0.99),
        ("cap_radius_cm", 4.01),
        ("cap_radius_cm", math.nan),
        ("cap_radius_cm", "2.5"),
        ("cap_height_cm", 0.1),
        ("friction_torque", -0.1),
        ("damping", 1.0),
        ("seed", -1),
    ],
)
def test_bad_parameters_name_the_field(field: str, value: object) -> None:
    with pytest.raises(sc.SceneError, match=field) as info:
        sc.SceneParams(**{field: value})
    assert info.value.field == field


@pytest.mark.parametrize("radius", [1.0, 4.0])
def test_the_whole_radius_range_builds(radius: float) -> None:
    scene = sc.build_scene(sc.SceneParams(cap_radius_cm=radius))
    assert scene.model.geom(sc.CAP_GEOM).size[0] == pytest.approx(radius / 100)


def test_hand_is_palm_down_above_the_cap() -> None:
    scene = sc.build_scene()
    m = scene.model
    d = mujoco.MjData(m)
    sc.set_posture(scene, d, np.zeros(24))
    mujoco.mj_forward(m, d)
    palm = d.body("robot0:palm")
    assert palm.xpos[2] > sc.CAP_CENTRE[2] + 0.05  # above the cap
    fingers = palm.xmat.reshape(3, 3)[:, 2]
    np.testing.assert_allclose(fingers, [1, 0, 0], atol=1e-6)  # fingers along +x
    tip_open = d.site_xpos[scene.tip_sites["mf"]].copy()
    q = np.zeros(24)
    q[hm.joint_index("MFJ2")] = 1.2
    sc.set_posture(scene, d, q)
    mujoco.mj_forward(m, d)
    assert d.site_xpos[scene.tip_sites["mf"]][2] < tip_open[2] - 0.03  # flexing goes down


def test_reset_request_bounds_are_the_tasks() -> None:
    # one definition (shared.tasks.cap_turning): the wire schema and the scene use it
    schema = pm.ResetRequest.model_json_schema()["properties"]
    for field, (lo, hi) in (
        ("cap_radius_cm", task.CAP_RADIUS_CM_RANGE),
        ("cap_height_cm", task.CAP_HEIGHT_CM_RANGE),
        ("friction_torque", task.FRICTION_TORQUE_RANGE),
        ("damping", task.DAMPING_RANGE),
    ):
        assert (schema[field]["minimum"], schema[field]["maximum"]) == (lo, hi), field
    assert set(task.SPEC.cameras) == set(sc.CAMERAS)  # what a render may ask for


def test_model_files_come_from_the_installed_package() -> None:
    hand = sc.hand_asset_dir()
    assert (hand / "robot.xml").is_file()
    assert "site-packages" in str(hand) or "dist-packages" in str(hand)
