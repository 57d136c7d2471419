"""``manifolds demo``: the whole pipeline on one machine, then the report (``make demo``).

Starts its own router and store on free ports (SQLite under ``<out>/data``), records the
demonstrations through the datasource and a lockstep physics, trains both manifolds,
stores them, fits the contextual-ProMP baseline, grasps and turns caps at the trained
and intermediate radii with both manifolds, writes ``<out>/README.md`` and
``<out>/index.html`` and stops everything. The logic is in :mod:`services.demo`.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "record, train, turn and report, end to end on one machine (writes report/)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from services.demo.config import TURN_CLOCKS

    parser.add_argument("--quick", action="store_true",
                        help="3 radii x 3 sequences, turns at 3 radii, 2 cycles (CI)")  # fmt: skip
    parser.add_argument("--out", type=Path, default=Path("report"),
                        help="report directory; working data in OUT/data (default report)")  # fmt: skip
    parser.add_argument("--fresh", action="store_true",
                        help="delete OUT/data first: record, train and turn again")  # fmt: skip
    parser.add_argument("--cycles", type=int, default=None, help="turning cycles per radius")
    parser.add_argument("--physics-speed", type=float, default=None,
                        help="real-time physics speed factor for the turns (default 4)")  # fmt: skip
    parser.add_argument("--turn-clock", choices=TURN_CLOCKS, default=None,
                        help="the turns' physics clock (default realtime; --quick: lockstep, "
                        "the same turns whatever the machine's load)")  # fmt: skip
    parser.add_argument("--tasks", nargs="+", default=None, metavar="TASK",
                        help="tasks to run: cap-turning [door-opening] (default: both; "
                        "--quick: cap-turning)")  # fmt: skip
    parser.add_argument("--door-trials", type=int, default=None,
                        help="door episodes per method (default 50, --quick 10)")  # fmt: skip
    parser.add_argument("--cap-trials", type=int, default=None, metavar="N",
                        help="randomised cap-turning trials per method (default 10, --quick "
                        "2; 0: no trials stage)")  # fmt: skip
    parser.add_argument("--turn-pairs", type=int, default=None, metavar="N",
                        help="real-time physics + controller pairs the turns are spread over "
                        "(default 1; more where the machine has cores to spare)")  # fmt: skip
    parser.add_argument("--secure", action="store_true",
                        help="an authenticated, access-controlled bus: credentials and router "
                        "config in OUT/data/secrets, each service under its own user")  # fmt: skip
    parser.add_argument("--router-port", type=int, default=None, help="default: a free port")
    parser.add_argument("--store-port", type=int, default=None, help="default: a free port")


def run(args: argparse.Namespace) -> int:
    from services.demo.config import DemoConfig
    from services.demo.pipeline import run as run_pipeline

    try:
        cfg = DemoConfig.make(
            quick=args.quick, out=args.out, fresh=args.fresh, cycles=args.cycles,
            physics_speed=args.physics_speed, router_port=args.router_port,
            store_port=args.store_port, tasks=tuple(args.tasks) if args.tasks else None,
            door_trials=args.door_trials, cap_trials=args.cap_trials,
            turn_pairs=args.turn_pairs, secure=args.secure, turn_clock=args.turn_clock,
        )  # fmt: skip
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return run_pipeline(cfg)
