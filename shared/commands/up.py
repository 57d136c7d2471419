"""``manifolds up``: the router and every installed service as child processes.

Logs are prefixed with the child's name. Each child must declare its
liveliness token before the launcher reports the system up. A child that dies
is reported loudly and not restarted. Ctrl-C / SIGTERM stops every child
(SIGTERM, then SIGKILL after a grace period); children also get SIGTERM from
the kernel if the launcher itself is killed, so none is left orphaned.

:class:`Supervisor` is that supervision on its own (start, wait for the ready line or
the liveliness token, report deaths, stop all); ``manifolds demo`` uses it too.
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from shared.bus import BusError, open_session, shutdown_on_signals, wait_alive
from shared.settings import BusSettings, RouterSettings, load
from shared.util import module_exists

HELP = "start the router and all services, wait until they are alive, stop them on Ctrl-C"
log = logging.getLogger("mm.up")

# Start order: the store first (others talk to it), then physics (datasource and
# controller need it).
SERVICES = ("store", "physics", "datasource", "trainer", "controller")
_PR_SET_PDEATHSIG = 1


def installed_services() -> list[str]:
    return [s for s in SERVICES if module_exists(f"services.{s}.__main__")]


def _die_with_parent() -> None:  # runs in the child between fork and exec
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)


@dataclass
class Child:
    """One supervised process. Its output goes line by line to ``sink`` (default: printed
    with a ``name |`` prefix); ``ready_marker`` sets ``ready`` when a line starts with it."""

    name: str
    argv: list[str]
    service: str | None = None  # liveliness service name, None for the router
    instance: str = "main"
    proc: subprocess.Popen | None = None
    ready: threading.Event = field(default_factory=threading.Event)
    ready_marker: str | None = None
    reported_exit: bool = False
    env: dict[str, str] | None = None  # extra variables for this child only
    sink: Callable[[str, str], None] | None = None  # (name, line)

    def start(self, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            self.argv,
            env=dict(env, **(self.env or {})),
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            text=True,
            bufsize=1,
            preexec_fn=_die_with_parent,
        )
        threading.Thread(target=self._pump, daemon=True, name=f"log-{self.name}").start()

    def _pump(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            if self.ready_marker and line.startswith(self.ready_marker):
                self.ready.set()
            if self.sink is not None:
                self.sink(self.name, line)
            else:
                print(f"{self.name:>12} | {line}", flush=True)

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None


class Supervisor:
    """Starts children, waits for them to be alive, reports deaths, stops them all.

    ``manifolds up`` and ``manifolds demo`` share it. ``stop_all`` stops the services
    in reverse start order and the router (a child with ``service=None`` named
    ``router``) last, so services close their sessions cleanly.
    """

    def __init__(self, env: dict[str, str] | None = None, logger: logging.Logger = log) -> None:
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.log = logger
        self.started: list[Child] = []

    def start(self, child: Child) -> Child:
        child.start(self.env)
        self.started.append(child)
        return child

    def wait_ready(self, child: Child, timeout_s: float, stop: threading.Event) -> bool:
        """Wait for ``child.ready`` (its ready marker line); False if it died or timed out."""
        deadline = time.monotonic() + timeout_s
        while not child.ready.wait(0.1):
            if not child.alive():
                self.log.error("%s exited with code %s", child.name, child.proc.returncode)
                return False
            if stop.is_set() or time.monotonic() > deadline:
                self.log.error("%s did not become ready", child.name)
                return False
        return True

    def wait_alive(
        self, session, child: Child, timeout_s: float, stop: threading.Event | None = None
    ) -> bool:
        """Wait for the child's liveliness token; False if it died, timed out or ``stop``."""
        stop = stop or threading.Event()
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not stop.is_set():
            if not child.alive():
                self.log.error(
                    "%s exited with code %s before it was alive",
                    child.name,
                    child.proc.returncode,
                )
                return False
            if wait_alive(session, child.service, child.instance, timeout_s=0.5):
                self.log.info("%s alive", child.name)
                return True
        if not stop.is_set():
            self.log.error("%s not alive after %.0f s", child.name, timeout_s)
        return False

    def newly_dead(self) -> list[Child]:
        """Children that exited since the last call (each reported once)."""
        dead = []
        for child in self.started:
            if not child.alive() and not child.reported_exit:
                child.reported_exit = True
                dead.append(child)
        return dead

    def stop_all(self, grace_s: float = 5.0) -> None:
        routers = [c for c in self.started if c.service is None and c.name == "router"]
        services = [c for c in reversed(self.started) if c not in routers]
        _stop_all(services, grace_s)
        _stop_all(routers, grace_s)

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop_all()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--services",
        default=None,
        help=f"comma-separated subset of {','.join(SERVICES)} (default: all installed; '' for none)",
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
        unknown = [s for s in wanted if s not in installed]
        if unknown:
            raise SystemExit(
                f"error: unknown or not installed service(s) {', '.join(unknown)}; "
                f"installed: {', '.join(installed) or 'none'}"
            )
    py = sys.executable
    children = [Child(s, [py, "-m", f"services.{s}"], service=s) for s in wanted]
    children += [
        Child(f"probe-{i}", [py, "-m", "shared.probe", "--instance", f"probe-{i}"], "probe",
              instance=f"probe-{i}")
        for i in range(1, args.probes + 1)
    ]  # fmt: skip
    return children


def _stop_all(children: list[Child], grace_s: float = 5.0) -> None:
    running = [c for c in children if c.alive()]
    for child in running:
        child.proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + grace_s
    for child in running:
        try:
            child.proc.wait(timeout=max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop within %.0f s: killing it", child.name, grace_s)
            child.proc.kill()
            child.proc.wait()


def run(args: argparse.Namespace) -> int:
    bus = load(BusSettings)
    router_settings = load(RouterSettings)
    children = _children(args)
    router = None
    if not args.no_router:
        router = Child("router", [sys.executable, "-m", "shared.commands.router"])
        router.ready_marker = "router ready"
    t0 = time.monotonic()
    supervisor = Supervisor()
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
                    for child in supervisor.newly_dead():
                        log.error(
                            "%s exited with code %s (not restarted)",
                            child.name,
                            child.proc.returncode,
                        )
                    if router is not None and not router.alive():
                        log.error("the router is gone: stopping everything")
                        return 1
            return 0
        finally:
            # Services first, the router last, so services close their sessions cleanly.
            supervisor.stop_all()
            log.info("stopped (ran %.1f s)", time.monotonic() - t0)
