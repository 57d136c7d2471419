"""DAPG's human door demonstrations imported by the datasource service, replayed through a
door physics, published like any recording, and trained on by the trainer service:
router, physics, datasource, trainer and store as processes."""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator

import pytest
import zenoh

from shared import bus, keys
from shared.messages.demos import DemosDone, RecordReply
from shared.messages.trainer import DemonstrationMessage, TrainReply
from shared.settings import BusSettings
from shared.tasks import door_opening as door
from tests.utils import Proc, free_port, python_module, service_env

pytestmark = pytest.mark.slow
DOOR_HAND = "dapgdoor"


@pytest.fixture(scope="module")
def system(router_endpoint: str, tmp_path_factory) -> Iterator[dict[str, Proc]]:
    port = free_port()
    store_dir = tmp_path_factory.mktemp("store")
    specs = {
        "store": ("services.store", "store ready", dict(
            MM_STORE_DATA_DIR=str(store_dir), MM_STORE_PORT=str(port), MM_STORE_BUS="false")),
        "physics": ("services.physics", "physics ready", dict(
            MM_PHYSICS_HAND=DOOR_HAND, MM_PHYSICS_TASK=door.TASK, MM_PHYSICS_CLOCK="lockstep",
            MM_BUS_INSTANCE="dapg-physics")),
        "datasource": ("services.datasource", "datasource ready", dict(
            MM_BUS_INSTANCE="dapg-ds")),
        "trainer": ("services.trainer", "trainer ready", dict(
            MM_STORE_URL=f"http://127.0.0.1:{port}", MM_BUS_INSTANCE="dapg-trainer")),
    }  # fmt: skip
    procs: dict[str, Proc] = {}
    try:
        for name, (module, _, env) in specs.items():
            procs[name] = python_module(module, env=service_env(router_endpoint, **env)).__enter__()
        for name, (_, ready, _) in specs.items():
            procs[name].wait_for_line(ready, timeout=90)
        yield procs
        for name, proc in procs.items():
            assert proc.alive(), f"{name} died:\n{proc.output[-2000:]}"
    finally:
        for proc in procs.values():
            proc.__exit__(None, None, None)


class _Collect:
    def __init__(self) -> None:
        self.items: dict[str, bytes] = {}
        self.done = threading.Event()

    def __call__(self, sample: zenoh.Sample) -> None:
        last = str(sample.key_expr).rsplit("/", 1)[1]
        self.items[last] = sample.payload.to_bytes()
        if last == "done":
            self.done.set()


def test_imported_replayed_published_and_trained(system, router_endpoint: str) -> None:
    with bus.open_session(BusSettings(connect=[router_endpoint])) as session:
        got = _Collect()
        session.declare_subscriber(keys.demos_any(door.TASK), got)
        req = {"source": "dapg", "task": door.TASK, "replay": True, "hand": DOOR_HAND}
        raw = bus.query(session, keys.DATASOURCE_RECORD, json.dumps(req).encode(), timeout_s=300)
        reply = RecordReply.decode(raw)
        assert reply.task == door.TASK and reply.sequence_ids == list(range(25))
        assert got.done.wait(30)
        assert DemosDone.decode(got.items["done"]).sequence_ids == list(range(25))
        msgs = [DemonstrationMessage.decode(got.items[str(i)]) for i in range(25)]
        for m in msgs:
            assert m.source == "dapg-replayed" and len(m.postures[0]) == 28
            assert set(m.params) == set(door.DOOR_POS_NAMES)
            assert len(m.signals["hinge"]) == len(m.postures)
        # physics-corrected: the postures are where the arm and hand went, not the commands
        opened = sum(max(m.signals["hinge"]) >= door.SUCCESS_HINGE_RAD for m in msgs)
        assert opened == 8  # the people's actions replayed from rest in this simulator

        # the trainer collected them and learns the door from them (no practice: quick)
        train = {"name": "door-bus", "task": door.TASK, "evaluate": False, "practice": 0}
        raw = bus.query(session, keys.TRAINER_TRAIN, json.dumps(train).encode(), timeout_s=300)
        trained = TrainReply.decode(raw)
        assert (trained.name, trained.version, trained.n_samples) == ("door-bus", 1, 25 * 60)
        assert trained.parameters == list(door.DOOR_POS_NAMES)


@pytest.mark.parametrize(
    ("request_", "field", "message"),
    [
        ({"source": "dapg", "task": door.TASK, "dapg": "../../etc/passwd.npz"}, "dapg", "pattern"),
        ({"source": "dapg", "task": door.TASK, "dapg": "missing.npz"}, "dapg", "cannot read"),
        ({"source": "dapg", "task": door.TASK, "replay": True}, None, "replay needs hand"),
        ({"source": "dapg"}, "task", "no vendored demonstrations"),
        (
            {"source": "dapg", "task": door.TASK, "replay": True, "hand": "nobody"},
            None,
            "without a reply",
        ),
    ],
    ids=["traversal", "missing-file", "replay-without-hand", "cap-task", "no-such-physics"],
)
def test_bad_import_requests_name_the_problem(
    system, router_endpoint: str, request_: dict, field: str | None, message: str
) -> None:
    with bus.open_session(BusSettings(connect=[router_endpoint])) as session:
        with pytest.raises(bus.BusError, match=message) as err:
            bus.query(session, keys.DATASOURCE_RECORD, json.dumps(request_).encode(),
                      timeout_s=30)  # fmt: skip
        if field is not None:
            assert field in str(err.value)
        # and the service still answers
        info = bus.query(session, keys.physics_info(DOOR_HAND))
        assert b"door-opening" in info
