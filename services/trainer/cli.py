"""``manifolds train``: build a Manipulation Manifold from a dataset file, with a progress bar.

Runs the same job as the trainer service (``mm/trainer/train``) in this process,
prints the evaluation table and uploads the result to the store over REST
(``MM_STORE_URL``, ``MM_STORE_TOKEN``) unless ``--no-upload``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

from shared.keys import DEFAULT_TASK
from shared.messages.trainer import METHODS

HELP = "build a Manipulation Manifold from a dataset file (paper or structured method)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--dataset",
        help="dataset file (.npz, docs/dataset.md); default: the task's vendored "
        "demonstrations (door-opening: DAPG's 25 human ones)",
    )
    parser.add_argument(
        "--method",
        choices=(*METHODS, "both"),
        default="paper",
        help="construction method (both: NAME-paper and NAME-structured, one table)",
    )
    parser.add_argument("--name", help="store name of the manifold (default: the task's name)")
    parser.add_argument(
        "--practice",
        type=int,
        default=None,
        metavar="N",
        help="tasks with vendored demonstrations: practice episodes on env seeds 0..N-1 "
        "whose successes are learned from too (default 100; 0: the demonstrations only)",
    )
    parser.add_argument("--task", default=DEFAULT_TASK)
    parser.add_argument("--json", action="store_true", help="print the reply(s) as JSON only")
    parser.add_argument("--no-upload", action="store_true", help="do not upload to the store")
    parser.add_argument("--no-eval", action="store_true", help="skip the evaluation")
    parser.add_argument("--figures", metavar="DIR", help="write the PNG figures to DIR")
    parser.add_argument("--max-iter", type=int, default=None, help="override the iteration limit")
    parser.add_argument(
        "--min-per-radius", type=int, default=2, help="refuse radii with fewer sequences (2)"
    )


class ProgressBar:
    """A one-line progress bar on stderr (silent when stderr is not a terminal and quiet)."""

    def __init__(self, label: str, stream=None, width: int = 30):
        self.label = label
        self.stream = stream or sys.stderr
        self.width = width
        self.tty = self.stream.isatty()
        self.t0 = time.monotonic()
        self._last_stage = ""

    def __call__(self, stage: str, fraction: float, message: str) -> None:
        filled = int(round(self.width * fraction))
        bar = "#" * filled + "-" * (self.width - filled)
        line = f"{self.label} [{bar}] {fraction:4.0%} {time.monotonic() - self.t0:5.1f}s {message}"
        if self.tty:
            self.stream.write("\r\x1b[2K" + line[:160])
            if stage in ("done", "failed"):
                self.stream.write("\n")
        elif stage != self._last_stage or stage in ("done", "failed"):
            self.stream.write(line + "\n")
        self.stream.flush()
        self._last_stage = stage


def run(args: argparse.Namespace) -> int:
    from services.trainer.jobs import Throttle, run_job, store_upload
    from shared.construction import ConstructionError
    from shared.dataset import Dataset, DatasetError
    from shared.evaluation import table

    args.name = args.name or args.task
    if args.dataset is None:
        return _run_vendored(args)
    try:
        dataset = Dataset.load(args.dataset)
    except DatasetError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    methods = list(METHODS) if args.method == "both" else [args.method]
    uploader = None if args.no_upload else store_upload
    replies, metrics = [], {}
    for method in methods:
        name = f"{args.name}-{method}" if args.method == "both" else args.name
        bar = Throttle(ProgressBar(f"{name} ({method})"), hz=10.0)
        try:
            result = run_job(
                dataset,
                name=name,
                method=method,
                task=args.task,
                run_evaluation=not args.no_eval,
                upload=uploader,
                figures_dir=args.figures,
                progress=bar,
                max_iter=args.max_iter,
                min_per_radius=args.min_per_radius,
            )
        except ConstructionError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except Exception as exc:  # noqa: BLE001 - e.g. the store is unreachable
            from shared.store_client import StoreError

            if isinstance(exc, StoreError):
                print(f"error: {exc} (use --no-upload to train without the store)", file=sys.stderr)
                return 1
            raise
        replies.append(result.reply)
        metrics[method] = result.reply.metrics
    if args.figures and len(methods) > 1:
        from services.trainer import figures as fig

        path = f"{args.figures}/{args.name}-evaluation.png"
        with open(path, "wb") as f:
            f.write(fig.evaluation_table(metrics, title=f"evaluation: {args.name}"))
    if args.json:
        out = [r.model_dump(mode="json") for r in replies]
        print(json.dumps(out[0] if len(out) == 1 else out, indent=2))
        return 0
    print(table(metrics))
    for r in replies:
        stored = f"stored as {r.name} version {r.version}" if r.uploaded else "not uploaded"
        print(f"{r.name} ({r.method}): {r.n_samples} samples, {r.n_sequences} sequences; {stored}")
    return 0


def _run_vendored(args: argparse.Namespace) -> int:
    """Train the task's learner on its vendored demonstrations and store the manifolds."""
    from services.trainer.jobs import run_vendored_job, store_upload
    from shared.errors import InputError
    from shared.store_client import StoreError

    practice = 100 if args.practice is None else args.practice
    if not 0 <= practice <= 10_000:
        print("error: --practice must be within 0..10000", file=sys.stderr)
        return 2
    try:
        replies = run_vendored_job(
            args.task, name=args.name, run_evaluation=not args.no_eval,
            upload=None if args.no_upload else store_upload,
            progress=ProgressBar(f"{args.name} ({args.task})"), practice_seeds=range(practice),
        )  # fmt: skip
    except InputError as exc:
        hint = " (record some: manifolds record --out demos.npz, then --dataset)"
        print(f"error: {exc}{hint if exc.field == 'dataset' else ''}", file=sys.stderr)
        return 2
    except StoreError as exc:
        print(f"error: {exc} (use --no-upload to train without the store)", file=sys.stderr)
        return 1
    out = [r.model_dump(mode="json") for r in replies]
    if args.json:
        print(json.dumps(out[0] if len(out) == 1 else out, indent=2))
        return 0
    for r in replies:
        print(f"{r.name}:")
        for key, value in r.metrics.items():
            print(f"{key:>22}: {value:.4g}")
        stored = f"stored as {r.name} version {r.version}" if r.uploaded else "not uploaded"
        print(f"{r.name} ({r.task}): {r.n_samples} samples; {stored}")
    return 0
