"""A client of the controller's turn queryable (``mm/controller/<hand>/turn``).

Example:
    >>> with bus.open_session() as session:                                   # doctest: +SKIP
    ...     reply = turn(session, TurnRequest(manifold="cap-turning"), radius_cm=2.5)
    ...     reply.estimated_radius_cm, reply.degrees_per_cycle
"""

from __future__ import annotations

from typing import Any

from shared import bus, keys
from shared.messages import ResetRequest
from shared.messages.controller import TurnReply, TurnRequest
from shared.tasks.cap_turning import CYCLE_S


def turn_timeout_s(request: TurnRequest, cycle_s: float = CYCLE_S) -> float:
    """How long a turn may take [s]: the grasp (a few seconds) plus the cycles in sim time,
    with room for physics running slower than real time."""
    return 30.0 + 3.0 * (request.cycles * cycle_s / request.speed + 5.0)


def turn(
    session: Any,
    request: TurnRequest,
    *,
    hand: str = keys.DEFAULT_HAND,
    radius_cm: float | None = None,
    cycle_s: float = CYCLE_S,
) -> TurnReply:
    """Ask the controller of ``hand`` to grasp and turn; raises ``shared.bus.BusError``.

    With ``radius_cm`` the physics scene is first reset to a cap of that radius: only
    physics is told it, the controller has to find it.
    """
    if radius_cm is not None:
        bus.query(session, keys.physics_reset(hand), ResetRequest(cap_radius_cm=radius_cm).encode())
    if request.timeout_s is None:  # the controller gives up when we do (and frees the hand)
        request = request.model_copy(update={"timeout_s": turn_timeout_s(request, cycle_s)})
    raw = bus.query(
        session, keys.controller_turn(hand), request.encode(), timeout_s=request.timeout_s
    )
    return TurnReply.decode(raw)


__all__ = ["turn", "turn_timeout_s"]
