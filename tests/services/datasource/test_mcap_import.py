"""MCAP recordings of sensor_msgs/JointState as demonstrations (``manifolds record --from-mcap``)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap_ros2.writer import Writer

from services.datasource.mcap_import import McapImportError, import_mcap
from shared import construction
from shared import hand_model as hm
from shared import ros2_msgs as rm
from shared.dataset import Dataset
from shared.mcap_log import write_dataset
from shared.synthetic import make_dataset
from tests.utils import REPO


def _record(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "record", *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )


def _record_here(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, str, str]:
    """``manifolds record`` in this process (its main), for the quick error cases."""
    from services.datasource.cli import main

    code = main(list(args))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def _foreign_mcap(
    path: Path, q: np.ndarray, t: np.ndarray, topic: str = "/joint_states", drop: str = ""
) -> None:
    """What a ROS 2 user records: Shadow names in their own order, extra names, Shadow signs."""
    rng = np.random.default_rng(7)
    order = rng.permutation(24)
    names = [hm.SHADOW_JOINT_NAMES[j] for j in order] + ["rh_FFJ0"]
    names = [n.replace(drop, "rh_XXJ9") if drop else n for n in names]
    with open(path, "wb") as f:
        w = Writer(f)
        schema = w.register_msgdef(rm.JOINT_STATE, rm.msgdef(rm.JOINT_STATE))
        w.register_msgdef(rm.STRING, rm.msgdef(rm.STRING))
        for ti, qi in zip(t, q, strict=True):
            position = [*hm.to_shadow(qi)[order], 0.0]
            msg = {"header": {"stamp": rm.stamp(ti), "frame_id": ""}, "name": names,
                   "position": position, "velocity": [], "effort": []}  # fmt: skip
            w.write_message(topic, schema, msg, log_time=rm.time_ns(ti))
        w.finish()


def test_a_foreign_recording_imports_with_its_joint_values(tmp_path: Path) -> None:
    seq = make_dataset((2.5,), sequences_per_radius=1, seed=2, n_range=(30, 31)).sequences[0]
    path = tmp_path / "user.mcap"
    _foreign_mcap(path, seq.postures, 100.0 + seq.time_s)
    ds = import_mcap([path], radius_cm=2.5, samples=None)
    (got,) = ds.sequences
    np.testing.assert_allclose(got.postures, hm.clamp_to_ranges(seq.postures), atol=1e-12)
    np.testing.assert_allclose(got.time_s, seq.time_s, atol=1e-9)
    assert got.radius_cm == 2.5 and got.source == "mcap"
    with pytest.raises(McapImportError, match="does not say the cap radius"):
        import_mcap([path], radius_cm=None)


def test_a_manifold_trains_from_an_mcap_recording(tmp_path: Path) -> None:
    source = make_dataset((1.5, 2.5, 3.5), sequences_per_radius=2, seed=4, n_range=(30, 34))
    mcap = write_dataset(source, tmp_path / "demos.mcap")
    out = tmp_path / "demos.npz"
    res = _record("--from-mcap", str(mcap), "--samples", "1000", "--out", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    ds = Dataset.load(out)
    assert ds.radii == [1.5, 2.5, 3.5] and len(ds.sequences) == 6
    for a, b in zip(ds.sequences, source.sequences, strict=True):
        np.testing.assert_allclose(a.postures, b.postures, atol=1e-12)
        np.testing.assert_allclose(a.cap_angle, b.cap_angle - b.cap_angle[0], atol=1e-12)
    built = construction.build(ds, "structured", max_iter=30)
    latent = built.manifold.ukr.transform(ds.sequences[2].postures[:1])
    assert latent.shape == (1, 2)
    # and back out as MCAP (manifolds record --format mcap)
    again = tmp_path / "again.mcap"
    res = _record("--from-mcap", str(mcap), "--format", "mcap", "--out", str(again))
    assert res.returncode == 0, res.stdout + res.stderr
    assert len(import_mcap([again]).sequences) == 6


def test_truncated_foreign_and_incomplete_files_get_a_clear_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    good = write_dataset(make_dataset((2.0,), 1, seed=1, n_range=(30, 31)), tmp_path / "a.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file\n")
    strings = tmp_path / "strings.mcap"
    with open(strings, "wb") as f:
        w = Writer(f)
        s = w.register_msgdef(rm.STRING, rm.msgdef(rm.STRING))
        w.write_message("/chatter", s, {"data": "hello"}, log_time=1)
        w.finish()
    few = tmp_path / "few.mcap"
    t = np.arange(5) * 0.1
    q = np.zeros((5, 24))
    _foreign_mcap(few, q, t, drop="rh_THJ1")  # a joint renamed to one nobody has
    cases = {
        cut: "truncated MCAP file",
        text: "not an MCAP file",
        strings: r"no topic of sensor_msgs/msg/JointState .*/chatter \(std_msgs/msg/String\)",
        few: "missing Shadow joints: rh_THJ1",
    }
    for path, message in cases.items():
        code, out, err = _record_here(
            capsys, "--from-mcap", str(path), "--radius", "2.0", "--out", str(tmp_path / "x.npz")
        )
        assert code == 2, (path, out, err)
        assert str(path) in err
        assert re.search(message, err), err
    assert not (tmp_path / "x.npz").exists()


def test_foreign_files_at_several_radii_train_a_manifold(tmp_path: Path) -> None:
    source = make_dataset((1.5, 2.5, 3.5), sequences_per_radius=2, seed=6, n_range=(30, 33))
    paths, radii = [], []
    for seq in source.sequences:  # one bag per demonstration, as a user would record them
        path = tmp_path / f"bag-{seq.sequence_id}.mcap"
        _foreign_mcap(path, seq.postures, 5.0 + seq.time_s)
        paths.append(str(path))
        radii.append(str(seq.radius_cm))
    out = tmp_path / "mine.npz"
    res = _record("--from-mcap", *paths, "--radius", *radii, "--out", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    ds = Dataset.load(out)
    assert ds.radii == [1.5, 2.5, 3.5]
    construction.build(ds, "structured", max_iter=20)
    res = _record("--from-mcap", *paths, "--radius", "2.0", "3.0", "--out", str(out))
    assert res.returncode == 2 and "one radius or one per file (6)" in res.stderr


def test_other_channels_of_a_bag_are_left_alone(tmp_path: Path) -> None:
    """A bag with a JSON channel (no ROS 2 decoder) next to the joint states still imports."""
    from mcap.writer import Writer as RawWriter

    seq = make_dataset((2.0,), sequences_per_radius=1, seed=9, n_range=(30, 31)).sequences[0]
    path = tmp_path / "mixed.mcap"
    with open(path, "wb") as f:
        w = RawWriter(f)
        w.start(profile="ros2")
        js = w.register_schema(rm.JOINT_STATE, "ros2msg", rm.msgdef(rm.JOINT_STATE).encode())
        js_ch = w.register_channel("/joint_states", "cdr", js)
        other = w.register_schema("Note", "jsonschema", b"{}")
        other_ch = w.register_channel("/notes", "json", other)
        from shared import rmw_zenoh as rz

        for i, (t, q) in enumerate(zip(seq.time_s, seq.postures, strict=True)):
            cdr = rz.serialize(rz.joint_state_message(rm.joint_state(t, q)), rm.JOINT_STATE)
            w.add_message(js_ch, log_time=rm.time_ns(t), data=cdr, publish_time=rm.time_ns(t))
            w.add_message(other_ch, log_time=rm.time_ns(t), data=b'{"i": %d}' % i, publish_time=0)
        w.finish()
    (got,) = import_mcap([path], radius_cm=2.0, samples=None).sequences
    np.testing.assert_allclose(got.postures, hm.clamp_to_ranges(seq.postures), atol=1e-12)


def test_the_service_imports_mcap_and_publishes_the_demonstrations(
    router_endpoint: str, tmp_path: Path
) -> None:
    """``mm/datasource/record`` with ``source: mcap``: no physics involved."""
    import json
    import os

    import zenoh

    from shared import bus, keys
    from shared.messages import DemonstrationMessage
    from shared.messages.demos import DemosDone, RecordReply
    from shared.settings import BusSettings
    from tests.utils import python_module

    source = make_dataset((2.0, 3.0), sequences_per_radius=1, seed=8, n_range=(30, 31))
    paths = []
    for seq in source.sequences:
        path = tmp_path / f"bag-{seq.sequence_id}.mcap"
        _foreign_mcap(path, seq.postures, seq.time_s)
        paths.append(path.name)  # names in the data folder: paths from the bus are refused
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(MM_BUS_CONNECT=router_endpoint, MM_BUS_INSTANCE="mcap-import",
               MM_DATA_DIR=str(tmp_path))  # fmt: skip
    with (
        python_module("services.datasource", env=env) as service,
        bus.open_session(BusSettings(connect=[router_endpoint])) as session,
    ):
        service.wait_for_line("datasource ready", timeout=60)
        # its token is declared after its queryable: seen here, the queryable is routed too
        assert bus.wait_alive(session, "datasource", "mcap-import", timeout_s=10)
        sub = session.declare_subscriber(keys.DEMOS_ALL, zenoh.handlers.FifoChannel(64))
        bad = {"source": "mcap", "mcap": ["missing.mcap"], "mcap_radius_cm": [2.0]}
        with pytest.raises(bus.BusError, match="missing.mcap: cannot read"):
            bus.query(session, keys.DATASOURCE_RECORD, json.dumps(bad).encode())
        bad["mcap"] = [str(tmp_path / paths[0])]
        with pytest.raises(bus.BusError, match="mcap.0: .* not a file name inside"):
            bus.query(session, keys.DATASOURCE_RECORD, json.dumps(bad).encode())
        with pytest.raises(bus.BusError, match="one radius or one per file"):
            req = {"source": "mcap", "mcap": paths, "mcap_radius_cm": [2.0, 3.0, 3.5]}
            bus.query(session, keys.DATASOURCE_RECORD, json.dumps(req).encode())
        req = {"source": "mcap", "mcap": paths, "mcap_radius_cm": [2.0, 3.0], "samples": 1000}
        reply = RecordReply.decode(
            bus.query(session, keys.DATASOURCE_RECORD, json.dumps(req).encode())
        )
        assert reply.sequence_ids == [0, 1] and reply.demonstrator_version == "mcap-import-1"
        got: dict[str, bytes] = {}
        while "done" not in got:
            sample = sub.recv()
            got[str(sample.key_expr).rsplit("/", 1)[1]] = sample.payload.to_bytes()
        for i, seq in enumerate(source.sequences):
            msg = DemonstrationMessage.decode(got[str(i)])
            assert msg.radius_cm == seq.radius_cm
            np.testing.assert_allclose(msg.postures, hm.clamp_to_ranges(seq.postures), atol=1e-12)
        assert DemosDone.decode(got["done"]).sequence_ids == [0, 1]
        assert service.stop() == 0, service.output[-2000:]
