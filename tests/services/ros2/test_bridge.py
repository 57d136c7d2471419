"""The ROS 2 bridge end to end: router + physics + ``python -m services.ros2``, and a ROS 2
client nobody here wrote (``zenoh-ros2-sdk``, a pure-Python rmw_zenoh implementation).

The SDK runs offline when it is given the message definitions (rosbags' text) and the type
hashes (the literals of docs/messages.md; without one it would try to fetch
ros2/common_interfaces to compute it).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest
import zenoh
from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber
from zenoh_ros2_sdk.session import ZenohSession

from shared import bus, keys
from shared import hand_model as hm
from shared import rmw_zenoh as rz
from shared import ros2_msgs as rm
from shared.messages import HandState, decode_joints
from tests.utils import Proc, python_module, service_env

pytestmark = pytest.mark.slow
DOMAIN = 7
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
T = rm.typestore().types


def _env(endpoint: str, **extra: str) -> dict[str, str]:
    return service_env(endpoint, **{"MM_BUS_INSTANCE": "ros2-test", **extra})


@pytest.fixture(scope="module")
def system(router_endpoint: str) -> Iterator[tuple[Proc, Proc]]:
    with python_module(
        "services.physics", env=_env(router_endpoint, MM_PHYSICS_WATCHDOG_S="0")
    ) as physics:
        physics.wait_for_line("physics ready", timeout=60)
        with python_module(
            "services.ros2", env=_env(router_endpoint, MM_ROS2_DOMAIN_ID=str(DOMAIN))
        ) as bridge:
            bridge.wait_for_line("ros2 bridge ready", timeout=30)
            yield physics, bridge
            assert bridge.alive(), bridge.output[-3000:]
        assert physics.alive(), physics.output[-3000:]


@pytest.fixture(scope="module")
def sdk(router_endpoint: str) -> Iterator[dict]:
    port = int(router_endpoint.rsplit(":", 1)[1])
    common = {"router_ip": "127.0.0.1", "router_port": port, "domain_id": DOMAIN}
    made: list = []

    def subscriber(topic: str, type_name: str, callback) -> ROS2Subscriber:
        s = ROS2Subscriber(
            topic=topic, msg_type=type_name, callback=callback, msg_definition=rm.msgdef(type_name),
            type_hash=rm.type_hash(type_name) if type_name != rm.JOINT_STATE else JOINT_STATE_HASH,
            **common,
        )  # fmt: skip
        made.append(s)
        return s

    def publisher(topic: str, type_name: str) -> ROS2Publisher:
        p = ROS2Publisher(
            topic=topic, msg_type=type_name, msg_definition=rm.msgdef(type_name),
            type_hash=rm.type_hash(type_name), **common,
        )  # fmt: skip
        made.append(p)
        return p

    yield {"subscriber": subscriber, "publisher": publisher}
    for entity in made:
        entity.close()
    if ZenohSession._instance is not None:
        ZenohSession._instance.close()


def _wait(event: threading.Event, what: str, timeout: float = 15.0) -> None:
    assert event.wait(timeout), f"timed out waiting for {what}"


def test_an_independent_ros2_client_receives_joint_states(
    system: tuple[Proc, Proc], sdk: dict, router: str, bus_session: zenoh.Session
) -> None:
    states: dict[int, HandState] = {}
    received: list = []
    raw: list = []
    matched = threading.Event()

    lock = threading.Lock()

    def on_state(sample: zenoh.Sample) -> None:
        s = HandState.decode(sample.payload.to_bytes())
        with lock:
            states[rm.time_ns(s.t)] = s

    def on_joint_state(msg) -> None:
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with lock:
            received.append(msg)
            if ns in states and len(received) >= 5:
                matched.set()

    data_key = keys.ros2_topic(DOMAIN, "/rh/joint_states", rm.JOINT_STATE, JOINT_STATE_HASH)
    clock_key = keys.ros2_topic(DOMAIN, "/clock", rm.CLOCK, rm.type_hash(rm.CLOCK))
    clocks: list = []
    subs = [
        bus_session.declare_subscriber(keys.hand_state(), on_state),
        bus_session.declare_subscriber(data_key, lambda s: raw.append(s.attachment.to_bytes())),
        bus_session.declare_subscriber(clock_key, lambda s: clocks.append(s.payload.to_bytes())),
    ]
    sdk["subscriber"]("/rh/joint_states", rm.JOINT_STATE, on_joint_state)
    _wait(matched, "a JointState whose stamp is a physics state's time")
    for sub in reversed(subs):  # the bridge's streams first, then the states they come from
        sub.undeclare()
    with lock:
        states = dict(states)
        received = list(received)

    msg = next(m for m in received if m.header.stamp.sec * 10**9 + m.header.stamp.nanosec in states)
    state = states[msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec]
    assert list(msg.name) == list(hm.SHADOW_JOINT_NAMES)
    np.testing.assert_array_equal(np.array(msg.position), hm.to_shadow(np.array(state.q)))
    assert len(msg.velocity) in (0, 24)
    clock_ns = {
        c.sec * 1_000_000_000 + c.nanosec
        for c in (rz.deserialize(b, rm.CLOCK).clock for b in clocks)
    }
    assert clock_ns & set(states)  # /clock = simulation time

    # the wire: a 33-byte attachment per sample, consecutive sequence numbers, one GID
    # that is the XXH3-128 of the publisher's own liveliness token
    parsed = [rz.parse_attachment(a) for a in raw]
    seqs = [p[0] for p in parsed]
    steps = np.diff(seqs)
    assert np.all(steps >= 1) and np.mean(steps == 1) > 0.9, seqs  # (a loaded machine may drop)
    tokens = [
        str(r.ok.key_expr)
        for r in bus_session.liveliness().get(keys.ros2_liveliness_all(DOMAIN), timeout=5)
    ]
    ours = [t for t in tokens if "/mm_bridge" in t]
    kinds = sorted(t.split("/")[5] for t in ours)
    assert kinds == ["MP", "MP", "MP", "MS", "MS", "NN"], ours
    assert any("/MP/" in t and "/%clock/rosgraph_msgs::msg::dds_::Clock_/" in t for t in ours)
    # the source timestamp is wall-clock time (ns since the epoch), as the spec says
    assert all(abs(p[1] - time.time_ns()) < 120e9 for p in parsed)
    mp = next(t for t in ours if "/MP/" in t and "%rh%joint_states/" in t)
    assert mp.endswith(f"/sensor_msgs::msg::dds_::JointState_/{JOINT_STATE_HASH}/::,10:,:,:,,")
    assert {p[2] for p in parsed} == {rz.entity_gid(mp)}
    assert any("/MS/" in t and "%rh%joint_states" in t for t in tokens if "/mm_bridge" not in t)


def _targets(
    bus_session: zenoh.Session,
) -> tuple[list[np.ndarray], threading.Event, zenoh.Subscriber]:
    got: list[np.ndarray] = []
    event = threading.Event()

    def on_target(sample: zenoh.Sample) -> None:
        got.append(decode_joints(sample.payload.to_bytes()))
        event.set()

    return got, event, bus_session.declare_subscriber(keys.hand_target(), on_target)


def _latest_state(bus_session: zenoh.Session) -> HandState:
    reply = bus.Latest()
    sub = bus_session.declare_subscriber(
        keys.hand_state(), lambda s: reply.put(HandState.decode(s.payload.to_bytes()))
    )
    try:
        state = reply.get(timeout_s=10)
        assert state is not None, "no hand state"
        return state
    finally:
        sub.undeclare()


def _wait_matched(pub: ROS2Publisher, bus_session: zenoh.Session, data_key: str) -> None:
    # the bridge's subscription is declared at start; its MS token says it is there
    tokens = [
        str(r.ok.key_expr)
        for r in bus_session.liveliness().get(keys.ros2_liveliness_all(DOMAIN), timeout=5)
    ]
    assert any("/MS/" in t and "/mm_bridge/" in t for t in tokens)
    matched = threading.Event()
    listener = pub.pub.declare_matching_listener(lambda s: matched.set() if s.matching else None)
    if not pub.pub.matching_status.matching:
        _wait(matched, f"the bridge's subscriber on {data_key}")
    listener.undeclare()


def test_a_ros2_command_moves_the_hand(
    system: tuple[Proc, Proc], sdk: dict, router: str, bus_session: zenoh.Session
) -> None:
    physics, bridge = system
    got, event, sub = _targets(bus_session)
    pub = sdk["publisher"]("/rh/joint_command", rm.FLOAT64_MULTI_ARRAY)
    _wait_matched(pub, bus_session, pub.keyexpr)
    layout = T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)

    # refused first: the wrong count, then garbage on the key; the bridge keeps running
    mark = bridge.mark()
    pub.publish(layout=layout, data=np.zeros(23))
    bridge.wait_for_line("data must hold 24 values", timeout=10, since=mark)
    raw_pub = bus_session.declare_publisher(pub.keyexpr)  # a client that is no ROS 2 node
    matched = threading.Event()
    listener = raw_pub.declare_matching_listener(lambda st: matched.set() if st.matching else None)
    if not raw_pub.matching_status.matching:
        _wait(matched, "the bridge's subscriber, seen from this session")
    listener.undeclare()
    raw_pub.put(b"\x7fnot cdr at all")
    bridge.wait_for_line("not CDR", timeout=10, since=mark)
    assert not got

    start = np.array(_latest_state(bus_session).q)
    target = start.copy()
    ff2 = hm.joint_index("FFJ2")
    target[ff2] = 1.0  # bend the first finger's proximal joint
    pub.publish(layout=layout, data=hm.to_shadow(target))
    _wait(event, "the forwarded target")
    np.testing.assert_allclose(got[0], target, atol=1e-12)
    deadline = time.monotonic() + 15
    while time.monotonic() < deadline:  # the hand follows (physics at speed 1)
        q = np.array(_latest_state(bus_session).q)
        if abs(q[ff2] - 1.0) < 0.15:
            break
    else:
        pytest.fail(f"FFJ2 did not move towards 1.0 rad: {start[ff2]:.3f} -> {q[ff2]:.3f}")
    sub.undeclare()


def test_a_one_point_trajectory_sets_the_joints_it_names(
    system: tuple[Proc, Proc], sdk: dict, router: str, bus_session: zenoh.Session
) -> None:
    physics, bridge = system
    got, event, sub = _targets(bus_session)
    pub = sdk["publisher"]("/rh_trajectory_controller/command", rm.JOINT_TRAJECTORY)
    _wait_matched(pub, bus_session, pub.keyexpr)
    header = T["std_msgs/msg/Header"](
        stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id=""
    )
    duration = T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)

    def point(positions):
        empty = np.array([], dtype=np.float64)
        return T["trajectory_msgs/msg/JointTrajectoryPoint"](
            positions=np.array(positions, dtype=np.float64), velocities=empty,
            accelerations=empty, effort=empty, time_from_start=duration,
        )  # fmt: skip

    mark = bridge.mark()
    pub.publish(header=header, joint_names=["rh_FFJ3"], points=[point([0.5]), point([0.6])])
    bridge.wait_for_line("only one point is executed", timeout=10, since=mark)
    pub.publish(header=header, joint_names=["rh_FFJ9"], points=[point([0.5])])
    bridge.wait_for_line("unknown Shadow joint 'rh_FFJ9'", timeout=10, since=mark)
    assert not got

    # rh_THJ1 (Shadow, positive flexes) is our THJ0 with the sign flipped
    pub.publish(header=header, joint_names=["rh_FFJ3", "rh_THJ1"], points=[point([0.7, 0.4])])
    _wait(event, "the forwarded trajectory point")
    q = got[0]
    assert q[hm.joint_index("FFJ2")] == pytest.approx(0.7)
    assert q[hm.joint_index("THJ0")] == pytest.approx(-0.4)
    sub.undeclare()
