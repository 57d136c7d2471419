"""The closed loop's fourth- and fifth-round mechanisms (docs/controller.md, "Fourth round",
"Fifth round"): the grasp's hold ending once the squeeze winds the cap back, frozen tips
that came off the cap closing on, the force limit giving way in the command, and the turn
radius beyond the trained border bounded. Each is checked to do what it says: on hand
states built here, and on a seeded, perturbed in-process trial with the suite's real
manifold and physics."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from services.controller import cap
from services.controller.closed_loop import ClosedLoopConfig
from services.controller.grasp_phases import find_grasp_phases
from services.controller.local import LocalHandLink
from services.controller.runner import TurnRunner, grasp_hold_fall
from services.controller.settings import ControllerSettings
from shared import scene as sc
from shared.hand_model import finger_joints, wrist_joints
from shared.messages.physics import FingertipContact, HandState
from shared.tasks.cap_turning import draw_perturbation

SEED_HOLD = 32  # r 1.73 cm, bottle (2.6, 2.8) mm off: the hold's squeeze winds it back
SEED_SMALL = 7  # r 1.42 cm, below the trained radii: the grasp closes at an extrapolated one
WRIST = wrist_joints()


def _state(t: float, q: np.ndarray, forces: dict[str, float], cap_deg: float = 0.0) -> HandState:
    return HandState(
        t=t, q=list(q), cap_angle=math.radians(cap_deg), cap_velocity=0.0,
        contacts={k: FingertipContact(touching=f > 0, force=f) for k, f in forces.items()},
    )  # fmt: skip


def _hold_fall(manifold, seed: int, config: ClosedLoopConfig, tmp_path) -> tuple[float, float]:
    """(deg the cap fell below where it was when the grasp's hold began, the hold's s)."""
    link = LocalHandLink(sc.SceneParams(**draw_perturbation(seed, "default")))
    phases = find_grasp_phases(manifold)
    path = tmp_path / f"turn-{seed}.csv"
    TurnRunner(link, ControllerSettings(), closed=config).run(
        manifold, name="structured", version=None, periodic=manifold.is_periodic,
        phase_pre=phases.pre, phase_contact=phases.contact, radius_range=manifold.radius_range,
        cycles=1, closed_loop=True, telemetry_path=path,
    )  # fmt: skip
    with path.open() as f:
        return grasp_hold_fall(list(csv.DictReader(f)))


def test_the_hold_ends_once_the_squeeze_winds_the_cap_back(structured_manifold, tmp_path):
    fall, held = _hold_fall(structured_manifold, SEED_HOLD, ClosedLoopConfig(), tmp_path)
    free, full = _hold_fall(structured_manifold, SEED_HOLD,
                            ClosedLoopConfig(hold_back_deg=math.inf), tmp_path)  # fmt: skip
    assert free > 5.0 and full > ControllerSettings().settle_s - 0.05  # without: 8-9 deg
    assert fall < ClosedLoopConfig().hold_back_deg + 0.2, fall  # with: ends at the line
    assert held < full


def test_a_frozen_tip_off_the_cap_closes_on_from_where_it_is() -> None:
    turn = TurnRunner(None, ControllerSettings(), closed=ClosedLoopConfig())
    th = finger_joints("th")
    measured = np.full(24, 0.3)
    command = np.full(24, 0.5)
    frozen: dict[int, float] = {}
    # the cap 3 deg back with the thumb on it: the thumb freezes where it is
    touch = {"th": 1.0, "ff": 0.0, "mf": 0.0, "rf": 0.0, "lf": 0.0}
    q = turn._freeze_touching(command, _state(0.0, measured, touch), math.radians(3), frozen)
    assert np.allclose(q[th], 0.3) and np.allclose(np.delete(q, th), 0.5)
    # still on it: held, though the closing command moves on
    q = turn._freeze_touching(
        command + 0.1, _state(0.004, measured, touch), math.radians(3), frozen
    )
    assert np.allclose(q[th], 0.3)
    # off it: it moves by the command's own increments from there (no jump to the command)
    off = dict(touch, th=0.0)
    q = turn._freeze_touching(command + 0.15, _state(0.008, measured, off), math.radians(3), frozen)
    assert np.allclose(q[th], 0.35)
    q = turn._freeze_touching(command + 0.25, _state(0.012, measured, off), math.radians(3), frozen)
    assert np.allclose(q[th], 0.45)
    assert np.allclose(q[WRIST], command[WRIST] + 0.25)  # the wrist is not held (default)


def test_the_force_limit_gives_way_towards_where_the_tip_is() -> None:
    turn = TurnRunner(None, ControllerSettings(), closed=ClosedLoopConfig())
    th = finger_joints("th")
    desired = np.full(24, 0.6)
    measured = np.full(24, 0.4)  # the cap holds every tip 0.2 rad short of the manifold
    pressing = {"th": 12.0, "ff": 1.0, "mf": 1.0, "rf": 1.0, "lf": 0.0}
    for k in range(250):  # 1 s of 4 ms states: many time constants
        turn._limit_force(_state(1.0 + 0.004 * k, measured, pressing), desired)
    command = turn._tracker.command(2.0, desired, measured) + turn._yield
    assert np.allclose(command[th], measured[th], atol=0.01)  # the thumb stops pushing
    assert np.allclose(np.delete(turn._yield, th), 0.0)  # the fingers under it press on
    light = dict(pressing, th=2.0)
    for k in range(250):  # pressing less: the give goes again, as fast
        turn._limit_force(_state(2.0 + 0.004 * k, measured, light), desired)
    assert np.allclose(turn._yield, 0.0, atol=1e-4)
    small = TurnRunner(None, ControllerSettings(), closed=ClosedLoopConfig())
    for k in range(25):  # a turn below force_yield_min_cm: the offset decays, no give
        small._limit_force(_state(1.0 + 0.004 * k, measured, pressing), desired, give=False)
    assert np.allclose(small._yield, 0.0)


def test_beyond_the_border_the_turn_radius_goes_at_most_extrapolate_max_cm_out(
    structured_manifold,
) -> None:
    scene = draw_perturbation(SEED_SMALL, "default")
    r_lo = structured_manifold.radius_range[0]
    reach = ClosedLoopConfig().extrapolate_max_cm
    turned = {}
    for name, config in (("free", ClosedLoopConfig(extrapolate_max_cm=math.inf)),
                         ("bounded", ClosedLoopConfig())):  # fmt: skip
        backend = cap.InProcess({"structured": structured_manifold}, closed=config)
        turned[name] = backend.turn(scene, "structured-closed", cycles=1)
    assert turned["free"]["estimated_radius_cm"] == pytest.approx(r_lo)  # "this far or beyond"
    assert turned["free"]["turn_radius_cm"] < r_lo - reach  # the grasp closed deeper than that
    assert turned["bounded"]["turn_radius_cm"] == pytest.approx(r_lo - reach)


SEED_UNFREEZE = 230  # r 2.93 cm, bottle (-2.3, -2.4) mm off: tips frozen in the grasp


def test_the_frozen_tips_blend_onto_the_grip_s_command() -> None:
    turn = TurnRunner(None, ControllerSettings(), closed=ClosedLoopConfig(grasp_unfreeze_s=0.3))
    th = finger_joints("th")
    command = np.full(24, 0.5)
    frozen = {j: 0.2 for j in th}
    start = turn._unfreeze(command, frozen, 0.0)
    assert np.allclose(start[th], 0.2) and np.allclose(np.delete(start, th), 0.5)
    assert np.allclose(turn._unfreeze(command, frozen, 0.1)[th], 0.3)  # a third of the way
    assert np.allclose(turn._unfreeze(command, frozen, 0.3), command)
    assert np.allclose(command, 0.5)  # the command itself is not changed
    at_once = TurnRunner(None, ControllerSettings(), closed=ClosedLoopConfig(grasp_unfreeze_s=0))
    assert np.allclose(at_once._unfreeze(command, frozen, 0.0), command)
    with pytest.raises(ValueError, match="grasp_unfreeze_s"):
        ClosedLoopConfig(grasp_unfreeze_s=-0.1)


def test_blending_the_unfreeze_keeps_the_squeeze_from_winding_the_cap_back(closed_trial) -> None:
    """Let go at once, the tips frozen in the grasp jump to the grip's command and the cap
    goes 5.5 deg back; blended over 0.3 s (the default), 2.7 deg."""
    back = {}
    for name, config in (("at once", ClosedLoopConfig(grasp_unfreeze_s=0.0)),
                         ("blended", ClosedLoopConfig())):  # fmt: skip
        trial = closed_trial(SEED_UNFREEZE, config)
        assert trial.error is None
        back[name] = trial.max_backward_deg
    assert back["at once"] > 5.0 and back["blended"] < 4.0, back
