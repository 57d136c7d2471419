"""A client of the physics service's queryables (``mm/physics/<hand>/{info,reset,step}``).

Every request is built from its schema (:mod:`shared.messages.physics`) and every reply
decoded by it, so a request the service would refuse fails here first with the same
field-naming error. Used by the datasource's recorder and the demo's open-loop playback.

Example:
    >>> with bus.open_session() as session:                      # doctest: +SKIP
    ...     physics = PhysicsClient(session, hand="rh")
    ...     physics.reset(ResetRequest(cap_radius_cm=2.0, seed=0))
    ...     states = physics.step(targets, n_steps=2)             # one HandState per target
"""

from __future__ import annotations

import logging
import threading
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
from shared.messages.physics import MAX_STEP_TARGETS, DoorResetRequest, DoorScene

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

    def _query(self, key: str, payload: bytes) -> bytes:
        if self.stop is not None and self.stop.is_set():
            raise ShuttingDown("shutting down: the physics request was abandoned")
        return bus.query(self.session, key, payload, timeout_s=self.timeout_s)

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

    def step(self, targets: Any, n_steps: int) -> list[HandState]:
        """One state per target (each held ``n_steps``); no targets: hold for ``n_steps``.

        Long target lists are sent in requests of at most ``MAX_STEP_TARGETS``.
        """
        rows = np.asarray(targets, dtype=np.float64).tolist()
        states: list[HandState] = []
        for start in range(0, max(len(rows), 1), MAX_STEP_TARGETS):
            request = StepRequest(targets=rows[start : start + MAX_STEP_TARGETS], n_steps=n_steps)
            raw = self._query(keys.physics_step(self.hand), request.encode())
            reply = StepReply.decode(raw)
            if reply.blowup:
                raise bus.BusError(
                    f"the physics of hand {self.hand!r} blew up (see mm/physics/{self.hand}/events)"
                )
            states.extend(reply.states)
        return states


__all__ = ["PhysicsClient"]
