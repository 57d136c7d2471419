"""``manifolds turn``: reset physics to a cap of radius R, then ask the controller to turn it.

Only physics is told R; the controller finds the radius itself.
"""

from __future__ import annotations

import argparse
import json
import sys

from services.controller.settings import ControllerSettings
from shared.bus import BusError, open_session
from shared.controller_client import turn
from shared.keys import DEFAULT_TASK
from shared.messages import ResetRequest
from shared.messages.controller import TurnReply, TurnRequest
from shared.settings import BusSettings, load

HELP = "reset physics to a cap of radius R and let the controller grasp and turn it"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--radius", type=float, required=True, help="cap radius [cm] (physics only)"
    )
    parser.add_argument("--cycles", type=int, default=3, help="full turning cycles (default 3)")
    parser.add_argument("--manifold", default=DEFAULT_TASK, help="manifold name in the store")
    parser.add_argument(
        "--method", default=None, help="use the manifold <manifold>-<method> (paper|structured)"
    )
    parser.add_argument("--speed", type=float, default=1.0, help="cycle speed factor (default 1)")
    parser.add_argument("--telemetry", action="store_true", help="write a per-sample CSV")
    parser.add_argument("--hand", default=None, help="hand id (default MM_CONTROLLER_HAND, rh)")
    parser.add_argument("--json", action="store_true", help="print the result as JSON")


def run(args: argparse.Namespace) -> int:
    settings = load(ControllerSettings)
    hand = args.hand or settings.hand
    try:
        ResetRequest(cap_radius_cm=args.radius)
        request = TurnRequest(
            manifold=args.manifold, method=args.method, cycles=args.cycles, speed=args.speed,
            telemetry=args.telemetry,
        )  # fmt: skip
    except ValueError as exc:
        print(f"error: {str(exc).splitlines()[0]}: {exc}", file=sys.stderr)
        return 2
    try:
        with open_session(load(BusSettings)) as session:
            reply = turn(
                session, request, hand=hand, radius_cm=args.radius, cycle_s=settings.cycle_s
            )
    except BusError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps({"true_radius_cm": args.radius, **reply.model_dump()}, indent=2))
    else:
        print(format_reply(args.radius, reply))
    return 0 if reply.success else 1


def format_reply(true_radius: float, r: TurnReply) -> str:
    lines = [
        f"manifold {r.manifold} v{r.version} ({'periodic' if r.periodic else 'non-periodic'})",
        f"cap radius: true {true_radius:.2f} cm, estimated {r.estimated_radius_cm:.2f} cm "
        f"(error {r.estimated_radius_cm - true_radius:+.2f} cm)"
        + (
            ""
            if r.turn_radius_cm == r.estimated_radius_cm
            else f"; turned at {r.turn_radius_cm:.2f} cm (beyond the trained radii)"
        ),  # fmt: skip
        f"grasp after {r.grasp_time_s:.2f} s at {r.grasp_phase_pct:.0f} % "
        f"(residual {r.projection_residual:.3f} rad)",
        f"{'cycle':>5} {'degrees':>8} {'opposing %':>13} {'any contact %':>14}",
    ]
    for c in r.cycles:
        opp = (
            "-" if c.opposing_window_pct is None else "{:.0f}-{:.0f}".format(*c.opposing_window_pct)
        )
        anyc = (
            "-" if c.contact_window_pct is None else "{:.0f}-{:.0f}".format(*c.contact_window_pct)
        )
        lines.append(f"{c.index:>5} {c.degrees:>8.1f} {opp:>13} {anyc:>14}")
    lines.append(
        f"commands: {r.commands} at {r.command_rate_hz:.1f} Hz (sim time), jitter "
        f"{r.command_jitter_ms:.2f} ms, max gap {r.command_max_gap_ms:.1f} ms; "
        f"{r.sim_time_s:.1f} s sim in {r.wall_time_s:.1f} s wall"
    )
    lines.append("result: " + ("turned every cycle" if r.success else "FAILED to turn every cycle"))
    return "\n".join(lines)
