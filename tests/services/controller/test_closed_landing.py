"""The closed loop's tenth-round landing (docs/controller.md, "Tenth round"): around the
contact window's start the phase runs at ``land_speed`` of its speed, so the tips meet the
cap slowly, and nowhere else. On the suite's real manifold and the hand's kinematics."""

from __future__ import annotations

import math

import pytest

from services.controller.closed_loop import ClosedLoopConfig, ClosedLoopTurn, config_from_json
from shared.errors import InputError
from tests.services.controller import contacts

RADIUS = 2.5
CYCLE_S = 2.0
ALL = contacts.touching("th", "ff", "mf", "rf")


def _loop(closed_loop_turn, config: ClosedLoopConfig, before_window: float) -> ClosedLoopTurn:
    """A turn starting ``before_window`` cycles before its contact window."""
    w_start = closed_loop_turn(config, radius_cm=RADIUS).w_start
    return closed_loop_turn(config, phase0=(w_start - before_window) % 1.0, radius_cm=RADIUS,
                            cycle_s=CYCLE_S)  # fmt: skip


def _seconds_through(loop: ClosedLoopTurn, start: float, end: float) -> float:
    """Seconds the phase takes from ``start`` to ``end`` cycles relative to the window's
    start, the cap held still and every tip but the little finger touching it."""
    dt, t = 0.002, 0.0
    # the unwrapped phase of the next window's start
    base = math.floor(loop.phase) + loop.w_start + (1.0 if loop.phase % 1.0 > loop.w_start else 0.0)
    entered = None
    q = loop.plan.posture(loop.phase, RADIUS)
    while loop.phase < base + end:
        t += dt
        loop.step(t, q, 0.0, ALL)
        if entered is None and loop.phase >= base + start:
            entered = t
        assert t < 10 * CYCLE_S, "the phase stopped"
    return t - entered


@pytest.mark.parametrize("land_speed", [0.3, 1.0])
def test_the_phase_slows_to_land_speed_around_the_window_start(
    closed_loop_turn, land_speed: float
) -> None:
    config = ClosedLoopConfig(land_speed=land_speed, guard_deg=math.inf)
    span = config.land_before + config.land_after
    landing = _seconds_through(_loop(closed_loop_turn, config, 0.1), -config.land_before + 0.005,
                               config.land_after - 0.005)  # fmt: skip
    assert landing == pytest.approx((span - 0.01) * CYCLE_S / land_speed, rel=0.03)
    # before the landing the phase runs at its own speed
    free = _seconds_through(_loop(closed_loop_turn, config, 0.2), -0.19, -0.09)
    assert free == pytest.approx(0.1 * CYCLE_S, rel=0.03)


def test_the_landing_settings_are_checked() -> None:
    assert ClosedLoopConfig().land_speed == 0.3  # on by default since the tenth round
    for text, field in (('{"land_speed": 0}', "land_speed"), ('{"land_before": -0.1}', "land_before"),
                        ('{"land_after": 0.6}', "land_after")):  # fmt: skip
        with pytest.raises(InputError, match=field):
            config_from_json(text)
    with pytest.raises(ValueError, match="land_speed"):
        ClosedLoopConfig(land_speed=-1.0)
