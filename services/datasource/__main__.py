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

import zenoh

from services.datasource import recorder as rec
from services.datasource.physics_client import BusPhysics
from services.datasource.settings import DatasourceSettings
from shared import bus, keys
from shared.dataset import DatasetError
from shared.messages import RequestError
from shared.messages.demos import (
    DemosDone,
    DemoSequence,
    RadiusSummary,
    RecordReply,
    RecordRequest,
)
from shared.settings import BusSettings, load_or_fail

log = logging.getLogger("mm.datasource")


def handle_record(
    session: zenoh.Session,
    settings: DatasourceSettings,
    payload: bytes | None,
    stop: threading.Event | None = None,
) -> bytes:
    req = RecordRequest.parse(payload)
    t0 = time.perf_counter()
    physics = BusPhysics(session, settings.hand, settings.step_timeout_s)
    physics.check()

    def publish(r: rec.Recorded) -> None:
        if stop is not None and stop.is_set():
            raise ShuttingDown("the datasource is shutting down: recording abandoned")
        s = r.sequence
        msg = DemoSequence.from_sequence(s)
        bus.put_json(session, keys.demo(req.task, s.sequence_id), msg)
        log.info(
            "sequence %d (r=%.2f cm): %d postures, cap +%.1f deg",
            s.sequence_id,
            s.radius_cm,
            len(s),
            s.turned_deg,
        )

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
    if req.out:
        try:
            dataset.save(req.out)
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
        for r in rec.summary_rows(dataset, recorded)
    ]
    done = DemosDone(
        task=req.task,
        sequence_ids=[s.sequence_id for s in dataset.sequences],
        seed=req.seed,
        demonstrator_version=dataset.demonstrator_version,
        summary=summary,
        out=req.out,
    )
    bus.put_json(session, keys.demos_done(req.task), done)
    return RecordReply(**done.model_dump(), record_time_s=time.perf_counter() - t0).encode()


class ShuttingDown(Exception):
    """Raised between sequences once the service stops, so the query gets an error reply."""


def _serve(
    session: zenoh.Session,
    queryable: zenoh.Queryable,
    settings: DatasourceSettings,
    stop: threading.Event,
) -> None:
    while not stop.is_set():
        try:
            query = queryable.try_recv()
        except zenoh.ZError:
            return
        if query is None:
            time.sleep(0.01)
            continue
        with query:
            payload = query.payload.to_bytes() if query.payload is not None else None
            try:
                reply = handle_record(session, settings, payload, stop)
            except RequestError as exc:
                log.warning("record request refused: %s", exc)
                bus.reply_error(query, str(exc), exc.field)
                continue
            except ShuttingDown as exc:
                log.warning("%s", exc)
                bus.reply_error(query, str(exc))
                continue
            except (bus.BusError, rec.RecordError) as exc:
                log.error("recording failed: %s", exc)
                bus.reply_error(query, str(exc))
                continue
            except Exception as exc:  # noqa: BLE001 - keep serving
                log.exception("recording failed")
                bus.reply_error(query, f"{type(exc).__name__}: {exc}")
                continue
            query.reply(query.key_expr, reply, encoding=zenoh.Encoding.APPLICATION_JSON)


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
            worker = threading.Thread(
                target=_serve, args=(session, queryable, settings, stop), daemon=True
            )
            worker.start()
            token = bus.declare_alive(session, "datasource", bus_settings.instance)
            log.info("datasource ready (physics hand %s)", settings.hand)
            print(f"datasource ready {keys.DATASOURCE_RECORD}", flush=True)
            try:
                stop.wait()
            finally:
                token.undeclare()
                # a recording ends at its next sequence (~2 s) and replies while the
                # session is still open
                worker.join(timeout=10)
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
