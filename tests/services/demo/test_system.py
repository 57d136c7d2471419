"""The demo system's process handling that the concurrent stages rely on: a ``manifolds``
command run at a lower priority and terminated by ``stop`` (the door stage's commands
when the demo fails), and children stopped early without counting as died (the
real-time physics after the turns). Real processes (the project's router)."""

from __future__ import annotations

import os
import threading
import time

import pytest

from services.demo.config import DemoConfig
from services.demo.system import ChildError, DemoSystem, Priority, _idle_class_prefix


def _wait(predicate, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.05)


def test_a_command_runs_at_its_priority_and_stop_terminates_it(tmp_path) -> None:
    system = DemoSystem(tmp_path, physics_speed=1.0)
    errors: list[BaseException] = []

    def run() -> None:
        try:  # `manifolds router` on the system's port: runs until stopped
            system.run_cli("router", priority=Priority(nice=5, idle=True))
        except ChildError as exc:
            errors.append(exc)

    thread = threading.Thread(target=run)
    thread.start()
    _wait(lambda: system._commands)
    (proc,) = system._commands
    assert os.getpriority(os.PRIO_PROCESS, proc.pid) >= 5
    if _idle_class_prefix():  # Linux with a chrt that may use the idle class
        assert os.sched_getscheduler(proc.pid) == os.SCHED_IDLE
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


def test_children_share_one_bytecode_cache_when_none_is_written(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("PYTHONDONTWRITEBYTECODE", "1")
    system = DemoSystem(tmp_path, physics_speed=1.0)
    try:
        assert "PYTHONDONTWRITEBYTECODE" not in system.env
        cache = tmp_path / "pycache"
        assert system.env["PYTHONPYCACHEPREFIX"] == str(cache)
        system.run_cli("--help")  # a real child: it compiles what it imports into the cache
        # the prefix holds each source's directory tree: <cache>/<repo>/services/cli/main.*.pyc
        compiled = [p.relative_to(cache) for p in cache.rglob("*.pyc")]
        assert any(p.parts[-3:-1] == ("services", "cli") and p.name.startswith("main.")
                   for p in compiled), compiled[:20]  # fmt: skip
    finally:
        system.stop()


def test_turn_pairs_have_hands_and_processes_of_their_own(tmp_path) -> None:
    system = DemoSystem(tmp_path, physics_speed=4.0)
    try:
        hands, children = system.turn_children(2)
        assert hands == ["rh", "rh1"]
        assert [c.name for c in children] == ["physics", "controller", "physics1", "controller1"]
        for child, hand in zip(children, ["rh", "rh", "rh1", "rh1"], strict=True):
            assert child.instance == hand and child.env["MM_BUS_INSTANCE"] == hand
        assert (
            children[0].env["MM_PHYSICS_HAND"] == "rh"
            and children[2].env["MM_PHYSICS_HAND"] == "rh1"
        )
        assert children[3].env["MM_CONTROLLER_HAND"] == "rh1"
        assert {c.env["MM_PHYSICS_CLOCK"] for c in children[::2]} == {"realtime"}
    finally:
        system.stop()


def test_lockstep_turns_run_physics_on_the_lockstep_clock(tmp_path) -> None:
    system = DemoSystem(tmp_path, physics_speed=4.0)
    try:
        hands, children = system.turn_children(1, "lockstep")
        physics = children[0]
        assert hands == ["rh"] and physics.env["MM_PHYSICS_CLOCK"] == "lockstep"
        assert "MM_PHYSICS_SPEED" not in physics.env  # the controller's steps set the pace
    finally:
        system.stop()


def test_the_turn_clock_is_checked_and_quick_turns_in_lockstep() -> None:
    assert DemoConfig.make(quick=True).turn_clock == "lockstep"
    assert DemoConfig.make().turn_clock == "realtime"
    assert DemoConfig.make(quick=True, turn_clock="realtime").turn_clock == "realtime"
    with pytest.raises(ValueError, match="turn clock must be one of realtime, lockstep"):
        DemoConfig.make(turn_clock="wallclock")


def test_priority_prefixes() -> None:
    assert Priority().prefix() == []
    assert Priority(nice=19).prefix() == ["nice", "-n", "19"]
    idle = Priority(nice=19, idle=True).prefix()
    assert idle[-3:] == ["nice", "-n", "19"] and idle[:-3] == list(_idle_class_prefix())
