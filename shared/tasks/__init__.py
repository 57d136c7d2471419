"""The manipulation tasks the system knows, each defined in one module.

A :class:`Task` is data: the robot's joints and ranges (the posture dimension), the
task's parameters and how physics draws them, its progress measure and success rule,
its simulation and reset request (named as ``"module:Class"``, imported on use so this
package needs no MuJoCo), and where its demonstrations come from. Services look a task
up by the name their keys carry (:func:`get`) and never branch on it.
docs/tasks.md walks through adding one.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from shared.errors import InputError

#: the vendored data (demonstrations of the tasks that have them): the checkout's data/, or in
#: an installed wheel (the Docker image) its copy packaged beside this module (pyproject.toml)
_PACKAGED_DATA = Path(__file__).resolve().parent / "vendored"
DATA_DIR = (
    _PACKAGED_DATA if _PACKAGED_DATA.is_dir() else Path(__file__).resolve().parents[2] / "data"
)

# A target may overshoot a joint range a little (it is clamped); beyond this it is
# treated as garbage and refused (e.g. random bytes that happen to have the right length).
TARGET_RANGE_TOLERANCE = 0.5  # [rad]


class UnknownTask(InputError):
    def __init__(self, name: str) -> None:
        super().__init__(f"unknown task {name!r}; tasks: {', '.join(names())}", "task")


@dataclass(frozen=True)
class Parameter:
    """One task parameter (what a demonstration varies and a manifold axis means)."""

    name: str
    unit: str
    low: float
    high: float
    description: str = ""


@dataclass(frozen=True)
class Task:
    """One manipulation task (see the module docstring)."""

    name: str
    title: str
    joint_names: tuple[str, ...]
    joint_ranges: np.ndarray  # (n, 2) [rad]
    parameters: tuple[Parameter, ...]
    progress_name: str  # what HandState.progress() reads
    progress_unit: str
    success_rule: str  # one sentence, for info and reports
    success_progress: float  # progress at or beyond which the task is done
    cyclic: bool  # the movement repeats (the manifold's time axis is periodic)
    state_rate_hz: float  # the physics' default state rate [1/s of sim time]
    sim: str  # "module:Class" of the simulation (shared.sim.HandSim protocol)
    reset_request: str  # "module:Class" of the physics reset request message
    cameras: tuple[str, ...]
    #: joints a posture error is measured over (the hand: not an arm that moves with it)
    error_joints: slice = field(default_factory=lambda: slice(None))
    demonstrations: Path | None = None  # vendored recordings, if the task has any
    #: "module:function" that learns the task's manifolds from its vendored recordings:
    #: ``learn(task, *, run_evaluation, progress, practice_seeds) -> [(name suffix,
    #: Manifold, metrics), ...]`` (the first, suffix "", is the task's manifold)
    learner: str | None = None

    @property
    def posture_dim(self) -> int:
        return len(self.joint_names)

    def check_target(self, q: object, tolerance: float = TARGET_RANGE_TOLERANCE) -> np.ndarray:
        """A finite target of this task's dimension within its ranges +- ``tolerance``.

        Raises ValueError naming the first offending joint.
        """
        arr = np.asarray(q, dtype=np.float64)
        if arr.shape != (self.posture_dim,):
            raise ValueError(
                f"{self.name} posture must have shape ({self.posture_dim},), got {arr.shape}"
            )
        if not np.isfinite(arr).all():
            raise ValueError("posture contains NaN or infinity")
        lo = self.joint_ranges[:, 0] - tolerance
        hi = self.joint_ranges[:, 1] + tolerance
        bad = np.flatnonzero((arr < lo) | (arr > hi))
        if bad.size:
            i = int(bad[0])
            lo_i, hi_i = self.joint_ranges[i]
            raise ValueError(
                f"{self.joint_names[i]} = {arr[i]:.6g} rad is outside its range "
                f"[{lo_i:g}, {hi_i:g}] by more than {tolerance:g} rad"
            )
        return arr

    def clamp(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.joint_ranges[:, 0], self.joint_ranges[:, 1])

    def sim_class(self) -> type:
        return _load(self.sim)

    def reset_request_class(self) -> type:
        return _load(self.reset_request)

    def learner_function(self) -> Any:
        if self.learner is None:
            raise InputError(f"{self.name} has no learner for vendored demonstrations", "task")
        return _load(self.learner)

    def describe(self) -> dict[str, Any]:
        """What physics ``info`` says about the task."""
        return {
            "name": self.name,
            "title": self.title,
            "posture_dim": self.posture_dim,
            "parameters": [
                {"name": p.name, "unit": p.unit, "low": p.low, "high": p.high}
                for p in self.parameters
            ],
            "progress": {"name": self.progress_name, "unit": self.progress_unit},
            "success": self.success_rule,
            "cyclic": self.cyclic,
        }


def _load(path: str) -> Any:
    module, _, name = path.partition(":")
    return getattr(importlib.import_module(module), name)


def _registry() -> dict[str, Task]:
    from shared.tasks import cap_turning, door_opening

    return {t.name: t for t in (cap_turning.SPEC, door_opening.SPEC)}


def names() -> list[str]:
    return sorted(_registry())


def get(name: str) -> Task:
    """The task called ``name``; :class:`UnknownTask` (an InputError) otherwise."""
    try:
        return _registry()[name]
    except KeyError:
        raise UnknownTask(name) from None


__all__ = ["DATA_DIR", "Parameter", "Task", "UnknownTask", "get", "names"]
