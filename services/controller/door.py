"""Opening the door: the manifold strategy and its baselines, run trial by trial
through a physics service (no Zenoh here beyond the :class:`PhysicsClient`).

The door position is not given to any method: each infers it from the handle position
physics reports at the start (``handle - HANDLE_OFFSET``), standing in for perception.
The manifold strategy is :class:`shared.door_policy.ManifoldDoorPolicy` (the trainer's
practice runs it too).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from shared.door_learning import BehaviourCloning, DoorDemo, KernelAverage, NearestReplay, fit_promp
from shared.door_policy import ManifoldDoorPolicy, door_position
from shared.manifold import Manifold
from shared.messages.physics import DoorResetRequest, HandState
from shared.physics_client import PhysicsClient
from shared.tasks import door_opening as door

#: DAPG's own rule, reported beside the task's: the door open for more than 25 steps
DAPG_OPEN_STEPS = 25


class Policy(Protocol):
    def start(self, state: HandState, steps: int) -> np.ndarray | None:
        """Begin a trial; an open-loop policy returns all its targets here (they are sent
        in one step request), a closed-loop one None."""

    def target(self, state: HandState) -> np.ndarray:
        """The next target from the current state."""


@dataclass
class PlanPolicy:
    """An open-loop plan of targets at the inferred door position."""

    plan: Callable[[np.ndarray, int], np.ndarray]

    def start(self, state: HandState, steps: int) -> np.ndarray | None:
        self._targets = np.asarray(self.plan(door_position(state), steps))
        self._next = 0
        return self._targets

    def target(self, state: HandState) -> np.ndarray:
        """The plan's next row, whatever the state (held at its end)."""
        row = self._targets[min(self._next, len(self._targets) - 1)]
        self._next += 1
        return row


@dataclass
class BCPolicy:
    model: BehaviourCloning

    def start(self, state: HandState, steps: int) -> np.ndarray | None:
        return None

    def target(self, state: HandState) -> np.ndarray:
        return self.model.target(state)


def promp_plan(demos: list[DoorDemo]) -> Callable[[np.ndarray, int], np.ndarray]:
    promp = fit_promp(demos)
    return lambda pos, steps: promp.evaluate(np.linspace(0.0, 1.0, steps), pos)


def policies(
    manifolds: dict[str, Manifold], demos: list[DoorDemo], methods: list[str], seed: int = 0
) -> dict[str, Policy]:
    """The methods asked for (see :data:`METHODS`), built from the same demonstrations;
    ``manifolds``: the stored ones the manifold methods use (``manifold``,
    ``manifold-human``)."""
    return {m: build() for m, build in policy_builders(manifolds, demos, methods, seed).items()}


def policy_builders(
    manifolds: dict[str, Manifold], demos: list[DoorDemo], methods: list[str], seed: int = 0
) -> dict[str, Callable[[], Policy]]:
    """What :func:`policies` calls for each method, to build them later or elsewhere (the
    in-process evaluation fits BC while the other methods' trials run)."""
    builders: dict[str, Callable[[], Policy]] = {
        "manifold": lambda: ManifoldDoorPolicy(manifolds["manifold"]),
        "manifold-human": lambda: ManifoldDoorPolicy(manifolds["manifold-human"]),
        "manifold-open-loop": lambda: ManifoldDoorPolicy(manifolds["manifold"], gated=False),
        "replay-nearest": lambda: PlanPolicy(NearestReplay(demos).plan),
        "kernel-average": lambda: PlanPolicy(KernelAverage(demos).plan),
        "promp": lambda: PlanPolicy(promp_plan(demos)),
        "bc": lambda: BCPolicy(BehaviourCloning(demos, seed=seed)),
    }
    return {m: builders[m] for m in methods}


METHODS = (
    "manifold", "manifold-human", "manifold-open-loop", "replay-nearest", "kernel-average",
    "promp", "bc",
)  # fmt: skip
#: which stored manifold each manifold method uses: the store name plus this suffix
MANIFOLD_SUFFIX = {"manifold": "", "manifold-human": "-human", "manifold-open-loop": ""}


@dataclass
class Trial:
    seed: int
    door_pos: list[float]
    success: bool  # the task's rule: hinge >= 1.35 rad within the episode
    max_hinge: float
    steps_to_success: int | None
    steps_open: int  # steps with the hinge >= 1.35 rad (DAPG counts > 25)
    hinge: list[float] = field(default_factory=list, repr=False)
    #: (steps, 30) the scene's joint positions (28 posture, hinge, latch), for a replay
    qpos: np.ndarray | None = field(default=None, repr=False)

    def summary(self) -> dict[str, Any]:
        return {k: v for k, v in asdict(self).items() if k not in ("hinge", "qpos")}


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
    task = door.SPEC  # its progress measure (the hinge) and its success rule
    hinge = np.array([s.progress(task.progress_name) for s in states])
    opened = np.flatnonzero(hinge >= task.success_progress)
    return Trial(
        seed=seed,
        door_pos=list(scene.door_pos),
        success=bool(opened.size),
        max_hinge=float(hinge.max()),
        steps_to_success=int(opened[0]) + 1 if opened.size else None,
        steps_open=int(opened.size),
        hinge=hinge.tolist(),
        qpos=np.array([[*s.q, s.door.hinge, s.door.latch] for s in states]),
    )


__all__ = [
    "DAPG_OPEN_STEPS",
    "MANIFOLD_SUFFIX",
    "METHODS",
    "BCPolicy",
    "ManifoldDoorPolicy",
    "PlanPolicy",
    "Trial",
    "door_position",
    "policies",
    "policy_builders",
    "run_trial",
]
