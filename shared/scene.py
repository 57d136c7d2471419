"""The cap-turning scene: the Shadow hand palm-down above a bottle with a hinged cap.

Composed with :class:`mujoco.MjSpec` from the Shadow hand model files that ship
with the installed ``gymnasium-robotics`` wheel (no network at run time, and
``gymnasium_robotics`` is never imported: its files are only located).

Geometry (world frame, metres): the cap's centre is at ``CAP_CENTRE``; the hand
points its fingers along +x with the palm facing down (-z), its palm origin
7.4 cm above and 11.5 cm behind the cap centre (a placement that turns caps of
1.5-3.5 cm radius, see docs/physics.md). The bottle is a static body; the cap
is its child on a vertical hinge ``cap:hinge`` whose friction torque and
damping model the turning resistance.

Example:
    >>> scene = build_scene(SceneParams(cap_radius_cm=2.5))
    >>> scene.model.nu
    20
"""

from __future__ import annotations

import importlib.util
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from shared import hand_model as hm

# The scene's parameters are the task's (one definition); re-exported for scene users.
from shared.tasks.cap_turning import CAMERAS, SceneError, SceneParams  # noqa: F401

TIMESTEP = 0.002  # [s]
CAP_CENTRE = np.array([0.0, 0.0, 0.20])  # [m], world frame
PALM_OFFSET = np.array([-0.115, 0.0, 0.074])  # palm origin relative to the cap centre [m]
NECK_LENGTH = 0.02  # [m]
NECK_RADIUS_FRACTION = 0.6  # neck radius / cap radius, so fingertips can curl under the rim
CAP_ARMATURE = 5e-4  # [kg m^2]; with a tiny armature frictionloss acts like a damper

CAP_BODY = "cap"
CAP_JOINT = "cap:hinge"
CAP_GEOM = "cap:geom"

HAND_MOUNT = "robot0:hand mount"
# Mount -> palm offset in the mount frame (robot.xml: forearm, wrist, palm bodies).
_MOUNT_TO_PALM = np.array([0.0, 0.01, 0.29])
# Palm-down orientation: palm z (fingers) -> world +x, palm y -> world +z (fingers
# flex towards -y, i.e. downwards), palm x -> world +y. Columns are the palm axes.
_MOUNT_ROT = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

_HAND_FILES = ("shared.xml", "shared_asset.xml", "robot.xml")


def hand_asset_dir() -> Path:
    """Directory of the Shadow hand MJCF files inside the installed gymnasium-robotics."""
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "the Shadow hand model ships with gymnasium-robotics, which is not installed "
            "(uv sync installs it)"
        )
    root = Path(next(iter(spec.submodule_search_locations))) / "envs" / "assets"
    hand = root / "hand"
    missing = [f for f in _HAND_FILES if not (hand / f).is_file()]
    if missing:
        raise FileNotFoundError(f"Shadow hand files missing in {hand}: {', '.join(missing)}")
    return hand


def hand_spec() -> mujoco.MjSpec:
    """The bare Shadow hand (robot.xml in a minimal wrapper) as an MjSpec."""
    hand = hand_asset_dir()
    meshdir = hand.parent / "stls" / "hand"
    wrapper = f"""<mujoco model="shadow_hand">
  <compiler angle="radian" meshdir="{meshdir}"/>
  <include file="shared.xml"/>
  <asset><include file="shared_asset.xml"/></asset>
  <worldbody><include file="robot.xml"/></worldbody>
</mujoco>"""
    include = {name: (hand / name).read_bytes() for name in _HAND_FILES}
    spec = mujoco.MjSpec.from_string(wrapper, include=include)
    for mesh in spec.meshes:  # absolute paths survive attaching into another spec
        if mesh.file and not os.path.isabs(mesh.file):
            mesh.file = str(meshdir / mesh.file)
    return spec


def _quat_from_matrix(rot: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rot).ravel())
    return quat


@dataclass
class Scene:
    """A compiled scene: model, the spec it came from and name lookups."""

    params: SceneParams
    spec: mujoco.MjSpec
    model: mujoco.MjModel
    joint_qpos: np.ndarray = field(repr=False)  # (24,) qpos address per JOINT_NAMES
    joint_dof: np.ndarray = field(repr=False)  # (24,) dof address per JOINT_NAMES
    actuator_ids: np.ndarray = field(repr=False)  # (20,) actuator id per ACTUATED_JOINTS
    cap_qpos: int = 0
    cap_dof: int = 0
    cap_geom: int = 0
    tip_geoms: dict[str, int] = field(default_factory=dict)
    tip_sites: dict[str, int] = field(default_factory=dict)

    def describe(self) -> dict[str, Any]:
        """Plain description (what a reset replies)."""
        return {
            "params": self.params.as_dict(),
            "timestep": float(self.model.opt.timestep),
            "cap_centre": [float(v) for v in cap_centre(self.params)],
            "cap_radius": self.params.cap_radius,
            "cap_height": self.params.cap_height,
            "neck_radius": NECK_RADIUS_FRACTION * self.params.cap_radius,
            "palm_position": [float(v) for v in CAP_CENTRE + PALM_OFFSET],
            "cameras": list(CAMERAS),
            "n_joints": hm.N_JOINTS,
            "n_actuators": int(self.model.nu),
        }


def cap_centre(params: SceneParams) -> np.ndarray:
    """Where the cap's centre is with the scene's bottle offset [m] (the nominal place
    ``CAP_CENTRE`` is what the controller knows)."""
    return CAP_CENTRE + np.array([params.bottle_x_mm, params.bottle_y_mm, 0.0]) / 1000.0


def open_posture() -> np.ndarray:
    """Fingers straight, thumb abducted away from the cap (24,) [rad]."""
    q = np.zeros(hm.N_JOINTS)
    q[hm.joint_index("THJ4")] = 0.3
    q[hm.joint_index("THJ3")] = 0.3
    return hm.clamp_to_ranges(q)


def build_spec(params: SceneParams) -> mujoco.MjSpec:
    """Compose the scene spec (not compiled)."""
    # The hand's own spec is the base; the bottle, cap, lights and cameras are added
    # to its world body (no attach step, so no default/size conflicts to merge).
    spec = hand_spec()
    spec.modelname = "capturn"
    spec.compiler.degree = False
    spec.option.timestep = TIMESTEP
    spec.option.iterations = 50
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 5.0
    spec.visual.quality.shadowsize = 2048
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.5, 0.5, 0.5]
    spec.visual.global_.offwidth = 1280
    spec.visual.global_.offheight = 960
    spec.stat.center = CAP_CENTRE + np.array([-0.04, 0.0, 0.03])
    spec.stat.extent = 0.3

    world = spec.worldbody
    spec.add_texture(
        name="grid",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.32, 0.36, 0.42],
        rgb2=[0.26, 0.3, 0.35],
        width=256,
        height=256,
    )
    floor_mat = spec.add_material(name="floor", texrepeat=[8, 8], reflectance=0.1)
    floor_mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[1.0, 1.0, 0.05],
        material="floor",
        contype=1,
        conaffinity=1,
    )
    world.add_light(name="key", pos=[0.3, -0.3, 0.9], dir=[-0.3, 0.3, -0.9], castshadow=1)
    world.add_light(name="fill", pos=[-0.3, 0.4, 0.8], dir=[0.3, -0.4, -0.8], castshadow=0)

    r, h = params.cap_radius, params.cap_height
    neck_r = NECK_RADIUS_FRACTION * r
    cap_bottom = CAP_CENTRE[2] - h / 2
    shoulder = cap_bottom - NECK_LENGTH
    bottle_r = max(0.03, r + 0.004)

    centre = cap_centre(params)
    bottle = world.add_body(name="bottle", pos=[centre[0], centre[1], 0.0])
    bottle.add_geom(
        name="bottle:body",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[bottle_r, shoulder / 2, 0],
        pos=[0, 0, shoulder / 2],
        rgba=[0.35, 0.6, 0.85, 0.9],
        contype=1,
        conaffinity=1,
    )
    bottle.add_geom(
        name="bottle:neck",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[neck_r, NECK_LENGTH / 2, 0],
        pos=[0, 0, shoulder + NECK_LENGTH / 2],
        rgba=[0.35, 0.6, 0.85, 0.9],
        contype=1,
        conaffinity=1,
    )
    cap = bottle.add_body(name=CAP_BODY, pos=[0, 0, CAP_CENTRE[2]])
    cap.add_joint(
        name=CAP_JOINT,
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0, 0, 1],
        damping=params.damping * params.resistance_scale,
        frictionloss=params.friction_torque * params.resistance_scale,
        armature=CAP_ARMATURE,
    )
    cap.add_geom(
        name=CAP_GEOM,
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[r, h / 2, 0],
        rgba=[0.85, 0.25, 0.2, 1.0],
        condim=4,
        friction=[params.cap_friction_scale, 0.005, 0.0001],
        density=500.0,
        contype=1,
        conaffinity=1,
    )
    # A stripe on the cap makes its rotation visible in renders.
    cap.add_geom(
        name="cap:mark",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.8 * r / 2, 0.0015, 0.0005],
        pos=[0.8 * r / 2, 0, h / 2 + 0.0003],
        rgba=[1.0, 1.0, 1.0, 1.0],
        contype=0,
        conaffinity=0,
        mass=0.0,
    )

    cams = {
        "front": [0.32, -0.12, 0.36],
        "side": [0.0, -0.38, 0.30],
        "top": [-0.02, -0.001, 0.55],
        "closeup": [0.12, -0.14, 0.30],
        "thumb": [-0.02, 0.22, 0.28],
    }
    for name, pos in cams.items():
        cam = world.add_camera(name=name, pos=pos, fovy=40.0)
        cam.mode = mujoco.mjtCamLight.mjCAMLIGHT_TARGETBODY
        cam.targetbody = CAP_BODY

    # The hand, re-posed palm-down (fixed to the world through its mount body).
    mount = spec.body(HAND_MOUNT)
    palm = CAP_CENTRE + PALM_OFFSET
    mount.alt.type = mujoco.mjtOrientation.mjORIENTATION_QUAT  # else the MJCF euler wins
    mount.quat = _quat_from_matrix(_MOUNT_ROT)
    mount.pos = palm - _MOUNT_ROT @ _MOUNT_TO_PALM
    return spec


def build_scene(params: SceneParams | None = None) -> Scene:
    """Compose and compile the scene for ``params`` (defaults: r = 2.5 cm)."""
    params = params or SceneParams()
    spec = build_spec(params)
    model = spec.compile()
    return _index(params, spec, model)


def _index(params: SceneParams, spec: mujoco.MjSpec, model: mujoco.MjModel) -> Scene:
    def joint(name: str) -> Any:
        try:
            return model.joint(name)
        except KeyError:
            names = [model.joint(i).name for i in range(model.njnt)]
            raise KeyError(f"joint {name!r} not in the scene; joints: {names}") from None

    joints = [joint(hm.model_name(n)) for n in hm.JOINT_NAMES]
    acts = [model.actuator(hm.actuator_name(n)).id for n in hm.ACTUATED_JOINTS]
    cap = joint(CAP_JOINT)
    return Scene(
        params=params,
        spec=spec,
        model=model,
        joint_qpos=np.array([int(j.qposadr[0]) for j in joints]),
        joint_dof=np.array([int(j.dofadr[0]) for j in joints]),
        actuator_ids=np.array(acts),
        cap_qpos=int(cap.qposadr[0]),
        cap_dof=int(cap.dofadr[0]),
        cap_geom=model.geom(CAP_GEOM).id,
        tip_geoms={t: model.geom(g).id for t, g in hm.FINGERTIP_GEOMS.items()},
        tip_sites={t: model.site(s).id for t, s in hm.FINGERTIP_SITES.items()},
    )


def set_posture(scene: Scene, data: mujoco.MjData, q: np.ndarray) -> None:
    """Write a (24,) posture into ``data.qpos`` and matching controls (no stepping)."""
    q = hm.clamp_to_ranges(q)
    data.qpos[scene.joint_qpos] = q
    data.ctrl[scene.actuator_ids] = hm.posture_to_controls(q)


def get_posture(scene: Scene, data: mujoco.MjData) -> np.ndarray:
    """The (24,) joint angles [rad] in JOINT_NAMES order."""
    return data.qpos[scene.joint_qpos].copy()
