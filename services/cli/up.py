"""``manifolds up``: the router and every installed service as child processes.

Logs are prefixed with the child's name. Each child must declare its
liveliness token before the launcher reports the system up. A child that dies
(the router too) is logged and restarted with backoff (0.5 s doubling to 30 s);
``mm/up/status`` answers the children with their restart counts (``manifolds
status`` shows them). Ctrl-C / SIGTERM stops every child
(SIGTERM, then SIGKILL after a grace period); children also get SIGTERM from
the kernel if the launcher itself is killed, so none is left orphaned.

``--secure`` runs them on an authenticated, access-controlled bus: credentials for every
service (``shared.bus_access``; made once in ``--secure-dir``), the router started with
the generated config, each child logged in as itself (docs/operations.md).

The supervision itself is :class:`shared.supervisor.Supervisor` (``manifolds demo``
uses it too).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from pathlib import Path

from shared import bus_access, keys
from shared.bus import BusError, open_session, serve_key, shutdown_on_signals
from shared.messages import ENCODING_JSON
from shared.messages.supervisor import ChildStatus, UpStatus, UpStatusRequest
from shared.settings import BusSettings, RouterSettings, load
from shared.supervisor import Child, Supervisor
from shared.util import module_exists

HELP = "start the router and all services, wait until they are alive, stop them on Ctrl-C"
log = logging.getLogger("mm.up")

# Start order: the store first (others talk to it), then physics (datasource and
# controller need it).
SERVICES = ("store", "physics", "datasource", "trainer", "controller")
# Started only when named in --services (e.g. --services physics,ros2,viewer).
OPTIONAL_SERVICES = ("ros2", "viewer")


def installed_services(optional: bool = False) -> list[str]:
    names = SERVICES + OPTIONAL_SERVICES if optional else SERVICES
    return [s for s in names if module_exists(f"services.{s}.__main__")]


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--services",
        default=None,
        help=f"comma-separated subset of {','.join(SERVICES + OPTIONAL_SERVICES)} "
        f"(default: all installed but {','.join(OPTIONAL_SERVICES)}; '' for none)",
    )
    parser.add_argument(
        "--probes", type=int, default=0, help="also start N probe participants (wiring checks)"
    )
    parser.add_argument(
        "--no-router", action="store_true", help="use a router that is already running"
    )
    parser.add_argument(
        "--timeout", type=float, default=60.0, help="seconds to wait for each child to be alive"
    )
    parser.add_argument(
        "--secure",
        action="store_true",
        help="authenticated, access-controlled bus: credentials and router config in "
        "--secure-dir (made if missing), each service under its own user",
    )
    parser.add_argument(
        "--secure-dir", type=Path, default=Path("secrets"), help="default: ./secrets"
    )
    parser.add_argument(
        "--exit-when-up",
        action="store_true",
        help="stop everything as soon as all children are alive (smoke test)",
    )


def _children(args: argparse.Namespace) -> list[Child]:
    installed = installed_services()
    if args.services is None:
        wanted = installed
    else:
        wanted = [s.strip() for s in args.services.split(",") if s.strip()]
        installed = installed_services(optional=True)
        unknown = [s for s in wanted if s not in installed]
        if unknown:
            raise SystemExit(
                f"error: unknown or not installed service(s) {', '.join(unknown)}; "
                f"installed: {', '.join(installed) or 'none'}"
            )
    py = sys.executable
    children = [Child(s, [py, "-m", f"services.{s}"], service=s, restart=True) for s in wanted]
    children += [
        Child(f"probe-{i}", [py, "-m", "services.probe", "--instance", f"probe-{i}"], "probe",
              instance=f"probe-{i}", restart=True)
        for i in range(1, args.probes + 1)
    ]  # fmt: skip
    return children


def _secure(directory: Path) -> bus_access.LocalSecurity:
    """Credentials for every user and the router's config in ``directory``."""
    security = bus_access.LocalSecurity.prepare(directory, "manifolds up --secure")
    log.info(
        "secured bus: credentials in %s/; for the CLI: MM_BUS_USERNAME=evaluation "
        "MM_BUS_PASSWORD_FILE=%s",
        directory,
        security.files["evaluation"],
    )
    return security


def run(args: argparse.Namespace) -> int:
    bus = load(BusSettings)
    router_settings = load(RouterSettings)
    children = _children(args)
    router = None
    if not args.no_router:
        router = Child("router", [sys.executable, "-m", "services.cli.router"], restart=True)
        router.ready_marker = "router ready"
    security = _secure(args.secure_dir) if args.secure else None
    if security is not None:  # each child logs in as itself (the Supervisor), we as operator
        bus = load(BusSettings, **security.credentials("operator"))
    t0 = time.monotonic()
    supervisor = Supervisor(security=security)
    with shutdown_on_signals() as stop:
        try:
            if router is not None:
                supervisor.start(router)
                log.info("router starting on %s", ",".join(router_settings.listen))
                remaining = args.timeout - (time.monotonic() - t0)
                if not supervisor.wait_ready(router, remaining, stop):
                    return 1
            try:
                session = open_session(bus)
            except BusError as exc:
                log.error("%s", exc)
                return 2
            with session:

                def status(payload: bytes | None) -> bytes:
                    UpStatusRequest.parse(payload)
                    rows = [ChildStatus(**row) for row in supervisor.status()]
                    return UpStatus(children=rows).encode()

                serve_key(session, keys.UP_STATUS, status, ENCODING_JSON, "up-status")
                for child in children:
                    supervisor.start(child)
                for child in children:
                    if not supervisor.wait_alive(session, child, args.timeout, stop):
                        return 1
                names = ", ".join(c.name for c in children) or "no services"
                log.info("up in %.1f s: router + %s", time.monotonic() - t0, names)
                print(f"all up: {names}", flush=True)
                if args.exit_when_up:
                    return 0
                while not stop.wait(0.2):
                    supervisor.supervise()  # logs each death and restart
            return 0
        finally:
            # Services first, the router last, so services close their sessions cleanly.
            supervisor.stop_all()
            log.info("stopped (ran %.1f s)", time.monotonic() - t0)
