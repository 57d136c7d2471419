"""Reconnection after the router is killed (-9) and restarted on the same endpoint.

Starts a router, physics (lockstep), the datasource, the trainer (no upload) and the
controller; then, three times, kills the router with SIGKILL, starts a new one on the
same endpoint and measures the time from launching the new router to every service's
liveliness token being back (seen by a fresh client session); the router's own start
is in it (timed from its "router ready", the services were often back already: 0.00 s). Goal (issue
17): < 5 s. ``tests/services/test_router_restart.py`` checks the behaviour (tokens,
queryables, announcements, the next turn); this measures its time.

Run: ``make bench`` or ``.venv/bin/python -m bench.run_all reconnect``.
"""

from __future__ import annotations

import os
import signal
import statistics
import subprocess
import time
from contextlib import ExitStack

from bench._procs import free_port, service, start, stop

SERVICES = {
    "physics": "physics ready",
    "datasource": "datasource ready",
    "trainer": "trainer ready",
    "controller": "ready",
}
ROUNDS = 3


def _router(env: dict[str, str]) -> subprocess.Popen:
    return start("services.cli.router", env, "router ready")


def _all_back(endpoint: str, t0: float, deadline_s: float = 120.0) -> float:
    """Seconds from ``t0`` until every service's liveliness token is back."""
    from shared import bus
    from shared.settings import BusSettings

    with bus.open_session(BusSettings(connect=[endpoint])) as session:
        while time.monotonic() - t0 < deadline_s:
            alive = {p.service for p in bus.live_participants(session, timeout_s=0.5)}
            if set(SERVICES) <= alive:
                return time.monotonic() - t0
    raise RuntimeError(f"not every service back within {deadline_s} s")


def main() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(
        MM_ROUTER_LISTEN=endpoint,
        MM_BUS_CONNECT=endpoint,
        PYTHONUNBUFFERED="1",
        MM_PHYSICS_CLOCK="lockstep",
        MM_TRAINER_UPLOAD="false",
    )
    router = _router(env)
    times = []
    try:
        with ExitStack() as stack:
            for name, ready in SERVICES.items():
                stack.enter_context(service(f"services.{name}", env, ready))
            _all_back(endpoint, time.monotonic())
            for _ in range(ROUNDS):
                stop(router, signal.SIGKILL)
                t0 = time.monotonic()
                router = _router(env)
                times.append(_all_back(endpoint, t0))
    finally:
        stop(router)
    print("| services | rounds | all back, from launching the new router [s]: min | median | max |")
    print("| --- | ---: | ---: | ---: | ---: |")
    print(
        f"| {', '.join(SERVICES)} | {ROUNDS} | {min(times):.2f} | "
        f"{statistics.median(times):.2f} | {max(times):.2f} |"
    )


if __name__ == "__main__":
    main()
