"""The physics service end to end: a real router, a real subprocess, a Zenoh client only.

Nothing of ``services.physics`` is imported here: the test talks to
``python -m services.physics`` through the bus, as any other client would.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import zenoh

from shared import bus, keys
from shared.capturn import CapTurnCycle
from shared.hand_model import JOINT_NAMES, clamp_to_ranges
from shared.messages import (
    HandState,
    PhysicsEvent,
    PhysicsInfo,
    ResetRequest,
    SceneDescription,
    StepReply,
    encode_joints,
)
from shared.physics_client import PhysicsClient
from shared.settings import BusSettings
from shared.util import rss_mb
from tests.shared.test_render import hand_pixel_fraction
from tests.utils import Proc, python_module

pytestmark = pytest.mark.slow

SAFETY_S = 30.0  # only a guard against hanging; nothing asserts on time


def _service(endpoint: str, instance: str, **env: str) -> Proc:
    base = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    base.update({"MM_BUS_CONNECT": endpoint, "MM_BUS_INSTANCE": instance}, **env)
    return python_module("services.physics", env=base)


@pytest.fixture(scope="module")
def session(router_endpoint: str) -> Iterator[zenoh.Session]:
    with bus.open_session(BusSettings(connect=[router_endpoint])) as s:
        yield s


def _start(endpoint: str, instance: str, hand: str, **env: str) -> Iterator[Proc]:
    with _service(endpoint, instance, MM_PHYSICS_HAND=hand, **env) as proc:
        proc.wait_for_line("physics ready", timeout=60)
        yield proc
        assert proc.alive(), f"physics died:\n{proc.output[-3000:]}"
        # Within the launcher's grace period (5 s), else `manifolds up` has to SIGKILL it.
        assert proc.stop(timeout=5) == 0, proc.output[-3000:]


@pytest.fixture(scope="module")
def realtime(router_endpoint: str, session: zenoh.Session) -> Iterator[Proc]:
    yield from _start(
        router_endpoint, "rt", "rh", MM_PHYSICS_SPEED="2", MM_PHYSICS_WATCHDOG_S="0.5"
    )


@pytest.fixture(scope="module")
def lockstep(router_endpoint: str, session: zenoh.Session) -> Iterator[Proc]:
    yield from _start(
        router_endpoint, "ls", "ls", MM_PHYSICS_CLOCK="lockstep", MM_PHYSICS_RENDER_QUEUE="1"
    )


def _json(session: zenoh.Session, key: str, payload: dict | None = None) -> bytes:
    return bus.query(session, key, None if payload is None else json.dumps(payload).encode())


def _info(session: zenoh.Session, hand: str = "rh") -> PhysicsInfo:
    return PhysicsInfo.decode(_json(session, keys.physics_info(hand)))


def test_alive_and_info(realtime: Proc, session: zenoh.Session) -> None:
    assert bus.wait_alive(session, "physics", "rt", timeout_s=10)
    info = _info(session)
    assert info.joint_names == list(JOINT_NAMES)
    assert info.shadow_joint_names[:3] == ["rh_WRJ2", "rh_WRJ1", "rh_FFJ4"]
    assert len(info.shadow_joint_names) == len(info.shadow_joint_signs) == 24
    assert len(info.joint_ranges) == 24
    assert info.timestep == 0.002
    assert info.clock.clock == "realtime"
    assert info.clock.state_rate_hz == pytest.approx(250)


def test_reset_errors_name_the_field(realtime: Proc, session: zenoh.Session) -> None:
    for payload, field in [({"cap_radius_cm": 5.0}, "cap_radius_cm"), ({"seed": -2}, "seed")]:
        with pytest.raises(bus.BusError, match=f"field: {field}"):
            _json(session, keys.physics_reset(), payload)
    with pytest.raises(bus.BusError, match="JSON"):
        bus.query(session, keys.physics_reset(), b"\x00garbage")


def test_grasp_contacts_and_twist_over_the_topics(realtime: Proc, session: zenoh.Session) -> None:
    desc = SceneDescription.decode(_json(session, keys.physics_reset(), {"cap_radius_cm": 2.5}))
    assert desc.cap_radius_cm == 2.5
    cycle = CapTurnCycle(cap_radius_cm=2.5)
    rate = 250.0
    _, plan = cycle.postures(rate_hz=rate, n_cycles=2)
    grasp_end = int(0.40 * len(plan) / 2)  # the closing grasp is phase 0 -> 0.40
    states = session.declare_subscriber(keys.hand_state(), zenoh.handlers.FifoChannel(4096))
    pub = session.declare_publisher(keys.hand_target())
    t0 = None
    touched: set[str] = set()
    cap_at_grasp = None
    last = None
    deadline = time.monotonic() + SAFETY_S
    try:
        while time.monotonic() < deadline:
            sample = states.recv()
            state = HandState.decode(sample.payload.to_bytes())
            t0 = state.t if t0 is None else t0
            i = int((state.t - t0) * rate)  # follow the simulation clock
            if i >= len(plan):
                last = state
                break
            pub.put(encode_joints(plan[i]))
            if i <= grasp_end:
                touched |= {tip for tip, c in state.contacts.items() if c.touching}
                cap_at_grasp = state.cap_angle
    finally:
        states.undeclare()
        pub.undeclare()
    assert last is not None, "the state stream stopped"
    assert {"mf", "th"} <= touched, f"no fingertip contacts during the grasp: {touched}"
    assert last.cap_angle > np.radians(2), (cap_at_grasp, last.cap_angle)


def test_bad_payloads_keep_the_previous_target(realtime: Proc, session: zenoh.Session) -> None:
    good = np.zeros(24)
    good[JOINT_NAMES.index("FFJ2")] = 0.6
    before = _info(session).rejected_targets
    session.put(keys.hand_target(), encode_joints(good))
    _wait(lambda: np.allclose(_info(session).target, clamp_to_ranges(good)))
    rng = np.random.default_rng(11)
    bad = [
        encode_joints(good)[:-8],  # wrong length
        np.full(24, np.nan).tobytes(),  # NaN
        b'"a JSON string"',
        rng.bytes(192),  # random bytes of the right length
        rng.bytes(57),
        b'{"q": [0.1, 0.2]}',
    ]
    for payload in bad:
        session.put(keys.hand_target(), payload)
    _wait(lambda: _info(session).rejected_targets >= before + len(bad))
    info = _info(session)
    assert info.rejected_targets == before + len(bad)
    np.testing.assert_allclose(info.target, clamp_to_ranges(good))
    assert realtime.alive()
    # The JSON form is accepted.
    other = good.copy()
    other[JOINT_NAMES.index("MFJ2")] = 0.4
    session.put(keys.hand_target(), json.dumps({"q": other.tolist()}))
    _wait(lambda: np.allclose(_info(session).target, other))


def test_watchdog_event_when_targets_stop(realtime: Proc, session: zenoh.Session) -> None:
    watchdog = threading.Event()

    def on_event(sample: zenoh.Sample) -> None:
        if PhysicsEvent.decode(sample.payload.to_bytes()).event == "watchdog":
            watchdog.set()

    events = session.declare_subscriber(keys.physics_events(), on_event)
    try:
        session.put(keys.hand_target(), encode_joints(np.zeros(24)))
        assert watchdog.wait(SAFETY_S), "no watchdog event after the targets stopped"
    finally:
        events.undeclare()


def test_lockstep_twist_is_deterministic_and_renders(
    lockstep: Proc, session: zenoh.Session, tmp_path_factory: pytest.TempPathFactory
) -> None:
    cycle = CapTurnCycle(cap_radius_cm=2.5)
    _, plan = cycle.postures(rate_hz=250, n_cycles=2)
    finals = []
    for _ in range(2):
        _json(session, keys.physics_reset("ls"), {"cap_radius_cm": 2.5, "seed": 1})
        states = []
        for chunk in np.array_split(plan, 4):
            reply = StepReply.decode(
                _json(session, keys.physics_step("ls"), {"targets": chunk.tolist(), "n_steps": 2})
            )
            states += reply.states
        finals.append(states[-1])
    assert finals[0] == finals[1]  # same requests, same states
    assert finals[0].cap_angle > np.radians(5)
    assert finals[0].t == pytest.approx(len(plan) * 2 * 0.002)

    # A PNG of the hand grasping the cap.
    grasp = cycle.closing_grasp(rate_hz=250, duration_s=0.8)
    _json(session, keys.physics_reset("ls"), {"cap_radius_cm": 2.5})
    reply = StepReply.decode(
        _json(session, keys.physics_step("ls"), {"targets": grasp.tolist(), "n_steps": 2})
    )
    assert any(c.touching for c in reply.states[-1].contacts.values())
    png = _json(
        session, keys.physics_render("ls"), {"camera": "closeup", "width": 320, "height": 240}
    )
    path = tmp_path_factory.mktemp("physics") / "grasp.png"
    path.write_bytes(png)
    _check_png_shows_the_hand(path)


def _check_png_shows_the_hand(path: Path) -> None:
    from PIL import Image

    frame = np.asarray(Image.open(path).convert("RGB"))
    assert frame.shape == (240, 320, 3)
    assert frame.std() > 10, "blank frame"
    assert hand_pixel_fraction(frame) > 0.05, "the hand is not in the picture"


def test_lockstep_uses_the_topic_target_when_a_step_has_none(
    lockstep: Proc, session: zenoh.Session
) -> None:
    _json(session, keys.physics_reset("ls"), {"cap_radius_cm": 2.0})
    q = np.zeros(24)
    q[JOINT_NAMES.index("RFJ2")] = 0.9
    session.put(keys.hand_target("ls"), encode_joints(q))
    _wait(lambda: _probe_target(session, q))
    reply = StepReply.decode(_json(session, keys.physics_step("ls"), {"n_steps": 200}))
    assert reply.states[-1].q[JOINT_NAMES.index("RFJ2")] > 0.5


def _probe_target(session: zenoh.Session, q: np.ndarray) -> bool:
    _json(session, keys.physics_step("ls"), {"n_steps": 1})
    return np.allclose(_info(session, "ls").target, q)


def _wait(condition, timeout: float = SAFETY_S) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met before the safety timeout")
        time.sleep(0.02)


# --- the lease, bounded memory, the render queue (issue 17) --------------------------------
def test_one_client_holds_the_hand(lockstep: Proc, session: zenoh.Session) -> None:
    """A client's reset and steps are refused while another holds the lease ("hand busy,
    held by <holder>"), its targets are counted drops, and the holder is not disturbed."""
    holder = PhysicsClient(session, "ls")
    before = _info(session, "ls").foreign_targets
    with holder.lease("controller", ttl_s=30.0):
        holder.reset(ResetRequest(cap_radius_cm=2.5, seed=2))
        start = holder.step([], 0)[-1]
        with pytest.raises(bus.BusError, match="hand busy, held by controller"):
            _json(session, keys.physics_reset("ls"), {"cap_radius_cm": 1.5})
        with pytest.raises(bus.BusError, match="hand busy, held by controller"):
            _json(session, keys.physics_step("ls"), {"n_steps": 10})
        with pytest.raises(bus.BusError, match="hand busy, held by controller"):
            PhysicsClient(session, "ls").acquire("datasource")
        q = np.zeros(24)
        q[JOINT_NAMES.index("RFJ2")] = 0.9
        for _ in range(20):
            session.put(keys.hand_target("ls"), encode_joints(q))
        _wait(lambda: _info(session, "ls").foreign_targets >= before + 20)
        info = _info(session, "ls")
        assert info.lease is not None and info.lease.holder == "controller"
        assert info.scene.cap_radius_cm == 2.5  # the stranger's reset did nothing
        assert holder.step([], 0)[-1] == start  # nor did its steps or targets
    assert _info(session, "ls").lease is None
    _json(session, keys.physics_reset("ls"), {"cap_radius_cm": 1.5})  # free again


def test_memory_is_bounded_across_resets(realtime: Proc, session: zenoh.Session) -> None:
    """Resets through the bus, as the issue's 1000 did (RSS 569 -> 737 MB): once the
    scenes in use are compiled (cached, shared/sim.py), a reset allocates only its
    MjData, so RSS stays within RESET_RSS_BOUND_MB however many resets follow."""
    radii = (2.0, 2.5, 3.0)

    def resets(n: int) -> None:
        for i in range(n):
            _json(session, keys.physics_reset(), {"cap_radius_cm": radii[i % 3], "seed": i})

    resets(9)  # warm up: the three scenes compiled once
    before = rss_mb(realtime.proc.pid)
    resets(150)
    growth = rss_mb(realtime.proc.pid) - before
    assert growth < RESET_RSS_BOUND_MB, f"RSS grew {growth:.1f} MB over 150 resets"


RESET_RSS_BOUND_MB = 4.0  # main grew ~8-18 MB per 150 resets here; now ~0.1


def test_memory_is_bounded_across_resets_to_new_scenes(
    realtime: Proc, session: zenoh.Session
) -> None:
    """Every reset a radius never seen, as in the soak (random radii: the scene cache
    misses each time; there the service grew 139 -> 371 MB over 177 resets and turns
    before freed models were trimmed). This shorter run is a guard, not the soak: once
    the cache is full, RSS stays within NEW_SCENE_RSS_BOUND_MB."""
    radii = iter(np.linspace(1.4, 3.6, 60))

    def resets(n: int) -> None:
        for _ in range(n):
            _json(session, keys.physics_reset(), {"cap_radius_cm": float(next(radii))})

    resets(12)  # the cache full (8 scenes) and evicting
    before = rss_mb(realtime.proc.pid)
    resets(48)
    growth = rss_mb(realtime.proc.pid) - before
    assert growth < NEW_SCENE_RSS_BOUND_MB, f"RSS grew {growth:.1f} MB over 48 new scenes"


NEW_SCENE_RSS_BOUND_MB = 24.0  # 8 cached scenes are ~150 MB; one more would be ~19


def test_renders_beyond_the_queue_are_answered_busy(lockstep: Proc, session: zenoh.Session) -> None:
    """MM_PHYSICS_RENDER_QUEUE=1: of a burst of renders, those beyond the one waiting are
    refused at once with "render busy"; the service answers the next render."""
    payload = json.dumps({"camera": "front", "width": 320, "height": 240}).encode()
    burst = [
        session.get(keys.physics_render("ls"), payload=payload, timeout=SAFETY_S) for _ in range(8)
    ]
    replies = [next(iter(r)) for r in burst]
    errors = [r.err.payload.to_bytes().decode() for r in replies if r.ok is None]
    assert len(errors) >= 1 and all("render busy" in e for e in errors), errors
    assert any(r.ok is not None for r in replies)
    assert _info(session, "ls").busy_renders >= len(errors)
    assert (
        bus.query(session, keys.physics_render("ls"), payload, timeout_s=SAFETY_S)[:4] == b"\x89PNG"
    )
