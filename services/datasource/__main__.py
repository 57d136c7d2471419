"""``python -m services.datasource``: records demonstrations on request over Zenoh.

Serves ``mm/datasource/record`` (one recording at a time, FifoChannel loop);
publishes each finished sequence on ``mm/demos/<task>/<sequence-id>`` and then
``mm/demos/<task>/done``, and replies with the summary. It drives the physics
service of ``MM_DATASOURCE_HAND`` in lockstep.
"""

from __future__ import annotations

import argparse
import logging
import sys
import threading
import time
from typing import Any

import zenoh

from services.datasource import mcap_import
from services.datasource import recorder as rec
from services.datasource.settings import DatasourceSettings
from shared import bus, keys
from shared.dataset import DatasetError
from shared.errors import ShuttingDown
from shared.messages import ENCODING_JSON, RequestError
from shared.messages.demos import (
    DemonstrationMessage,
    DemosDone,
    RadiusSummary,
    RecordReply,
    RecordRequest,
)
from shared.physics_client import PhysicsClient
from shared.settings import BusSettings, DataSettings, load_or_fail

log = logging.getLogger("mm.datasource")


def handle_record(
    session: zenoh.Session,
    settings: DatasourceSettings,
    payload: bytes | None,
    stop: threading.Event | None = None,
) -> bytes:
    req = RecordRequest.parse(payload)
    t0 = time.perf_counter()
    if req.out:
        DataSettings().resolve(req.out, "out")  # refused before any work, not after it
    if req.source == "mcap":
        return _import_mcap(session, req, t0)
    if req.source == "dapg":
        return _import_dapg(session, settings, req, t0, stop)
    physics = PhysicsClient(session, settings.hand, settings.step_timeout_s, stop)
    physics.info()  # "start the physics service" if it is not there

    def publish(r: rec.Recorded) -> None:
        if stop is not None and stop.is_set():
            raise ShuttingDown("the datasource is shutting down: recording abandoned")
        s = r.sequence
        msg = DemonstrationMessage.from_demonstration(s)
        bus.put_json(session, keys.demo(req.task, s.sequence_id), msg)
        log.info(
            "sequence %d (r=%.2f cm): %d postures, cap +%.1f deg",
            s.sequence_id,
            s.radius_cm,
            len(s),
            s.turned_deg,
        )

    # The hand is ours for the recording, and its clock is: a lockstep lease stops a
    # real-time physics, so the same seed gives the same bytes (docs/physics.md).
    with physics.lease(rec.LEASE_HOLDER, settings.lease_ttl_s, lockstep=True):
        dataset, recorded = rec.record_dataset(
            physics,
            req.radii_cm,
            req.sequences,
            req.seed,
            settings.min_turn_deg,
            settings.max_attempts,
            on_sequence=publish,
            task=req.task,
        )
    return _complete(session, req, dataset, rec.summary_rows(dataset, recorded), req.seed, t0)


def _complete(
    session: zenoh.Session,
    req: RecordRequest,
    dataset: Any,
    rows: list[dict],
    seed: int | None,
    t0: float,
) -> bytes:
    """Write the dataset if asked, publish ``done`` and build the reply of a recording."""
    if req.out:
        try:
            dataset.save(DataSettings().resolve(req.out, "out"))
        except (OSError, DatasetError) as exc:
            raise RequestError(f"cannot write {req.out}: {exc}", "out") from None
    summary = [
        RadiusSummary(
            radius_cm=r["radius_cm"],
            sequences=r["sequences"],
            postures=r["postures"],
            turned_deg_min=r["turned_deg_min"],
            turned_deg_mean=r["turned_deg_mean"],
            attempts=r["attempts"],
        )
        for r in rows
    ]
    done = DemosDone(
        task=req.task,
        sequence_ids=[s.sequence_id for s in dataset.sequences],
        seed=seed,
        demonstrator_version=dataset.demonstrator_version,
        summary=summary,
        out=req.out,
    )
    bus.put_json(session, keys.demos_done(req.task), done)
    return RecordReply(**done.model_dump(), record_time_s=time.perf_counter() - t0).encode()


def _import_mcap(session: zenoh.Session, req: RecordRequest, t0: float) -> bytes:
    """``source: mcap``: the files' JointState topics as demonstrations, published like a
    recording (``mm/demos/<task>/<id>`` each, then ``done``)."""
    radii = req.mcap_radius_cm or [None]
    per_file = radii * len(req.mcap) if len(radii) == 1 else radii
    data = DataSettings()
    files = [str(data.resolve(f, f"mcap.{i}")) for i, f in enumerate(req.mcap)]
    dataset = mcap_import.import_mcap(files, per_file, req.samples, task=req.task)
    for s in dataset.sequences:
        bus.put_json(
            session, keys.demo(req.task, s.sequence_id), DemonstrationMessage.from_demonstration(s)
        )
    log.info(
        "imported %d demonstrations from %d MCAP file(s)", len(dataset.sequences), len(req.mcap)
    )
    rows = [{**r, "attempts": r["sequences"]} for r in dataset.summary()]  # none redone
    return _complete(session, req, dataset, rows, None, t0)


def _import_dapg(
    session: zenoh.Session,
    settings: DatasourceSettings,
    req: RecordRequest,
    t0: float,
    stop: threading.Event | None,
) -> bytes:
    """``source: dapg``: the task's vendored DAPG demonstrations (optionally replayed through
    physics), published like a recording: ``mm/demos/<task>/<id>`` each, then ``done``."""
    from services.datasource import dapg_import
    from shared import dapg, tasks
    from shared.door_learning import VENDORED_FILE

    task = tasks.get(req.task)
    if task.demonstrations is None:
        raise RequestError(f"task: {task.name} has no vendored demonstrations", "task")
    path = task.demonstrations / (req.dapg or VENDORED_FILE)
    try:
        demos = dapg.load(path)
    except dapg.DapgError as exc:
        raise RequestError(str(exc), "dapg") from None
    if req.replay:
        physics = PhysicsClient(session, req.hand, settings.step_timeout_s, stop)
        info = physics.info()
        if info.task.get("name") != task.name:
            raise RequestError(
                f"hand: physics {req.hand} runs {info.task.get('name')}, not {task.name}", "hand"
            )
        with physics.lease(rec.LEASE_HOLDER, settings.lease_ttl_s, lockstep=True):
            msgs = dapg_import.messages(demos, physics)  # all checked before any is published
    else:
        physics = None
        msgs = dapg_import.messages(demos, None)
    for m in msgs:
        bus.put_json(session, keys.demo(task.name, m.sequence_id), m)
    log.info("imported %d DAPG demonstrations from %s%s", len(msgs), path.name,
             " (replayed through physics)" if physics else "")  # fmt: skip
    done = DemosDone(
        task=task.name,
        sequence_ids=[m.sequence_id for m in msgs],
        seed=None,
        demonstrator_version=msgs[0].source if msgs else "dapg",
        summary=[],
        out=None,
    )
    bus.put_json(session, keys.demos_done(task.name), done)
    return RecordReply(**done.model_dump(), record_time_s=time.perf_counter() - t0).encode()


class Recorder:
    """Answers record requests one at a time (``busy`` is held while one runs)."""

    def __init__(self, session: zenoh.Session, settings: DatasourceSettings, stop: threading.Event):
        self.session = session
        self.settings = settings
        self.stop = stop
        self.busy = threading.Lock()

    def __call__(self, payload: bytes | None) -> bytes:
        with self.busy:
            if self.stop.is_set():
                raise ShuttingDown("the datasource is shutting down")
            return handle_record(self.session, self.settings, payload, self.stop)


def run(settings: DatasourceSettings, bus_settings: BusSettings) -> int:
    with bus.shutdown_on_signals() as stop:
        try:
            session = bus.open_session(bus_settings)
        except bus.BusError as exc:
            log.error("%s", exc)
            return 2
        with session:
            queryable = session.declare_queryable(
                keys.DATASOURCE_RECORD, zenoh.handlers.FifoChannel(16)
            )
            recorder = Recorder(session, settings, stop)
            answering = threading.Lock()
            receiver = bus.serve(queryable, recorder, ENCODING_JSON, "datasource-record",
                                 answering=answering)  # fmt: skip
            token = bus.declare_alive(session, "datasource", bus_settings.instance)
            log.info("datasource ready (physics hand %s)", settings.hand)
            print(f"datasource ready {keys.DATASOURCE_RECORD}", flush=True)
            try:
                stop.wait()
            finally:
                token.undeclare()
                # The request under way (a recording ends at its next sequence, ~2 s) is
                # answered while the session is still open: ``answering`` is free once its
                # reply is out. (Waiting on the recorder's ``busy`` lost the reply in about
                # one run of four: the handler frees it before the reply is sent.)
                if answering.acquire(timeout=15):
                    answering.release()
        receiver.join(timeout=2)  # the closed session ended its channel
    log.info("datasource stopped")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m services.datasource",
        description="record demonstrations on mm/datasource/record (MM_DATASOURCE_*, MM_BUS_*)",
    )
    parser.add_argument("-v", "--verbose", action="store_true")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    return run(load_or_fail(DatasourceSettings), load_or_fail(BusSettings))


if __name__ == "__main__":
    sys.exit(main())
