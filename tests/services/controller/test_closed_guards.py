"""The closed loop's second-round mechanisms (docs/controller.md, "Closed loop"): the
backward guard (off until the tenth round, on at 4 deg since, with the landing of
test_closed_landing.py), localising the cap at the grasp (on
since the third round, with the circle fit of test_closed_force.py; here each tip's rim
offset, ``localise_circle`` off) and freezing the touching tips in the grasp (on). Each is
checked to do what it says, on the suite's real manifold and the hand's real kinematics /
physics."""

from __future__ import annotations

import math

import numpy as np

from services.controller import cap
from services.controller.closed_loop import ClosedLoopConfig, _release_ik, spare_thumb
from shared.capturn import CapTurnCycle
from shared.scene import CAP_CENTRE
from tests.services.controller import contacts

RADIUS = 2.5
SEED_CREEP = 34  # the thumb meets the off-centre cap first
ALL = contacts.touching("th", "ff", "mf", "rf")


def _axis_mm(q: np.ndarray) -> dict[str, float]:
    tips = _release_ik().tip_positions(q)
    return {k: 1000 * float(np.linalg.norm(tips[k][:2] - CAP_CENTRE[:2])) for k in ALL if ALL[k]}


def test_the_guard_lifts_the_tips_off_and_stands_still_while_the_cap_falls(
    closed_loop_turn,
) -> None:
    config = ClosedLoopConfig(guard_deg=2.0, guard_resume_end=False, guard_predict_s=0.0)
    loop = closed_loop_turn(config, radius_cm=RADIUS)
    dt, t = 0.002, 0.0
    q = loop.plan.posture(loop.phase, RADIUS)  # the measured posture: on the manifold
    for _ in range(20):  # the cap at its best: the cycle goes on
        t += dt
        loop.step(t, q, 0.0, ALL)
    assert loop.guards == 0 and loop.phase > loop.phase0
    # the cap falls 3 deg over 60 ms: past 2 deg the guard fires
    for k in range(30):
        t += dt
        q_cmd, phase, _ = loop.step(t, q, -math.radians(0.1 * (k + 1)), ALL)
    assert loop.guards == 1 and loop.reset_tracking  # the pressing offset goes
    held_at = phase
    # it lifts every tip off the cap (out from the axis) and holds, time standing still
    for _ in range(int(0.5 * config.guard_min_s / dt)):  # past the lift, within the hold
        t += dt
        q_cmd, phase, _ = loop.step(t, q, -math.radians(3.0), ALL)
        assert phase == held_at
    before, after = _axis_mm(q), _axis_mm(q_cmd)
    for tip in before:
        assert after[tip] - before[tip] > 0.5 * config.release_out_mm, (tip, before, after)
    # the cap has stopped: the cycle goes on, and the guard is re-armed below the cap
    for _ in range(int(config.guard_min_s / dt)):
        t += dt
        _, phase, _ = loop.step(t, q, -math.radians(3.0), ALL)
    assert phase > held_at and loop.guards == 1


def test_the_guard_fires_on_where_a_fast_falling_cap_is_heading(closed_loop_turn) -> None:
    """The cap falling at 60 deg/s: with ``guard_predict_s`` (0.06 s: 3.6 deg ahead) the
    guard fires about a degree below the cap's best; without, only once it is ``guard_deg``
    (4) below. A cap creeping 3 deg back at 5 deg/s does not fire it."""
    fired_at = {}
    for predict in (0.06, 0.0):
        loop = closed_loop_turn(ClosedLoopConfig(guard_predict_s=predict), radius_cm=RADIUS)
        q = loop.plan.posture(loop.phase, RADIUS)
        dt, t, cap_deg = 0.002, 0.0, 0.0
        loop.step(t, q, 0.0, ALL)
        while loop.guards == 0 and cap_deg > -10:
            t += dt
            cap_deg -= 60.0 * dt
            loop.step(t, q, math.radians(cap_deg), ALL)
        fired_at[predict] = -cap_deg
    assert 0.4 < fired_at[0.06] < 1.5 and 4.0 <= fired_at[0.0] < 4.3, fired_at
    loop = closed_loop_turn(ClosedLoopConfig(), radius_cm=RADIUS)
    q = loop.plan.posture(loop.phase, RADIUS)
    loop.step(0.0, q, 0.0, ALL)
    for k in range(1, 400):
        loop.step(0.002 * k, q, -math.radians(min(3.0, 0.01 * k)), ALL)
    assert loop.guards == 0


def test_localising_shifts_every_fingertip_by_the_offset_the_rim_implies(
    closed_loop_turn,
) -> None:
    """On a demonstrator posture squeezing a centred 2.5 cm cap, the touching tips put the
    cap within a millimetre of its nominal centre, and the posture shift moves every
    fingertip by that estimate."""
    q = CapTurnCycle(cap_radius_cm=RADIUS).posture_at(0.5)
    config = ClosedLoopConfig(localise_circle=False, localise_spare_thumb=False)
    loop = closed_loop_turn(config, radius_cm=RADIUS)
    loop._localise(q, ALL)
    offset = loop.centre[:2] - CAP_CENTRE[:2]
    assert np.linalg.norm(offset) < 0.001, offset
    assert loop._shift_q is not None
    ik = _release_ik()
    before, after = ik.tip_positions(q), ik.tip_positions(q + loop._shift_q)
    for k in ("th", "ff", "mf", "rf"):
        assert np.linalg.norm(after[k][:2] - before[k][:2] - offset) < 3e-4, k


def test_localising_a_cap_off_away_from_the_thumb_does_not_move_the_thumb_in(
    closed_loop_turn,
) -> None:
    """The tips at the rim of a 2.5 cm cap, then all 2.5 mm off from the thumb's side (the
    fingers' way, by IK): the circle through them moves by that, every finger follows the
    estimate's part across the thumb's direction, and the thumb does not move in towards
    the cap (with ``localise_spare_thumb`` off it does, by more than 2 mm)."""
    ik = _release_ik()
    q0 = CapTurnCycle(cap_radius_cm=RADIUS).posture_at(0.2)  # at the rim: room to move
    tips = {k: v for k, v in ik.tip_positions(q0).items() if k in ALL and ALL[k]}
    u = tips["th"][:2] - CAP_CENTRE[:2]
    u /= np.linalg.norm(u)
    d = -0.0025 * u
    q = ik.solve({k: p + np.array([d[0], d[1], 0.0]) for k, p in tips.items()}, q0,
                 iterations=60)  # fmt: skip
    thumb_in = {}
    for spare in (True, False):
        found = []
        for posture in (q0, q):
            loop = closed_loop_turn(ClosedLoopConfig(localise_spare_thumb=spare),
                                    radius_cm=RADIUS)  # fmt: skip
            loop._localise(posture, ALL)
            found.append(loop.centre[:2] - CAP_CENTRE[:2])
        assert np.linalg.norm(found[1] - found[0] - d) < 5e-4, (found, d)
        before, after = ik.tip_positions(q), ik.tip_positions(q + loop._shift_q)
        moved = {k: after[k][:2] - before[k][:2] for k in tips}
        thumb_in[spare] = -float(moved["th"] @ u)
        expected = spare_thumb(found[1], u) if spare else found[1]
        for k in ("ff", "mf", "rf"):
            assert np.linalg.norm(moved[k] - expected) < 3e-4, (k, moved[k], expected)
    assert abs(thumb_in[True]) < 3e-4 and thumb_in[False] > 2e-3, thumb_in


def test_sparing_the_thumb_keeps_an_offset_towards_it_and_the_part_across() -> None:
    u = np.array([-0.8, 0.6])
    towards, across = 0.002 * u, 0.002 * np.array([0.6, 0.8])
    assert np.allclose(spare_thumb(towards + across, u), towards + across)
    assert np.allclose(spare_thumb(-towards + across, u), across)
    assert np.allclose(spare_thumb(-towards, 3.0 * u), 0.0)
    assert np.allclose(spare_thumb(across, np.zeros(2)), across)  # no thumb direction


def test_freezing_the_touching_tips_bounds_the_grasp_s_creep(
    structured_manifold, default_dataset
) -> None:
    """A scene whose thumb meets the off-centre cap first (seed 34: bottle 1 mm off, r 2.54):
    closing on, it winds the cap back; frozen once the cap is 0.5 deg back (the default) it
    goes back less."""
    demonstrated = cap.demonstrated_degrees(default_dataset)
    settings = cap.TrialSettings(perturb="default", cycles=1, demonstrated=demonstrated)
    outcome = {}
    for name, config in (("free", ClosedLoopConfig(grasp_freeze_deg=math.inf)),
                         ("frozen", ClosedLoopConfig())):  # fmt: skip
        backend = cap.InProcess({"structured": structured_manifold}, closed=config)
        outcome[name] = cap.run_trial(backend, SEED_CREEP, "structured-closed", settings)
    assert all(t.error is None for t in outcome.values())
    assert outcome["frozen"].max_backward_deg < outcome["free"].max_backward_deg, outcome
