"""The closed loop's Cartesian release on a seeded, perturbed in-process trial: while the
fingertips lift radially off the cap (phase standing still) the cap goes back by less
than the success rule's 5 deg."""

from __future__ import annotations

import functools
import math
from types import SimpleNamespace

import numpy as np

from services.controller import cap, closed_loop, runner
from shared.capturn import CapTurnCycle
from shared.scene import CAP_CENTRE
from shared.tasks.cap_turning import draw_perturbation
from tests.services.controller import contacts

SEED = 6  # a perturbed scene (bottle offset, friction, resistance, noise, latency)


class _Recording(closed_loop.ClosedLoopTurn):
    """The closed loop, noting the cap angle of every state fed to it."""

    log: list[tuple[float, float, bool]]  # (t, cap angle, lifting off)

    def step(self, t, q, cap_angle, touching):
        out = super().step(t, q, cap_angle, touching)
        lifting = self._lift_off is not None and t < self._lift_off[0] + self.config.release_ik_s
        type(self).log.append((t, cap_angle, lifting))
        return out


def _trial(monkeypatch, manifold, dataset, config: closed_loop.ClosedLoopConfig):
    _Recording.log = []
    monkeypatch.setattr(runner, "ClosedLoopTurn", functools.partial(_Recording, config=config))
    settings = cap.TrialSettings(perturb="default", cycles=2,
                                 demonstrated=cap.demonstrated_degrees(dataset))  # fmt: skip
    trial = cap.run_trial(cap.InProcess({"structured": manifold}), SEED, "structured-closed",
                          settings)  # fmt: skip
    return trial, list(_Recording.log)


def _lift_drops(log) -> list[float]:
    """The cap's largest fall below its start [deg] in each lift-off span."""
    drops, span = [], []
    for _, angle, lifting in [*log, (0.0, 0.0, False)]:
        if lifting:
            span.append(angle)
        elif span:
            a = np.degrees(span)
            drops.append(float(a[0] - a.min()))
            span = []
    return drops


def test_the_release_lifts_off_without_turning_the_cap_back(
    monkeypatch, structured_manifold, default_dataset
) -> None:
    assert draw_perturbation(SEED, "default")["bottle_x_mm"] != 0.0
    config = closed_loop.ClosedLoopConfig()
    assert config.release_ik  # the default
    trial, log = _trial(monkeypatch, structured_manifold, default_dataset, config)
    assert trial.error is None
    drops = _lift_drops(log)
    assert len(drops) >= 2  # one release per contact window
    # Under the success rule's 5 deg: measured here [0.2, 0.0, 0.0].
    assert max(drops) < 5.0, drops
    # Not asserted: the trial's net rotation. On this scene (r = 1.41 cm, below the
    # trained range; bottle 2 mm off) the cap turns +46.6 and +24.2 deg, but 9.9 deg back
    # at the first window's start (the fourth round's defaults: 73.7 deg *back* in all),
    # not at the lift-offs; the small caps are issue 15's open failure
    # (docs/controller.md), not the release's.


def test_the_lift_off_posture_moves_the_tips_out_and_up() -> None:
    """On a demonstrator posture squeezing a 2.5 cm cap, with the bottle 3 mm off: every
    tip leaves along the radius from the cap's centre (corrected by the touching tips)."""
    config = closed_loop.ClosedLoopConfig()
    q = CapTurnCycle(cap_radius_cm=2.5).posture_at(0.5)
    turn = SimpleNamespace(config=config, radius_cm=2.5)
    touching = contacts.touching("th", "ff", "mf", "rf")
    lifted = closed_loop.ClosedLoopTurn._lifted(turn, q, touching)
    ik = closed_loop._release_ik()
    before, after = ik.tip_positions(q), ik.tip_positions(lifted)
    for tip in ("th", "ff", "mf", "rf"):
        d0, d1 = before[tip][:2] - CAP_CENTRE[:2], after[tip][:2] - CAP_CENTRE[:2]
        out_mm = 1000 * (np.linalg.norm(d1) - np.linalg.norm(d0))
        turned = math.degrees(math.atan2(d0[0] * d1[1] - d0[1] * d1[0], d0 @ d1))
        assert out_mm > 0.6 * config.release_out_mm, (tip, out_mm)
        assert abs(turned) < 3.0, (tip, turned)
        assert 1000 * (after[tip][2] - before[tip][2]) > 0.5 * config.release_up_mm
