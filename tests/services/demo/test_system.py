"""The demo system's process handling that the concurrent stages rely on: a ``manifolds``
command run at a lower priority and terminated by ``stop`` (the door stage's commands
when the demo fails), and children stopped early without counting as died (the
real-time physics after the turns). Real processes (the project's router)."""

from __future__ import annotations

import os
import threading
import time

import pytest

from services.demo.system import ChildError, DemoSystem


def _wait(predicate, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.05)


def test_a_command_runs_niced_and_stop_terminates_it(tmp_path) -> None:
    system = DemoSystem(tmp_path, physics_speed=1.0)
    errors: list[BaseException] = []

    def run() -> None:
        try:  # `manifolds router` on the system's port: runs until stopped
            system.run_cli("router", nice=5)
        except ChildError as exc:
            errors.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    _wait(lambda: system._commands)
    (proc,) = system._commands
    assert os.getpriority(os.PRIO_PROCESS, proc.pid) >= 5
    system.stop()
    thread.join(30.0)
    assert not thread.is_alive()
    assert errors and "manifolds router failed" in str(errors[0])
    with pytest.raises(ChildError, match="stopping"):
        system.run_cli("status")  # nothing new starts once stopping


def test_children_stopped_early_are_not_reported_as_died(tmp_path) -> None:
    system = DemoSystem(tmp_path, physics_speed=1.0)
    try:
        system.start_router(60.0, threading.Event())
        (router,) = system.supervisor.started
        system.stop_children([router])
        assert not router.alive()
        system.check()  # no ChildError: it was stopped on purpose
    finally:
        system.stop()
