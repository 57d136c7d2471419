"""The trainer service over the real router: progress, reply, upload to the real store."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

from shared import keys
from shared.messages import DemonstrationMessage, ErrorReply, TrainProgress, TrainReply
from shared.messages.demos import DemosDone
from tests.utils import free_port, python_module

pytestmark = pytest.mark.slow


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, **extra}


def _get(session, payload: bytes, timeout: float = 120.0, attempts: int = 1):
    for _ in range(attempts):
        replies = list(session.get(keys.TRAINER_TRAIN, payload=payload, timeout=timeout))
        if replies:
            break
    assert len(replies) == 1
    reply = replies[0]
    if reply.ok is not None:
        return TrainReply.decode(reply.ok.payload.to_bytes()), None
    return None, ErrorReply.decode(reply.err.payload.to_bytes())


def _put(session, key: str, payload: bytes) -> None:
    # Demonstrations must not be lost: block instead of dropping under congestion.
    import zenoh

    session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)


class _Collector:
    def __init__(self):
        self.items: list[tuple[float, TrainProgress]] = []
        self.cond = threading.Condition()

    def __call__(self, sample) -> None:
        msg = TrainProgress.decode(sample.payload.to_bytes())
        with self.cond:
            self.items.append((time.monotonic(), msg))
            self.cond.notify_all()

    def wait_for(self, predicate, timeout_s: float) -> list[tuple[float, TrainProgress]]:
        with self.cond:
            assert self.cond.wait_for(lambda: predicate(self.items), timeout_s), self.items[-3:]
            return list(self.items)


@pytest.fixture
def store(router, tmp_path):
    port = free_port()
    env = _env(
        MM_STORE_DATA_DIR=str(tmp_path / "store"),
        MM_STORE_PORT=str(port),
        MM_STORE_TOKEN="test-token",
        MM_STORE_BUS="false",
    )
    with python_module("services.store", env=env) as proc:
        proc.wait_for_line("store ready", timeout=60)
        yield f"http://127.0.0.1:{port}"


def test_train_over_the_bus_and_store(router, bus_session, store, dataset_file):
    from shared.bus import wait_alive
    from shared.store_client import StoreClient

    env = _env(MM_STORE_URL=store, MM_STORE_TOKEN="test-token", MM_BUS_INSTANCE="t1",
               MM_DATA_DIR=str(dataset_file.parent))  # fmt: skip
    with python_module("services.trainer", env=env) as trainer:
        trainer.wait_for_line("trainer ready", timeout=60)
        assert wait_alive(bus_session, "trainer", "t1", timeout_s=10)
        progress = _Collector()
        # declared before the request on the same session: the router has it first
        sub = bus_session.declare_subscriber(keys.TRAINER_PROGRESS, progress)
        request = {"name": "cap-test", "method": "paper", "dataset": dataset_file.name}
        reply, err = _get(bus_session, json.dumps(request).encode())
        assert err is None, err
        assert reply.name == "cap-test" and reply.version == 1 and reply.uploaded
        assert reply.method == "paper" and reply.n_sequences == 8
        assert "loro_rms_deg_r2" in reply.metrics and "border_jump_deg" in reply.metrics
        request["method"] = "structured"
        reply2, err = _get(bus_session, json.dumps(request).encode())
        assert err is None, err
        assert reply2.version == 2 and reply2.method == "structured"
        assert reply2.metrics["border_jump_deg"] * 3 < reply.metrics["border_jump_deg"]
        items = progress.wait_for(lambda it: [m.stage for _, m in it].count("done") == 2, 10)
        sub.undeclare()
        stages = [m.stage for _, m in items]
        assert stages[0] == "load" and "construct" in stages and "evaluate" in stages
        assert stages.count("done") == 2
        for job in {m.job for _, m in items}:
            fractions = [m.fraction for _, m in items if m.job == job]
            assert fractions == sorted(fractions) and fractions[-1] == 1.0
        # (the rate limit itself is tested with a fake clock: test_units.py)
        with StoreClient(url=store) as client:
            detail = client.get("cap-test", arrays=False)
            assert detail["version"] == 2 and detail["method"] == "structured"
            assert detail["periodic"] is True
            traj = client.trajectory("cap-test", radius=2.0, steps=10)
            assert traj["postures"].shape == (10, 24)
            assert not any(k.startswith("manifold.") for k in detail["metrics"])
            # what the controller does: the stored document, conventions and all
            m, version = client.load_manifold("cap-test", 2)
            assert version == 2 and m.radius_scale == pytest.approx(3.0)
            assert m.is_periodic and m.method == "structured" and m.task == detail["task"]
            _, postures = m.trajectory(2.0, 10)
            np.testing.assert_allclose(postures, traj["postures"], atol=1e-9)
    assert trainer.proc.returncode == 0


def test_bad_requests_demos_and_shutdown(router, bus_session, small_dataset, tmp_path):
    from shared.bus import wait_alive

    env = _env(MM_TRAINER_UPLOAD="false", MM_BUS_INSTANCE="t2", MM_DATA_DIR=str(tmp_path))
    with python_module("services.trainer", env=env) as trainer:
        trainer.wait_for_line("trainer ready", timeout=60)
        # the token is declared after the queryable: once it is seen, queries are routed
        assert wait_alive(bus_session, "trainer", "t2", timeout_s=10)
        # bad requests get an ErrorReply naming the field
        cases = [
            (b"not json", None),
            (json.dumps({"name": "x", "colour": "red"}).encode(), "colour"),
            (json.dumps({"name": "x", "method": "magic"}).encode(), "method"),
            (json.dumps({"method": "paper"}).encode(), "name"),
            (json.dumps({"name": "x", "dataset": "no.npz"}).encode(), "dataset"),
            # paths from the bus are names in MM_DATA_DIR, never paths of their own
            (json.dumps({"name": "x", "dataset": str(tmp_path / "no.npz")}).encode(), "dataset"),
            (json.dumps({"name": "x", "dataset": "../../etc/passwd"}).encode(), "dataset"),
            (json.dumps({"name": "x"}).encode(), "dataset"),  # no demos collected yet
        ]
        for payload, field in cases:
            # (a retry: once in a while the very first query after start-up went unanswered)
            reply, err = _get(bus_session, payload, timeout=10, attempts=3)
            assert reply is None and err is not None, payload
            assert err.field == field, (payload, err)
        # demonstrations: two bad payloads are counted and dropped, the good ones collected
        _put(bus_session, keys.demo("cap-turning", 900), b"\x00garbage")
        _put(bus_session, keys.demo("cap-turning", 901), json.dumps({"sequence_id": 901}).encode())
        for s in small_dataset.sequences:
            msg = DemonstrationMessage.from_demonstration(s)
            _put(bus_session, keys.demo("cap-turning", s.sequence_id), msg.encode())
        done = DemosDone(
            task="cap-turning",
            sequence_ids=[s.sequence_id for s in small_dataset.sequences],
            seed=small_dataset.seed,
            demonstrator_version=small_dataset.demonstrator_version,
            summary=[],
        )
        _put(bus_session, keys.demos_done("cap-turning"), done.encode())
        line = trainer.wait_for_line("recording for cap-turning done", timeout=10)
        assert "done: 8 sequences" in line and "; 8 held" in line
        reply, err = _get(bus_session, json.dumps({"name": "from-demos", "method": "paper",
                                                   "evaluate": False}).encode())  # fmt: skip
        assert err is None, err
        assert reply.n_sequences == 8 and reply.uploaded is False and reply.version is None
        # a single radius: refused before training, naming the field
        bad = DemonstrationMessage(sequence_id=0, radius_cm=2.0, postures=[[0.0] * 24] * 5)
        for i in range(2):
            _put(
                bus_session,
                keys.demo("other", i),
                bad.model_copy(update={"sequence_id": i}).encode(),
            )
        trainer.wait_for_line("demonstration 1 for task other (2 held)", timeout=10)
        _, err = _get(bus_session, json.dumps({"name": "y", "task": "other"}).encode(), timeout=30)
        assert err is not None and err.field == "radius_cm"
        assert "at least 2 different radii" in err.error
        trainer.stop(signal.SIGTERM)
    assert trainer.proc.returncode == 0
    assert "2 bad messages dropped" in trainer.output


def test_sigterm_abandons_the_running_job_with_an_error_reply(router, bus_session, tmp_path):
    from shared.bus import wait_alive
    from shared.synthetic import make_dataset

    path = make_dataset(seed=0).save(tmp_path / "default-like.npz")  # a job of several seconds
    env = _env(MM_TRAINER_UPLOAD="false", MM_BUS_INSTANCE="t3", MM_DATA_DIR=str(tmp_path))
    with python_module("services.trainer", env=env) as trainer:
        trainer.wait_for_line("trainer ready", timeout=60)
        assert wait_alive(bus_session, "trainer", "t3", timeout_s=10)
        constructing = threading.Event()

        def on_progress(sample) -> None:
            if TrainProgress.decode(sample.payload.to_bytes()).stage == "construct":
                constructing.set()

        sub = bus_session.declare_subscriber(keys.TRAINER_PROGRESS, on_progress)
        result: list = []
        request = json.dumps({"name": "long", "method": "paper", "dataset": path.name}).encode()
        worker = threading.Thread(target=lambda: result.append(_get(bus_session, request)))
        worker.start()
        assert constructing.wait(30), "the job never started constructing"
        trainer.stop(signal.SIGTERM)
        worker.join(timeout=30)
        sub.undeclare()
    assert trainer.proc.returncode == 0
    ((reply, err),) = result
    assert reply is None and "shutting down" in err.error
    assert "abandoned" in trainer.output


def test_a_task_with_vendored_demonstrations_trains_on_request(router, bus_session, store):
    """door-opening: no dataset, nothing collected: the trainer learns from the vendored
    human demonstrations (and a little practice) and stores the manifold."""
    from shared.bus import wait_alive
    from shared.store_client import StoreClient

    env = _env(MM_STORE_URL=store, MM_STORE_TOKEN="test-token", MM_BUS_INSTANCE="t-door")
    with python_module("services.trainer", env=env) as trainer:
        trainer.wait_for_line("trainer ready", timeout=60)
        assert wait_alive(bus_session, "trainer", "t-door", timeout_s=10)
        request = {"name": "door", "task": "door-opening", "evaluate": False, "practice": 2}
        reply, err = _get(bus_session, json.dumps(request).encode())
        assert err is None, err
        assert (reply.name, reply.task, reply.version, reply.uploaded) == (
            "door",
            "door-opening",
            1,
            True,
        )
        assert reply.metrics["practice_episodes"] == 2
        with StoreClient(url=store) as client:
            manifold, version = client.load_manifold("door")
            human, _ = client.load_manifold("door-human")
        assert version == 1 and manifold.param_names == ["door_x", "door_y", "door_z"]
        assert manifold.posture_dim == 28 and human.n_samples == 25 * 60
