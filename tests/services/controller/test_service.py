"""The controller service over the real router, with the real store and physics services."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import pytest

from shared import keys
from shared.bus import BusError, live_participants, open_session, put_json, query
from shared.messages import ManifoldAnnouncement, ResetRequest
from shared.messages.controller import TurnReply, TurnRequest
from shared.physics_client import PhysicsClient
from shared.settings import BusSettings
from shared.store_client import StoreClient
from tests.utils import free_port, python_module

NAME = "cap-turning"


@pytest.fixture(scope="module")
def system(router_endpoint, structured_manifold, tmp_path_factory):
    data = tmp_path_factory.mktemp("controller-system")
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(
        MM_ROUTER_LISTEN=router_endpoint,
        MM_BUS_CONNECT=router_endpoint,
        MM_STORE_PORT=str(port),
        MM_STORE_URL=f"http://127.0.0.1:{port}",
        MM_STORE_DATABASE_URL=f"sqlite:///{data / 'store.sqlite3'}",
        # Faster than real time, with headroom for a loaded 2-core machine.
        MM_PHYSICS_SPEED="2",
        MM_CONTROLLER_TELEMETRY_DIR=str(data / "telemetry"),
    )
    system: dict = {}
    store = python_module("services.store", env=env).start()
    physics = python_module("services.physics", env=env).start()
    controller = python_module("services.controller", env=env).start()
    try:
        store.wait_for_line("store ready", timeout=60)
        with StoreClient(url=env["MM_STORE_URL"], timeout_s=120) as client:  # a loaded machine
            client.upload(f"{NAME}-structured", structured_manifold.to_dict(), method="structured")
        physics.wait_for_line("physics ready", timeout=60)
        controller.wait_for_line("ready", timeout=60)
        system = {"env": env, "store": store, "physics": physics, "controller": controller}
        yield system
    finally:
        # a test may have replaced the controller: stop whichever runs now, and the first
        for proc in (system.get("controller", controller), controller, physics, store):
            proc.stop()


def _session(system):
    return open_session(BusSettings(connect=[system["env"]["MM_BUS_CONNECT"]]))


def _turn(session, radius, **request):
    query(session, keys.physics_reset(), ResetRequest(cap_radius_cm=radius).encode())
    raw = query(session, keys.controller_turn(), TurnRequest(**request).encode(), timeout_s=120)
    return TurnReply.decode(raw)


def test_turn_cli_json(system):
    cli = python_module(
        "services.cli", "turn", "--radius", "2.5", "--cycles", "2", "--method", "structured",
        "--telemetry", "--json", env=system["env"],
    )  # fmt: skip
    with cli:
        cli.proc.wait(timeout=180)
    assert cli.proc.returncode == 0, cli.output
    result = json.loads(cli.output[cli.output.index("{") :])
    assert result["true_radius_cm"] == 2.5
    assert abs(result["estimated_radius_cm"] - 2.5) < 0.3
    assert result["success"] and len(result["degrees_per_cycle"]) == 2
    assert all(d > 0 for d in result["degrees_per_cycle"])
    # the rate depends on the machine's load (the benchmarks measure it): reported, plausible
    assert 0 < result["command_rate_hz"] <= 260
    assert os.path.exists(result["telemetry"])


def test_bad_requests_are_refused_and_the_service_keeps_running(system):
    with _session(system) as session:
        for payload, needle in [
            (b"\x00\xffgarbage", "JSON"),
            (b'{"cycles": 0}', "cycles"),
            (b'{"manifold": "a/b"}', "manifold"),
            (b'{"speed": NaN}', "speed"),
            (b'{"unknown": 1}', "unknown"),
        ]:
            with pytest.raises(BusError, match=needle):
                query(session, keys.controller_turn(), payload, timeout_s=10)
        with pytest.raises(BusError, match="no manifold named 'nothing-here'"):
            query(session, keys.controller_turn(), b'{"manifold": "nothing-here"}', timeout_s=10)
        alive = {p.service for p in live_participants(session)}
    assert "controller" in alive


def test_second_concurrent_turn_is_refused(system):
    outcomes: list[object] = []

    def turn(session):
        try:
            outcomes.append(_turn(session, 2.5, method="structured", cycles=1))
        except BusError as exc:
            outcomes.append(exc)

    with _session(system) as session:
        query(session, keys.physics_reset(), ResetRequest(cap_radius_cm=2.5).encode())
        mark = system["controller"].mark()
        first = threading.Thread(target=turn, args=(session,))
        first.start()
        system["controller"].wait_for_line("turn: cap-turning-structured", timeout=30, since=mark)
        with pytest.raises(BusError, match="busy"):
            query(session, keys.controller_turn(), TurnRequest(method="structured").encode())
        first.join(timeout=120)
    assert len(outcomes) == 1 and isinstance(outcomes[0], TurnReply), outcomes


def test_a_turn_whose_requester_gave_up_frees_the_hand(system):
    """The requester stops waiting mid-turn (its timeout ran out): the controller abandons
    the turn and releases its physics lease, so another lease holder (a recording) resets
    the hand now, not "hand busy, held by controller" until 1000 cycles would have ended."""
    with _session(system) as session:
        query(session, keys.physics_reset(), ResetRequest(cap_radius_cm=2.5).encode())
        mark = system["controller"].mark()
        request = TurnRequest(method="structured", cycles=1000, timeout_s=3.0)
        with pytest.raises(BusError):  # gone before the grasp has even closed
            query(session, keys.controller_turn(), request.encode(), timeout_s=request.timeout_s)
        # logged after the lease was released (the turn's `finally`)
        system["controller"].wait_for_line("turn abandoned", timeout=30, since=mark)
        other = PhysicsClient(session, timeout_s=10.0)
        with other.lease("datasource", ttl_s=5.0):
            assert other.reset(ResetRequest(cap_radius_cm=3.0)).t == 0.0
        # and the controller takes the next turn
        assert _turn(session, 2.5, method="structured", cycles=1).version == 1


def test_sigterm_during_a_turn_replies_an_error_and_exits_cleanly(system):
    errors: list[BusError] = []

    def turn(session):
        try:
            _turn(session, 2.5, method="structured", cycles=20)
        except BusError as exc:
            errors.append(exc)

    with _session(system) as session:
        mark = system["controller"].mark()
        worker = threading.Thread(target=turn, args=(session,))
        worker.start()
        system["controller"].wait_for_line("turn: cap-turning-structured", timeout=30, since=mark)
        code = system["controller"].stop(signal.SIGTERM, timeout=8.0)
        worker.join(timeout=10)
    assert code == 0, system["controller"].output
    assert errors and "shutting down" in str(errors[0])
    assert "FATAL" not in system["controller"].output
    # a fresh controller for the tests after this one, its cache warmed while the store is up
    system["controller"] = python_module("services.controller", env=system["env"]).start()
    system["controller"].wait_for_line("ready", timeout=60)
    with _session(system) as session:
        assert _turn(session, 2.5, method="structured", cycles=1).version == 1


def test_store_down_uses_the_cached_manifold(system):
    system["store"].stop()
    with _session(system) as session:
        reply = _turn(session, 2.5, method="structured", cycles=1)
        assert reply.version == 1 and len(reply.cycles) == 1
        # A new version announced while the store is unreachable: the reload fails and
        # the cached copy serves, with a warning.
        ann = ManifoldAnnouncement(name=f"{NAME}-structured", version=99, task=NAME,
                                   method="structured")  # fmt: skip
        put_json(session, keys.store_manifold(ann.name), ann)
        system["controller"].wait_for_line("version 99 announced, will reload", timeout=5)
        reply = _turn(session, 2.5, method="structured", cycles=1)
        assert reply.version == 1 and len(reply.cycles) == 1
        system["controller"].wait_for_line("using cached cap-turning-structured v1", timeout=5)
        with pytest.raises(BusError, match="no cached copy of 'cap-turning-paper'"):
            _turn(session, 2.5, method="paper", cycles=1)


def test_physics_gone_stops_streaming_and_replies_an_error(system):
    errors: list[BusError] = []
    replied = threading.Event()

    def turn(session):
        try:
            _turn(session, 2.5, method="structured", cycles=20)
        except BusError as exc:
            errors.append(exc)
        replied.set()

    with _session(system) as session:
        mark = system["controller"].mark()
        worker = threading.Thread(target=turn, args=(session,))
        worker.start()
        system["controller"].wait_for_line("grasp after", timeout=60, since=mark)  # turning now
        system["physics"].proc.send_signal(signal.SIGKILL)
        killed = time.monotonic()
        assert replied.wait(10), "no reply after physics was killed"
        waited = time.monotonic() - killed
        worker.join()
    assert errors and "physics disappeared" in str(errors[0])
    print(f"reply {waited:.2f} s after physics was killed (link lease 1 s)")
    assert system["controller"].alive()
