"""A client of the physics service's queryables (``mm/physics/<hand>/{info,reset,step}``).

Every request is built from its schema (:mod:`shared.messages.physics`) and every reply
decoded by it, so a request the service would refuse fails here first with the same
field-naming error. Used by the datasource's recorder and the demo's open-loop playback.

The hand is taken with a lease (``mm/physics/<hand>/lease``, docs/physics.md): while
it is held, every request carries its token as the query's attachment, and other
clients are refused with "hand busy, held by <holder>".

Example:
    >>> with bus.open_session() as session:                      # doctest: +SKIP
    ...     physics = PhysicsClient(session, hand="rh")
    ...     with physics.lease("datasource", lockstep=True):     # the hand is ours
    ...         physics.reset(ResetRequest(cap_radius_cm=2.0, seed=0))
    ...         states = physics.step(targets, n_steps=2)         # one HandState per target
    ...         few = physics.step(targets, 2, sample=[0, 99])    # only the states read
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from shared import bus, keys
from shared.errors import ShuttingDown
from shared.messages import (
    HandState,
    PhysicsInfo,
    ResetRequest,
    SceneDescription,
    StepReply,
    StepRequest,
)
from shared.messages.physics import (
    MAX_STEP_TARGETS,
    DoorResetRequest,
    DoorScene,
    LeaseInfo,
    LeaseRequest,
    decode_states,
    encode_attachment,
    encode_step_request,
)

log = logging.getLogger("mm.physics_client")


class PhysicsClient:
    """Reset and step the physics service ``hand`` through a Zenoh session."""

    def __init__(
        self,
        session: Any,
        hand: str = keys.DEFAULT_HAND,
        timeout_s: float = 30.0,
        stop: threading.Event | None = None,
    ):
        self.session = session
        self.hand = hand
        self.timeout_s = timeout_s
        # checked before every request, so a shutdown abandons work within one step
        self.stop = stop
        self.lease_token: str | None = None
        self.holder: str | None = None

    @property
    def attachment(self) -> bytes | None:
        """What a target put or a request carries: the lease token, if one is held."""
        return encode_attachment(lease=self.lease_token)

    def _query(self, key: str, payload: bytes) -> bytes:
        if self.stop is not None and self.stop.is_set():
            raise ShuttingDown("shutting down: the physics request was abandoned")
        return bus.query(
            self.session, key, payload, timeout_s=self.timeout_s, attachment=self.attachment
        )

    # --- the lease ---------------------------------------------------------------------
    def acquire(self, holder: str, ttl_s: float = 10.0, lockstep: bool = False) -> LeaseInfo:
        """Take the hand (BusError "hand busy, held by <holder>" if another client has it).

        ``lockstep`` stops a real-time physics clock while the lease is held, so the
        steps of this client alone advance time (reproducible recording)."""
        request = LeaseRequest(
            op="acquire", holder=holder, token=self.lease_token, ttl_s=ttl_s, lockstep=lockstep
        )
        info = LeaseInfo.decode(self._query(keys.physics_lease(self.hand), request.encode()))
        self.lease_token, self.holder = info.token, holder
        return info

    def renew(self, ttl_s: float = 10.0) -> LeaseInfo:
        """Extend the lease (every accepted request renews it too)."""
        if self.lease_token is None or self.holder is None:
            raise bus.BusError("renew: no lease held; acquire first")
        request = LeaseRequest(op="renew", holder=self.holder, token=self.lease_token, ttl_s=ttl_s)
        return LeaseInfo.decode(self._query(keys.physics_lease(self.hand), request.encode()))

    def release(self) -> None:
        """Give the hand back (a lapsed or missing lease is not an error)."""
        if self.lease_token is None or self.holder is None:
            return
        request = LeaseRequest(op="release", holder=self.holder, token=self.lease_token)
        try:
            bus.query(self.session, keys.physics_lease(self.hand), request.encode(),
                      timeout_s=min(self.timeout_s, 5.0))  # fmt: skip
        except bus.BusError as exc:  # it lapses by itself within its ttl
            log.warning("could not release the lease of hand %s: %s", self.hand, exc)
        finally:
            self.lease_token = None

    @contextmanager
    def lease(
        self, holder: str, ttl_s: float = 10.0, lockstep: bool = False
    ) -> Iterator[LeaseInfo]:
        """Hold the hand for the ``with`` block (released on the way out, even on error)."""
        info = self.acquire(holder, ttl_s, lockstep)
        try:
            yield info
        finally:
            self.release()

    def info(self, timeout_s: float = 5.0) -> PhysicsInfo:
        try:
            raw = bus.query(self.session, keys.physics_info(self.hand), timeout_s=timeout_s)
        except bus.BusError as exc:
            raise bus.BusError(
                f"{exc}; start the physics service for hand {self.hand!r} "
                f"(MM_PHYSICS_HAND={self.hand} MM_PHYSICS_CLOCK=lockstep python -m services.physics)"
            ) from None
        return PhysicsInfo.decode(raw)

    def check_lockstep(self) -> PhysicsInfo:
        """The service's info; warns if its clock is not lockstep (not reproducible)."""
        info = self.info()
        if info.clock.clock != "lockstep":
            log.warning(
                "physics %s runs the %s clock: recordings will not be bit-reproducible "
                "(use MM_PHYSICS_CLOCK=lockstep)",
                self.hand,
                info.clock.clock,
            )
        return info

    def reset(self, request: ResetRequest | DoorResetRequest) -> SceneDescription | DoorScene:
        """Reset to the scene of the request (the task's: its reply type follows)."""
        raw = self._query(keys.physics_reset(self.hand), request.encode())
        return type(request).reply.decode(raw)

    def step(
        self,
        targets: Any,
        n_steps: int,
        sample: Sequence[int] | None = None,
        binary: bool = True,
    ) -> list[HandState]:
        """One state per target (each held ``n_steps``); no targets: hold for ``n_steps``.

        ``sample``: only the states after these target indices (increasing), the
        fast path (no state is built or sent for the others). ``binary`` (default)
        sends targets and states as binary frames; ``binary=False`` uses JSON.
        Long target lists are sent in requests of at most ``MAX_STEP_TARGETS``.
        """
        rows = np.asarray(targets, dtype=np.float64)
        rows = rows.reshape(len(rows), -1) if rows.size else rows.reshape(0, 0)
        want = None if sample is None else np.asarray(sample, dtype=np.intp)
        states: list[HandState] = []
        for start in range(0, max(len(rows), 1), MAX_STEP_TARGETS):
            chunk = rows[start : start + MAX_STEP_TARGETS]
            local = None
            if want is not None:
                end = start + max(len(chunk), 1)
                local = (want[(want >= start) & (want < end)] - start).tolist()
            if binary:
                payload = encode_step_request(
                    chunk, n_steps=n_steps, sample=local, encoding="binary"
                )
            else:
                payload = StepRequest(
                    targets=chunk.tolist(), n_steps=n_steps, sample=local
                ).encode()
            raw = self._query(keys.physics_step(self.hand), payload)
            reply = decode_states(raw) if binary else StepReply.decode(raw)
            if reply.blowup:
                raise bus.BusError(
                    f"the physics of hand {self.hand!r} blew up (see mm/physics/{self.hand}/events)"
                )
            states.extend(reply.states)
        return states


class LeaseKeeper:
    """Holds the lease for a client whose targets come from a callback (the ROS 2 bridge).

    ``want()`` is called per command, from a thread that may block briefly (a receive
    loop, not a Zenoh callback): without the hand it asks for it at once, so the command
    it precedes already carries the token (a target sent beside the grant would arrive
    as a stranger's and be dropped); while another client holds the hand it asks again at
    most every ``retry_s``. A thread gives the hand back after ``idle_s`` without
    commands. Targets carry ``attachment``; the physics renews the lease with each one
    it accepts."""

    def __init__(
        self, client: PhysicsClient, holder: str, idle_s: float = 2.0, retry_s: float = 1.0
    ) -> None:
        self.client, self.holder, self.idle_s, self.retry_s = client, holder, idle_s, retry_s
        self._last_want: float | None = None
        self._next_try = 0.0
        self._busy_logged = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="lease-keeper", daemon=True)
        self._thread.start()

    @property
    def attachment(self) -> bytes | None:
        return self.client.attachment

    def want(self) -> None:
        now = time.monotonic()
        self._last_want = now
        if self.client.lease_token is not None or now < self._next_try:
            return
        with self._lock:
            if self.client.lease_token is not None:
                return
            self._next_try = now + self.retry_s
            try:
                self.client.acquire(self.holder, ttl_s=self.idle_s + self.retry_s)
            except bus.BusError as exc:
                if not self._busy_logged:  # once per busy spell, not per retry
                    log.warning("%s: %s (its targets are dropped until it is free)",
                                self.holder, exc)  # fmt: skip
                    self._busy_logged = True
                return
            log.info("%s holds the hand %s", self.holder, self.client.hand)
            self._busy_logged = False

    def _loop(self) -> None:
        while not self._stop.wait(self.retry_s):
            last = self._last_want
            if last is None or time.monotonic() - last <= self.idle_s:
                continue
            with self._lock:
                self.client.release()  # a no-op without the hand; never raises

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)
        with self._lock:
            self.client.release()


__all__ = ["LeaseKeeper", "PhysicsClient"]
