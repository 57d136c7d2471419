"""The closed loop's third-round mechanisms (docs/controller.md, "Third round"): the
tips' force limit in the turn and localising the cap by a circle through the touching
tips. Each is checked to do what it says: on hand states built here, and on seeded,
perturbed in-process trials with the suite's real manifold and physics."""

from __future__ import annotations

import functools
import math

import numpy as np

from services.controller import cap, closed_loop, runner
from services.controller.closed_loop import ClosedLoopConfig, _circle_offset
from services.controller.settings import ControllerSettings
from shared.hand_model import finger_joints
from shared.messages.physics import FingertipContact, HandState
from shared.scene import CAP_CENTRE
from shared.tasks.cap_turning import draw_perturbation
from tests.services.controller import contacts

SEED_THUMB = 25  # r 1.79 cm, bottle 1.8 mm off: the thumb winds the cap back in the turn
SEED_OFFSET = 4  # r 2.50 cm, bottle (-2.7, -0.7) mm off


def _state(forces: dict[str, float], t: float) -> HandState:
    return HandState(
        t=t, q=[0.0] * 24, cap_angle=0.0, cap_velocity=0.0,
        contacts={k: FingertipContact(touching=f > 0, force=f) for k, f in forces.items()},
    )  # fmt: skip


def test_a_tip_over_the_force_limit_lets_its_pressing_offset_go() -> None:
    turn = runner.TurnRunner(None, ControllerSettings(), closed=ClosedLoopConfig())
    turn._tracker.offset[:] = 0.1
    forces = {"th": 12.0, "ff": 1.0, "mf": 0.0, "rf": 4.9, "lf": 0.0}
    for k in range(21):  # 20 states 4 ms apart: 80 ms, one time constant
        turn._limit_force(_state(forces, 1.0 + 0.004 * k), np.zeros(24))
    decayed = 0.1 * math.exp(-0.08 / ClosedLoopConfig().force_limit_tau_s)
    assert np.allclose(turn._tracker.offset[finger_joints("th")], decayed)
    for tip in ("ff", "mf", "rf", "lf"):  # under the limit, or not touching: kept
        assert np.allclose(turn._tracker.offset[finger_joints(tip)], 0.1), tip
    off = runner.TurnRunner(None, ControllerSettings(),
                            closed=ClosedLoopConfig(tip_force_limit_n=math.inf))  # fmt: skip
    off._tracker.offset[:] = 0.1
    for k in range(2):
        off._limit_force(_state(forces, 1.0 + 0.004 * k), np.zeros(24))
    assert np.allclose(off._tracker.offset, 0.1)


def test_the_circle_through_the_touching_tips_is_centred_on_the_cap() -> None:
    centre = CAP_CENTRE[:2] + np.array([-0.0027, 0.0021])
    angles = {"th": 2.8, "ff": 0.6, "mf": 0.1, "rf": -0.5, "lf": -1.0}
    tips = {k: np.array([*(centre + 0.031 * np.array([np.cos(a), np.sin(a)])), 0.2])
            for k, a in angles.items()}  # fmt: skip
    touching = contacts.touching("th", "mf", "rf")
    assert np.allclose(_circle_offset(tips, touching), centre - CAP_CENTRE[:2], atol=1e-9)
    assert _circle_offset(tips, {"th": True, "mf": True}) is None  # two points: no circle


class _Noting(closed_loop.ClosedLoopTurn):
    """The closed loop, noting the cap centre it localised at its first state."""

    centres: list[np.ndarray]

    def step(self, t, q, cap_angle, touching):
        first = self._t is None
        out = super().step(t, q, cap_angle, touching)
        if first:
            type(self).centres.append(self.centre.copy())
        return out


def test_localising_finds_the_bottle_offset_from_the_grasp(monkeypatch, closed_trial) -> None:
    _Noting.centres = []
    # the grasp freeze as it was when this scene was picked (2.5 deg): the fifth round's
    # 1 deg holds the tips sooner, and the circle through the same three touching tips
    # lands 1.7 mm off here (RMS over seeds 0-39: x 0.65 / y 1.22 mm against 0.61 / 1.04)
    config = ClosedLoopConfig(grasp_freeze_deg=2.5)
    monkeypatch.setattr(runner, "ClosedLoopTurn", functools.partial(_Noting, config=config))
    trial = closed_trial(SEED_OFFSET, config)
    assert trial.error is None
    scene = draw_perturbation(SEED_OFFSET, "default")
    truth = np.array([scene["bottle_x_mm"], scene["bottle_y_mm"]])
    found = 1000 * (_Noting.centres[0][:2] - CAP_CENTRE[:2])
    assert np.linalg.norm(truth) > 2.5  # the bottle is well off its nominal place
    assert np.linalg.norm(found - truth) < 1.5, (found, truth)


def test_the_force_limit_keeps_the_thumb_from_winding_the_cap_back(closed_trial) -> None:
    # with the grasp freeze this scene was picked with (2.5 deg): without the limit, the
    # fifth round's 1 deg freeze keeps it 2.7 deg back here; and the guard as it was then
    # (the eleventh round's look-ahead lifts the tips off before the thumb winds it past 5)
    # and no wait (the thirteenth round's closes the fingers on this 1.79 cm cap, and
    # without the limit it then goes 3.7 deg back)
    base = {"grasp_freeze_deg": 2.5, "guard_predict_s": 0.0, "max_wait_s": 0.0}
    limited = closed_trial(SEED_THUMB, ClosedLoopConfig(**base), cycles=2)
    free = closed_trial(SEED_THUMB, ClosedLoopConfig(**base, tip_force_limit_n=math.inf), cycles=2)
    assert limited.error is None and free.error is None
    assert free.max_backward_deg > cap.MAX_BACKWARD_DEG  # without it: over the line
    assert limited.max_backward_deg < cap.MAX_BACKWARD_DEG, limited
