"""``manifolds record``: record a demonstration dataset through the physics service.

Needs the router and a physics service in lockstep for the datasource's hand::

    manifolds router &
    MM_PHYSICS_CLOCK=lockstep python -m services.physics &
    manifolds record --out data/demos.npz
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

from services.datasource import glove, mcap_import
from services.datasource import recorder as rec
from services.datasource.settings import DatasourceSettings
from shared import bus
from shared.dataset import Dataset, DatasetError
from shared.mcap_log import write_dataset
from shared.messages import RequestError
from shared.messages.demos import RecordRequest
from shared.physics_client import PhysicsClient
from shared.settings import BusSettings, load
from shared.tasks.cap_turning import DEFAULT_RADII_CM, DEMONSTRATOR_RADIUS_RANGE_CM

HELP = "record cap-turning demonstrations (scripted, from a glove log or an MCAP file) into a dataset file"
log = logging.getLogger("mm.datasource")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    lo, hi = DEMONSTRATOR_RADIUS_RANGE_CM
    parser.add_argument(
        "--radii",
        type=float,
        nargs="+",
        default=list(DEFAULT_RADII_CM),
        metavar="CM",
        help=f"cap radii [cm], {lo}-{hi} (default: {' '.join(map(str, DEFAULT_RADII_CM))})",
    )
    parser.add_argument("--sequences", type=int, default=5, help="sequences per radius (5)")
    parser.add_argument("--seed", type=int, default=0, help="seed of every variation (0)")
    parser.add_argument(
        "--from-glove",
        nargs="+",
        metavar="LOG",
        help="replay glove log(s) (.csv or .jsonl) instead of the scripted demonstrator",
    )
    parser.add_argument("--calibration", help="glove calibration file (JSON), with --from-glove")
    parser.add_argument(
        "--from-mcap",
        nargs="+",
        metavar="MCAP",
        help="import sensor_msgs/JointState recordings (Shadow names) from MCAP file(s); "
        "needs no physics",
    )
    parser.add_argument(
        "--topics", nargs="+", metavar="TOPIC", help="with --from-mcap: only these topics"
    )
    parser.add_argument(
        "--radius",
        type=float,
        nargs="+",
        default=None,
        metavar="CM",
        help="cap radius [cm] for --from-glove (2.5); for --from-mcap files that do not say "
        "theirs: one for all files or one per file",
    )
    parser.add_argument(
        "--samples",
        type=int,
        default=40,
        help="postures per replayed glove sequence / imported MCAP topic (40)",
    )
    parser.add_argument(
        "--format",
        choices=("npz", "mcap"),
        default="npz",
        help="npz: the dataset file (default); mcap: ROS 2 JointState messages, one topic per "
        "demonstration (shared/mcap_log.py)",
    )
    parser.add_argument(
        "--out", required=True, help="file to write (.npz or, --format mcap, .mcap)"
    )


_OPTION = {"radii_cm": "--radii", "sequences": "--sequences", "seed": "--seed"}


def _validate(args: argparse.Namespace) -> str | None:
    if args.from_glove and args.from_mcap:
        return "--from-glove and --from-mcap exclude each other"
    if args.topics and not args.from_mcap:
        return "--topics is only used with --from-mcap"
    if args.from_mcap:
        radii = args.radius or []
        if len(radii) not in (0, 1, len(args.from_mcap)):
            return f"--radius: give one radius or one per file ({len(args.from_mcap)})"
        lo, hi = DEMONSTRATOR_RADIUS_RANGE_CM
        if any(not lo <= r <= hi for r in radii):
            return f"--radius must be within {lo}-{hi} cm"
        if not 2 <= args.samples <= 10_000:
            return "--samples must be within 2-10000"
        return None
    if args.radius is not None and not args.from_glove:
        return "--radius is only used with --from-glove or --from-mcap (scripted: --radii)"
    if args.radius is not None and len(args.radius) != 1:
        return "--radius: one radius with --from-glove"
    args.radius = 2.5 if args.radius is None else args.radius[0]
    # The datasource's own request schema holds the limits (what the service would refuse).
    try:
        RecordRequest.build(
            radii_cm=[args.radius] if args.from_glove else args.radii,
            sequences=args.sequences,
            seed=args.seed,
        )
    except RequestError as exc:
        top = (exc.field or "").split(".")[0]
        option = "--radius" if args.from_glove and top == "radii_cm" else _OPTION.get(top, top)
        return f"{option}: {str(exc).split(': ', 1)[-1]}"
    if args.from_glove and not args.calibration:
        return "--from-glove needs --calibration FILE"
    if args.calibration and not args.from_glove:
        return "--calibration is only used with --from-glove"
    if not 2 <= args.samples <= 10_000:
        return "--samples must be within 2-10000"
    return None


def run(args: argparse.Namespace) -> int:
    problem = _validate(args)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    if args.from_mcap:
        return _import_mcap(args)
    settings = load(DatasourceSettings)
    # Read the glove inputs before touching the bus: bad files fail fast.
    logs, calibration = [], None
    if args.from_glove:
        try:
            calibration = glove.Calibration.load(args.calibration)
            logs = [glove.read_log(p) for p in args.from_glove]
        except glove.GloveError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    t0 = time.perf_counter()
    try:
        with bus.open_session(load(BusSettings)) as session:
            physics = PhysicsClient(session, settings.hand, settings.step_timeout_s)
            physics.info()
            lease = physics.lease(rec.LEASE_HOLDER, settings.lease_ttl_s, lockstep=True)
            with lease:  # the hand and its clock are ours: reproducible (docs/physics.md)
                if calibration is not None:
                    dataset = _replay(physics, logs, calibration, args)
                    rows = dataset.summary()
                else:
                    total = len(args.radii) * args.sequences

                    def progress(r: rec.Recorded) -> None:
                        s = r.sequence
                        print(
                            f"[{s.sequence_id + 1}/{total}] r={s.radius_cm:.2f} cm: "
                            f"{len(s)} postures, cap +{s.turned_deg:.1f} deg, "
                            f"{len(r.attempts)} attempt(s), {r.seconds:.1f} s",
                            flush=True,
                        )

                    dataset, recorded = rec.record_dataset(
                        physics,
                        args.radii,
                        args.sequences,
                        args.seed,
                        settings.min_turn_deg,
                        settings.max_attempts,
                        on_sequence=progress,
                    )
                    rows = rec.summary_rows(dataset, recorded)
    except (bus.BusError, rec.RecordError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return _write(dataset, rows, args, t0)


def _write(dataset: Dataset, rows: list[dict], args: argparse.Namespace, t0: float) -> int:
    try:
        save = write_dataset if args.format == "mcap" else Dataset.save
        path = save(dataset, args.out)
    except (OSError, DatasetError) as exc:
        print(f"error: cannot write {args.out}: {exc}", file=sys.stderr)
        return 1
    print()
    print(rec.format_table(rows))
    print(f"\nwrote {path}: {len(dataset.sequences)} sequences in {time.perf_counter() - t0:.1f} s")
    return 0


def _import_mcap(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    try:
        radii = args.radius or [None]
        per_file = radii * len(args.from_mcap) if len(radii) == 1 else radii
        dataset = mcap_import.import_mcap(args.from_mcap, per_file, args.samples, args.topics)
    except (mcap_import.McapImportError, DatasetError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    for s in dataset.sequences:
        print(
            f"[{s.sequence_id + 1}/{len(dataset.sequences)}] r={s.radius_cm:.2f} cm: "
            f"{len(s)} postures, {s.time_s[-1]:.2f} s",
            flush=True,
        )
    return _write(dataset, dataset.summary(), args, t0)


def _replay(
    physics: PhysicsClient,
    logs: list[glove.GloveLog],
    calibration: glove.Calibration,
    args: argparse.Namespace,
) -> Dataset:
    sequences = []
    for i, lg in enumerate(logs):
        q = calibration.apply(lg.sensors)
        targets = glove.resample(lg.t, q, rec.demo.CONTROL_RATE_HZ)
        seq = rec.replay_targets(physics, args.radius, targets, i, args.samples)
        print(
            f"[{i + 1}/{len(logs)}] {lg.source}: {len(seq)} postures, cap {seq.turned_deg:+.1f} deg",
            flush=True,
        )
        sequences.append(seq)
    return Dataset(sequences, seed=None, demonstrator_version="glove-replay-1", created="")


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    parser = argparse.ArgumentParser(prog="manifolds record", description=HELP)
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
