"""Cap-turning trials for ``manifolds evaluate --task cap-turning``: one function per trial.

A trial is ``run_trial(backend, seed, method, settings) -> CapTrial``: the scene is drawn
from the seed at the perturbation level (:func:`shared.tasks.cap_turning.draw_perturbation`,
the same scene for every method), physics is reset to it and the method grasps and turns
the cap for ``settings.cycles`` cycles. Methods:

* ``paper``: the paper's manifold, the open-loop controller (radius inferred);
* ``structured-open``: the structured manifold, the open-loop controller;
* ``structured-closed``: the structured manifold, the closed-loop controller
  (:mod:`~.closed_loop`);
* ``promp-open``: the contextual ProMP's movement at the *true* radius, played open
  loop from the reset (no grasp, no feedback: ``shared.promp``).

Backends: :class:`InProcess` (the physics logic in this process, no bus: for iterating)
and :class:`Bus` (physics, store and controller services: the result that counts). Both
run the same procedure on the same physics; the test checks that they agree.

A trial succeeds when the cap's net rotation from the first fingertip contact to the end
is at least ``DEGREES_FRACTION`` of what the demonstrations turn in as many cycles at the
nearest trained radius, and no backward motion (a drop of the cap angle below its
running maximum) exceeds ``MAX_BACKWARD_DEG``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol

import numpy as np

from services.controller.closed_loop import ClosedLoopConfig
from services.controller.grasp_phases import find_grasp_phases
from services.controller.local import LocalHandLink
from services.controller.runner import ControllerError, TurnRunner, net_and_backward
from services.controller.settings import ControllerSettings
from shared import keys
from shared import scene as sc
from shared.bus import BusError
from shared.controller_client import turn as controller_turn
from shared.local_physics import LocalPhysics
from shared.messages import ResetRequest
from shared.messages.controller import TurnRequest
from shared.physics_client import PhysicsClient
from shared.tasks.cap_turning import CYCLE_S, draw_perturbation

METHODS = ("paper", "structured-open", "structured-closed", "promp-open")
#: the stored manifold each manifold method uses: ``<manifold>-<construction>``
CONSTRUCTION = {
    "paper": "paper",
    "structured-open": "structured",
    "structured-closed": "structured",
}
DEGREES_FRACTION = 0.6
MAX_BACKWARD_DEG = 5.0
RADIUS_TOLERANCE_CM = 0.2
PROMP_STEPS = 200  # postures per ProMP cycle (resampled to the command rate)
PROMP_SETTLE_S = 0.2  # the first posture is held this long before the first cycle


def demonstrated_degrees(dataset) -> dict[float, float]:
    """Mean cap degrees of one demonstration (one cycle), per trained radius."""
    out: dict[float, list[float]] = {}
    for s in dataset.sequences:
        out.setdefault(float(s.radius_cm), []).append(s.turned_deg)
    return {r: float(np.mean(v)) for r, v in sorted(out.items())}


def needed_degrees(radius: float, demonstrated: dict[float, float], cycles: int) -> float:
    """The success threshold: ``DEGREES_FRACTION`` of ``cycles`` demonstrations at the
    nearest trained radius (the larger where two are equally near)."""
    gap = min(abs(r - radius) for r in demonstrated)
    nearest = [d for r, d in demonstrated.items() if abs(abs(r - radius) - gap) < 1e-9]
    return DEGREES_FRACTION * cycles * max(nearest)


@dataclass(frozen=True)
class TrialSettings:
    perturb: str = "default"
    cycles: int = 3
    demonstrated: dict[float, float] = field(default_factory=dict)
    trained_range: tuple[float, float] = (1.5, 3.5)


@dataclass
class CapTrial:
    seed: int
    method: str
    scene: dict[str, Any]
    success: bool
    net_rotation_deg: float
    deg_per_cycle: float
    max_backward_deg: float
    needed_deg: float
    regrasps: int = 0
    estimated_radius_cm: float | None = None
    radius_error_cm: float | None = None
    in_trained_range: bool = False
    degrees_per_cycle: list[float] = field(default_factory=list)
    error: str | None = None
    wall_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class Backend(Protocol):
    """Where a trial runs: reset + turn by the controller, reset + open-loop playback."""

    def turn(self, scene: dict[str, Any], method: str, cycles: int) -> dict[str, Any]:
        """The controller's turn reply (as a dict: ``TurnReply`` fields) on ``scene``."""

    def play(self, scene: dict[str, Any], targets: np.ndarray, settle: int) -> list[float]:
        """Reset to ``scene`` with the hand at ``targets[0]``, hold it ``settle`` periods,
        play the targets one per state period; the cap angles from the first contact."""


def _promp_targets(promp, radius_cm: float, cycles: int, rate_hz: float) -> np.ndarray:
    """``cycles`` cycles of the ProMP's movement at ``radius_cm``, one posture per command."""
    phase, q = promp.trajectory(radius_cm, steps=PROMP_STEPS)
    n = round(CYCLE_S * rate_hz)
    grid = np.arange(n) / n
    one = np.stack([np.interp(grid, phase, q[:, j]) for j in range(q.shape[1])], axis=1)
    return np.tile(one, (cycles, 1))


def run_trial(
    backend: Backend, seed: int, method: str, settings: TrialSettings, promp=None
) -> CapTrial:
    """One seeded trial of ``method`` (its scene: ``draw_perturbation(seed, perturb)``)."""
    scene = draw_perturbation(seed, settings.perturb)
    r_true = float(scene["cap_radius_cm"])
    need = needed_degrees(r_true, settings.demonstrated, settings.cycles)
    lo, hi = settings.trained_range
    common = {"seed": seed, "method": method, "scene": scene, "needed_deg": need,
              "in_trained_range": lo <= r_true <= hi}  # fmt: skip
    t0 = time.perf_counter()
    try:
        if method == "promp-open":
            rate = ControllerSettings().rate_hz
            targets = _promp_targets(promp, r_true, settings.cycles, rate)
            caps = backend.play(scene, targets, round(PROMP_SETTLE_S * rate))
            net, back = net_and_backward(caps)
            reply = {"net_rotation_deg": net, "max_backward_deg": back, "degrees_per_cycle": []}
        else:
            reply = backend.turn(scene, method, settings.cycles)
    except (ControllerError, BusError) as exc:  # e.g. no grasp: a failed trial, not a crash
        return CapTrial(**common, success=False, net_rotation_deg=0.0, deg_per_cycle=0.0,
                        max_backward_deg=0.0, error=str(exc),
                        wall_s=time.perf_counter() - t0)  # fmt: skip
    net, back = float(reply["net_rotation_deg"]), float(reply["max_backward_deg"])
    est = reply.get("estimated_radius_cm")
    return CapTrial(
        **common,
        success=net >= need and back <= MAX_BACKWARD_DEG,
        net_rotation_deg=net,
        deg_per_cycle=net / settings.cycles,
        max_backward_deg=back,
        regrasps=int(reply.get("regrasps", 0)),
        estimated_radius_cm=None if est is None else float(est),
        radius_error_cm=None if est is None else float(est) - r_true,
        degrees_per_cycle=[float(d) for d in reply.get("degrees_per_cycle", [])],
        wall_s=time.perf_counter() - t0,
    )


# --- in process ------------------------------------------------------------------------------
class InProcess:
    """Trials on the physics logic in this process: the controller's :class:`TurnRunner`
    on a :class:`LocalHandLink`, the ProMP on :class:`LocalPhysics` (no Zenoh)."""

    def __init__(
        self,
        manifolds: dict[str, Any],
        settings: ControllerSettings | None = None,
        closed: ClosedLoopConfig | None = None,
    ):
        self.manifolds = manifolds  # construction name -> Manifold
        self.settings = settings or ControllerSettings()
        self.closed = closed  # the closed loop's knobs (None: its defaults)
        self._phases = {k: find_grasp_phases(m) for k, m in manifolds.items()}

    def turn(self, scene: dict[str, Any], method: str, cycles: int) -> dict[str, Any]:
        construction = CONSTRUCTION[method]
        manifold, phases = self.manifolds[construction], self._phases[construction]
        link = LocalHandLink(sc.SceneParams(**scene))
        result = TurnRunner(link, self.settings, closed=self.closed).run(
            manifold, name=construction, version=None, periodic=manifold.is_periodic,
            phase_pre=phases.pre, phase_contact=phases.contact,
            radius_range=manifold.radius_range, cycles=cycles,
            closed_loop=method.endswith("-closed"),
        )  # fmt: skip
        return result.to_dict()

    def play(self, scene: dict[str, Any], targets: np.ndarray, settle: int) -> list[float]:
        physics = LocalPhysics()
        return _play(physics, scene, targets, settle)


# --- through the services -------------------------------------------------------------------
class Bus:
    """Trials through the services: physics (``hand``) reset over the bus, the turn by the
    controller service (with the store's manifolds ``<manifold>-<construction>``), the
    ProMP played through physics' ``step`` queryable. Physics should run the lockstep
    clock: the controller then drives it step by step, as fast as both go."""

    def __init__(self, session: Any, hand: str, manifold: str) -> None:
        self.session = session
        self.hand = hand
        self.manifold = manifold
        self.physics = PhysicsClient(session, hand)
        # says whether a controller serves this hand (its turn queryable), without asking it
        self._controller = session.declare_querier(keys.controller_turn(hand))

    def controller_there(self, timeout_s: float) -> bool:
        """Whether a controller serves the hand, waiting up to ``timeout_s`` for one."""
        there = threading.Event()
        listener = self._controller.declare_matching_listener(
            lambda status: there.set() if status.matching else None
        )
        try:
            return self._controller.matching_status.matching or there.wait(timeout_s)
        finally:
            listener.undeclare()

    def alive(self) -> bool:
        """Both of the pair still there (a failed trial: the worker's fault or its own?)."""
        try:
            self.physics.info(timeout_s=2.0)
        except BusError:
            return False
        return self._controller.matching_status.matching

    def close(self) -> None:
        self._controller.undeclare()

    def turn(self, scene: dict[str, Any], method: str, cycles: int) -> dict[str, Any]:
        self.physics.reset(ResetRequest(**scene))
        request = TurnRequest(manifold=self.manifold, method=CONSTRUCTION[method], cycles=cycles,
                              closed_loop=method.endswith("-closed"))  # fmt: skip
        return controller_turn(self.session, request, hand=self.hand).model_dump()

    def play(self, scene: dict[str, Any], targets: np.ndarray, settle: int) -> list[float]:
        return _play(self.physics, scene, targets, settle)


def _play(physics, scene: dict[str, Any], targets: np.ndarray, settle: int) -> list[float]:
    """Open-loop playback on a reset/step physics (``LocalPhysics`` or ``PhysicsClient``)."""
    physics.reset(ResetRequest(**scene, q=[float(v) for v in targets[0]]))
    steps = round(1.0 / (ControllerSettings().rate_hz * sc.TIMESTEP))  # per command
    states = physics.step(np.repeat(targets[:1], settle, axis=0), steps) if settle else []
    states = list(states) + list(physics.step(targets, steps))
    caps, touched = [], False
    for s in states:
        touched = touched or any(s.touching().values())
        if touched:
            caps.append(float(s.cap_angle))
    return caps


__all__ = [
    "CONSTRUCTION",
    "METHODS",
    "Backend",
    "Bus",
    "CapTrial",
    "InProcess",
    "TrialSettings",
    "demonstrated_degrees",
    "needed_degrees",
    "run_trial",
]
