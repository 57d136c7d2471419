"""``manifolds log``: record the bus into an MCAP file of ROS 2 messages.

    manifolds log --out run.mcap                      # until Ctrl-C
    manifolds log --out run.mcap --seconds 10         # 10 s of wall time
    manifolds log --out run.mcap --states 2500        # the next 2500 hand states
    manifolds log --out run.mcap --keys mm/hand/rh/state
    manifolds log --out turn.mcap --from-telemetry data/telemetry/turn-*.csv   # no bus

Hand states, joint targets, demonstrations and the physics events / trainer progress
become the ROS 2 messages of ``shared.mcap_log`` (topics and types in its docstring,
docs/messages.md "MCAP logs"), logged at simulation time. A payload that does not decode
is counted and skipped; the file is always finished (a valid MCAP) on the way out.
"""

from __future__ import annotations

import argparse
import logging
import queue
import sys
import time
from pathlib import Path

import zenoh

from shared import bus, keys
from shared import hand_model as hm
from shared.errors import InputError
from shared.mcap_log import McapFormatError, McapLog
from shared.messages import (
    DemonstrationMessage,
    HandState,
    MessageError,
    PhysicsInfo,
    decode_joints_any,
)
from shared.settings import BusSettings, load

HELP = "record hand state, targets, demonstrations and events into an MCAP file (ROS 2 messages)"
log = logging.getLogger("mm.log")


def default_keys(hand: str) -> list[str]:
    return [
        keys.hand_state(hand),
        keys.hand_target(hand),
        keys.DEMOS_ALL,
        keys.physics_events(hand),
        keys.TRAINER_PROGRESS,
    ]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="MCAP file to write (.mcap)")
    parser.add_argument(
        "--keys",
        nargs="+",
        metavar="KEY",
        help="key expressions to record (default: the hand's state and target, "
        "mm/demos/**, physics events, trainer progress)",
    )
    parser.add_argument("--seconds", type=float, help="stop after this many wall seconds")
    parser.add_argument("--states", type=int, help="stop after this many hand states")
    parser.add_argument("--hand", default=keys.DEFAULT_HAND, help="hand id (rh)")
    parser.add_argument(
        "--from-telemetry",
        nargs="+",
        metavar="CSV",
        help="convert controller telemetry CSV(s) (manifolds turn ... telemetry) instead of "
        "recording the bus",
    )


class BusLogger:
    """Routes (key, payload) pairs into an :class:`McapLog` (no transport here)."""

    def __init__(self, mcap: McapLog, hand: str) -> None:
        self.mcap = mcap
        self.state_key = keys.hand_state(hand)
        self.target_key = keys.hand_target(hand)
        self.states = 0
        self.dropped = 0
        self.seen: set[str] = set()

    def handle(self, key: str, payload: bytes) -> None:
        if key not in self.seen:
            self.seen.add(key)
            print(f"receiving {key}", flush=True)
        try:
            if key == self.state_key:
                self.mcap.hand_state(HandState.decode(payload))
                self.states += 1
            elif key == self.target_key:
                n = len(self.mcap.names) if self.mcap.names else hm.N_JOINTS
                self.mcap.target(decode_joints_any(payload, n))
            elif key.startswith(f"{keys.ROOT}/demos/") and not key.endswith("/done"):
                task = key.split("/")[2]
                self.mcap.demonstration(DemonstrationMessage.decode(payload), task)
            else:
                self.mcap.text(key, payload)
        except (MessageError, InputError, ValueError, UnicodeDecodeError) as exc:
            self.dropped += 1
            log.warning("dropped a payload on %s: %s", key, exc)


def _task_joints(session: zenoh.Session, hand: str) -> list[str] | None:
    """The joints physics simulates (its ``info``), or None (the Shadow hand's 24) when no
    physics answers: states of another dimension are then counted and skipped."""
    try:
        info = PhysicsInfo.decode(bus.query(session, keys.physics_info(hand), timeout_s=2.0))
    except (bus.BusError, MessageError) as exc:
        log.info("no physics info (%s): assuming the Shadow hand's 24 joints", exc)
        return None
    return list(info.joint_names)


def _convert_telemetry(paths: list[str], out: Path, hand: str) -> int:
    tmp = out.with_name(out.name + ".tmp")
    try:
        with McapLog(tmp, hand) as mcap:
            rows = sum(mcap.telemetry_csv(p) for p in paths)
    except McapFormatError as exc:
        tmp.unlink(missing_ok=True)
        print(f"error: {exc}", file=sys.stderr)
        return 2
    tmp.replace(out)
    print(f"wrote {out}: {rows} telemetry rows, {sum(mcap.counts.values())} messages", flush=True)
    return 0


def run(args: argparse.Namespace) -> int:
    if args.seconds is not None and not args.seconds > 0:
        print("error: --seconds must be > 0", file=sys.stderr)
        return 2
    if args.states is not None and args.states < 1:
        print("error: --states must be >= 1", file=sys.stderr)
        return 2
    try:
        key_exprs = [str(zenoh.KeyExpr(k)) for k in (args.keys or default_keys(args.hand))]
    except zenoh.ZError as exc:
        print(f"error: --keys: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if not out.parent.is_dir():
        print(f"error: --out: no directory {out.parent}", file=sys.stderr)
        return 2
    if args.from_telemetry:
        return _convert_telemetry(args.from_telemetry, out, args.hand)
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()

    def on_sample(sample: zenoh.Sample) -> None:  # no Zenoh calls, no blocking
        inbox.put((str(sample.key_expr), sample.payload.to_bytes()))

    try:
        session = bus.open_session(load(BusSettings))
    except bus.BusError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    joint_names = _task_joints(session, args.hand)
    t0 = time.monotonic()
    deadline = None if args.seconds is None else t0 + args.seconds
    with bus.shutdown_on_signals() as stop, session, McapLog(out, args.hand, joint_names) as mcap:
        subs = [session.declare_subscriber(k, on_sample) for k in key_exprs]
        logger = BusLogger(mcap, args.hand)
        print(f"logging {' '.join(key_exprs)} to {out}", flush=True)
        while not stop.is_set():
            if deadline is not None and time.monotonic() >= deadline:
                break
            if args.states is not None and logger.states >= args.states:
                break
            try:
                key, payload = inbox.get(timeout=0.1)
            except queue.Empty:
                continue
            logger.handle(key, payload)
        for sub in subs:
            sub.undeclare()
    total = sum(mcap.counts.values())
    print(f"wrote {out}: {total} messages in {time.monotonic() - t0:.1f} s", flush=True)
    for topic, n in sorted(mcap.counts.items()):
        print(f"  {topic}: {n}")
    if logger.dropped:
        print(f"  dropped (undecodable): {logger.dropped}")
    return 0
