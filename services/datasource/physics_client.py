"""The physics service as the recorder sees it, over the bus (lockstep ``step`` requests)."""

from __future__ import annotations

import json
import logging

import numpy as np

from shared import bus, keys
from shared.messages import HandState, PhysicsInfo, StepReply

log = logging.getLogger("mm.datasource")


class BusPhysics:
    """Reset and step the physics service ``hand`` through a Zenoh session."""

    def __init__(self, session: object, hand: str = "rh", timeout_s: float = 30.0) -> None:
        self.session = session
        self.hand = hand
        self.timeout_s = timeout_s

    def check(self) -> PhysicsInfo:
        """The service's info; warns if its clock is not lockstep (not reproducible)."""
        try:
            info = PhysicsInfo.decode(
                bus.query(self.session, keys.physics_info(self.hand), timeout_s=5.0)
            )
        except bus.BusError as exc:
            raise bus.BusError(
                f"{exc}; the datasource needs the physics service for hand {self.hand!r} "
                f"(MM_PHYSICS_HAND={self.hand} MM_PHYSICS_CLOCK=lockstep python -m services.physics)"
            ) from None
        if info.clock.clock != "lockstep":
            log.warning(
                "physics %s runs the %s clock: recordings will not be bit-reproducible "
                "(use MM_PHYSICS_CLOCK=lockstep)",
                self.hand,
                info.clock.clock,
            )
        return info

    def reset(self, cap_radius_cm: float, seed: int | None) -> dict:
        payload = {"cap_radius_cm": cap_radius_cm, "seed": seed}
        raw = bus.query(
            self.session,
            keys.physics_reset(self.hand),
            json.dumps(payload).encode(),
            timeout_s=self.timeout_s,
        )
        return json.loads(raw)

    def step(self, targets: np.ndarray, n_steps: int) -> list[HandState]:
        payload = json.dumps({"targets": np.asarray(targets).tolist(), "n_steps": n_steps})
        raw = bus.query(
            self.session, keys.physics_step(self.hand), payload.encode(), timeout_s=self.timeout_s
        )
        reply = StepReply.decode(raw)
        if reply.blowup:
            raise bus.BusError("the physics blew up during the recording (see its events)")
        return reply.states
