"""The door-opening simulation: gymnasium-robotics' ``AdroitHandDoor-v1`` model.

:class:`DoorSim` follows the task-simulation protocol of :class:`shared.sim.HandSim`
(``from_request``, ``reset_to``, ``set_target``, ``hold``, ``step``, ``state``,
``describe``, ``make_renderer``), so the physics service runs it as it runs the cap.
The model, its actuator settings and its seeded door positions are the env's own (the
env object is built once for them); stepping is MuJoCo's, with the env's
``mj_rnePostConstraint`` after each request, so ``step(5)`` is one env step, bit for bit
(tests/shared/test_door_sim.py).
"""

from __future__ import annotations

import contextlib
import functools
import io
import threading
import warnings
from typing import Any

import mujoco
import numpy as np

from shared.messages.physics import DoorResetRequest, DoorScene, DoorState, HandState
from shared.sim import Blowup, check_stable
from shared.tasks import door_opening as door

N_POSTURE = len(door.JOINT_NAMES)


#: make_env swaps the process-wide sys.stdout/stderr and warning filters while it runs:
#: two threads at once would leave one's stand-ins in place (the in-process evaluation's
#: workers lost the command's JSON output that way)
_QUIET_LOCK = threading.Lock()


def make_env() -> Any:
    """A fresh ``AdroitHandDoorEnv`` (quietly: the package prints a notice at import)."""
    with (
        _QUIET_LOCK,
        contextlib.redirect_stdout(io.StringIO()),
        contextlib.redirect_stderr(io.StringIO()),
        warnings.catch_warnings(),
    ):
        warnings.simplefilter("ignore")
        from gymnasium_robotics.envs.adroit_hand.adroit_door import AdroitHandDoorEnv

        return AdroitHandDoorEnv()


def seeded_door_pos(seed: int) -> np.ndarray:
    """The door position ``env.reset(seed=seed)`` draws (its generator, its order)."""
    from gymnasium.utils import seeding

    rng, _ = seeding.np_random(seed)
    return np.array([rng.uniform(low=lo, high=hi) for lo, hi in door.DRAW_BOX])


@functools.cache
def actuator_ranges() -> np.ndarray:
    """The 28 actuators' control ranges (28, 2) [rad / m], read from the env's model."""
    return make_env().model.actuator_ctrlrange.copy()


def target_from_action(action: np.ndarray) -> np.ndarray:
    """The position target an env action in [-1, 1] means (clipped as the env clips it)."""
    lo, hi = actuator_ranges().T
    return 0.5 * (lo + hi) + np.clip(action, -1.0, 1.0) * 0.5 * (hi - lo)


def action_from_target(target: np.ndarray) -> np.ndarray:
    """The env action that commands a position target (the inverse, unclipped)."""
    lo, hi = actuator_ranges().T
    return (np.asarray(target) - 0.5 * (lo + hi)) / (0.5 * (hi - lo))


class DoorSim:
    """The door scene's model and data; a step applies the current 28-D target."""

    task = door.SPEC
    actuated_joints = door.JOINT_NAMES
    fingertips: tuple[str, ...] = ()  # no fingertip contacts are reported for the door

    def __init__(self, request: DoorResetRequest | None = None) -> None:
        self.env = make_env()
        self.model = self.env.model
        self.data = self.env.data
        self._door_body = self.env.door_body_id
        self._handle_site = self.env.handle_site_id
        self._grasp_site = self.env.grasp_site_id
        self._hinge_qpos = int(
            self.model.jnt_qposadr[self.env._model_names.joint_name2id["door_hinge"]]
        )
        self._latch_qpos = int(self.model.jnt_qposadr[self.env._model_names.joint_name2id["latch"]])
        self._ctrl_lo = self.model.actuator_ctrlrange[:, 0].copy()
        self._ctrl_hi = self.model.actuator_ctrlrange[:, 1].copy()
        self.steps = 0
        self.reset_to(request or DoorResetRequest())

    @classmethod
    def from_request(cls, request: DoorResetRequest) -> DoorSim:
        return cls(request)

    # --- scene -------------------------------------------------------------------------
    def reset_to(self, request: DoorResetRequest) -> None:
        """The door where the request puts it (``door_pos``), or where the env's reset
        with ``seed`` draws it, or the middle of the env's box; the arm and hand at
        ``q`` (default: the env's initial posture, all zero), at rest."""
        if request.door_pos is not None:
            pos = np.asarray(request.door_pos, dtype=np.float64)
        elif request.seed is not None:
            pos = seeded_door_pos(request.seed)
        else:
            pos = door.DRAW_BOX.mean(axis=1)
        q0 = self.env.init_qpos[:N_POSTURE].copy()
        if request.q is not None:
            q0 = self.task.clamp(self.task.check_target(request.q))
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        m.body_pos[self._door_body] = pos
        d.qpos[:N_POSTURE] = q0
        mujoco.mj_forward(m, d)
        self.request = request
        self.door_pos = pos
        self.target = q0.copy()
        d.ctrl[:] = np.clip(q0, self._ctrl_lo, self._ctrl_hi)
        self._warnings = 0

    @property
    def time(self) -> float:
        return float(self.data.time)

    # --- control ---------------------------------------------------------------------------
    def set_target(self, q: np.ndarray) -> None:
        """Position targets for the 28 actuators [rad / m] (validated, clipped to the
        actuators' ranges as the env clips its actions)."""
        self.target = self.task.check_target(q)
        self.data.ctrl[:] = np.clip(self.target, self._ctrl_lo, self._ctrl_hi)

    def hold(self) -> None:
        self.set_target(self.posture())

    def posture(self) -> np.ndarray:
        return self.data.qpos[:N_POSTURE].copy()

    def step(self, n: int = 1) -> None:
        """Advance ``n`` MuJoCo steps (2 ms; 5 are one env step); raises :class:`Blowup`."""
        if n <= 0:
            return
        m, d = self.model, self.data
        mujoco.mj_step(m, d, nstep=n)
        mujoco.mj_rnePostConstraint(m, d)
        self.steps += n
        try:
            self._warnings = check_stable(d, self._warnings)
        except Blowup:
            self._warnings = -1  # report each blow-up once; reset_to clears it
            raise

    # --- the env's action scale (the demonstrations' actions are normalised) ---------------
    @property
    def act_mean(self) -> np.ndarray:
        return 0.5 * (self._ctrl_lo + self._ctrl_hi)

    @property
    def act_rng(self) -> np.ndarray:
        return 0.5 * (self._ctrl_hi - self._ctrl_lo)

    def target_from_action(self, action: np.ndarray) -> np.ndarray:
        """The position target an env action in [-1, 1] means (clipped as the env does)."""
        return self.act_mean + np.clip(action, -1.0, 1.0) * self.act_rng

    # --- observation ---------------------------------------------------------------------
    def door_state(self) -> DoorState:
        d = self.data
        return DoorState.model_construct(
            hinge=float(d.qpos[self._hinge_qpos]),
            latch=float(d.qpos[self._latch_qpos]),
            handle=d.site_xpos[self._handle_site].tolist(),
            palm=d.site_xpos[self._grasp_site].tolist(),
        )

    def state(self) -> HandState:
        return HandState.model_construct(
            t=float(self.data.time),
            q=self.data.qpos[:N_POSTURE].tolist(),
            cap_angle=None,
            cap_velocity=None,
            contacts={},
            door=self.door_state(),
        )

    def show(self, state: HandState) -> None:
        """Mirror a state physics published into this data (kinematics only: no step);
        a viewer draws it. Raises ValueError if the posture is not the task's 28 values."""
        d = self.data
        d.qpos[:N_POSTURE] = self.task.check_target(state.q)
        if state.door is not None:
            d.qpos[self._hinge_qpos] = state.door.hinge
            d.qpos[self._latch_qpos] = state.door.latch
        d.time = state.t
        mujoco.mj_forward(self.model, d)

    def describe(self) -> DoorScene:
        return DoorScene(
            door_pos=[float(v) for v in self.door_pos],
            seed=self.request.seed,
            timestep=float(self.model.opt.timestep),
            cameras=list(self.task.cameras),
            t=float(self.data.time),
        )

    def make_renderer(self, size: tuple[int, int], *, shadows: bool = True) -> Any:
        from shared.render import ModelRenderer

        return ModelRenderer(self.model, self.task.cameras, size, shadows=shadows)


def render_replay(
    qpos: np.ndarray,
    door_pos: np.ndarray,
    *,
    camera: str | None = None,
    size: tuple[int, int] = (480, 360),
    every: int = 2,
    shadows: bool = False,
) -> list[np.ndarray]:
    """Frames of a recorded episode: every ``every``-th row of ``qpos`` (steps, 30) drawn
    with the door at ``door_pos`` (kinematics only).

    Shadows are off by default: with the software GL of a headless machine a 480 x 360
    frame takes ~5x longer with them (0.7-1.0 s against 0.13-0.17 s on a loaded 2-core
    machine), and the hand, the handle and the door's swing show as well without."""
    sim = DoorSim(DoorResetRequest(door_pos=[float(v) for v in door_pos]))
    renderer = sim.make_renderer(size, shadows=shadows)
    try:
        frames = []
        for row in np.asarray(qpos)[::every]:
            sim.data.qpos[: len(row)] = row
            mujoco.mj_forward(sim.model, sim.data)
            frames.append(renderer.render(sim.data, camera))
        return frames
    finally:
        renderer.close()


__all__ = [
    "render_replay",
    "DoorSim",
    "action_from_target",
    "actuator_ranges",
    "make_env",
    "seeded_door_pos",
    "target_from_action",
]
