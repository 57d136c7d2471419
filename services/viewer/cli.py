"""``manifolds view``: watch the simulated hand live in a browser (the viewer service)."""

from __future__ import annotations

import argparse

from shared.settings import BusSettings, load

HELP = "watch the hand, the cap (or door) and the joint plots live in a browser"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--hand", default=None, help="the hand to watch (MM_VIEWER_HAND, rh)")
    parser.add_argument("--port", type=int, default=None, help="HTTP port (MM_VIEWER_PORT, 8071)")
    parser.add_argument("--host", default=None, help="interface (MM_VIEWER_HOST, 127.0.0.1)")
    parser.add_argument("--fps", type=float, default=None, help="frames per second (10)")
    parser.add_argument("--camera", default=None, help="camera (default: the task's first)")


def run(args: argparse.Namespace) -> int:
    from services.viewer.server import serve
    from services.viewer.settings import ViewerSettings

    overrides = {
        k: v
        for k, v in {
            "hand": args.hand,
            "port": args.port,
            "host": args.host,
            "fps": args.fps,
            "camera": args.camera,
        }.items()
        if v is not None
    }
    return serve(load(ViewerSettings, **overrides), load(BusSettings))
