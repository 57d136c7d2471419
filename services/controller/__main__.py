"""``python -m services.controller``: the controller's Zenoh wiring (logic in ``runner``).

Serves ``mm/controller/<hand>/turn``. One turn at a time per hand: a second
request while one runs is refused, not queued. A turn whose requester stopped waiting
(``TurnRequest.timeout_s`` ran out) is abandoned and its physics lease released. States come in through a
callback into a queue (the callback does no Zenoh calls and never blocks);
physics' liveliness is watched so streaming stops within about a second of
physics disappearing.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import zenoh

from services.controller.manifolds import ManifoldCache, ManifoldUnavailable
from services.controller.runner import ControllerError, PhysicsGone, TurnRunner
from services.controller.settings import ControllerSettings
from shared import keys
from shared.bus import (
    BusError,
    DropCounter,
    Latest,
    accept,
    declare_alive,
    decode_sample,
    hot_publisher,
    open_session_or_fail,
    receive_loop,
    reply_error,
    reply_json,
    shutdown_on_signals,
)
from shared.messages import (
    HandState,
    ManifoldAnnouncement,
    encode_joints,
)
from shared.messages.controller import CycleReport, TurnReply, TurnRequest
from shared.physics_client import PhysicsClient
from shared.settings import BusSettings, StoreClientSettings, load, load_or_fail
from shared.store_client import StoreClient

log = logging.getLogger("mm.controller")
LEASE_HOLDER = "controller"  # how the physics lease names a turn to others


class ZenohHandLink:
    """HandLink over Zenoh: state topic in, target topic out, physics liveliness watched.

    States arrive in a one-slot mailbox (:class:`shared.bus.Latest`): the control acts on
    the present, so when the controller falls behind physics running faster than real
    time the backlog is skipped (and counted), not queued. Between turns states are not
    kept at all (``start_turn`` / ``end_turn``): an idle controller takes 250 states a
    second and does nothing with them.
    """

    def __init__(self, session: zenoh.Session, settings: ControllerSettings, drops: DropCounter):
        self.settings = settings
        self.drops = drops
        self._states = Latest()
        self._in_turn = threading.Event()
        self._alive_physics: set[str] = set()
        self._gone_since: float | None = time.monotonic()
        self._lock = threading.Lock()
        self._physics_up = threading.Event()
        self._pub = hot_publisher(session, keys.hand_target(settings.hand))
        self.physics = PhysicsClient(session, settings.hand, timeout_s=settings.physics_timeout_s)
        self._sub = session.declare_subscriber(keys.hand_state(settings.hand), self._on_state)
        self._alive_sub = session.liveliness().declare_subscriber(
            keys.alive_any("physics"), self._on_alive, history=True
        )

    @property
    def skipped(self) -> int:
        """States passed over because a newer one was waiting."""
        return self._states.skipped

    def _on_alive(self, sample: zenoh.Sample) -> None:
        instance = str(sample.key_expr).rsplit("/", 1)[-1]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive_physics.add(instance)
                self._gone_since = None
                self._physics_up.set()
            else:
                self._alive_physics.discard(instance)
                if not self._alive_physics:
                    self._gone_since = time.monotonic()
                    self._physics_up.clear()

    def _on_state(self, sample: zenoh.Sample) -> None:
        # no Zenoh call and no decoding here (Zenoh's callback thread): the turn's thread
        # decodes the one state it takes; outside a turn nothing is kept
        if self._in_turn.is_set():
            self._states.put(sample)

    def start_turn(self) -> None:
        """Forget the states that came before this turn and restart the skip count."""
        self._states.clear()
        self._states.skipped = 0
        self._in_turn.set()

    def end_turn(self) -> None:
        """Stop keeping states (until the next ``start_turn``)."""
        self._in_turn.clear()
        self._states.clear()

    def next_state(self, timeout_s: float) -> HandState | None:
        sample = self._states.get(timeout_s)
        if sample is None:
            return None
        return decode_sample(sample, HandState.decode, self.drops, HandState.max_bytes)

    def send(self, q: np.ndarray) -> None:
        # the lease token rides along: physics drops targets of clients without the lease
        self._pub.put(encode_joints(q), attachment=self.physics.attachment)

    def physics_alive(self) -> bool:
        with self._lock:
            return self._gone_since is None

    def wait_physics(self, timeout_s: float) -> bool:
        return self._physics_up.wait(timeout_s)


class LockstepHandLink:
    """HandLink on a lockstep physics service: each state is one ``step`` request carrying
    the newest command (what the in-process link does, over the bus). Deterministic, and
    as fast as physics and transport go: no real-time clock to wait for."""

    def __init__(self, physics: PhysicsClient, control_steps: int) -> None:
        self.physics = physics
        self.control_steps = control_steps
        self.skipped = 0
        self._pending: list[list[float]] = []

    def next_state(self, timeout_s: float) -> HandState | None:
        targets, self._pending = self._pending, []
        try:
            return self.physics.step(targets, self.control_steps)[-1]
        except BusError as exc:
            raise PhysicsGone(f"physics step failed: {exc}") from None

    def send(self, q: np.ndarray) -> None:
        self._pending = [[float(v) for v in q]]

    def physics_alive(self) -> bool:
        return True  # a step request that fails raises instead


def turn_reply(result) -> TurnReply:
    d = result.to_dict()
    d["cycles"] = [
        CycleReport(
            index=c.index,
            degrees=c.degrees,
            opposing_window_pct=list(c.opposing_window_pct) if c.opposing_window_pct else None,
            contact_window_pct=list(c.contact_window_pct) if c.contact_window_pct else None,
            opposing_fraction=c.opposing_fraction,
            contact_fraction=c.contact_fraction,
            turned=c.turned,
        )
        for c in result.cycles
    ]
    return TurnReply(**d)


class Controller:
    def __init__(self, session: zenoh.Session, settings: ControllerSettings) -> None:
        self.settings = settings
        self.drops = DropCounter(log)
        self.link = ZenohHandLink(session, settings, self.drops)
        store = load(StoreClientSettings)
        self.cache = ManifoldCache(lambda: StoreClient(store))
        self._busy = threading.Lock()
        self.stopping = threading.Event()
        self._announcements = session.declare_subscriber(
            keys.STORE_MANIFOLDS_ALL, self._on_announcement
        )

    def shutdown(self, timeout_s: float = 3.0) -> bool:
        """Abort a running turn (its query gets an error reply) while the session is open."""
        self.stopping.set()
        if self._busy.acquire(timeout=timeout_s):
            self._busy.release()
            return True
        log.warning("a turn did not end within %.1f s of the shutdown", timeout_s)
        return False

    def _on_announcement(self, sample: zenoh.Sample) -> None:
        ann = decode_sample(sample, ManifoldAnnouncement.decode, self.drops)
        if ann is not None:
            self.cache.invalidate(ann.name, ann.version)

    def handle(self, query: zenoh.Query) -> None:
        """Runs in the queryable loop: refuse if busy, else run the turn in a worker."""
        request = accept(query, TurnRequest, "controller", self.stopping)
        if request is None:
            return
        # the requester waits timeout_s from about now; after that nobody reads the reply
        deadline = None if request.timeout_s is None else time.monotonic() + request.timeout_s
        if not self._busy.acquire(blocking=False):
            reply_error(query, f"busy: a turn is already running on hand {self.settings.hand}")
            query.drop()
            return
        threading.Thread(target=self._turn, args=(query, request, deadline), daemon=True).start()

    def _turn(self, query: zenoh.Query, request: TurnRequest, deadline: float | None) -> None:
        try:
            reply_json(query, turn_reply(self.turn(request, deadline)))
        except (ControllerError, ManifoldUnavailable) as exc:
            log.error("turn failed: %s", exc)
            reply_error(query, str(exc))
        except Exception as exc:  # noqa: BLE001 - reply, log, keep serving
            log.exception("turn crashed")
            reply_error(query, f"internal error: {type(exc).__name__}: {exc}")
        finally:
            query.drop()
            self._busy.release()

    def turn(self, request: TurnRequest, deadline: float | None = None):
        if not self.link.wait_physics(self.settings.physics_timeout_s):
            raise ControllerError(f"physics for hand {self.settings.hand} is not alive")
        entry = self.cache.get(request.manifold_name)
        link: ZenohHandLink | LockstepHandLink = self.link
        try:
            info = self.link.physics.info()
        except BusError as exc:
            raise ControllerError(f"physics for hand {self.settings.hand}: {exc}") from None
        if info.clock.clock == "lockstep":  # nothing moves unless asked: drive it by steps
            link = LockstepHandLink(self.link.physics, info.control_steps)
        telemetry = None
        if request.telemetry:
            stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%S")
            name = f"turn-{entry.name}-{self.settings.hand}-{stamp}.csv"  # controllers side by side
            telemetry = Path(self.settings.telemetry_dir) / name
        runner = TurnRunner(link, self.settings, stop=self.stopping, deadline=deadline)
        try:  # the hand is ours for the turn: a recording cannot drive it underneath
            self.link.physics.acquire(LEASE_HOLDER, self.settings.lease_ttl_s)
        except BusError as exc:
            raise ControllerError(str(exc)) from None
        self.link.start_turn()
        try:
            return self._run(runner, link, info.clock.clock, entry, request, telemetry)
        finally:
            self.link.physics.release()
            self.link.end_turn()  # an idle controller keeps no states

    def _run(self, runner: TurnRunner, link, clock: str, entry, request: TurnRequest,
             telemetry: Path | None):  # fmt: skip
        log.info("turn: %s v%d, %d cycles, speed %.2f, %s loop, %s physics", entry.name,
                 entry.version, request.cycles, request.speed,
                 "closed" if request.closed_loop else "open", clock)  # fmt: skip
        result = runner.run(
            entry.manifold,
            name=entry.name,
            version=entry.version,
            periodic=entry.manifold.is_periodic,
            phase_pre=entry.phases.pre,
            phase_contact=entry.phases.contact,
            radius_range=entry.manifold.radius_range,
            cycles=request.cycles,
            speed=request.speed,
            telemetry_path=telemetry,
            closed_loop=request.closed_loop,
        )
        result.states_skipped = link.skipped
        if result.states_skipped:
            log.info("skipped %d stale states (the controller fell behind physics)",
                     result.states_skipped)  # fmt: skip
        return result


def main() -> int:
    logging.basicConfig(
        level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s"
    )
    settings = load_or_fail(ControllerSettings)
    bus = load_or_fail(BusSettings)
    load_or_fail(StoreClientSettings)
    with shutdown_on_signals() as stop:
        with open_session_or_fail(bus) as session:
            controller = Controller(session, settings)
            turns = session.declare_queryable(
                keys.controller_turn(settings.hand), zenoh.handlers.FifoChannel(16)
            )
            receiver = receive_loop(turns, controller.handle, "controller-turn")
            token = declare_alive(session, "controller", bus.instance)
            log.info("controller for hand %s ready", settings.hand)
            stop.wait()
            controller.shutdown()  # before the session closes under the worker
            token.undeclare()
        receiver.join(timeout=2)  # the closed session ended its channel
    return 0


if __name__ == "__main__":
    sys.exit(main())
