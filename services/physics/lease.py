"""Who may drive the hand: one exclusive, expiring lease (no transport here).

While a lease is held, reset, step and targets are accepted only with its token;
every accepted request renews it, and it lapses ``ttl_s`` after the last one, so a
client that dies frees the hand by itself. With no lease held anyone may drive the
hand (a hand-typed ``step`` from the CLI still works). A ``lockstep`` lease also
stops the real-time clock while it is held (``PhysicsCore.run_realtime``).
"""

from __future__ import annotations

import secrets
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from shared.errors import OperationError
from shared.messages.physics import LeaseInfo, LeaseRequest


class HandBusy(OperationError):
    """Another client holds the hand; the message says who."""


@dataclass
class Lease:
    token: str
    holder: str
    lockstep: bool
    ttl_s: float
    expires: float  # clock() time

    def info(self, now: float, with_token: bool, released: bool = False) -> LeaseInfo:
        return LeaseInfo(
            holder=self.holder,
            token=self.token if with_token else None,
            lockstep=self.lockstep,
            ttl_s=self.ttl_s,
            expires_in_s=0.0 if released else max(0.0, self.expires - now),
            released=released,
        )


class LeaseBook:
    """The one lease of a hand.

    Args:
        clock: monotonic seconds (tests pass their own).
        on_change: called with (what, lease) after a grant, release or lapse,
            outside the book's lock (the service publishes a ``lease`` event).
    """

    def __init__(
        self,
        clock: Callable[[], float] = time.monotonic,
        on_change: Callable[[str, Lease], None] = lambda _w, _l: None,
    ) -> None:
        self._clock = clock
        self._on_change = on_change
        self._lock = threading.Lock()
        self._lease: Lease | None = None

    def _current(self, now: float) -> tuple[Lease | None, Lease | None]:
        """(the live lease, a lease that just lapsed); caller holds the lock."""
        lease = self._lease
        if lease is not None and now >= lease.expires:
            self._lease = None
            return None, lease
        return lease, None

    def _lapsed(self, lapsed: Lease | None) -> None:
        if lapsed is not None:
            self._on_change("expired", lapsed)

    def current(self) -> Lease | None:
        with self._lock:
            lease, lapsed = self._current(self._clock())
        self._lapsed(lapsed)
        return lease

    def lockstep(self) -> bool:
        """True while a lockstep lease holds the real-time clock."""
        lease = self.current()
        return lease is not None and lease.lockstep

    def busy(self, lease: Lease, now: float) -> HandBusy:
        return HandBusy(
            f"hand busy, held by {lease.holder} (lease expires in "
            f"{max(0.0, lease.expires - now):.1f} s unless renewed)"
        )

    def handle(self, request: LeaseRequest) -> LeaseInfo:
        """acquire / renew / release; :class:`HandBusy` if another client holds the hand."""
        changed: tuple[str, Lease] | None = None
        with self._lock:
            now = self._clock()
            lease, lapsed = self._current(now)
            if request.op == "acquire":
                if lease is not None and lease.token != request.token:
                    raise self.busy(lease, now)
                lease = Lease(
                    token=lease.token if lease else secrets.token_hex(8),
                    holder=request.holder,
                    lockstep=request.lockstep,
                    ttl_s=request.ttl_s,
                    expires=now + request.ttl_s,
                )
                self._lease = lease
                changed = ("granted", lease)
                reply = lease.info(now, with_token=True)
            elif lease is None or lease.token != request.token:
                if request.op == "release":  # nothing of the caller's is held: done
                    reply = LeaseInfo(holder=request.holder, token=None, lockstep=False,
                                      ttl_s=request.ttl_s, expires_in_s=0.0, released=True)  # fmt: skip
                elif lease is None:
                    raise HandBusy(
                        f"lease of {request.holder} lapsed or was never granted; acquire it again"
                    )
                else:
                    raise self.busy(lease, now)
            elif request.op == "renew":
                lease.ttl_s = request.ttl_s
                lease.expires = now + request.ttl_s
                reply = lease.info(now, with_token=True)
            else:  # release
                self._lease = None
                changed = ("released", lease)
                reply = lease.info(now, with_token=False, released=True)
        self._lapsed(lapsed)
        if changed is not None:
            self._on_change(*changed)
        return reply

    def check(self, token: str | None) -> None:
        """Let a request through (renewing the holder's lease) or raise :class:`HandBusy`."""
        with self._lock:
            now = self._clock()
            lease, lapsed = self._current(now)
            if lease is not None:
                if token != lease.token:
                    raise self.busy(lease, now)
                lease.expires = now + lease.ttl_s
        self._lapsed(lapsed)

    def allows(self, token: str | None) -> bool:
        """:meth:`check` as a bool (for targets: dropped, not answered)."""
        try:
            self.check(token)
        except HandBusy:
            return False
        return True
