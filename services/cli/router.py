"""``manifolds router``: the project's Zenoh router (a Python session in router mode)."""

from __future__ import annotations

import argparse
import logging

from shared.bus import BusError, open_router, shutdown_on_signals
from shared.settings import RouterSettings, load

HELP = "run the Zenoh router every service connects to (MM_ROUTER_LISTEN)"
log = logging.getLogger("mm.router")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        help="comma-separated endpoints (default: MM_ROUTER_LISTEN or tcp/127.0.0.1:7447)",
    )


def run(args: argparse.Namespace) -> int:
    overrides = {"listen": args.listen} if getattr(args, "listen", None) else {}
    settings = load(RouterSettings, **overrides)
    with shutdown_on_signals() as stop:
        try:
            session = open_router(settings)
        except BusError as exc:
            log.error("%s", exc)
            return 2
        with session:
            log.info("router listening on %s", ",".join(settings.listen))
            # Flushed on its own line so launchers and tests can wait for it.
            print(f"router ready {','.join(settings.listen)}", flush=True)
            stop.wait()
    log.info("router stopped")
    return 0


def main() -> int:
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    parser = argparse.ArgumentParser(prog="python -m services.cli.router", description=HELP)
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())
