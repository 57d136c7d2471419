"""The closed loop's fourteenth-round wrist hold (docs/controller.md, "Fourteenth round"): in
the grasp, with a tip frozen and the hand closing beyond the trained radii, the wrist's
tracking offset stands still (``grasp_hold_wrist``). On the runner's own state, and on a
seeded, perturbed in-process trial with the suite's real manifold and physics."""

from __future__ import annotations

import numpy as np

from services.controller.closed_loop import ClosedLoopConfig
from services.controller.runner import TurnRunner
from services.controller.settings import ControllerSettings
from shared.hand_model import wrist_joints

WRIST = wrist_joints()
# r 1.58 cm, bottle 2.6 mm towards the fingers: the fingers meet the cap long before the
# thumb, and the wrist's offset, growing while they are frozen, presses them round it
SEED_OFF_CENTRE = 1050


def test_the_wrist_s_offset_stands_still_once_held() -> None:
    desired, measured = np.full(24, 0.5), np.full(24, 0.4)  # blocked 0.1 rad short
    turn = TurnRunner(None, ControllerSettings(), closed=ClosedLoopConfig())
    turn._tracker.command(0.0, desired, measured)
    turn._tracker.command(0.05, desired, measured)  # the offset grows: 12/s x 0.05 s x 0.1
    grown = turn._tracker.offset[WRIST].copy()
    assert np.allclose(grown, 0.06)
    turn._hold_wrist_offset()
    for k in range(1, 5):
        turn._tracker.command(0.05 + 0.01 * k, desired, measured)
        turn._hold_wrist_offset()
        assert np.allclose(turn._tracker.offset[WRIST], grown)
    assert np.all(np.delete(turn._tracker.offset, WRIST) > grown[0])  # the rest grows on
    off = TurnRunner(None, ControllerSettings(), closed=ClosedLoopConfig(grasp_hold_wrist=False))
    off._tracker.offset[WRIST] = 0.02
    off._tracker.command(0.0, desired, measured)
    off._tracker.command(0.05, desired, measured)
    off._hold_wrist_offset()
    assert np.allclose(off._tracker.offset[WRIST], 0.08)  # not held


def test_holding_the_wrist_keeps_an_off_centre_cap_from_going_back(closed_trial) -> None:
    """One cycle: without the hold the cap goes 5.29 deg back, with it 4.98."""
    back = {}
    for name, config in (("free", ClosedLoopConfig(grasp_hold_wrist=False)),
                         ("held", ClosedLoopConfig())):  # fmt: skip
        trial = closed_trial(SEED_OFF_CENTRE, config)
        assert trial.error is None
        back[name] = trial.max_backward_deg
    assert back["free"] > 5.0 and back["held"] < back["free"] - 0.2, back
