"""The door-opening task: the Adroit hand on a 4-DoF arm opens a door (DAPG's scene).

The scene is gymnasium-robotics' ``AdroitHandDoor-v1`` (its model and its actuator
settings, :mod:`shared.door_sim`); the demonstrations are DAPG's 25 human ones, vendored
in ``data/dapg-door`` (Apache-2.0, provenance in its README). The task's parameter is the
door's position, which the env draws uniformly from :data:`DRAW_BOX` at reset.
"""

from __future__ import annotations

import numpy as np

from shared import hand_model as hm
from shared.tasks import DATA_DIR, Parameter, Task

TASK = "door-opening"

ARM_JOINTS = ("ARTz", "ARRx", "ARRy", "ARRz")
JOINT_NAMES = ARM_JOINTS + tuple(hm.JOINT_NAMES)
#: the model's joint ranges [rad] (adroit_door.xml; tests/shared/test_door_sim.py checks
#: them against the model). The hand's differ a little from the Shadow model's.
JOINT_RANGES = np.array(
    [[-0.3, 0.5], [-0.75, 0.75], [-0.75, 0.75], [-1.0, 2.0], [-0.524, 0.175],
     [-0.785, 0.611], [-0.436, 0.436], [0.0, 1.571], [0.0, 1.571], [0.0, 1.571],
     [-0.436, 0.436], [0.0, 1.571], [0.0, 1.571], [0.0, 1.571], [-0.436, 0.436],
     [0.0, 1.571], [0.0, 1.571], [0.0, 1.571], [0.0, 0.698], [-0.436, 0.436],
     [0.0, 1.571], [0.0, 1.571], [0.0, 1.571], [-1.047, 1.047], [0.0, 1.309],
     [-0.262, 0.262], [-0.524, 0.524], [-1.571, 0.0]]
)  # fmt: skip

#: the env's door position distribution at reset [m] (AdroitHandDoorEnv.reset_model)
DRAW_BOX = np.array([[-0.3, -0.2], [0.25, 0.35], [0.252, 0.35]])
#: what a reset may ask for: the box the demonstrations span, with a margin [m]
DOOR_POS_BOX = np.array([[-0.35, -0.05], [0.15, 0.45], [0.2, 0.45]])
DOOR_POS_NAMES = ("door_x", "door_y", "door_z")

#: the handle site relative to the door body with the door closed [m] (the model's; a
#: controller infers the door position from the handle position physics reports)
HANDLE_OFFSET = np.array([0.29, -0.15, -0.025])
#: the latch counts as turned, and the door as opening, beyond these [rad]
LATCH_TURNED_RAD = 0.3
HINGE_OPENING_RAD = 0.2

FRAME_SKIP = 5  # MuJoCo steps per env step (2 ms each)
STEP_S = 0.01  # one env step [s]
EPISODE_STEPS = 200  # the env's episode length (its TimeLimit)
SUCCESS_HINGE_RAD = 1.35  # the env's success rule

DEMONSTRATIONS_DIR = DATA_DIR / "dapg-door"

SPEC = Task(
    name=TASK,
    title="open a door (Adroit hand on a 4-DoF arm, 28 joints)",
    joint_names=JOINT_NAMES,
    joint_ranges=JOINT_RANGES,
    parameters=tuple(
        Parameter(name, "m", float(lo), float(hi), "door position")
        for name, (lo, hi) in zip(DOOR_POS_NAMES, DRAW_BOX, strict=True)
    ),
    progress_name="door.hinge",
    progress_unit="rad",
    success_rule=(
        f"the door hinge reaches {SUCCESS_HINGE_RAD} rad within "
        f"{EPISODE_STEPS} steps of {STEP_S * 1e3:.0f} ms"
    ),
    success_progress=SUCCESS_HINGE_RAD,
    cyclic=False,
    state_rate_hz=1.0 / STEP_S,
    sim="shared.door_sim:DoorSim",
    reset_request="shared.messages.physics:DoorResetRequest",
    cameras=("fixed", "vil_camera"),
    error_joints=slice(len(ARM_JOINTS), None),
    demonstrations=DEMONSTRATIONS_DIR,
    learner="shared.door_learning:learn_vendored",
)

__all__ = [
    "ARM_JOINTS",
    "DEMONSTRATIONS_DIR",
    "DOOR_POS_BOX",
    "DOOR_POS_NAMES",
    "DRAW_BOX",
    "EPISODE_STEPS",
    "FRAME_SKIP",
    "HANDLE_OFFSET",
    "HINGE_OPENING_RAD",
    "LATCH_TURNED_RAD",
    "JOINT_NAMES",
    "JOINT_RANGES",
    "SPEC",
    "STEP_S",
    "SUCCESS_HINGE_RAD",
    "TASK",
]
