"""One training job, shared by the service and ``manifolds train`` (no Zenoh here).

validate -> construct -> evaluate -> figures -> upload, reporting progress through a
callback ``progress(stage, fraction, message)`` where ``fraction`` is the job's overall
progress in ``[0, 1]``.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from shared.construction import (
    MIN_SEQUENCES_PER_RADIUS,
    Construction,
    ConstructionError,
    PaperConfig,
    StructuredConfig,
    build,
    validate,
)
from shared.dataset import Dataset, Demonstration
from shared.errors import InputError
from shared.evaluation import Evaluation, evaluate
from shared.keys import DEFAULT_TASK
from shared.manifold import Manifold
from shared.messages.trainer import TrainReply
from shared.ukr import limit_blas_threads

log = logging.getLogger("mm.trainer")

Progress = Callable[[str, float, str], None]
#: upload(name, manifold, *, task, method, metrics) -> stored version
Uploader = Callable[..., int]

# Share of the job's progress per stage (evaluation retrains several times).
_SPAN = {"validate": (0.0, 0.02), "construct": (0.02, 0.35), "evaluate": (0.35, 0.95)}


def _no_progress(stage: str, fraction: float, message: str) -> None:
    pass


@dataclass
class JobResult:
    reply: TrainReply
    construction: Construction
    evaluation: Evaluation | None
    figures: list[Path] = field(default_factory=list)

    @property
    def manifold(self) -> Manifold:
        return self.construction.manifold


def store_upload(
    name: str, manifold: Manifold, *, task: str, method: str, metrics: dict[str, float]
) -> int:
    """Upload to the store's REST API (``MM_STORE_URL``, ``MM_STORE_TOKEN``); the new version."""
    from shared.settings import StoreClientSettings
    from shared.store_client import StoreClient

    settings = StoreClientSettings()
    # One Idempotency-Key for every attempt: after a timeout the retry learns the version
    # the store committed instead of storing a second one (or reporting a failure).
    with StoreClient(settings) as store:
        created = store.upload(name, manifold.to_dict(), task=task, method=method, metrics=metrics)
    if created.get("replayed"):
        log.info("%s v%s was stored by an earlier attempt (Idempotency-Key %s)", name,
                 created["version"], created.get("idempotency_key"))  # fmt: skip
    return int(created["version"])


class Throttle:
    """Passes progress on at most ``hz`` times per second (stage changes always pass)."""

    def __init__(self, sink: Progress, hz: float = 4.0):
        self.sink = sink
        self.period = 1.0 / hz
        self._last = -1e9
        self._stage: str | None = None
        self._lock = threading.Lock()

    def __call__(self, stage: str, fraction: float, message: str) -> None:
        now = time.monotonic()
        with self._lock:
            if stage == self._stage and now - self._last < self.period and fraction < 1.0:
                return
            self._stage, self._last = stage, now
        self.sink(stage, fraction, message)


def run_job(
    sequences: Dataset | list[Demonstration],
    *,
    name: str,
    method: str,
    task: str = DEFAULT_TASK,
    run_evaluation: bool = True,
    upload: Uploader | None = None,
    figures_dir: str | Path | None = None,
    progress: Progress = _no_progress,
    config: PaperConfig | StructuredConfig | None = None,
    max_iter: int | None = None,
    blas_threads: int | None = 1,
    min_per_radius: int = MIN_SEQUENCES_PER_RADIUS,
) -> JobResult:
    """Build, evaluate, draw and upload one manifold. Raises ConstructionError on bad input.

    ``blas_threads``: at most this many BLAS threads while training (1 is much faster on a
    busy machine; ``None`` or 0 leaves the pool alone).
    """
    with limit_blas_threads(blas_threads or None):
        return _run_job(
            sequences,
            name=name,
            method=method,
            task=task,
            run_evaluation=run_evaluation,
            upload=upload,
            figures_dir=figures_dir,
            progress=progress,
            config=config,
            max_iter=max_iter,
            min_per_radius=min_per_radius,
        )


def _run_job(
    sequences: Dataset | list[Demonstration],
    *,
    name: str,
    method: str,
    task: str,
    run_evaluation: bool,
    upload: Uploader | None,
    figures_dir: str | Path | None,
    progress: Progress,
    config: PaperConfig | StructuredConfig | None,
    max_iter: int | None,
    min_per_radius: int,
) -> JobResult:
    seqs = sequences.sequences if isinstance(sequences, Dataset) else list(sequences)

    def staged(stage: str) -> Progress:
        lo, hi = _SPAN[stage]
        return lambda s, f, m: progress(s, lo + (hi - lo) * min(max(f, 0.0), 1.0), m)

    progress("validate", 0.0, f"validating {len(seqs)} sequences")
    groups = validate(seqs, method, min_per_radius=min_per_radius)  # before any training
    radii = list(groups)
    staged("validate")("validate", 1.0, f"{len(seqs)} sequences, radii {radii} cm")
    construction = build(
        seqs, method, config, staged("construct"), task=task, max_iter=max_iter,
        min_per_radius=min_per_radius,
    )  # fmt: skip
    log.info(
        "%s: %s manifold built from %d samples in %.2f s",
        name, method, construction.n_samples, construction.train_time_s,
    )  # fmt: skip
    evaluation = None
    metrics: dict[str, float] = {"train_time_s": construction.train_time_s}
    if run_evaluation:
        evaluation = evaluate(
            construction, seqs, config=config, progress=staged("evaluate"), max_iter=max_iter
        )
        metrics = evaluation.metrics
    figures: list[Path] = []
    if figures_dir is not None:
        from services.trainer import figures as fig

        progress("figures", 0.95, f"writing figures to {figures_dir}")
        figures = fig.write(figures_dir, name, construction.manifold, {method: metrics})
    version: int | None = None
    if upload is not None:
        progress("upload", 0.97, "uploading to the store")
        version = int(
            upload(name, construction.manifold, task=task, method=method, metrics=metrics)
        )
    reply = TrainReply(
        name=name,
        version=version,
        method=method,  # type: ignore[arg-type]
        task=task,
        uploaded=version is not None,
        n_sequences=construction.n_sequences,
        n_samples=construction.n_samples,
        radii_cm=[float(r) for r in radii],
        parameters=construction.manifold.param_names,
        train_time_s=construction.train_time_s,
        metrics={k: float(v) for k, v in metrics.items()},
    )
    progress("done", 1.0, f"{name}: done" + (f", stored as version {version}" if version else ""))
    return JobResult(reply, construction, evaluation, figures)


def run_vendored_job(
    task_name: str,
    *,
    name: str,
    run_evaluation: bool = True,
    upload: Uploader | None = None,
    progress: Progress = _no_progress,
    practice_seeds: range | None = None,
    demonstrations: list | None = None,
) -> list[TrainReply]:
    """Train a task's learner on its vendored demonstrations (``Task.learner``): one reply
    per manifold it learns, the first the task's own (stored as ``name``, the others as
    ``name`` plus their suffix). ConstructionError if the task has no learner."""
    from shared import tasks

    task = tasks.get(task_name)
    if task.learner is None:
        raise ConstructionError(
            f"no dataset given and {task.name} has no vendored demonstrations", "dataset"
        )
    where = f"{len(demonstrations)} collected" if demonstrations else str(task.demonstrations)
    progress("load", 0.0, f"the demonstrations ({where})")
    kwargs: dict = {} if practice_seeds is None else {"practice_seeds": practice_seeds}
    if demonstrations:
        kwargs["demonstrations"] = demonstrations
    with limit_blas_threads(1):  # as run_job: the same results, faster on a busy machine
        learned = task.learner_function()(
            task, run_evaluation=run_evaluation, progress=progress, **kwargs
        )
    replies = []
    for suffix, manifold, metrics in learned:
        version = None
        if upload is not None:
            progress("upload", 0.97, f"uploading {name + suffix} to the store")
            version = int(upload(name + suffix, manifold, task=task.name,
                                 method=manifold.method, metrics=metrics))  # fmt: skip
        replies.append(TrainReply(
            name=name + suffix, version=version, method=manifold.method, task=task.name,
            uploaded=version is not None, n_sequences=int(metrics.get("n_sequences", 0)),
            n_samples=manifold.n_samples, radii_cm=[], parameters=manifold.param_names,
            train_time_s=float(metrics.get("train_time_s", 0.0)),
            metrics={k: float(v) for k, v in metrics.items()},
        ))  # fmt: skip
    progress("done", 1.0, f"{name}: done")
    return replies


def describe_error(exc: BaseException) -> tuple[str, str | None]:
    """(message, field) for an ErrorReply."""
    if isinstance(exc, InputError):  # ConstructionError, a refused path, ...
        return str(exc), exc.field
    return f"{type(exc).__name__}: {exc}", None


__all__ = [
    "JobResult",
    "Throttle",
    "describe_error",
    "run_job",
    "run_vendored_job",
    "store_upload",
]
