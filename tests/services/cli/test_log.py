"""``manifolds log``: a real logger process on the test router, read back with ``mcap``."""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from shared import hand_model as hm
from shared import keys
from shared.mcap_log import read_joint_state_sequences
from shared.messages import DemonstrationMessage, HandState, encode_joints
from shared.synthetic import make_dataset
from tests.utils import python_module

N_STATES = 20


def _wait_matching(pub: zenoh.Publisher, timeout_s: float = 10.0) -> None:
    matched = threading.Event()
    listener = pub.declare_matching_listener(lambda s: matched.set() if s.matching else None)
    if not pub.matching_status.matching:
        assert matched.wait(timeout_s), "the logger's subscriber never matched"
    listener.undeclare()


def _state(i: int, q: np.ndarray) -> HandState:
    contact = {"touching": False, "force": 0.0}
    return HandState(
        t=0.004 * (i + 1),
        q=list(q),
        cap_angle=0.01 * i,
        cap_velocity=2.5,
        contacts={tip: contact for tip in hm.FINGERTIPS},
    )


def test_log_writes_states_targets_and_demonstrations_as_ros2_messages(
    router: str, bus_session: zenoh.Session, tmp_path: Path
) -> None:
    out = tmp_path / "run.mcap"
    rng = np.random.default_rng(0)
    postures = rng.uniform(hm.JOINT_RANGES[:, 0], hm.JOINT_RANGES[:, 1], size=(N_STATES, 24))
    target = rng.uniform(hm.JOINT_RANGES[:, 0], hm.JOINT_RANGES[:, 1])
    demo = DemonstrationMessage.from_demonstration(
        make_dataset((2.0,), sequences_per_radius=1, seed=1, n_range=(30, 31)).sequences[0]
    )
    with python_module(
        "services.cli", "log", "--out", str(out), "--states", str(N_STATES), "--seconds", "30",
        env=dict(os.environ),
    ) as logger:  # fmt: skip
        logger.wait_for_line("logging", timeout=20)
        state_pub = bus_session.declare_publisher(keys.hand_state())
        demo_pub = bus_session.declare_publisher(keys.demo("cap-turning", demo.sequence_id))
        target_pub = bus_session.declare_publisher(keys.hand_target())
        for pub in (state_pub, demo_pub, target_pub):  # each of the logger's subscribers
            _wait_matching(pub)
        demo_pub.put(demo.encode())
        target_pub.put(encode_joints(target))
        target_pub.put(b"not a joint vector")  # counted, skipped
        logger.wait_for_line("dropped a payload on mm/hand/rh/target", timeout=10)
        logger.wait_for_line("receiving mm/demos/cap-turning/0", timeout=10)
        for i, q in enumerate(postures):
            state_pub.put(_state(i, q).encode())
        logger.wait_for_line("wrote", timeout=20)
        deadline = time.monotonic() + 10
        while logger.alive() and time.monotonic() < deadline:
            logger.proc.wait(timeout=0.5)
        assert logger.proc.returncode == 0, logger.output
    assert "dropped (undecodable): 1" in logger.output, logger.output

    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        schemas = {ch.topic: summary.schemas[ch.schema_id] for ch in summary.channels.values()}
        assert schemas["/rh/joint_states"].name == "sensor_msgs/msg/JointState"
        assert schemas["/rh/joint_states"].encoding == "ros2msg"
        assert b"MSG: std_msgs/Header" in schemas["/rh/joint_states"].data
        states = [
            (msg, ros)
            for _, ch, msg, ros in reader.iter_decoded_messages(topics=["/rh/joint_states"])
        ]
    assert len(states) == N_STATES
    for i, (msg, ros) in enumerate(states):
        assert list(ros.name) == list(hm.SHADOW_JOINT_NAMES)
        np.testing.assert_allclose(hm.from_shadow(np.array(ros.position)), postures[i], atol=0)
        ns = round(0.004 * (i + 1) * 1e9)
        assert msg.log_time == ns  # simulation time
        assert ros.header.stamp.sec * 1_000_000_000 + ros.header.stamp.nanosec == ns
    # velocities from consecutive states, in Shadow's signs
    expected = hm.to_shadow((postures[1] - postures[0]) / 0.004)
    np.testing.assert_allclose(np.array(states[1][1].velocity), expected, rtol=1e-9)

    seqs = {s.topic: s for s in read_joint_state_sequences(out)}
    np.testing.assert_allclose(seqs["/rh/target/joint_states"].q[0], target, atol=0)
    imported = seqs["/demos/cap_turning/seq_0000"]
    np.testing.assert_allclose(imported.q, np.array(demo.postures), atol=0)
    assert imported.metadata["radius_cm"] == "2.0"
    np.testing.assert_allclose(imported.cap_angle, demo.cap_angle, atol=0)


def test_log_converts_controller_telemetry(tmp_path: Path) -> None:
    import subprocess
    import sys

    from services.controller.runner import _Telemetry
    from tests.utils import REPO

    tel = _Telemetry()
    rng = np.random.default_rng(3)
    cmds = rng.uniform(hm.JOINT_RANGES[:, 0], hm.JOINT_RANGES[:, 1], size=(6, 24))
    for i, cmd in enumerate(cmds):
        stage = "grasp" if i < 3 else "turn"
        tel.add(stage, _state(i, cmds[i]), 0.1 * i, 2.5, cmd)
    csv_path = tmp_path / "turn.csv"
    tel.write(csv_path)
    out = tmp_path / "turn.mcap"
    cmd = [sys.executable, "-m", "services.cli", "log", "--out", str(out), "--from-telemetry"]
    res = subprocess.run(
        [*cmd, str(csv_path)], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0, res.stdout + res.stderr
    seqs = {s.topic: s for s in read_joint_state_sequences(out)}
    np.testing.assert_allclose(seqs["/controller/rh/command"].q, cmds, atol=1e-12)
    np.testing.assert_allclose(seqs["/controller/rh/command"].t, 0.004 * np.arange(1, 7))
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        stages = [r.data for *_, r in reader.iter_decoded_messages(topics=["/controller/rh/stage"])]
    assert stages == ["grasp", "turn"]
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    res = subprocess.run([*cmd, str(bad)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "not a controller telemetry CSV" in res.stderr
    assert not out.with_name("turn.mcap.tmp").exists()


def test_another_tasks_joints_are_logged_by_their_own_names(tmp_path: Path) -> None:
    from shared.mcap_log import McapLog
    from shared.messages.physics import DoorState

    names = ["ARTz", "ARRx", "ARRy", "ARRz", *hm.JOINT_NAMES]
    q = np.linspace(-0.1, 0.1, 28)
    door = DoorState(hinge=0.5, latch=0.2, handle=[0, 0, 0], palm=[0, 0, 0])
    with McapLog(tmp_path / "door.mcap", "rh", names) as log:
        log.hand_state(HandState(t=0.01, q=list(q), door=door))
    with open(tmp_path / "door.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        msgs = {ch.topic: ros for _, ch, _, ros in reader.iter_decoded_messages()}
    assert list(msgs["/rh/joint_states"].name) == names
    np.testing.assert_array_equal(np.array(msgs["/rh/joint_states"].position), q)
    assert list(msgs["/rh/door/joint_states"].position) == [0.5, 0.2]
    assert "/rh/cap/joint_states" not in msgs
