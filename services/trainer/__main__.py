"""``python -m services.trainer``: the trainer service (thin Zenoh transport).

* collects demonstrations from ``mm/demos/<task>/<sequence-id>`` (bad payloads are
  counted and dropped);
* answers ``mm/trainer/train`` (``TrainRequest`` -> ``TrainReply`` or ``ErrorReply``):
  trains on the request's dataset file or on the collected demonstrations, one job at
  a time, in a worker thread;
* publishes ``TrainProgress`` on ``mm/trainer/progress`` (at most MM_TRAINER_PROGRESS_HZ);
* uploads the manifold to the store over REST (``MM_STORE_URL``) unless
  ``MM_TRAINER_UPLOAD=false``;
* declares ``mm/alive/trainer/<instance>`` when ready; stops on SIGINT/SIGTERM.
"""

from __future__ import annotations

import itertools
import logging
import queue
import sys
import threading
from typing import Any

import zenoh
from pydantic import ValidationError

from services.trainer.settings import TrainerSettings
from shared import keys, tasks
from shared.bus import (
    DropCounter,
    accept,
    declare_alive,
    decode_sample,
    open_session_or_fail,
    put_json,
    receive_loop,
    reply_error,
    reply_json,
    shutdown_on_signals,
)
from shared.dataset import Dataset, DatasetError, Demonstration
from shared.errors import InputError, ShuttingDown
from shared.keys import DEFAULT_TASK
from shared.messages import RequestError
from shared.messages.demos import DemosDone
from shared.messages.trainer import DemonstrationMessage, TrainProgress, TrainRequest
from shared.settings import BusSettings, DataSettings, load_or_fail

log = logging.getLogger("mm.trainer")


def decode_demo(payload: bytes, task: str = DEFAULT_TASK) -> Demonstration | DemonstrationMessage:
    """A demonstration message -> :class:`shared.dataset.Demonstration` (raises on bad input);
    for a task with its own learner (door opening) the message itself, which it reads."""
    msg = DemonstrationMessage.decode(payload)
    if _has_learner(task):
        return msg
    return msg.to_demonstration()


def _has_learner(task: str) -> bool:
    try:
        return tasks.get(task).learner is not None
    except InputError:
        return False


class Demos:
    """Demonstrations collected from the bus, per task (thread-safe, bounded)."""

    def __init__(self, limit: int):
        self.limit = limit
        self._lock = threading.Lock()
        self._by_task: dict[str, dict[int, Demonstration]] = {}

    def add(self, task: str, seq: Demonstration) -> None:
        with self._lock:
            demos = self._by_task.setdefault(task, {})
            demos[seq.sequence_id] = seq
            while len(demos) > self.limit:
                demos.pop(next(iter(demos)))

    def get(self, task: str) -> list[Demonstration]:
        with self._lock:
            return [s for _, s in sorted(self._by_task.get(task, {}).items())]


class Worker(threading.Thread):
    """Runs one job at a time; replies to the query when the job ends."""

    def __init__(self, session: zenoh.Session, settings: TrainerSettings, demos: Demos):
        super().__init__(name="trainer-worker", daemon=True)
        self.session = session
        self.settings = settings
        self.demos = demos
        self.jobs: queue.Queue[tuple[Any, TrainRequest] | None] = queue.Queue()
        self.counter = itertools.count(1)
        self.stopping = threading.Event()

    def shutdown(self, timeout_s: float = 10.0) -> None:
        """Abandon the running job at its next progress step and refuse the queued ones,
        each with an error reply, while the session is still open."""
        self.stopping.set()
        while True:
            try:
                item = self.jobs.get_nowait()
            except queue.Empty:
                break
            if item is not None:
                query, _ = item
                reply_error(query, "the trainer is shutting down: job not started")
                query.drop()
        self.jobs.put(None)
        self.join(timeout=timeout_s)
        if self.is_alive():
            log.warning("the running job did not stop within %.0f s of the shutdown", timeout_s)

    def run(self) -> None:
        while True:
            item = self.jobs.get()
            if item is None:
                return
            query, request = item
            try:
                self.handle(query, request)
            finally:
                query.drop()  # sends the final reply marker

    def handle(self, query: Any, request: TrainRequest) -> None:
        from services.trainer.jobs import (
            Throttle,
            describe_error,
            run_job,
            run_vendored_job,
            store_upload,
        )

        job = f"{request.name}-{next(self.counter)}"

        def publish(stage: str, fraction: float, message: str) -> None:
            msg = TrainProgress(job=job, stage=stage, fraction=float(fraction), message=message)
            try:
                put_json(self.session, keys.TRAINER_PROGRESS, msg)
            except Exception as exc:  # noqa: BLE001 - progress must not kill a job
                log.warning("cannot publish progress: %s", exc)

        throttled = Throttle(publish, self.settings.progress_hz)

        def progress(stage: str, fraction: float, message: str) -> None:
            if self.stopping.is_set():
                raise ShuttingDown("the trainer is shutting down: job abandoned")
            throttled(stage, fraction, message)

        try:
            if request.dataset is not None:
                progress("load", 0.0, f"loading {request.dataset}")
                path = DataSettings().resolve(request.dataset, "dataset")
                try:
                    sequences: Dataset | list[Demonstration] = Dataset.load(path)
                except DatasetError as exc:
                    raise RequestError(str(exc), "dataset") from None
            else:
                sequences = self.demos.get(request.task)
            upload = store_upload if (self.settings.upload and request.upload) else None
            if request.dataset is None and _has_learner(request.task):
                # the task's own learner, on what was collected or else its vendored data
                replies = run_vendored_job(
                    request.task, name=request.name, upload=upload, progress=progress,
                    demonstrations=sequences or None,
                    run_evaluation=request.evaluate and self.settings.evaluate,
                    practice_seeds=None if request.practice is None else range(request.practice),
                )  # fmt: skip
                reply_json(query, replies[0])
                log.info("job %s done: %s v%s", job, replies[0].name, replies[0].version)
                return
            if not sequences:
                raise RequestError(
                    f"no dataset given and no demonstrations collected for task "
                    f"{request.task!r} (on {keys.DEMOS_ALL})",
                    "dataset",
                )
            result = run_job(
                sequences,
                name=request.name,
                method=request.method,
                task=request.task,
                run_evaluation=request.evaluate and self.settings.evaluate,
                upload=upload,
                figures_dir=self.settings.figures_dir,
                progress=progress,
                max_iter=self.settings.max_iter,
                blas_threads=self.settings.blas_threads,
                min_per_radius=self.settings.min_sequences_per_radius,
            )
        except ShuttingDown:
            log.warning("job %s abandoned: shutting down", job)
            publish("failed", 1.0, "the trainer is shutting down")
            reply_error(query, "the trainer is shutting down: job abandoned")
            return
        except RequestError as exc:
            publish("failed", 1.0, str(exc))
            reply_error(query, str(exc), exc.field)
            return
        except Exception as exc:  # noqa: BLE001 - a failed job is an error reply, not a crash
            message, field = describe_error(exc)
            log.warning("job %s failed: %s", job, message)
            publish("failed", 1.0, message)
            reply_error(query, message, field)
            return
        reply_json(query, result.reply)
        log.info(
            "job %s done: %s v%s (%s)",
            job, result.reply.name, result.reply.version, request.method,
        )  # fmt: skip


def _demo_task(key: str) -> tuple[str, str] | None:
    parts = key.split("/")
    if len(parts) != 4 or parts[0] != keys.ROOT or parts[1] != "demos":
        return None
    return parts[2], parts[3]


def main() -> int:
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    settings = load_or_fail(TrainerSettings)
    bus = load_or_fail(BusSettings)
    drops = DropCounter(log)
    demos = Demos(settings.max_demos)
    with shutdown_on_signals() as stop:
        with open_session_or_fail(bus) as session:
            worker = Worker(session, settings, demos)
            worker.start()
            sub = session.declare_subscriber(keys.DEMOS_ALL, zenoh.handlers.FifoChannel(1024))
            queryable = session.declare_queryable(
                keys.TRAINER_TRAIN, zenoh.handlers.FifoChannel(64)
            )
            receivers = [
                receive_loop(sub, lambda sample: _on_demo(sample, demos, drops), "trainer-demos"),
                receive_loop(queryable, lambda query: _on_query(query, worker), "trainer-train"),
            ]
            token = declare_alive(session, "trainer", bus.instance)
            log.info(
                "trainer ready (instance %s, upload %s, store %s)",
                bus.instance, "on" if settings.upload else "off", _store_url(),
            )  # fmt: skip
            stop.wait()
            token.undeclare()
            worker.shutdown()  # error replies to the running and queued jobs, session still open
        for thread in receivers:  # the closed session ended their channels
            thread.join(timeout=2)
    log.info("trainer stopped (%d bad messages dropped)", drops.total)
    return 0


def _store_url() -> str:
    from shared.settings import StoreClientSettings

    try:
        return StoreClientSettings().url
    except ValidationError:
        return "?"


def _on_demo(sample: Any, demos: Demos, drops: DropCounter) -> None:
    key = str(sample.key_expr)
    parsed = _demo_task(key)
    if parsed is None:
        drops.drop(key, "not a demo key")
        return
    task, last = parsed
    if last == "done":
        done = decode_sample(sample, DemosDone.decode, drops, DemosDone.max_bytes, key)
        if done is not None:
            log.info(
                "recording for %s done: %d sequences (seed %s); %d held",
                task, len(done.sequence_ids), done.seed, len(demos.get(task)),
            )  # fmt: skip
        return
    seq = decode_sample(
        sample, lambda p: decode_demo(p, task), drops, DemonstrationMessage.max_bytes, key
    )
    if seq is None:
        return
    if last.isdigit() and int(last) != seq.sequence_id:
        drops.drop(key, f"sequence_id {seq.sequence_id} does not match the key")
        return
    demos.add(task, seq)
    log.info("demonstration %d for task %s (%d held)", seq.sequence_id, task, len(demos.get(task)))


def _on_query(query: Any, worker: Worker) -> None:
    request = accept(query, TrainRequest, "trainer", worker.stopping)
    if request is not None:
        worker.jobs.put((query, request))


if __name__ == "__main__":
    sys.exit(main())
