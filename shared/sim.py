"""The simulation of one scene: MuJoCo model and data, targets, steps and states.

:class:`HandSim` owns model and data of one scene and exposes ``step`` and ``state``;
it knows nothing of services or transport. The physics service wraps it (clocks,
requests, watchdog: ``services/physics/core.py``); the datasource's and the
controller's in-process runners step it directly.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import logging
import threading
from collections import OrderedDict, deque
from typing import Any

import mujoco
import numpy as np

from shared import hand_model as hm
from shared import scene as sc
from shared.errors import OperationError
from shared.messages import FingertipContact, HandState, ResetRequest, SceneDescription
from shared.tasks import cap_turning

log = logging.getLogger("mm.sim")

_BAD_WARNINGS = [
    int(w)
    for w in (
        mujoco.mjtWarning.mjWARN_BADQACC,
        mujoco.mjtWarning.mjWARN_BADQPOS,
        mujoco.mjtWarning.mjWARN_BADQVEL,
        mujoco.mjtWarning.mjWARN_BADCTRL,
    )
]
_MAX_ABS_QVEL = 1e4  # [rad/s] beyond this the state is treated as blown up
_NOT_TOUCHING = FingertipContact(touching=False, force=0.0)  # shared: never mutated
_NO_CONTACTS = dict.fromkeys(hm.FINGERTIPS, _NOT_TOUCHING)

# Compiled scenes by their parameters (the seed only jitters the start posture, so it is
# not part of the key). Compiling an MjSpec per reset made the service's RSS grow with
# every reset (malloc keeps the freed model and spec memory fragmented across threads);
# a reset to one of the last SCENE_CACHE_SIZE scenes allocates only a new MjData.
# The model is never written after compilation, so sims may share it.
SCENE_CACHE_SIZE = 8
_scenes: OrderedDict[sc.SceneParams, sc.Scene] = OrderedDict()
_scenes_lock = threading.Lock()


def _malloc_trim():
    """glibc's ``malloc_trim`` (None elsewhere). With a new scene per reset (random radii:
    the cache misses every time) the freed models stayed as fragmented heap: the
    physics service grew 139 -> 371 MB over 177 resets in a 30-minute soak; trimming
    after each compile keeps it flat (bench/soak.py, docs/physics.md)."""
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name).malloc_trim if name else None
    except (OSError, AttributeError):
        return None


_TRIM = _malloc_trim()


def cached_scene(params: sc.SceneParams) -> sc.Scene:
    """The compiled scene of ``params`` (its ``params`` carry the seed asked for)."""
    key = dataclasses.replace(params, seed=None)
    with _scenes_lock:
        scene = _scenes.get(key)
        if scene is not None:
            _scenes.move_to_end(key)
    if scene is None:
        scene = sc.build_scene(key)
        with _scenes_lock:
            _scenes[key] = scene
            while len(_scenes) > SCENE_CACHE_SIZE:
                _scenes.popitem(last=False)
        if _TRIM is not None:  # the compile's scratch (and an evicted model) back to the OS
            _TRIM(0)
    return dataclasses.replace(scene, params=params)


class Blowup(OperationError):
    """The simulation produced NaN/inf or MuJoCo reported an instability."""


def check_stable(data: mujoco.MjData, warnings_seen: int) -> int:
    """The count of MuJoCo's instability warnings; :class:`Blowup` if it grew or the
    state is not finite or runs away."""
    # Called after every step request and control tick: five numpy calls (were eight),
    # the slow checks only to say what went wrong (a NaN or inf fails the max's test too).
    number = data.warning.number.tolist()
    warnings = sum(number[i] for i in _BAD_WARNINGS)
    if warnings != warnings_seen:
        raise Blowup(f"MuJoCo reported an instability at t={data.time:.4f} s")
    qvel = data.qvel
    if not (np.abs(qvel).max(initial=0.0) <= _MAX_ABS_QVEL and np.isfinite(data.qpos).all()):
        if not (np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(qvel))):
            raise Blowup(f"non-finite state at t={data.time:.4f} s")
        raise Blowup(f"joint velocity beyond {_MAX_ABS_QVEL:g} rad/s at t={data.time:.4f} s")
    return warnings


def run_rows(sim, rows: np.ndarray, n_steps: int, sample, step=None) -> tuple[np.ndarray, list]:
    """A step request on a task simulation without a batch runner (the door): each row set
    as the target and held for ``n_steps`` (``step(n)``, default ``sim.step``), the state
    after the rows in ``sample`` (default: every row). (indices, states)."""
    want = np.arange(len(rows)) if sample is None else np.asarray(sample, dtype=np.intp)
    wanted, states = set(want.tolist()), []
    step = sim.step if step is None else step
    for i, q in enumerate(rows):
        sim.set_target(q)
        step(n_steps)
        if i in wanted:
            states.append(sim.state())
    return want, states


# --- the simulation ----------------------------------------------------------------------
class HandSim:
    """One scene's model and data; a step applies the current target.

    Args:
        params: the scene to build.
        q0: initial posture (24,) [rad]; default the open posture.
    """

    task = cap_turning.SPEC
    actuated_joints = tuple(hm.ACTUATED_JOINTS)
    fingertips = tuple(hm.FINGERTIPS)

    def __init__(self, params: sc.SceneParams | None = None, q0: np.ndarray | None = None) -> None:
        self.steps = 0
        self.reset(params or sc.SceneParams(), q0)

    # --- the task-simulation protocol the physics service drives (shared.tasks.Task.sim)
    @classmethod
    def from_request(cls, request: ResetRequest) -> HandSim:
        sim = cls.__new__(cls)
        sim.steps = 0
        sim.reset_to(request)
        return sim

    def reset_to(self, request: ResetRequest) -> None:
        """Rebuild the scene a reset request asks for (SceneError names a bad field)."""
        params = sc.SceneParams.from_request(request)
        self.reset(params, None if request.q is None else np.asarray(request.q))

    def make_renderer(self, size: tuple[int, int], *, shadows: bool = True) -> Any:
        from shared.render import SceneRenderer

        return SceneRenderer(self.scene, size, shadows=shadows)

    def reset(self, params: sc.SceneParams, q0: np.ndarray | None = None) -> None:
        """Rebuild the scene; the hand starts (and is held) at ``q0``."""
        if q0 is None:
            q0 = sc.open_posture()
            if params.seed is not None:
                rng = np.random.default_rng(params.seed)
                q0 = q0 + rng.normal(0.0, 0.01, hm.N_JOINTS)
        q0 = hm.couple_distal(hm.validate_posture(q0))
        self.scene = cached_scene(params)
        self.request = ResetRequest.model_construct(**params.as_dict(), q=None)
        self.model = self.scene.model
        self.data = mujoco.MjData(self.model)
        self.q0 = q0
        sc.set_posture(self.scene, self.data, q0)
        mujoco.mj_forward(self.model, self.data)
        self.target = q0.copy()
        self._ctrl = hm.posture_to_controls(q0)
        # Perturbations: command latency (targets wait in a queue, in sim time) and
        # joint-state noise (seeded per scene: the same reset reports the same noise).
        self._latency_s = params.latency_ms / 1000.0
        self._delayed: deque[tuple[float, np.ndarray]] = deque()
        self._noise = np.radians(params.joint_noise_deg)
        self._noise_rng = np.random.default_rng([params.seed or 0, 15])
        self._warnings = 0
        self._tip_of_geom = {g: tip for tip, g in self.scene.tip_geoms.items()}

    @property
    def params(self) -> sc.SceneParams:
        return self.scene.params

    @property
    def time(self) -> float:
        return float(self.data.time)

    def set_target(self, q: np.ndarray) -> None:
        """Set the 24-D joint target [rad] (validated, clamped to ranges)."""
        self.target = hm.clamp_to_ranges(hm.validate_posture(q))
        ctrl = hm.posture_to_controls(self.target)
        if self._latency_s > 0:
            self._delayed.append((self.data.time + self._latency_s - 1e-9, ctrl))
            return
        self._ctrl = ctrl
        self.data.ctrl[self.scene.actuator_ids] = self._ctrl

    def hold(self) -> None:
        """Target the current posture (what the watchdog does)."""
        self.set_target(hm.couple_distal(self.posture()))

    def posture(self) -> np.ndarray:
        return sc.get_posture(self.scene, self.data)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps under the current target; raises :class:`Blowup`."""
        m, d = self.model, self.data
        d.ctrl[self.scene.actuator_ids] = self._ctrl
        if self._delayed:
            for _ in range(n):  # step by step: a delayed target lands at its own time
                while self._delayed and self._delayed[0][0] <= d.time:
                    self._ctrl = self._delayed.popleft()[1]
                    d.ctrl[self.scene.actuator_ids] = self._ctrl
                mujoco.mj_step(m, d)
        else:
            for _ in range(n):
                mujoco.mj_step(m, d)
        self.steps += n
        try:
            self._warnings = check_stable(d, self._warnings)
        except Blowup:
            self._warnings = int(d.warning.number[_BAD_WARNINGS].sum())
            raise

    def run(
        self, targets: np.ndarray, n_steps: int, sample: np.ndarray | None = None
    ) -> tuple[np.ndarray, list[HandState]]:
        """Apply each row of ``targets`` (checked by the caller) for ``n_steps`` steps and
        return the state after the rows in ``sample`` (default: every row) only.

        The fast path of a ``step`` request: the controls of all rows are computed at
        once, and no state is built for a row nobody reads. Same arithmetic as
        ``set_target`` + ``step`` per row, so the same states (tested). Stability is
        checked at every sampled row and at the end; raises :class:`Blowup`.
        """
        targets = np.asarray(targets, dtype=np.float64)
        want = np.arange(len(targets)) if sample is None else np.asarray(sample, dtype=np.intp)
        if self._latency_s > 0 or self._delayed:
            # command latency: targets wait in sim time, so row by row (set_target + step)
            wanted_rows = set(want.tolist())
            out: list[HandState] = []
            for i, q in enumerate(targets):
                self.set_target(q)
                self.step(n_steps)
                if i in wanted_rows:
                    out.append(self.state())
            return want, out
        clamped = hm.clamp_to_ranges(targets)
        # einsum (no BLAS): each row's controls do not depend on how many rows came along
        controls = np.clip(
            np.einsum("ij,kj->ik", clamped, hm.ACTUATION_MATRIX),
            hm.ACTUATOR_RANGES[:, 0],
            hm.ACTUATOR_RANGES[:, 1],
        )
        m, d, ids = self.model, self.data, self.scene.actuator_ids
        step = mujoco.mj_step
        states: list[HandState] = []
        wanted = set(want.tolist())
        for i in range(len(targets)):
            d.ctrl[ids] = controls[i]
            for _ in range(n_steps):
                step(m, d)
            if i in wanted:
                self._check()
                states.append(self.state())
        self.steps += n_steps * len(targets)
        if len(targets):
            self.target, self._ctrl = clamped[-1].copy(), controls[-1].copy()
            self._check()
        return want, states

    def _check(self) -> None:
        try:
            self._warnings = check_stable(self.data, self._warnings)
        except Blowup:
            self._warnings = int(self.data.warning.number[_BAD_WARNINGS].sum())
            raise

    def contacts(self) -> dict[str, FingertipContact]:
        """Per fingertip: touching the cap, and the summed normal force [N]."""
        d = self.data
        out = dict(_NO_CONTACTS)
        if d.ncon:
            geoms = d.contact.geom[: d.ncon]
            cap = self.scene.cap_geom
            hits = np.flatnonzero((geoms[:, 0] == cap) | (geoms[:, 1] == cap))
            if hits.size:
                force: dict[str, float] = {}
                f6 = np.zeros(6)
                pairs = geoms[hits]
                others = np.where(pairs[:, 0] == cap, pairs[:, 1], pairs[:, 0]).tolist()
                for i, other in zip(hits.tolist(), others, strict=True):
                    tip = self._tip_of_geom.get(other)
                    if tip is None:
                        continue
                    mujoco.mj_contactForce(self.model, d, i, f6)
                    force[tip] = force.get(tip, 0.0) + abs(float(f6[0]))
                # model_construct: the values are ours and finite (step() checks them).
                for tip, f in force.items():
                    out[tip] = FingertipContact.model_construct(touching=True, force=f)
        return out

    def state(self) -> HandState:
        d = self.data
        q = self.posture()
        if self._noise > 0:
            q = q + self._noise_rng.normal(0.0, self._noise, q.shape)
        return HandState.model_construct(
            t=float(d.time),
            q=q.tolist(),
            cap_angle=float(d.qpos[self.scene.cap_qpos]),
            cap_velocity=float(d.qvel[self.scene.cap_dof]),
            contacts=self.contacts(),
        )

    def show(self, state: HandState) -> None:
        """Mirror a state physics published into this data (kinematics only: no step);
        a viewer draws it. Raises ValueError if the posture is not 24 finite angles."""
        sc.set_posture(self.scene, self.data, hm.validate_posture(np.asarray(state.q)))
        if state.cap_angle is not None:
            self.data.qpos[self.scene.cap_qpos] = state.cap_angle
        self.data.time = state.t
        mujoco.mj_forward(self.model, self.data)

    def describe(self) -> SceneDescription:
        p = self.params
        info = self.scene.describe()
        return SceneDescription(
            cap_radius_cm=p.cap_radius_cm,
            cap_height_cm=p.cap_height_cm,
            friction_torque=p.friction_torque,
            damping=p.damping,
            seed=p.seed,
            bottle_x_mm=p.bottle_x_mm,
            bottle_y_mm=p.bottle_y_mm,
            cap_friction_scale=p.cap_friction_scale,
            resistance_scale=p.resistance_scale,
            joint_noise_deg=p.joint_noise_deg,
            latency_ms=p.latency_ms,
            timestep=info["timestep"],
            cap_centre=info["cap_centre"],
            neck_radius=info["neck_radius"],
            palm_position=info["palm_position"],
            cameras=info["cameras"],
            t=float(self.data.time),
        )
