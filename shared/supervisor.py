"""Child processes under supervision: start, wait until ready or alive, report deaths,
restart the ones marked ``restart`` with backoff, stop.

``manifolds up`` (restarts) and ``manifolds demo`` (a death is an error) share it. A child's output goes line by line to
a sink (default: printed with a ``name |`` prefix); children get SIGTERM from the kernel
if the supervising process dies, so none is left orphaned.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from shared.bus import wait_alive
from shared.bus_access import LocalSecurity

log = logging.getLogger("mm.supervisor")
_PR_SET_PDEATHSIG = 1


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
    restart: bool = False  # restarted with backoff by Supervisor.supervise when it dies
    restarts: int = 0
    restarts_in_a_row: int = 0  # since it last ran for STABLE_S
    last_exit_code: int | None = None
    started_at: float = 0.0  # time.monotonic() of the last start
    restart_at: float | None = None  # when the pending restart is due

    def start(self, env: dict[str, str]) -> None:
        self.started_at = time.monotonic()
        self.restart_at = None
        self.ready.clear()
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
    ``router``) last, so services close their sessions cleanly. With ``security`` (a
    secured bus) each child it starts logs in as its ``service`` and the router gets the
    generated config.
    """

    def __init__(
        self,
        env: dict[str, str] | None = None,
        logger: logging.Logger = log,
        security: LocalSecurity | None = None,
    ) -> None:
        self.env = dict(os.environ if env is None else env, PYTHONUNBUFFERED="1")
        self.log = logger
        self.security = security  # a secured bus: each child logs in as its service
        self.started: list[Child] = []

    def start(self, child: Child) -> Child:
        if self.security is not None:
            login = (
                self.security.router_env()
                if child.service is None
                else self.security.env(child.service)
            )
            child.env = {**(child.env or {}), **login}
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

    def supervise(self, now: float | None = None) -> list[Child]:
        """Restart the dead children marked ``restart``, each after its backoff
        (:func:`backoff_s`: 0.5 s doubling to 30 s, reset once a child has run for a
        minute); log each death and each restart. Returns the children restarted now.
        Call it periodically."""
        now = time.monotonic() if now is None else now
        restarted = []
        for child in self.started:
            if not child.restart or child.proc is None or child.alive():
                continue
            if child.restart_at is None:  # a death not yet seen
                if now - child.started_at >= STABLE_S:
                    child.restarts_in_a_row = 0
                delay = backoff_s(child.restarts_in_a_row)
                child.last_exit_code = child.proc.returncode
                child.restart_at = now + delay
                child.reported_exit = True
                self.log.error(
                    "%s exited with code %s: restarting in %.1f s (restart %d)",
                    child.name, child.last_exit_code, delay, child.restarts + 1,
                )  # fmt: skip
            elif now >= child.restart_at:
                child.restarts += 1
                child.restarts_in_a_row = child.restarts_in_a_row + 1
                child.start(self.env)
                child.reported_exit = False
                self.log.warning(
                    "%s restarted (pid %d, restart %d)", child.name, child.proc.pid, child.restarts
                )
                restarted.append(child)
        return restarted

    def status(self) -> list[dict]:
        """One row per child: name, service, instance, pid, alive, restarts, last exit code."""
        return [
            {
                "name": c.name,
                "service": c.service,
                "instance": c.instance,
                "pid": c.proc.pid if c.proc is not None else None,
                "alive": c.alive(),
                "restarts": c.restarts,
                "last_exit_code": c.last_exit_code,
            }
            for c in self.started
        ]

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


#: a child that ran this long before it died is restarted without the accumulated backoff [s]
STABLE_S = 60.0


def backoff_s(restarts_in_a_row: int) -> float:
    """The wait before a restart [s]: 0.5 s, doubling with each restart in a row, at most 30 s."""
    return min(30.0, 0.5 * 2.0**restarts_in_a_row)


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


__all__ = ["Child", "Supervisor"]
