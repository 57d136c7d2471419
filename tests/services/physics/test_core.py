"""The simulation and the service logic, without Zenoh."""

from __future__ import annotations

import json

import numpy as np
import pytest

from services.physics.core import PhysicsCore
from services.physics.settings import PhysicsSettings
from shared import hand_model as hm
from shared import scene as sc
from shared.capturn import CapTurnCycle
from shared.messages import (
    HandState,
    PhysicsEvent,
    PhysicsInfo,
    RequestError,
    SceneDescription,
    StepReply,
    encode_joints,
)
from shared.sim import HandSim


def _core(**settings: object) -> tuple[PhysicsCore, list[bytes], list[PhysicsEvent]]:
    states: list[bytes] = []
    events: list[PhysicsEvent] = []
    core = PhysicsCore(
        PhysicsSettings(clock="lockstep", **settings),
        publish_state=lambda b, _attachment: states.append(b),
        publish_event=lambda b: events.append(PhysicsEvent.decode(b)),
    )
    return core, states, events


def _step(core: PhysicsCore, targets: np.ndarray, n_steps: int = 2) -> StepReply:
    payload = json.dumps({"targets": np.asarray(targets).tolist(), "n_steps": n_steps})
    return StepReply.decode(core.handle_step(payload.encode()))


def test_state_has_the_documented_fields() -> None:
    sim = HandSim()
    sim.step(5)
    state = HandState.model_validate(sim.state().model_dump())  # validates the constructed model
    assert state.t == pytest.approx(0.01)
    assert len(state.q) == 24
    assert set(state.contacts) == set(hm.FINGERTIPS)
    assert not any(state.touching().values())


def test_lockstep_is_deterministic() -> None:
    grasp = CapTurnCycle(cap_radius_cm=2.5).closing_grasp(rate_hz=250, duration_s=0.5)
    runs = []
    for _ in range(2):
        core, _, _ = _core()
        core.handle_reset(b'{"cap_radius_cm": 2.5, "seed": 3}')
        runs.append(_step(core, grasp).states[-1])
    assert runs[0] == runs[1]


def test_scripted_cycle_turns_the_cap_forward() -> None:
    core, states, _ = _core()
    core.handle_reset(b'{"cap_radius_cm": 2.5}')
    _, q = CapTurnCycle(cap_radius_cm=2.5).postures(rate_hz=250, n_cycles=2)
    reply = _step(core, q)
    touched = {tip for s in reply.states for tip, c in s.contacts.items() if c.touching}
    assert {"ff", "mf", "th"} <= touched
    assert max(s.contacts["th"].force for s in reply.states) > 0.1
    assert reply.states[-1].cap_angle > np.radians(5)
    assert len(states) == 1  # lockstep publishes the state after each request


def test_reset_replies_with_the_scene_and_names_bad_fields() -> None:
    core, _, events = _core()
    desc = SceneDescription.decode(core.handle_reset(b'{"cap_radius_cm": 3.0, "damping": 0.01}'))
    assert desc.cap_radius_cm == 3.0
    assert desc.damping == 0.01
    assert desc.t == 0.0
    assert events[-1].event == "reset"
    for payload, field in [
        (b'{"cap_radius_cm": 4.5}', "cap_radius_cm"),
        (b'{"cap_radius_cm": 0.5}', "cap_radius_cm"),
        (b'{"friction_torque": -1}', "friction_torque"),
        (b'{"seed": "x"}', "seed"),
        (b'{"radius": 2}', "radius"),
    ]:
        with pytest.raises(RequestError) as info:
            core.handle_reset(payload)
        assert info.value.field == field
    with pytest.raises(RequestError, match="JSON"):
        core.handle_reset(b"\x00\xff")


def test_bad_targets_are_counted_and_the_last_good_one_stays() -> None:
    core, _, _ = _core()
    good = sc.open_posture()
    good[hm.joint_index("FFJ2")] = 0.7
    assert core.on_target(encode_joints(good))
    rng = np.random.default_rng(7)
    bad = [
        encode_joints(good)[:-8],
        np.full(24, np.nan).tobytes(),
        b'"a json string"',
        b'{"q": [1, 2, 3]}',
        rng.bytes(192),
        rng.bytes(191),
    ]
    for payload in bad:
        assert not core.on_target(payload)
    _step(core, np.empty((0, 24)))
    info = PhysicsInfo.decode(core.handle_info())
    assert info.rejected_targets == len(bad)
    np.testing.assert_allclose(info.target, hm.clamp_to_ranges(good))
    assert core.on_target(json.dumps({"q": good.tolist()}).encode())  # the JSON form works


def test_step_refuses_out_of_range_targets_with_the_index() -> None:
    core, _, _ = _core()
    q = np.zeros((2, 24))
    q[1, 0] = 9.0
    with pytest.raises(RequestError) as info:
        _step(core, q)
    assert info.value.field == "targets.1"


def test_blowup_resets_the_scene_and_reports_an_event() -> None:
    core, _, events = _core()
    _step(core, np.zeros((3, 24)))
    core.sim.data.qvel[:] = np.nan
    reply = _step(core, np.zeros((1, 24)))
    assert reply.blowup
    assert core.blowups == 1
    assert events[-1].event == "blowup"
    assert np.all(np.isfinite(reply.states[-1].q))
    assert _step(core, np.zeros((1, 24))).states[-1].t > 0  # keeps running


def test_watchdog_holds_the_posture() -> None:
    core, _, events = _core(watchdog_s=0.05)
    q = sc.open_posture()
    q[hm.joint_index("MFJ2")] = 1.0
    core.on_target(encode_joints(q))
    core.tick()
    core._last_target_wall -= 1.0  # pretend a second passed without targets
    core.tick()
    assert events[-1].event == "watchdog"
    np.testing.assert_allclose(core.sim.target, hm.couple_distal(core.sim.posture()), atol=0.05)
    core.on_target(encode_joints(q))
    core.tick()
    assert events[-1].event == "resumed"
    np.testing.assert_allclose(core.sim.target, q)


def test_clock_meter_measures_across_a_reset() -> None:
    from services.physics.core import ClockMeter

    meter = ClockMeter(window_wall=100.0, window_sim=5.0)
    meter.rebase(sim_before=7.0, sim_after=0.0)  # 2 s simulated, then a reset to 0
    meter.roll(now=101.5, sim_t=1.0)  # and 1 s more, in 1.5 s of wall time
    assert meter.achieved_speed == pytest.approx(2.0)


def test_reset_keeps_the_reported_speed_positive() -> None:
    core, _, _ = _core()
    core.meter.window_sim = core.sim.time
    for _ in range(50):
        core.tick()
    core.handle_reset(b'{"cap_radius_cm": 2.0}')
    core.meter.roll(core.meter.window_wall + 1.0, core.sim.time)
    assert core.meter.achieved_speed > 0
