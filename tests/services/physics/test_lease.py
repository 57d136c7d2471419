"""The hand's lease and the step fast path, in the physics logic (no Zenoh)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest

from services.physics.core import PhysicsCore
from services.physics.lease import HandBusy, LeaseBook
from services.physics.settings import PhysicsSettings
from shared.capturn import CapTurnCycle
from shared.messages import PhysicsEvent, RequestError, StepReply, encode_joints
from shared.messages.physics import (
    LeaseInfo,
    LeaseRequest,
    decode_states,
    encode_step_request,
)


class FakeClock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _core(**settings: object) -> tuple[PhysicsCore, list[PhysicsEvent]]:
    events: list[PhysicsEvent] = []
    core = PhysicsCore(
        PhysicsSettings(**settings),
        publish_event=lambda b: events.append(PhysicsEvent.decode(b)),
    )
    return core, events


def _lease(core: PhysicsCore, **fields: object) -> LeaseInfo:
    return LeaseInfo.decode(core.handle_lease(LeaseRequest(**fields).encode()))


def _step(core: PhysicsCore, targets: np.ndarray, lease: str | None = None, **fields) -> StepReply:
    payload = json.dumps({"targets": np.asarray(targets).tolist(), "n_steps": 2, **fields})
    return StepReply.decode(core.handle_step(payload.encode(), lease))


def test_one_holder_at_a_time_and_the_lease_lapses() -> None:
    clock = FakeClock()
    book = LeaseBook(clock)
    a = book.handle(LeaseRequest(op="acquire", holder="controller", ttl_s=2.0))
    assert a.token and a.holder == "controller"
    with pytest.raises(HandBusy, match="hand busy, held by controller"):
        book.handle(LeaseRequest(op="acquire", holder="datasource"))
    with pytest.raises(HandBusy, match="held by controller"):
        book.check(None)
    book.check(a.token)  # the holder passes, and renews
    clock.now += 1.5
    book.check(a.token)
    clock.now += 1.5  # 1.5 s after the last renewal: still held
    assert not book.allows("someone-else")
    clock.now += 0.6  # 2.1 s: lapsed
    b = book.handle(LeaseRequest(op="acquire", holder="datasource"))
    assert b.token != a.token
    with pytest.raises(HandBusy, match="held by datasource"):
        book.handle(LeaseRequest(op="renew", holder="controller", token=a.token))
    book.handle(LeaseRequest(op="release", holder="datasource", token=b.token))
    assert book.current() is None
    book.check(None)  # nobody holds it: anyone may drive


def test_lease_requests_name_bad_fields() -> None:
    with pytest.raises(RequestError) as info:
        LeaseRequest.parse(b'{"op": "steal", "holder": "x"}')
    assert info.value.field == "op"
    with pytest.raises(RequestError, match="token"):
        LeaseRequest.parse(b'{"op": "renew", "holder": "x"}')
    with pytest.raises(RequestError) as info:
        LeaseRequest.parse(b'{"op": "acquire", "holder": "x", "ttl_s": 1e9}')
    assert info.value.field == "ttl_s"


def test_others_are_refused_and_their_targets_are_counted_drops() -> None:
    core, events = _core(clock="lockstep")
    held = _lease(core, op="acquire", holder="controller")
    with pytest.raises(HandBusy, match="hand busy, held by controller"):
        core.handle_reset(b'{"cap_radius_cm": 2.0}')
    with pytest.raises(HandBusy, match="held by controller"):
        _step(core, np.zeros((1, 24)))
    q = np.zeros(24)
    assert not core.on_target(encode_joints(q))  # no token
    assert not core.on_target(encode_joints(q), lease="forged")
    assert core.on_target(encode_joints(q), lease=held.token)
    info = core.info()
    assert info.foreign_targets == 2 and info.refused_requests == 2
    assert info.lease is not None and info.lease.holder == "controller"
    assert info.lease.token is None  # the token is told to its holder only
    core.handle_reset(b'{"cap_radius_cm": 2.0}', held.token)
    _step(core, np.zeros((1, 24)), held.token)
    _lease(core, op="release", holder="controller", token=held.token)
    assert core.info().lease is None
    core.handle_reset(b"{}")  # free again
    assert [e.detail["what"] for e in events if e.event == "lease"] == ["granted", "released"]


def test_a_lockstep_lease_holds_the_real_time_clock() -> None:
    core, _ = _core(clock="realtime", speed=20.0, watchdog_s=0.0)
    stop = threading.Event()
    loop = threading.Thread(target=core.run_realtime, args=(stop,), daemon=True)
    loop.start()
    try:
        deadline = 30.0
        assert _wait(lambda: core.sim.time > 0.05, deadline)
        held = _lease(core, op="acquire", holder="datasource", lockstep=True)
        core.handle_reset(b'{"seed": 1}', held.token)
        first = _step(core, np.zeros((0, 24)), held.token, n_steps=0).states[0]
        # the real-time loop is idle: a second look, after it had time to tick, is the same
        assert not _wait(lambda: core.sim.time != first.t, 0.3)
        assert _step(core, np.zeros((0, 24)), held.token, n_steps=0).states[0] == first
        _lease(core, op="release", holder="datasource", token=held.token)
        assert _wait(lambda: core.sim.time > first.t + 0.05, deadline)  # runs again
    finally:
        stop.set()
        loop.join(timeout=5)


def _wait(cond, timeout_s: float) -> bool:
    done = threading.Event()
    for _ in range(int(timeout_s / 0.01)):
        if cond():
            return True
        done.wait(0.01)
    return cond()


def test_sampled_binary_steps_give_the_states_of_the_full_json_reply() -> None:
    _, plan = CapTurnCycle(cap_radius_cm=2.5).postures(rate_hz=250, n_cycles=1)
    plan = plan[:200]
    full, _ = _core(clock="lockstep")
    fast, _ = _core(clock="lockstep")
    for core in (full, fast):
        core.handle_reset(b'{"seed": 4}')
    every = _step(full, plan).states
    sample = [0, 17, 100, 199]
    reply = decode_states(
        fast.handle_step(encode_step_request(plan, n_steps=2, sample=sample, encoding="binary"))
    )
    assert reply.index == sample and not reply.blowup
    assert [s.model_dump() for s in reply.states] == [every[i].model_dump() for i in sample]
    assert fast.sim.data.qpos.tobytes() == full.sim.data.qpos.tobytes()


def test_bad_binary_step_requests_name_the_field() -> None:
    core, _ = _core(clock="lockstep")
    good = encode_step_request(np.zeros((3, 24)), n_steps=2)
    for payload, field in (
        (good[:-8], "frame"),  # truncated body
        (b"MMF1" + b"\xff" * 8, "frame"),
        (encode_step_request(np.zeros((3, 23)), n_steps=2), "targets"),
        (encode_step_request(np.full((2, 24), np.nan), n_steps=2), "targets.0"),
        (encode_step_request(np.zeros((3, 24)), n_steps=2, sample=[0, 5]), "sample"),
        (encode_step_request(np.zeros((3, 24)), n_steps=-1), "n_steps"),
    ):
        with pytest.raises(RequestError) as info:
            core.handle_step(payload)
        assert info.value.field == field, (field, str(info.value))
    q = np.zeros((2, 24))
    q[1, 3] = 9.0
    with pytest.raises(RequestError) as info:
        core.handle_step(encode_step_request(q, n_steps=2))
    assert info.value.field == "targets.1"
    assert decode_states(core.handle_step(encode_step_request(np.zeros((3, 24)), n_steps=2,
                                                              encoding="binary"))).states  # fmt: skip
