"""``manifolds status``: the participants that are alive on the bus (liveliness), and,
when a ``manifolds up`` supervises them, how often each was restarted."""

from __future__ import annotations

import argparse
import json
import sys

from shared import keys
from shared.bus import BusError, live_participants, open_session, query
from shared.messages import MessageError
from shared.messages.supervisor import UpStatus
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
        supervised = _supervised(session, args.timeout)
    missing = sorted(set(args.require) - {p.service for p in participants})
    if args.json:
        rows = []
        for p in participants:
            row = {"service": p.service, "instance": p.instance}
            if (p.service, p.instance) in supervised:
                row["restarts"] = supervised[p.service, p.instance].restarts
            rows.append(row)
        print(json.dumps(rows))
    elif not participants:
        print("no live services")
    else:
        print(f"{'service':<12} {'instance':<12} restarts")
        for p in participants:
            child = supervised.get((p.service, p.instance))
            print(f"{p.service:<12} {p.instance:<12} {child.restarts if child else '-'}")
    for child in supervised.values():
        if not child.alive:
            print(
                f"{child.name}: down, restarting (exit code {child.last_exit_code}, "
                f"{child.restarts} restarts)",
                file=sys.stderr,
            )
    if missing:
        print(f"not alive: {', '.join(missing)}", file=sys.stderr)
        return 1
    return 0


def _supervised(session, timeout_s: float) -> dict:
    """(service, instance) -> ChildStatus of the children a ``manifolds up`` supervises
    (the router under its own name); empty when none answers."""
    try:
        status = UpStatus.decode(query(session, keys.UP_STATUS, timeout_s=timeout_s))
    except (BusError, MessageError):
        return {}
    return {(c.service or c.name, c.instance): c for c in status.children}
