"""Opening Zenoh sessions and the small conventions every participant follows.

This module and the thin service entry points (``services/*/__main__.py``) are the only
places that import zenoh: sessions, liveliness, request/reply with error replies, the
blocking receive loops (:func:`receive_loop`, :func:`serve`) and the newest-sample
mailbox (:class:`Latest`).
"""

from __future__ import annotations

import json
import logging
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, TypeVar

import zenoh

from shared import keys
from shared.errors import InputError, ManifoldsError, UnavailableError
from shared.messages import (
    ENCODING_JOINTS,
    ENCODING_JSON,
    ErrorReply,
    Message,
    MessageError,
    Request,
    RequestError,
)
from shared.messages.core import MAX_MESSAGE_BYTES, check_size
from shared.settings import BusSettings, RouterSettings, fail

log = logging.getLogger("mm.bus")


class BusError(UnavailableError):
    """The bus could not be reached or used; the message names the setting to fix."""


def _base_config(mode: str, lease_ms: int, conf: zenoh.Config | None = None) -> zenoh.Config:
    conf = conf or zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    # Explicit wiring only: no multicast discovery, and no gossip (else clients
    # behind the router would find each other and bypass it).
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    return conf


def client_config(settings: BusSettings) -> zenoh.Config:
    conf = _base_config("client", settings.lease_ms)
    conf.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    conf.insert_json5("connect/timeout_ms", str(int(settings.connect_timeout_ms)))
    conf.insert_json5("connect/exit_on_failure", "true")
    if settings.username is not None and settings.password is not None:
        credentials = {"user": settings.username, "password": settings.password.get_secret_value()}
        conf.insert_json5("transport/auth/usrpwd", json.dumps(credentials))
    if settings.tls_root_ca is not None:
        conf.insert_json5(
            "transport/link/tls/root_ca_certificate", json.dumps(str(settings.tls_root_ca))
        )
    return conf


def router_config(settings: RouterSettings) -> zenoh.Config:
    """Router mode on ``MM_ROUTER_LISTEN``, on top of ``MM_ROUTER_CONFIG`` when set (its
    authentication, access control and TLS sections; listen and lease come from the
    settings)."""
    base = None
    if settings.config is not None:
        try:
            base = zenoh.Config.from_file(str(settings.config))
        except zenoh.ZError as exc:
            raise BusError(
                f"MM_ROUTER_CONFIG={settings.config} is not a valid Zenoh config: {exc}"
            ) from None
    conf = _base_config("router", settings.lease_ms, base)
    conf.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    conf.insert_json5("listen/exit_on_failure", "true")
    return conf


def describe_security(conf: zenoh.Config) -> str:
    """What a router config secures, read back from the config Zenoh runs (the router's
    start line says it, so a log shows whether a bus was secured)."""
    dictionary = json.loads(conf.get_json("transport/auth/usrpwd/dictionary_file"))
    acl = json.loads(conf.get_json("access_control"))
    parts = [f"user/password authentication ({dictionary})" if dictionary else "no authentication"]
    if acl.get("enabled"):
        parts.append(
            f"access control, default {acl.get('default_permission')}, "
            f"{len(acl.get('policies') or [])} policies"
        )
    else:
        parts.append("no access control")
    return ", ".join(parts)


_log_initialised = False


def _init_zenoh_log() -> None:
    global _log_initialised
    if not _log_initialised:
        zenoh.init_log_from_env_or("error")
        _log_initialised = True


def open_session(settings: BusSettings | None = None) -> zenoh.Session:
    """A client session connected to the router(s) named by ``MM_BUS_CONNECT``."""
    settings = settings or BusSettings()
    _init_zenoh_log()
    try:
        return zenoh.open(client_config(settings))
    except zenoh.ZError as exc:
        as_user = f" as MM_BUS_USERNAME={settings.username}" if settings.username else ""
        hint = (
            "wrong MM_BUS_USERNAME / MM_BUS_PASSWORD?"
            if settings.username
            else "a secured router needs MM_BUS_USERNAME / MM_BUS_PASSWORD"
        )
        raise BusError(
            f"cannot reach the Zenoh router at MM_BUS_CONNECT={','.join(settings.connect)}"
            f"{as_user} within {settings.connect_timeout_ms} ms (is `manifolds router` "
            f"running? {hint}): {str(exc).split(' at ')[0]}"
        ) from None


def open_session_or_fail(settings: BusSettings) -> zenoh.Session:
    """:func:`open_session`, exiting with the one-line error (service start-up)."""
    try:
        return open_session(settings)
    except BusError as exc:
        fail(str(exc))


def open_router(settings: RouterSettings | None = None) -> zenoh.Session:
    """A Zenoh session in router mode listening on ``MM_ROUTER_LISTEN``."""
    settings = settings or RouterSettings()
    _init_zenoh_log()
    conf = router_config(settings)
    try:
        return zenoh.open(conf)
    except zenoh.ZError as exc:
        raise BusError(
            f"cannot listen on MM_ROUTER_LISTEN={','.join(settings.listen)} "
            f"(port in use?): {str(exc).split(' at ')[0]}"
        ) from None


# --- liveliness -------------------------------------------------------------------
def declare_alive(session: zenoh.Session, service: str, instance: str) -> zenoh.LivelinessToken:
    return session.liveliness().declare_token(keys.alive(service, instance))


@dataclass(frozen=True, order=True)
class Participant:
    service: str
    instance: str


def live_participants(session: zenoh.Session, timeout_s: float = 1.0) -> list[Participant]:
    found = set()
    for reply in session.liveliness().get(keys.ALIVE_ALL, timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            found.add(Participant(*keys.parse_alive(str(reply.ok.key_expr))))
        except ValueError:
            log.warning("ignoring malformed liveliness key %s", reply.ok.key_expr)
    return sorted(found)


def wait_alive(
    session: zenoh.Session,
    service: str,
    instance: str | None = None,
    timeout_s: float = 10.0,
) -> bool:
    """Block until ``mm/alive/<service>/<instance or any>`` exists, or time out."""
    key = keys.alive_any(service) if instance is None else keys.alive(service, instance)
    seen = threading.Event()

    def on_token(sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            seen.set()

    # history=True: a token declared before the subscriber counts too
    sub = session.liveliness().declare_subscriber(key, on_token, history=True)
    try:
        return seen.wait(timeout_s)
    finally:
        sub.undeclare()


# --- publishing and replying ---------------------------------------------------------
def put_json(session: zenoh.Session, key: str, message: Message) -> None:
    # Control messages (demos, announcements, progress) must not be dropped under
    # load: zenoh's default for put is DROP.
    session.put(
        key,
        message.encode(),
        encoding=zenoh.Encoding.APPLICATION_JSON,
        congestion_control=zenoh.CongestionControl.BLOCK,
    )


def reply_json(query: zenoh.Query, message: Message, key: str | None = None) -> None:
    query.reply(key or query.key_expr, message.encode(), encoding=zenoh.Encoding.APPLICATION_JSON)


def reply_error(query: zenoh.Query, error: str, field: str | None = None) -> None:
    query.reply_err(
        ErrorReply(error=error, field=field).encode(), encoding=zenoh.Encoding.APPLICATION_JSON
    )


def hot_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    """Publisher for the joint-vector hot path: blocking (lossless), express, real-time."""
    return session.declare_publisher(
        key,
        encoding=zenoh.Encoding(ENCODING_JOINTS),
        congestion_control=zenoh.CongestionControl.BLOCK,
        priority=zenoh.Priority.REAL_TIME,
        express=True,
    )


def json_publisher(session: zenoh.Session, key: str) -> zenoh.Publisher:
    return session.declare_publisher(key, encoding=zenoh.Encoding(ENCODING_JSON))


def query(
    session: zenoh.Session,
    key: str,
    payload: bytes | None = None,
    timeout_s: float = 10.0,
    attachment: bytes | None = None,
) -> bytes:
    """One request/reply; raises BusError with the replier's error or on silence."""
    t0 = time.monotonic()
    replies = list(session.get(key, payload=payload, timeout=timeout_s, attachment=attachment))
    if not replies:
        raise BusError(_silence(key, timeout_s, time.monotonic() - t0))
    reply = replies[0]
    if reply.ok is not None:
        return reply.ok.payload.to_bytes()
    raw = reply.err.payload.to_bytes()
    try:
        err = ErrorReply.decode(raw)
        detail = f"{err.error}" + (f" (field: {err.field})" if err.field else "")
    except MessageError:
        detail = raw.decode(errors="replace")
    raise BusError(f"{key} refused the request: {detail}")


def _silence(key: str, timeout_s: float, elapsed_s: float) -> str:
    """What an empty reply list means: the timeout, or (well before it) a query that
    ended unanswered, which is a lost router connection or a replier that went away."""
    if elapsed_s >= 0.9 * timeout_s:
        return f"no reply from {key} within {timeout_s:.1f} s (is the service running?)"
    return (
        f"the query to {key} ended after {elapsed_s:.1f} s without a reply (of the "
        f"{timeout_s:.1f} s allowed): nothing answers it (is the service running? on a "
        f"secured bus: may MM_BUS_USERNAME ask it?), or the connection to the router or the "
        f"service was lost while it ran"
    )


# --- counting bad input ------------------------------------------------------------
class DropCounter:
    """Counts rejected messages by reason; logs the first few of each place, then at most
    one line per place every ``interval_s`` (with the count), so a flood of bad input
    cannot flood the log."""

    def __init__(self, logger: logging.Logger, first: int = 5, interval_s: float = 10.0) -> None:
        self._log = logger
        self._lock = threading.Lock()
        self._first = first
        self._interval_s = interval_s
        self._logged_at: dict[str, float] = {}
        self.counts: Counter[str] = Counter()

    def drop(self, where: str, reason: str) -> None:
        now = time.monotonic()
        with self._lock:
            self.counts[where] += 1
            n = self.counts[where]
            due = n <= self._first or now - self._logged_at.get(where, -1e9) >= self._interval_s
            if due:
                self._logged_at[where] = now
        if due:
            self._log.warning("dropped message on %s (%d so far): %s", where, n, reason)

    @property
    def total(self) -> int:
        return sum(self.counts.values())


def decode_or_drop(
    decode: Callable[[bytes], Any], payload: bytes, where: str, counter: DropCounter
) -> Any | None:
    """``decode(payload)``, or None after counting the drop: whatever the payload does to
    the decoder (a MessageError, or anything else it raises) is a drop, never a crash."""
    try:
        return decode(payload)
    except MessageError as exc:
        counter.drop(where, str(exc))
    except Exception as exc:  # noqa: BLE001 - a bad payload must never kill a service
        counter.drop(where, f"{type(exc).__name__}: {exc}")
    return None


def sample_bytes(sample: Any, max_bytes: int = MAX_MESSAGE_BYTES) -> bytes:
    """A sample's payload, or a MessageError for one larger than ``max_bytes`` (checked
    on Zenoh's buffer, before it is copied)."""
    check_size(len(sample.payload), max_bytes, str(sample.key_expr))
    return sample.payload.to_bytes()


def decode_sample(
    sample: Any,
    decode: Callable[[bytes], Any],
    counter: DropCounter,
    max_bytes: int = MAX_MESSAGE_BYTES,
    where: str | None = None,
) -> Any | None:
    """The one path from a received sample to a message, for every subscriber: the size
    is checked on Zenoh's buffer before it is copied or parsed, then ``decode`` runs
    under :func:`decode_or_drop`. None (counted, logged at a bounded rate) for anything
    malformed."""
    where = where or str(sample.key_expr)
    try:
        payload = sample_bytes(sample, max_bytes)
    except MessageError as exc:
        counter.drop(where, str(exc))
        return None
    return decode_or_drop(decode, payload, where, counter)


# --- receiving -------------------------------------------------------------------------------
def receive_loop(source: Any, handle: Callable[[Any], None], name: str) -> threading.Thread:
    """A thread that blocks on ``source.recv()`` (a FifoChannel subscriber or queryable) and
    hands each item to ``handle`` until the session closes (which ends the channel).

    ``handle`` must not raise for a bad item (count or reply it); if it does, the error
    is logged and the loop goes on.
    """

    def loop() -> None:
        while True:
            try:
                item = source.recv()
            except zenoh.ZError:
                return  # channel closed: the session is shutting down
            try:
                handle(item)
            except Exception:  # noqa: BLE001 - one bad item must not end the loop
                log.exception("%s: handling an item failed", name)

    thread = threading.Thread(target=loop, name=name, daemon=True)
    thread.start()
    return thread


class Latest:
    """A one-slot mailbox for "the newest sample only", fed by a subscriber callback.

    ``put`` (from Zenoh's callback thread) replaces what is waiting and counts the
    replaced item as skipped; ``get(timeout_s)`` blocks until an item arrives. This is
    ``RingChannel(1)`` with a timeout: zenoh-python 1.10's ``recv()`` has none, and a
    consumer that must notice a shutdown or a lost peer within a tenth of a second
    cannot block in it (``undeclare`` from another thread while ``recv`` blocks fails
    with "Already borrowed").
    """

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._item: Any = None
        self._has = False
        self.skipped = 0
        self.received = 0

    def put(self, item: Any) -> None:
        with self._cond:
            if self._has:
                self.skipped += 1
            self._item, self._has = item, True
            self.received += 1
            self._cond.notify_all()

    def wait_received(self, count: int, timeout_s: float) -> bool:
        """Block until ``count`` items have been put in all (without taking any)."""
        with self._cond:
            return self._cond.wait_for(lambda: self.received >= count, timeout_s)

    def get(self, timeout_s: float) -> Any | None:
        """The newest item (taking it), or None after ``timeout_s``."""
        with self._cond:
            if not self._has and not self._cond.wait_for(lambda: self._has, timeout_s):
                return None
            item, self._item, self._has = self._item, None, False
            return item

    def clear(self) -> None:
        with self._cond:
            self._item, self._has = None, False


def query_payload(query: zenoh.Query, max_bytes: int = MAX_MESSAGE_BYTES) -> bytes | None:
    """The request's bytes; a RequestError for one larger than ``max_bytes``, checked on
    Zenoh's buffer before it is copied or parsed (every queryable reads through here)."""
    if query.payload is None:
        return None
    check_size(len(query.payload), max_bytes, "request", RequestError)
    return query.payload.to_bytes()


def query_attachment(query: zenoh.Query) -> bytes | None:
    return query.attachment.to_bytes() if query.attachment is not None else None


R = TypeVar("R", bound=Request)


def accept(
    query: zenoh.Query, request_type: type[R], service: str, stopping: threading.Event
) -> R | None:
    """The query's request decoded with its schema, or None after an error reply: a
    refusal naming the bad field, or "the <service> is shutting down". For queryables
    that answer later from a worker (the query is dropped here only when refused)."""
    try:
        request = request_type.parse(query_payload(query, request_type.max_bytes))
    except RequestError as exc:
        reply_error(query, str(exc), exc.field)
        query.drop()
        return None
    if stopping.is_set():
        reply_error(query, f"the {service} is shutting down")
        query.drop()
        return None
    return request


def serve(
    queryable: Any,
    handler: Callable[[bytes | None], bytes],
    encoding: str | Callable[[bytes], str],
    name: str,
    on_exit: Callable[[], None] | None = None,
    max_bytes: int = MAX_MESSAGE_BYTES,
    with_attachment: bool = False,
    answering: threading.Lock | None = None,
) -> threading.Thread:
    """Answer the queries of a FifoChannel queryable one at a time, in a thread, until
    the session closes: ``handler(payload) -> reply bytes``
    (``handler(payload, attachment)`` with ``with_attachment``).

    ``answering`` is held from a query's receipt until its reply is out: a service that
    takes it before closing its session does not close under a reply on its way.

    A refusal is an error reply, never a dead loop: an :class:`~shared.errors.InputError`
    (a bad request) names its field, any other :class:`~shared.errors.ManifoldsError`
    says what failed, and an unexpected exception is logged with its traceback and
    answered with its type. ``encoding`` may be a function of the reply bytes (a
    queryable that answers JSON or a binary frame). ``on_exit`` runs in the thread when it
    ends (e.g. to close a GL context the thread owns). A request larger than ``max_bytes``
    is refused unread.
    """

    def answer(query: zenoh.Query) -> None:
        with query:
            try:
                payload = query_payload(query, max_bytes)
                if with_attachment:
                    reply = handler(payload, query_attachment(query))  # type: ignore[call-arg]
                else:
                    reply = handler(payload)
            except InputError as exc:
                log.warning("%s request refused: %s", name, exc)
                reply_error(query, str(exc), exc.field)
            except ManifoldsError as exc:
                log.error("%s request failed: %s", name, exc)
                reply_error(query, str(exc))
            except Exception as exc:  # noqa: BLE001 - reply, log, keep serving
                log.exception("%s request failed", name)
                reply_error(query, f"{type(exc).__name__}: {exc}")
            else:
                enc = encoding(reply) if callable(encoding) else encoding
                query.reply(query.key_expr, reply, encoding=zenoh.Encoding(enc))

    def loop() -> None:
        try:
            while True:
                try:
                    query = queryable.recv()
                except zenoh.ZError:
                    return  # channel closed: the session is shutting down
                if answering is None:
                    answer(query)
                else:
                    with answering:
                        answer(query)
        finally:
            if on_exit is not None:
                on_exit()

    thread = threading.Thread(target=loop, name=name, daemon=True)
    thread.start()
    return thread


def serve_key(
    session: zenoh.Session,
    key: str,
    handler: Callable[[bytes | None], bytes],
    encoding: str,
    name: str,
    max_bytes: int = MAX_MESSAGE_BYTES,
) -> threading.Thread:
    """:func:`serve` on a new FifoChannel queryable of ``key``."""
    queryable = session.declare_queryable(key, zenoh.handlers.FifoChannel(16))
    return serve(queryable, handler, encoding, name, max_bytes=max_bytes)


# --- running until told to stop ------------------------------------------------------------
@contextmanager
def shutdown_on_signals() -> Iterator[threading.Event]:
    """An event set by SIGINT/SIGTERM, so ``with`` blocks close sessions on the way out."""
    stop = threading.Event()
    previous = {}

    def handler(signum: int, _frame: Any) -> None:
        log.info("received %s, shutting down", signal.Signals(signum).name)
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    try:
        yield stop
    finally:
        for sig, old in previous.items():
            signal.signal(sig, old)
