"""``python -m services.physics``: the physics service's Zenoh wiring (logic in ``core``).

Reads ``MM_PHYSICS_*`` and ``MM_BUS_*``, opens a client session, subscribes the
hand target (the newest good target wins), serves reset / info /
render / step (one FifoChannel loop thread each; render owns the GL context),
publishes the state and events, declares ``mm/alive/physics/<instance>`` once
ready, and runs until SIGINT/SIGTERM. Targets are validated in the subscriber
callback into a pending slot (see ``PhysicsCore.on_target``). ``--viewer`` also opens MuJoCo's
interactive viewer (needs a display).
"""

from __future__ import annotations

import argparse
import logging
import os
import queue
import sys
import threading
import time
from collections.abc import Callable

import zenoh

from services.physics.core import PhysicsCore
from services.physics.settings import PhysicsSettings
from shared import keys
from shared.bus import (
    declare_alive,
    json_publisher,
    open_session_or_fail,
    query_payload,
    reply_error,
    sample_bytes,
    serve,
    shutdown_on_signals,
)
from shared.errors import InputError
from shared.messages import (
    ENCODING_JOINTS,
    ENCODING_JSON,
    ENCODING_PNG,
    JointTarget,
    MessageError,
    StepRequest,
)
from shared.messages.physics import decode_attachment, is_frame
from shared.settings import BusSettings, load_or_fail

log = logging.getLogger("mm.physics")


def run(settings: PhysicsSettings, bus: BusSettings, viewer: bool = False) -> int:
    hand = settings.hand
    with shutdown_on_signals() as stop:
        with open_session_or_fail(bus) as session:
            state_pub = session.declare_publisher(
                keys.hand_state(hand),
                encoding=zenoh.Encoding(ENCODING_JSON),
                express=True,
                priority=zenoh.Priority.REAL_TIME,
            )
            event_pub = json_publisher(session, keys.physics_events(hand))
            try:
                core = PhysicsCore(
                    settings,
                    publish_state=lambda b, a: state_pub.put(b, attachment=a),
                    publish_event=event_pub.put,
                )
            except InputError as exc:
                log.error("%s", exc)
                return 2
            # The callback only decodes and validates into the core's pending slot
            # (no Zenoh call, no simulation lock): every bad payload is counted,
            # and a bad payload never displaces a good target still waiting to
            # be applied (which a RingChannel(1) of raw samples would do).
            session.declare_subscriber(
                keys.hand_target(hand), lambda sample: _on_target(core, sample)
            )

            def leased(handle: Callable[[bytes | None, str | None], bytes]) -> Callable:
                # the lease token travels as the query's attachment (docs/physics.md)
                return lambda payload, attachment: handle(payload, decode_attachment(attachment)[0])

            def step_encoding(reply: bytes) -> str:
                return ENCODING_JOINTS if is_frame(reply) else ENCODING_JSON

            handlers: dict[str, tuple[Callable, str | Callable[[bytes], str], bool]] = {
                "reset": (leased(core.handle_reset), ENCODING_JSON, True),
                "info": (core.handle_info, ENCODING_JSON, False),
                "step": (leased(core.handle_step), step_encoding, True),
                "lease": (leased(core.handle_lease), ENCODING_JSON, True),
            }
            threads = [
                serve(
                    session.declare_queryable(
                        keys.physics(hand, op), zenoh.handlers.FifoChannel(64)
                    ),
                    handler,
                    encoding,
                    f"physics-{op}",
                    with_attachment=attachment,
                    max_bytes=StepRequest.max_bytes if op == "step" else JointTarget.max_bytes,
                )
                for op, (handler, encoding, attachment) in handlers.items()
            ]
            threads.append(_serve_renders(session, core, settings.render_queue))

            token = declare_alive(session, "physics", bus.instance)
            core._event("ready", f"physics {hand} ready ({settings.clock} clock)")
            log.info(
                "physics ready: hand %s, task %s, clock %s, speed %g, state %g Hz, scene %s",
                hand,
                core.task.name,
                settings.clock,
                settings.speed,
                1.0 / (core.control_steps * float(core.sim.model.opt.timestep)),
                core.sim.describe().model_dump(exclude={"cameras", "timestep", "t"}),
            )
            print(f"physics ready {keys.hand_state(hand)}", flush=True)
            try:
                if viewer:
                    _run_viewer(core, stop)
                elif settings.clock == "realtime":
                    core.run_realtime(stop)
                else:
                    # Lockstep: targets are taken when a step request arrives.
                    stop.wait()
            finally:
                token.undeclare()
            threads[-1].stop()  # the render loop (its queue is ours, not a Zenoh channel)
        # the closed session ended their channels; one deadline for all (2 s each could add
        # up past the launcher's 5 s grace, after which it SIGKILLs)
        deadline = time.monotonic() + 2.0
        for t in threads:
            t.join(timeout=max(0.0, deadline - time.monotonic()))
    log.info("physics stopped")
    return 0


def _on_target(core: PhysicsCore, sample: zenoh.Sample) -> None:
    raw = sample.attachment.to_bytes() if sample.attachment is not None else None
    lease, seq = decode_attachment(raw)
    try:  # an oversized payload is refused by its size, unread
        payload = sample_bytes(sample, JointTarget.max_bytes)
    except MessageError as exc:
        core.reject("target", str(exc))
        return
    core.on_target(payload, lease=lease, seq=seq)


def _serve_renders(session: zenoh.Session, core: PhysicsCore, limit: int) -> threading.Thread:
    """Renders one at a time in their own thread (it owns the GL context), at most
    ``limit`` waiting: a render asked beyond that is answered "render busy" at once
    instead of queueing behind seconds of work."""
    waiting: queue.Queue[zenoh.Query | None] = queue.Queue()
    slots = threading.BoundedSemaphore(limit)

    def on_query(query: zenoh.Query) -> None:
        if not slots.acquire(blocking=False):
            core.busy_renders += 1
            reply_error(query, f"render busy: {limit} renders are waiting; retry later")
            query.drop()
            return
        waiting.put(query)

    def answer(query: zenoh.Query) -> None:
        png = error = field = None
        try:
            png = core.handle_render(query_payload(query))
        except InputError as exc:
            error, field = str(exc), exc.field
        except Exception as exc:  # noqa: BLE001 - reply, log, keep serving
            log.exception("render failed")
            error = f"{type(exc).__name__}: {exc}"
        finally:
            # The slot is free before the reply leaves: a client that asks again once
            # answered finds room (not "busy" behind its own finished render).
            slots.release()
        try:
            if error is not None:
                reply_error(query, error, field)
            else:
                query.reply(query.key_expr, png, encoding=zenoh.Encoding(ENCODING_PNG))
        finally:
            query.drop()

    def loop() -> None:
        try:
            while (query := waiting.get()) is not None:
                answer(query)
        finally:
            core.close_renderer()

    queryable = session.declare_queryable(keys.physics_render(core.settings.hand), on_query)
    thread = threading.Thread(target=loop, name="physics-render", daemon=True)
    thread.start()
    thread.stop = lambda: waiting.put(None)  # type: ignore[attr-defined]
    thread.queryable = queryable  # type: ignore[attr-defined]  # kept alive with the thread
    return thread


def _run_viewer(core: PhysicsCore, stop: threading.Event) -> None:
    """The realtime loop with MuJoCo's passive viewer attached (needs a display)."""
    import mujoco.viewer

    while not stop.is_set():
        model, data = core.sim.model, core.sim.data
        with mujoco.viewer.launch_passive(model, data) as view:
            inner = threading.Event()

            def sync(view=view, model=model, inner=inner) -> None:
                while not stop.is_set() and view.is_running() and core.sim.model is model:
                    with core.lock:
                        view.sync()
                    stop.wait(1 / 60)
                inner.set()

            threading.Thread(target=sync, daemon=True).start()
            loop_stop = threading.Event()

            def watch(inner=inner, loop_stop=loop_stop) -> None:
                inner.wait()
                loop_stop.set()

            threading.Thread(target=watch, daemon=True).start()
            if core.settings.clock == "realtime":
                core.run_realtime(loop_stop)
            else:
                loop_stop.wait()
            if not view.is_running():
                stop.set()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m services.physics",
        description="MuJoCo Shadow hand + bottle cap over Zenoh (settings: MM_PHYSICS_*, MM_BUS_*)",
    )
    parser.add_argument("--viewer", action="store_true", help="open MuJoCo's interactive viewer")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    settings = load_or_fail(PhysicsSettings)
    bus = load_or_fail(BusSettings)
    if args.viewer and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print(
            "error: --viewer needs a display (DISPLAY is not set); use the render "
            "queryable or shared.render for offscreen images",
            file=sys.stderr,
        )
        return 2
    return run(settings, bus, viewer=args.viewer)


if __name__ == "__main__":
    sys.exit(main())
