"""``manifolds status``: the participants that are alive on the bus (liveliness)."""

from __future__ import annotations

import argparse
import json
import sys

from shared.bus import BusError, live_participants, open_session
from shared.settings import BusSettings, load

HELP = "list the live services (from their liveliness tokens)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="machine-readable output")
    parser.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for replies")
    parser.add_argument(
        "--require",
        action="append",
        default=[],
        metavar="SERVICE",
        help="exit 1 unless SERVICE is alive (repeatable; for health checks)",
    )


def run(args: argparse.Namespace) -> int:
    bus = load(BusSettings)
    try:
        session = open_session(bus)
    except BusError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    with session:
        participants = live_participants(session, timeout_s=args.timeout)
    missing = sorted(set(args.require) - {p.service for p in participants})
    if args.json:
        print(json.dumps([{"service": p.service, "instance": p.instance} for p in participants]))
    elif not participants:
        print("no live services")
    else:
        print(f"{'service':<12} instance")
        for p in participants:
            print(f"{p.service:<12} {p.instance}")
    if missing:
        print(f"not alive: {', '.join(missing)}", file=sys.stderr)
        return 1
    return 0
