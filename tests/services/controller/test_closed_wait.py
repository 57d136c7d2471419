"""The closed loop's thirteenth-round wait (docs/controller.md, "Thirteenth round"): in the
contact window, while no finger touches a cap that is not localised (turn radius below
``wait_max_radius_cm``, unset ``localise_min_cm``; inside the trained radii), the phase
waits and the hand closes further, for at most ``max_wait_s``. On hand states fed to the suite's real manifold, and
on a seeded, perturbed in-process trial with its real physics."""

from __future__ import annotations

import math

import pytest

from services.controller.closed_loop import ClosedLoopConfig, ClosedLoopTurn
from tests.services.controller import contacts

THUMB_ONLY = contacts.touching("th")
FINGER_ONLY = contacts.touching("ff")
# r 1.60 cm, bottle 2.7 mm towards the thumb: the grasp is made by the thumb and one
# finger, projected at 1.79 cm, and at that radius the fingers miss the cap
SEED_FINGERLESS = 342
DT = 0.002


def _in_window(closed_loop_turn, radius_cm: float, **overrides) -> ClosedLoopTurn:
    """A turn at ``radius_cm`` a tenth of a cycle into its contact window (past the grace),
    the backward guard off (the cap stands still here anyway)."""
    config = ClosedLoopConfig(guard_deg=math.inf, **overrides)
    w_start = closed_loop_turn(config, radius_cm=radius_cm).w_start
    return closed_loop_turn(config, phase0=(w_start + 0.1) % 1.0, radius_cm=radius_cm)


def _feed(loop: ClosedLoopTurn, touching: dict[str, bool], seconds: float, t0: float = 0.0):
    """Steps for ``seconds``, the cap still; (time after, last commanded radius)."""
    t, r_cmd = t0, loop.radius_cm
    q = loop.plan.posture(loop.phase, loop.radius_cm)
    for _ in range(round(seconds / DT)):
        t += DT
        _, _, r_cmd = loop.step(t, q, 0.0, touching)
    return t, r_cmd


def test_the_phase_waits_and_the_hand_closes_while_no_finger_touches(closed_loop_turn) -> None:
    config = ClosedLoopConfig()
    loop = _in_window(closed_loop_turn, 1.8)
    phase0 = loop.phase
    t, r_cmd = _feed(loop, THUMB_ONLY, 0.2)
    assert loop.phase == pytest.approx(phase0, abs=1e-3)  # standing still
    assert r_cmd == pytest.approx(1.8 - 0.2 * config.close_rate_cm_s, abs=0.01)
    _feed(loop, THUMB_ONLY, 0.3, t)  # past max_wait_s: the phase runs on
    assert loop.waited_s == pytest.approx(config.max_wait_s, abs=2 * DT)
    assert loop.phase > phase0 + 0.02


@pytest.mark.parametrize(
    ("radius_cm", "touching", "why"),
    [
        (1.8, FINGER_ONLY, "a finger on the cap"),
        (2.2, THUMB_ONLY, "a cap localised (from localise_min_cm)"),
        (1.3, THUMB_ONLY, "a radius beyond the trained ones"),
    ],
)
def test_no_wait(closed_loop_turn, radius_cm: float, touching: dict[str, bool], why: str) -> None:
    loop = _in_window(closed_loop_turn, radius_cm)
    phase0 = loop.phase
    _feed(loop, touching, 0.2)
    assert loop.waited_s == 0.0 and loop.close_cm == 0.0, why
    assert loop.phase > phase0 + 0.02, why


def test_the_wait_s_radius_bound_follows_localise_min_cm_unless_set(closed_loop_turn) -> None:
    assert ClosedLoopConfig().wait_max_radius_cm is None
    for overrides, waits in (({"localise_min_cm": 1.7}, False),
                             ({"localise_min_cm": 1.7, "wait_max_radius_cm": 1.9}, True)):  # fmt: skip
        loop = _in_window(closed_loop_turn, 1.8, **overrides)
        _feed(loop, THUMB_ONLY, 0.05)
        assert (loop.waited_s > 0) is waits, overrides


def test_waiting_turns_the_cap_the_fingers_missed(closed_trial) -> None:
    """One cycle: without the wait the cap turns 1.9 deg of the 5.8 needed; with it 46."""
    net = {}
    for name, config in (("no wait", ClosedLoopConfig(max_wait_s=0.0)),
                         ("wait", ClosedLoopConfig())):  # fmt: skip
        trial = closed_trial(SEED_FINGERLESS, config)
        assert trial.error is None
        net[name] = (trial.net_rotation_deg, trial.needed_deg, trial.max_backward_deg)
    assert net["no wait"][0] < net["no wait"][1], net  # hardly turned
    assert net["wait"][0] >= net["wait"][1] and net["wait"][2] < 5.0, net
