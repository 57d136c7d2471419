"""Recording end to end: router + physics (lockstep) + `manifolds record` / the datasource service."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import zenoh

from shared import bus, keys
from shared.dataset import Dataset
from shared.messages.demos import DemonstrationMessage, DemosDone, RecordReply
from shared.settings import BusSettings
from tests.utils import REPO, Proc, python_module

pytestmark = pytest.mark.slow
HAND = "ds"
EXAMPLES = REPO / "examples" / "glove"


def _env(endpoint: str, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(MM_BUS_CONNECT=endpoint, MM_DATASOURCE_HAND=HAND, **extra)
    return env


@pytest.fixture(scope="module")
def physics(router_endpoint: str) -> Iterator[Proc]:
    env = _env(router_endpoint, MM_PHYSICS_CLOCK="lockstep", MM_PHYSICS_HAND=HAND)
    env["MM_BUS_INSTANCE"] = "datasource-test"
    with python_module("services.physics", env=env) as proc:
        proc.wait_for_line("physics ready", timeout=60)
        yield proc
        assert proc.alive(), proc.output[-3000:]


def _record(endpoint: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.cli", "record", *args],
        env=_env(endpoint),
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_the_default_recording_holds_25_turning_sequences(default_dataset: Dataset) -> None:
    ds = default_dataset  # recorded in-process with RecordRequest's defaults
    assert len(ds.sequences) == 25
    assert ds.radii == [1.5, 2.0, 2.5, 3.0, 3.5]
    assert all(len(group) == 5 for group in ds.by_radius().values())
    for s in ds.sequences:
        assert 30 <= len(s) <= 45
        assert s.turned_deg >= 3.0, (s.sequence_id, s.turned_deg)
        assert s.source == "scripted"


def test_recording_through_the_bus_equals_the_in_process_recording(
    physics: Proc, router_endpoint: str, tmp_path: Path, default_dataset: Dataset
) -> None:
    """Lockstep physics over the bus gives the in-process bytes: the first two default
    sequences (r = 1.5 cm, ids 0 and 1, seed 0) recorded by `manifolds record`."""
    out = tmp_path / "demos.npz"
    res = _record(router_endpoint, "--radii", "1.5", "--sequences", "2", "--out", str(out))
    assert res.returncode == 0, res.stdout + res.stderr
    assert "| radius [cm] |" in res.stdout  # the summary table
    ds = Dataset.load(out)
    assert [s.sequence_id for s in ds.sequences] == [0, 1]
    for got, want in zip(ds.sequences, default_dataset.sequences[:2], strict=True):
        assert got.seed == want.seed
        for name in ("postures", "time_s", "cap_angle"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    with np.load(out, allow_pickle=False) as raw:  # numpy alone
        assert raw["postures"].shape[1] == 24


def test_same_seed_same_file(physics: Proc, router_endpoint: str, tmp_path: Path) -> None:
    args = ["--radii", "2.0", "3.0", "--sequences", "1", "--seed", "7"]
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    for path in (a, b):
        res = _record(router_endpoint, *args, "--out", str(path))
        assert res.returncode == 0, res.stdout + res.stderr
    assert a.read_bytes() == b.read_bytes()
    res = _record(router_endpoint, "--radii", "2.0", "3.0", "--sequences", "1", "--seed", "8",
                  "--out", str(tmp_path / "c.npz"))  # fmt: skip
    assert res.returncode == 0
    assert (tmp_path / "c.npz").read_bytes() != a.read_bytes()


def test_bad_arguments_fail_clearly_and_write_nothing(
    physics: Proc, router_endpoint: str, tmp_path: Path
) -> None:
    out = tmp_path / "x.npz"
    res = _record(router_endpoint, "--radii", "9", "--out", str(out))
    assert res.returncode == 2 and "--radii: Input should be less than or equal to 4" in res.stderr
    bad_log = tmp_path / "bad.csv"
    text = (EXAMPLES / "cap-turning-r2.5.csv").read_text().splitlines()
    bad_log.write_text("\n".join(text[:10] + [text[10][:20]]) + "\n")
    res = _record(router_endpoint, "--from-glove", str(bad_log), "--calibration",
                  str(EXAMPLES / "calibration.json"), "--out", str(out))  # fmt: skip
    assert res.returncode == 2
    assert "bad.csv:11" in res.stderr
    assert not out.exists()
    assert not list(tmp_path.glob(".*.tmp"))


def test_glove_replay_records_physics_corrected_postures(
    physics: Proc, router_endpoint: str, tmp_path: Path
) -> None:
    out = tmp_path / "glove.npz"
    res = _record(
        router_endpoint,
        "--from-glove",
        str(EXAMPLES / "cap-turning-r2.5.csv"),
        "--calibration",
        str(EXAMPLES / "calibration.json"),
        "--samples",
        "35",
        "--out",
        str(out),
    )
    assert res.returncode == 0, res.stdout + res.stderr
    ds = Dataset.load(out)
    assert len(ds.sequences) == 1 and len(ds.sequences[0]) == 35
    assert ds.sequences[0].source == "glove"


@contextmanager
def _datasource(endpoint: str, **env: str) -> Iterator[tuple[Proc, zenoh.Session]]:
    """The datasource service and a client session, both on the test router."""
    with (
        python_module("services.datasource", env=_env(endpoint, **env)) as service,
        bus.open_session(BusSettings(connect=[endpoint])) as session,
    ):
        service.wait_for_line("datasource ready", timeout=60)
        # "ready" is the service's own view; this session may not have its queryable routed
        # yet (a CI run: "ended after 0.0 s without a reply"). The token is declared after
        # the queryables, so once this session sees it, it reaches them too.
        assert bus.wait_alive(session, "datasource", timeout_s=30)
        yield service, session


def test_service_publishes_the_sequences_it_records(
    physics: Proc, router_endpoint: str, tmp_path: Path
) -> None:
    with _datasource(router_endpoint, MM_DATA_DIR=str(tmp_path)) as (service, session):
        sub = session.declare_subscriber(keys.DEMOS_ALL, zenoh.handlers.FifoChannel(256))
        with pytest.raises(bus.BusError, match="radii_cm"):
            bus.query(session, keys.DATASOURCE_RECORD, json.dumps({"radii_cm": [9.0]}).encode())
        # paths from the bus are names in MM_DATA_DIR: refused before any recording
        for out in (str(tmp_path / "svc.npz"), "../x.npz", "/tmp/x.npz"):
            with pytest.raises(bus.BusError, match="out: .* not a file name inside the data"):
                bus.query(session, keys.DATASOURCE_RECORD, json.dumps({"out": out}).encode())
        assert not (tmp_path.parent / "x.npz").exists()
        req = {"radii_cm": [2.5], "sequences": 2, "seed": 3, "out": "svc.npz"}
        reply = RecordReply.decode(
            bus.query(session, keys.DATASOURCE_RECORD, json.dumps(req).encode(), timeout_s=120)
        )
        assert reply.sequence_ids == [0, 1]
        got: dict[str, bytes] = {}
        while "done" not in got:
            sample = sub.recv()
            got[str(sample.key_expr).rsplit("/", 1)[1]] = sample.payload.to_bytes()
        seqs = [DemonstrationMessage.decode(got[k]) for k in ("0", "1")]
        assert all(s.radius_cm == 2.5 and 30 <= len(s.postures) <= 45 for s in seqs)
        done = DemosDone.decode(got["done"])
        assert done.sequence_ids == [0, 1]
        ds = Dataset.load(tmp_path / "svc.npz")
        np.testing.assert_allclose(ds.sequences[0].postures, seqs[0].postures)
        assert service.stop() == 0, service.output[-2000:]


def test_sigterm_abandons_a_recording_with_an_error_reply(
    physics: Proc, router_endpoint: str
) -> None:
    import signal
    import threading

    with _datasource(router_endpoint) as (service, session):
        errors: list[Exception] = []
        req = json.dumps({"radii_cm": [2.5], "sequences": 10, "seed": 4}).encode()

        def record() -> None:
            try:
                bus.query(session, keys.DATASOURCE_RECORD, req, timeout_s=120)
            except bus.BusError as exc:
                errors.append(exc)

        worker = threading.Thread(target=record)
        worker.start()
        service.wait_for_line("sequence 0 (r=2.50 cm)", timeout=60)  # recording
        code = service.stop(signal.SIGTERM, timeout=15)
        worker.join(timeout=30)
    assert code == 0, service.output[-2000:]
    # The service replies "shutting down" before it closes its session (the reply was lost
    # in the close in about one run of four while the shutdown waited on the recorder's
    # lock instead of the receiver's last reply)
    assert errors and "shutting down" in str(errors[0]), errors
    assert "FATAL" not in service.output


# --- recording against a real-time physics, as under `manifolds up` (issue 17) ---------------
RT_HAND = "dsrt"


@pytest.fixture(scope="module")
def realtime_physics(router_endpoint: str) -> Iterator[Proc]:
    """The physics `manifolds up` starts: the real-time clock (speed 1, watchdog on)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(MM_BUS_CONNECT=router_endpoint, MM_PHYSICS_HAND=RT_HAND,
               MM_BUS_INSTANCE="datasource-rt-test")  # fmt: skip
    with python_module("services.physics", env=env) as proc:
        proc.wait_for_line("physics ready", timeout=60)
        yield proc
        assert proc.alive(), proc.output[-3000:]


def _record_rt(endpoint: str, *args: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(MM_BUS_CONNECT=endpoint, MM_DATASOURCE_HAND=RT_HAND)
    return subprocess.run([sys.executable, "-m", "services.cli", "record", *args], env=env,
                          cwd=REPO, capture_output=True, text=True, timeout=600)  # fmt: skip


def test_recording_against_real_time_physics_is_reproducible(
    realtime_physics: Proc, router_endpoint: str, tmp_path: Path, default_dataset: Dataset
) -> None:
    """The recorder takes the hand with a lockstep lease, which stops the real-time clock:
    the same seed gives the same bytes twice, equal to the in-process recording, even with
    a stranger putting targets at the hand all along (they are counted drops)."""
    import threading

    from shared.messages import PhysicsInfo, encode_joints

    stop = threading.Event()
    with bus.open_session(BusSettings(connect=[router_endpoint])) as session:

        def stranger() -> None:  # a client without the lease, e.g. a stray teleoperation
            q = np.zeros(24)
            while not stop.wait(0.004):
                session.put(keys.hand_target(RT_HAND), encode_joints(q))

        paths = [tmp_path / "a.npz", tmp_path / "b.npz"]
        noise = threading.Thread(target=stranger, daemon=True)
        for i, out in enumerate(paths):
            if i == 1:
                noise.start()
            res = _record_rt(router_endpoint, "--radii", "1.5", "--sequences", "2",
                             "--out", str(out))  # fmt: skip
            assert res.returncode == 0, res.stdout + res.stderr
        stop.set()
        noise.join(timeout=5)
        info = PhysicsInfo.decode(bus.query(session, keys.physics_info(RT_HAND)))
    assert info.clock.clock == "realtime" and info.lease is None  # released after recording
    assert info.foreign_targets > 0  # the stranger's targets did arrive, and were dropped
    assert paths[0].read_bytes() == paths[1].read_bytes()
    ds = Dataset.load(paths[0])
    for got, want in zip(ds.sequences, default_dataset.sequences[:2], strict=True):
        for name in ("postures", "time_s", "cap_angle"):
            np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)


def test_a_recording_is_refused_while_a_turn_holds_the_hand(
    realtime_physics: Proc, router_endpoint: str, tmp_path: Path
) -> None:
    """The issue's interference: a recording started during a turn drove the hand under
    it. Now the turn's lease refuses the recording with who holds the hand."""
    from shared.physics_client import PhysicsClient

    out = tmp_path / "x.npz"
    with bus.open_session(BusSettings(connect=[router_endpoint])) as session:
        turn = PhysicsClient(session, RT_HAND)
        with turn.lease("controller", ttl_s=60.0):
            res = _record_rt(router_endpoint, "--radii", "2.0", "--sequences", "1",
                             "--out", str(out))  # fmt: skip
    assert res.returncode == 1, res.stdout + res.stderr
    assert "hand busy, held by controller" in res.stderr
    assert not out.exists()
