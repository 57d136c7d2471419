"""The router killed (-9) during a turn and restarted on the same endpoint, and physics
killed under a running controller and restarted (issue 17): nothing else is restarted.

Every service reconnects by itself: liveliness tokens back, queryables answer, the
store's announcements arrive again, the next turn works; the interrupted turn ends
with an error. The reconnection time is printed.
"""

from __future__ import annotations

import os
import signal
import threading
import time
from collections.abc import Iterator

import pytest
import zenoh

from shared import keys
from shared.bus import BusError, live_participants, open_session, query
from shared.messages import ManifoldAnnouncement, PhysicsInfo, ResetRequest
from shared.messages.controller import TurnReply, TurnRequest
from shared.settings import BusSettings
from shared.store_client import StoreClient
from tests.utils import Proc, free_port, python_module

# the session's structured manifold is recorded and built the first time a test needs it
pytestmark = pytest.mark.timeout(900)

NAME = "cap-turning-structured"
SERVICES = ("store", "physics", "datasource", "trainer", "controller")


class System:
    def __init__(self, env: dict[str, str], manifold) -> None:
        self.env = env
        self.endpoint = env["MM_BUS_CONNECT"]
        self.router = self._router()
        self.procs: dict[str, Proc] = {}
        self.manifold = manifold

    def _router(self) -> Proc:
        router = python_module("services.cli.router", env=self.env).start()
        router.wait_for_line("router ready", timeout=120)
        return router

    def restart_router(self) -> float:
        self.router = self._router()
        return time.monotonic()

    def start(self, service: str) -> Proc:
        self.procs[service] = python_module(f"services.{service}", env=self.env).start()
        return self.procs[service]

    def session(self) -> zenoh.Session:
        return open_session(BusSettings(connect=[self.endpoint]))

    def stop(self) -> None:
        for proc in reversed(list(self.procs.values())):
            proc.stop()
        self.router.stop()


@pytest.fixture(scope="module")
def system(structured_manifold, tmp_path_factory) -> Iterator[System]:
    data = tmp_path_factory.mktemp("router-restart")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port = free_port()
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env.update(
        MM_ROUTER_LISTEN=endpoint,
        MM_BUS_CONNECT=endpoint,
        MM_STORE_PORT=str(port),
        MM_STORE_URL=f"http://127.0.0.1:{port}",
        MM_STORE_DATABASE_URL=f"sqlite:///{data / 'store.sqlite3'}",
        MM_PHYSICS_SPEED="2",  # faster than real time, with headroom on a loaded machine
        MM_CONTROLLER_TELEMETRY_DIR=str(data),
        MM_TRAINER_UPLOAD="false",
        MM_DATA_DIR=str(data),
    )
    system = System(env, structured_manifold)
    try:
        for service in SERVICES:
            system.start(service)
        system.procs["store"].wait_for_line("store ready", timeout=180)
        with StoreClient(url=env["MM_STORE_URL"], timeout_s=120) as client:
            client.upload(NAME, structured_manifold.to_dict(), method="structured")
        with system.session() as session:
            _wait_all_alive(session, time.monotonic() + 90)
        yield system
    finally:
        system.stop()


def _wait_all_alive(session: zenoh.Session, deadline: float) -> None:
    while True:
        alive = {p.service for p in live_participants(session, timeout_s=0.5)}
        if set(SERVICES) <= alive:
            return
        if time.monotonic() > deadline:
            raise AssertionError(f"not alive: {sorted(set(SERVICES) - alive)}")
        time.sleep(0.05)  # poll; each round is also a liveliness query


def _turn(session: zenoh.Session, cycles: int) -> TurnReply:
    query(session, keys.physics_reset(), ResetRequest(cap_radius_cm=2.5).encode())
    request = TurnRequest(method="structured", cycles=cycles)
    return TurnReply.decode(query(session, keys.controller_turn(), request.encode(), 120))


def _turn_in_thread(system: System, outcome: list, cycles: int = 20) -> threading.Thread:
    """A long turn in a thread of its own session; its result or BusError in ``outcome``."""

    def run() -> None:
        t0 = time.monotonic()
        try:
            with system.session() as session:
                outcome.append(_turn(session, cycles))
        except BusError as exc:
            outcome.append(exc)
        outcome.append(time.monotonic() - t0)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    return thread


def _queryables_answer(session: zenoh.Session) -> None:
    query(session, keys.physics_info(), timeout_s=10)
    for key, needle in (
        (keys.controller_turn(), "JSON"),
        (keys.TRAINER_TRAIN, "JSON"),
        (keys.DATASOURCE_RECORD, "JSON"),
    ):
        with pytest.raises(BusError, match=needle):
            query(session, key, b"\xffnot json", timeout_s=10)


def _announcement_arrives(system: System, session: zenoh.Session, version: int) -> None:
    got = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        if ManifoldAnnouncement.decode(sample.payload.to_bytes()).version == version:
            got.set()

    sub = session.declare_subscriber(keys.STORE_MANIFOLDS_ALL, on)
    try:
        with StoreClient(url=system.env["MM_STORE_URL"], timeout_s=120) as client:
            uploaded = client.upload(NAME, system.manifold.to_dict(), method="structured")
        assert uploaded["version"] == version, uploaded
        assert got.wait(10), f"no announcement of {NAME} v{version} from the store"
    finally:
        sub.undeclare()


def test_router_killed_mid_turn_and_restarted(system: System) -> None:
    controller = system.procs["controller"]
    outcome: list = []
    mark = controller.mark()
    worker = _turn_in_thread(system, outcome)
    controller.wait_for_line("grasp after", timeout=90, since=mark)  # turning now
    killed = time.monotonic()
    system.router.stop(signal.SIGKILL)
    worker.join(timeout=30)
    assert not worker.is_alive(), "the interrupted turn got no answer within 30 s"
    assert isinstance(outcome[0], BusError), outcome
    print(f"interrupted turn: error after {time.monotonic() - killed:.2f} s: {outcome[0]}")
    assert "without a reply" in str(outcome[0])  # not "no reply within <timeout>"

    restarted = system.restart_router()
    with system.session() as session:
        _wait_all_alive(session, restarted + 60)
        reconnect_s = time.monotonic() - restarted
        print(f"all {len(SERVICES)} services alive {reconnect_s:.2f} s after the router restart")
        _queryables_answer(session)
        _announcement_arrives(system, session, version=2)
        # the interrupted turn's lease could not be released while the router was gone:
        # it runs out after its ttl (MM_CONTROLLER_LEASE_TTL_S), then the hand is free
        t_free = time.monotonic()
        while PhysicsInfo.decode(query(session, keys.physics_info())).lease is not None:
            assert time.monotonic() - t_free < 60, "the interrupted turn's lease never ran out"
            time.sleep(0.2)
        print(f"hand free {time.monotonic() - restarted:.2f} s after the router restart")
        reply = _turn(session, cycles=1)
        assert reply.success and len(reply.cycles) == 1, reply
    # the goal (< 5 s, issue 17) is a speed: printed above, not asserted on a loaded machine
    assert all(p.alive() for p in system.procs.values())


def test_physics_killed_under_the_controller_and_restarted(system: System) -> None:
    controller = system.procs["controller"]
    outcome: list = []
    mark = controller.mark()
    worker = _turn_in_thread(system, outcome)
    controller.wait_for_line("grasp after", timeout=90, since=mark)
    killed = time.monotonic()
    system.procs["physics"].stop(signal.SIGKILL)
    worker.join(timeout=30)
    assert not worker.is_alive(), "the interrupted turn got no answer within 30 s"
    assert isinstance(outcome[0], BusError) and "physics disappeared" in str(outcome[0]), outcome
    print(f"interrupted turn: error after {time.monotonic() - killed:.2f} s")

    started = time.monotonic()
    system.start("physics").wait_for_line("physics ready", timeout=90)
    with system.session() as session:
        _wait_all_alive(session, started + 90)
        print(f"physics alive again {time.monotonic() - started:.2f} s after its restart")
        reply = _turn(session, cycles=1)  # the same controller process
        assert reply.success and len(reply.cycles) == 1, reply
    assert controller.alive()
