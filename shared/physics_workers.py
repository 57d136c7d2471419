"""The physics services of one task on the bus, as workers for :mod:`shared.trial_pool`.

Found, not listed: a liveliness subscriber on ``mm/alive/physics/*`` (with history, so
services already up count) says when services came or went, and one query of
``mm/physics/*/info`` then returns every hand there is with its task and clock; a
physics service on another machine that reaches the same router is found the same way.
It asks again every few seconds too (a reply late on a loaded machine is not lost).
Only lockstep services of the task are used (their steps are a pure function of the
requests, so a trial's outcome does not depend on which one ran it).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from typing import Any

import zenoh

from shared import keys
from shared.messages import MessageError, PhysicsInfo

log = logging.getLogger("mm.physics_workers")


class PhysicsWorkers:
    """A :class:`shared.trial_pool.WorkerSource` of physics hands running ``task``.

    ``hands``: use only these (default: every one found). :attr:`refused` says, per hand
    found but not used, why (another task, not lockstep)."""

    def __init__(
        self,
        session: Any,
        task: str,
        hands: Sequence[str] | None = None,
        query_timeout_s: float = 5.0,
        rescan_s: float = 5.0,
    ):
        self.session = session
        self.task = task
        self.hands = set(hands) if hands else None
        self.query_timeout_s = query_timeout_s
        self.rescan_s = rescan_s
        self._scanned = -float("inf")
        self.refused: dict[str, str] = {}
        self.infos: dict[str, PhysicsInfo] = {}
        self._changed = threading.Event()
        self._changed.set()  # look once at start, whatever the tokens say
        self._sub = session.liveliness().declare_subscriber(
            keys.alive_any("physics"), lambda _sample: self._changed.set(), history=True
        )

    def close(self) -> None:
        self._sub.undeclare()

    def __enter__(self) -> PhysicsWorkers:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def workers(self) -> set[str]:
        # also every rescan_s: a reply that came too late (a loaded machine) is not lost
        if self._changed.is_set() or time.monotonic() - self._scanned > self.rescan_s:
            self._changed.clear()
            self.refresh()
        return set(self.infos)

    def wait_changed(self, timeout_s: float) -> bool:
        return self._changed.wait(timeout_s)

    def refresh(self) -> dict[str, PhysicsInfo]:
        """Ask every physics service for its info now (replaces what was known)."""
        found: dict[str, PhysicsInfo] = {}
        self._scanned = time.monotonic()
        # every service replies on the query's own key (mm/physics/*/info): no consolidation,
        # which would keep one reply per key, and every queryable, not the nearest
        replies = self.session.get(
            keys.physics_any("info"),
            timeout=self.query_timeout_s,
            target=zenoh.QueryTarget.ALL,
            consolidation=zenoh.ConsolidationMode.NONE,
        )
        for reply in replies:
            if reply.ok is None:
                log.warning("a physics info query failed: %s", reply.err.payload.to_bytes()[:200])
                continue
            try:
                info = PhysicsInfo.decode(reply.ok.payload.to_bytes())
            except MessageError as exc:
                log.warning("an unreadable physics info reply: %s", exc)
                continue
            if self.hands is not None and info.hand not in self.hands:
                continue
            reason = self._unfit(info)
            if reason:
                if self.refused.get(info.hand) != reason:
                    log.info("physics %s is not used: %s", info.hand, reason)
                self.refused[info.hand] = reason
                continue
            self.refused.pop(info.hand, None)
            found[info.hand] = info
        for hand in set(found) - set(self.infos):
            log.info("physics %s found", hand)
        self.infos = found
        return found

    def _unfit(self, info: PhysicsInfo) -> str | None:
        if info.task.get("name") != self.task:
            return f"it runs {info.task.get('name')}, not {self.task}"
        if info.clock.clock != "lockstep":
            return f"its clock is {info.clock.clock}, not lockstep (MM_PHYSICS_CLOCK=lockstep)"
        return None


__all__ = ["PhysicsWorkers"]
