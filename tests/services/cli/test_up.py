"""``manifolds up`` with two probe participants over the project's own router."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from shared import keys
from shared.bus import live_participants, open_session
from shared.messages import decode_joints, encode_joints
from shared.settings import BusSettings
from tests.utils import free_port, python_module


def _pids_with(cmdline_part: str) -> list[int]:
    pids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            cmd = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if cmdline_part in cmd:
            pids.append(int(entry.name))
    return pids


@pytest.fixture
def launched():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(MM_ROUTER_LISTEN=endpoint, MM_BUS_CONNECT=endpoint)
    up = python_module("services.cli", "up", "--services", "", "--probes", "2", env=env)
    with up:
        up.wait_for_line("all up", timeout=60)
        yield up, endpoint
    assert not up.alive()


def test_up_probes_roundtrip_and_kill(launched):
    up, endpoint = launched
    with open_session(BusSettings(connect=[endpoint])) as session:
        alive = {(p.service, p.instance) for p in live_participants(session)}
        assert {("probe", "probe-1"), ("probe", "probe-2")} <= alive

        # A joint vector through the codec, the router and a probe, and back.
        echoed = []
        got = threading.Event()

        def on_echo(sample: zenoh.Sample) -> None:
            echoed.append(decode_joints(sample.payload.to_bytes()))
            got.set()

        sub = session.declare_subscriber(keys.probe_out("probe-1"), on_echo)
        q = np.random.default_rng(7).uniform(-1.5, 1.5, 24)
        deadline = time.monotonic() + 5
        while not got.is_set() and time.monotonic() < deadline:
            session.put(keys.probe_in("probe-1"), encode_joints(q))
            got.wait(0.2)
        assert echoed, "no echo from probe-1"
        np.testing.assert_array_equal(echoed[0], q)  # bit-exact

        # Garbage is dropped and counted; the probe keeps serving.
        session.put(keys.probe_in("probe-1"), b"not a joint vector")
        got.clear()
        echoed.clear()
        session.put(keys.probe_in("probe-1"), encode_joints(q * 0.5))
        assert got.wait(5)
        np.testing.assert_array_equal(echoed[0], q * 0.5)
        up.wait_for_line("dropped message on mm/probe/probe-1/in", timeout=5)
        sub.undeclare()

        # SIGKILL one probe: its liveliness token disappears within 2 s, and the launcher
        # restarts it (issue 17: a dead service stayed dead).
        gone, back = threading.Event(), threading.Event()

        def on_alive(sample: zenoh.Sample) -> None:
            if str(sample.key_expr).endswith("probe-1"):
                if sample.kind == zenoh.SampleKind.DELETE:
                    gone.set()
                elif gone.is_set():
                    back.set()

        watch = session.liveliness().declare_subscriber(keys.ALIVE_ALL, on_alive)
        (pid,) = _pids_with("services.probe --instance probe-1")
        os.kill(pid, signal.SIGKILL)
        t_kill = time.monotonic()
        assert gone.wait(2.0), "probe-1 still alive 2 s after SIGKILL"
        assert time.monotonic() - t_kill < 2.0
        up.wait_for_line("probe-1 exited with code -9: restarting in 0.5 s (restart 1)", 5)
        assert back.wait(30), f"probe-1 not back 30 s after SIGKILL:\n{up.output[-2000:]}"
        print(f"probe-1 back {time.monotonic() - t_kill:.1f} s after SIGKILL")
        watch.undeclare()
        up.wait_for_line("probe-1 restarted (pid", 5)
        (new_pid,) = _pids_with("services.probe --instance probe-1")
        assert new_pid != pid
        # The liveliness query may answer from the router's state a moment behind the
        # subscriber that saw the token come back: ask until it agrees, within a deadline.
        deadline = time.monotonic() + 10
        while True:
            remaining = {(p.service, p.instance) for p in live_participants(session)}
            if {("probe", "probe-1"), ("probe", "probe-2")} <= remaining:
                break
            assert time.monotonic() < deadline, f"probes alive by query: {sorted(remaining)}"

        # the restarted probe serves again
        got.clear()
        echoed.clear()
        sub = session.declare_subscriber(keys.probe_out("probe-1"), on_echo)
        deadline = time.monotonic() + 5
        while not got.is_set() and time.monotonic() < deadline:
            session.put(keys.probe_in("probe-1"), encode_joints(q))
            got.wait(0.2)
        assert echoed and np.array_equal(echoed[0], q)
        sub.undeclare()

    # `manifolds status` shows the restart
    env = dict(up.env, MM_BUS_CONNECT=endpoint)
    status = python_module("services.cli", "status", "--json", env=env)
    with status:
        status.proc.wait(timeout=30)
    assert status.proc.returncode == 0, status.output
    rows = json.loads(status.output.strip().splitlines()[-1])
    assert {"service": "probe", "instance": "probe-1", "restarts": 1} in rows
    assert {"service": "probe", "instance": "probe-2", "restarts": 0} in rows
    table = python_module("services.cli", "status", env=env)
    with table:
        table.proc.wait(timeout=30)
    assert any(line.split() == ["probe", "probe-1", "1"] for line in table.lines), table.output

    # SIGTERM stops all
    assert up.stop(signal.SIGTERM) == 0
    assert not _pids_with("services.probe --instance probe-2")
    assert not _pids_with(f"MM_ROUTER_LISTEN={endpoint}")


def test_status_lists_live_services(router):
    with python_module("services.probe", "--instance", "solo") as probe:
        probe.wait_for_line("probe solo alive", timeout=30)
        status = python_module("services.cli", "status", "--json", "--require", "probe")
        with status:
            status.proc.wait(timeout=30)
        assert status.proc.returncode == 0, status.output
        assert '{"service": "probe", "instance": "solo"}' in status.output
    missing = python_module("services.cli", "status", "--require", "physics")
    with missing:
        missing.proc.wait(timeout=30)
    assert missing.proc.returncode == 1
    assert "not alive: physics" in missing.output


def test_launcher_rejects_unknown_service(router):
    up = python_module("services.cli", "up", "--services", "nonsense", "--no-router")
    with up:
        up.proc.wait(timeout=30)
    assert up.proc.returncode != 0
    assert "unknown or not installed service(s) nonsense" in up.output


def test_up_starts_the_optional_ros2_bridge_only_when_named(router):
    from services.cli.up import installed_services

    assert "ros2" not in installed_services()
    assert "ros2" in installed_services(optional=True)
    up = python_module("services.cli", "up", "--services", "ros2", "--no-router", "--exit-when-up")
    with up:
        up.proc.wait(timeout=60)
    assert up.proc.returncode == 0, up.output


@pytest.mark.parametrize(
    ("variable", "value", "expected"),
    [
        ("MM_BUS_LEASE_MS", "abc", "invalid setting MM_BUS_LEASE_MS"),
        ("MM_BUS_CONNECT", "127.0.0.1:7447", "invalid setting MM_BUS_CONNECT"),
        ("MM_BUS_CONNECT", "tcp/127.0.0.1:1", "cannot reach the Zenoh router at MM_BUS_CONNECT"),
    ],
)
def test_bad_settings_fail_with_one_line(variable, value, expected):
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env[variable] = value
    env["MM_BUS_CONNECT_TIMEOUT_MS"] = "500"
    proc = python_module("services.cli", "status", env=env)
    with proc:
        proc.proc.wait(timeout=30)
    assert proc.proc.returncode == 2
    lines = [line for line in proc.lines if line.strip()]
    assert len(lines) == 1, proc.output
    assert expected in lines[0]


def test_router_port_in_use_fails_clearly(router):
    env = dict(os.environ, MM_ROUTER_LISTEN=router)
    proc = python_module("services.cli.router", env=env)
    with proc:
        proc.proc.wait(timeout=30)
    assert proc.proc.returncode == 2
    assert "cannot listen on MM_ROUTER_LISTEN" in proc.output


def test_cli_help_lists_commands():
    from services.cli.main import available_commands

    proc = python_module("services.cli", "--help")
    with proc:
        proc.proc.wait(timeout=30)
    assert proc.proc.returncode == 0
    for name in available_commands():
        assert name in proc.output
    assert sys.executable
