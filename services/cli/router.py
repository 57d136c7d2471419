"""``manifolds router``: the project's Zenoh router (a Python session in router mode)."""

from __future__ import annotations

import argparse
import ipaddress
import logging

from shared.bus import (
    BusError,
    describe_security,
    open_router,
    router_config,
    shutdown_on_signals,
)
from shared.settings import RouterSettings, load

HELP = "run the Zenoh router every service connects to (MM_ROUTER_LISTEN)"
log = logging.getLogger("mm.router")


def is_loopback(endpoint: str) -> bool:
    """Whether a Zenoh endpoint (``tcp/127.0.0.1:7447``, ``tls/[::1]:7447``...) listens on
    loopback only."""
    address = endpoint.split("/", 1)[-1].split("#", 1)[0].split("?", 1)[0]
    host = address.rsplit(":", 1)[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--listen",
        help="comma-separated endpoints (default: MM_ROUTER_LISTEN or tcp/127.0.0.1:7447)",
    )


def run(args: argparse.Namespace) -> int:
    overrides = {"listen": args.listen} if getattr(args, "listen", None) else {}
    settings = load(RouterSettings, **overrides)
    if settings.config is None:
        exposed = [e for e in settings.listen if not is_loopback(e)]
        if exposed:
            log.error(
                "refusing to listen on %s without MM_ROUTER_CONFIG (authentication and "
                "access control): an open bus stays on loopback (docs/operations.md)",
                ",".join(exposed),
            )
            return 2
        log.warning(
            "open bus: no authentication or access control (no MM_ROUTER_CONFIG), loopback "
            "only; `manifolds up --secure` for a secured one"
        )
    with shutdown_on_signals() as stop:
        try:
            session = open_router(settings)
        except BusError as exc:
            log.error("%s", exc)
            return 2
        with session:
            log.info("router listening on %s", ",".join(settings.listen))
            if settings.config is not None:
                log.info(
                    "secured bus (MM_ROUTER_CONFIG=%s): %s",
                    settings.config,
                    describe_security(router_config(settings)),
                )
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
