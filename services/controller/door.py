"""Opening the door: the manifold strategy and its baselines, run trial by trial
through a physics service (no Zenoh here beyond the :class:`PhysicsClient`).

The door position is not given to any method: each infers it from the handle position
physics reports at the start (``handle - HANDLE_OFFSET``), standing in for perception.

The manifold strategy evaluates the door manifold at that position and advances its
time coordinate closed loop: at the nominal pace while reaching, held at the latch's
phase until the latch has turned and at the hinge's phase until the door has begun to
open (the demonstrations' events, learned with the manifold), then twice as fast
through the pull (people pulled slowly; the episode has 200 steps), and held once the
door is open.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from shared.door_learning import BehaviourCloning, DoorDemo, KernelAverage, NearestReplay, fit_promp
from shared.manifold import Manifold
from shared.messages.physics import DoorResetRequest, HandState
from shared.physics_client import PhysicsClient
from shared.tasks import door_opening as door

GRID = 400  # phase resolution of the precomputed trajectory
#: DAPG's own rule, reported beside the task's: the door open for more than 25 steps
DAPG_OPEN_STEPS = 25


def door_position(state: HandState) -> np.ndarray:
    """Where the door is, from where its handle is (the door closed)."""
    return np.asarray(state.door.handle) - door.HANDLE_OFFSET


class Policy(Protocol):
    closed_loop: bool

    def start(self, state: HandState, steps: int) -> np.ndarray | None:
        """Begin a trial; an open-loop policy returns all its targets here."""

    def target(self, state: HandState) -> np.ndarray:
        """The next target from the current state (closed loop)."""


@dataclass
class ManifoldDoorPolicy:
    """The door manifold with a closed-loop (or, ``gated=False``, an open-loop) time."""

    manifold: Manifold
    gated: bool = True
    reach_rate: float = 1.0  # phase per episode, until the latch turned
    turn_rate: float = 1.0  # until the door began to open
    pull_rate: float = 2.0  # afterwards
    gate: float = 0.02  # how far past an event's phase time may run ahead of it

    def __post_init__(self) -> None:
        self.closed_loop = self.gated
        self.latch_phase = float(self.manifold.extra["latch_phase"])
        self.hinge_phase = float(self.manifold.extra["hinge_phase"])

    def start(self, state: HandState, steps: int) -> np.ndarray | None:
        grid = np.linspace(0.0, 1.0, GRID + 1)
        self.trajectory = self.manifold.evaluate(grid, door_position(state))
        self.steps = steps
        self.phase = 0.0
        if not self.gated:
            idx = np.round(np.linspace(1.0 / steps, 1.0, steps) * GRID).astype(int)
            return self.trajectory[idx]
        return None

    def target(self, state: HandState) -> np.ndarray:
        d = state.door
        latched = d.latch < door.LATCH_TURNED_RAD
        closed = d.hinge < door.HINGE_OPENING_RAD
        rate = self.reach_rate if latched else self.turn_rate if closed else self.pull_rate
        phase = self.phase + rate / self.steps
        if latched:
            phase = min(phase, self.latch_phase + self.gate)
        elif closed:
            phase = min(phase, self.hinge_phase + self.gate)
        if d.hinge >= door.SUCCESS_HINGE_RAD + 0.05:
            phase = self.phase  # open: hold it there
        self.phase = min(phase, 1.0)
        return self.trajectory[int(round(self.phase * GRID))]


@dataclass
class PlanPolicy:
    """An open-loop plan of targets at the inferred door position."""

    plan: Callable[[np.ndarray, int], np.ndarray]
    closed_loop: bool = False

    def start(self, state: HandState, steps: int) -> np.ndarray | None:
        return np.asarray(self.plan(door_position(state), steps))

    def target(self, state: HandState) -> np.ndarray:
        raise NotImplementedError("open loop")


@dataclass
class BCPolicy:
    model: BehaviourCloning
    closed_loop: bool = True

    def start(self, state: HandState, steps: int) -> np.ndarray | None:
        return None

    def target(self, state: HandState) -> np.ndarray:
        return self.model.target(state)


def promp_plan(demos: list[DoorDemo]) -> Callable[[np.ndarray, int], np.ndarray]:
    promp = fit_promp(demos)
    return lambda pos, steps: promp.evaluate(np.linspace(0.0, 1.0, steps), pos)


def policies(
    manifold: Manifold | None, demos: list[DoorDemo], methods: list[str], seed: int = 0
) -> dict[str, Policy]:
    """The methods asked for (see :data:`METHODS`), built from the same demonstrations."""
    builders: dict[str, Callable[[], Policy]] = {
        "manifold": lambda: ManifoldDoorPolicy(manifold),
        "manifold-open-loop": lambda: ManifoldDoorPolicy(manifold, gated=False),
        "replay-nearest": lambda: PlanPolicy(NearestReplay(demos).plan),
        "kernel-average": lambda: PlanPolicy(KernelAverage(demos).plan),
        "promp": lambda: PlanPolicy(promp_plan(demos)),
        "bc": lambda: BCPolicy(BehaviourCloning(demos, seed=seed)),
    }
    return {m: builders[m]() for m in methods}


METHODS = ("manifold", "manifold-open-loop", "replay-nearest", "kernel-average", "promp", "bc")


@dataclass
class Trial:
    seed: int
    door_pos: list[float]
    success: bool  # the task's rule: hinge >= 1.35 rad within the episode
    max_hinge: float
    steps_to_success: int | None
    steps_open: int  # steps with the hinge >= 1.35 rad (DAPG counts > 25)
    hinge: list[float] = field(default_factory=list, repr=False)

    def summary(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if k != "hinge"}


def run_trial(
    physics: PhysicsClient, policy: Policy, seed: int, steps: int = door.EPISODE_STEPS
) -> Trial:
    """One env episode: reset with the env's seeded door, ``steps`` env steps."""
    scene = physics.reset(DoorResetRequest(seed=seed))
    state = physics.step([], 0)[-1]
    plan = policy.start(state, steps)
    if plan is not None:
        states = physics.step(plan, door.FRAME_SKIP)
    else:
        states = []
        for _ in range(steps):
            state = physics.step([policy.target(state)], door.FRAME_SKIP)[-1]
            states.append(state)
    hinge = np.array([s.door.hinge for s in states])
    opened = np.flatnonzero(hinge >= door.SUCCESS_HINGE_RAD)
    return Trial(
        seed=seed,
        door_pos=list(scene.door_pos),
        success=bool(opened.size),
        max_hinge=float(hinge.max()),
        steps_to_success=int(opened[0]) + 1 if opened.size else None,
        steps_open=int(opened.size),
        hinge=hinge.tolist(),
    )


__all__ = [
    "DAPG_OPEN_STEPS",
    "METHODS",
    "BCPolicy",
    "ManifoldDoorPolicy",
    "PlanPolicy",
    "Trial",
    "door_position",
    "policies",
    "run_trial",
]
