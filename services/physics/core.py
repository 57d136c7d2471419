"""Physics logic: the service behaviour around the simulation, without any transport.

:class:`PhysicsCore` adds what the service does with the simulation of its task
(``MM_PHYSICS_TASK``: :class:`shared.sim.HandSim`, :class:`shared.door_sim.DoorSim`)
(targets, requests, the real-time pacing, the watchdog, blow-up recovery); it takes and
returns bytes and schema objects, and is driven by ``__main__`` (Zenoh) or by
tests directly.

Clocks (``MM_PHYSICS_CLOCK``):

* ``realtime``: :meth:`PhysicsCore.run_realtime` steps one state period at a
  time, applies the latest target, publishes the state and sleeps until the
  wall clock catches up with ``sim time / speed``. A ``step`` request is served
  atomically between two periods (the loop waits on the lock) and the loop then
  re-anchors its clock, so the requested steps are not "caught up" afterwards.
* ``lockstep``: nothing moves on its own; ``step`` requests advance the clock
  (deterministic: same reset + same requests -> same states), and the state
  after each request is also published on the state topic.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from services.physics.lease import HandBusy, Lease, LeaseBook
from services.physics.settings import PhysicsSettings
from shared import hand_model as hm
from shared import tasks
from shared.errors import InputError
from shared.messages import (
    HandState,
    MessageError,
    PhysicsEvent,
    PhysicsInfo,
    RenderRequest,
    RequestError,
    StepReply,
    StepRequest,
    decode_joints_any,
)
from shared.messages.physics import (
    ClockStats,
    LeaseRequest,
    decode_step_request,
    encode_attachment,
    encode_states,
    is_frame,
)
from shared.sim import Blowup, run_rows

log = logging.getLogger("mm.physics")


# --- the service behaviour --------------------------------------------------------------------
@dataclass
class ClockMeter:
    """Windowed measurement of the achieved speed factor and publish rate."""

    window_wall: float = field(default_factory=time.monotonic)
    window_sim: float = 0.0
    published: int = 0
    achieved_speed: float | None = None
    achieved_rate: float | None = None

    def roll(self, now: float, sim_t: float) -> None:
        dt = now - self.window_wall
        if dt > 0:
            self.achieved_speed = (sim_t - self.window_sim) / dt
            self.achieved_rate = self.published / dt
        self.window_wall, self.window_sim, self.published = now, sim_t, 0

    def rebase(self, sim_before: float, sim_after: float) -> None:
        """The simulation clock jumped (a reset): keep the window's elapsed sim time."""
        self.window_sim += sim_after - sim_before


class PhysicsCore:
    """What the physics service does, independent of the transport.

    Args:
        settings: the service settings.
        publish_state: called with the JSON bytes of each state to publish and its
            attachment (``seq=<n>`` of the target applied before it, or None).
        publish_event: called with the JSON bytes of each event.
    """

    def __init__(
        self,
        settings: PhysicsSettings,
        publish_state: Callable[[bytes, bytes | None], None] = lambda _b, _a: None,
        publish_event: Callable[[bytes], None] = lambda _b: None,
    ) -> None:
        self.settings = settings
        self.publish_state = publish_state
        self.publish_event = publish_event
        self.lock = threading.Lock()
        self.task = tasks.get(settings.task)
        self.reset_request = self.task.reset_request_class()
        try:
            initial = self.reset_request.parse(settings.initial_reset)
            self.sim = self.task.sim_class().from_request(initial)
        except InputError as exc:
            raise InputError(f"MM_PHYSICS_INITIAL_RESET: {exc}", "initial_reset") from None
        dt = float(self.sim.model.opt.timestep)
        rate = settings.state_rate_hz or self.task.state_rate_hz
        self.control_steps = max(1, round(1.0 / (rate * dt)))
        self.rejected: Counter[str] = Counter()
        self.blowups = 0
        self.overruns = 0
        self.meter = ClockMeter()
        self._reanchor = True
        self._pending_lock = threading.Lock()
        self._pending: np.ndarray | None = None
        self._pending_seq: int | None = None
        self.leases = LeaseBook(on_change=self._lease_changed)
        self._target_lo = self.task.joint_ranges[:, 0] - tasks.TARGET_RANGE_TOLERANCE
        self._target_hi = self.task.joint_ranges[:, 1] + tasks.TARGET_RANGE_TOLERANCE
        self.foreign_targets = 0
        self.refused_requests = 0
        self.busy_renders = 0
        self._last_target_wall: float | None = None
        self._holding = False
        self._renderer = None  # created in the render thread (GL contexts are per thread)

    # --- targets --------------------------------------------------------------------------
    def on_target(
        self,
        payload: bytes,
        where: str = "target",
        lease: str | None = None,
        seq: int | None = None,
    ) -> bool:
        """Validate a raw or JSON target and keep it as the pending target.

        Safe to call from a Zenoh callback: it never blocks on the simulation
        lock (the stepping thread applies the pending target at its next
        period). A bad payload is logged and counted, and the previous good
        target stays in force. While another client holds the lease, the
        target is dropped and counted (``info.foreign_targets``).
        """
        if not self.leases.allows(lease):
            with self._pending_lock:
                self.foreign_targets += 1
                n = self.foreign_targets
            if n <= 5 or n % 1000 == 0:
                holder = self.leases.current()
                log.warning("dropped target %d from a client without the lease (held by %s)",
                            n, holder.holder if holder else "nobody")  # fmt: skip
            return False
        try:
            q = self.task.check_target(decode_joints_any(payload, self.task.posture_dim))
        except (MessageError, ValueError) as exc:
            self.reject(where, str(exc))
            return False
        except Exception as exc:  # noqa: BLE001 - a bad payload must never kill the service
            self.reject(where, f"{type(exc).__name__}: {exc}")
            return False
        with self._pending_lock:
            self._pending, self._pending_seq = q, seq
            self._last_target_wall = time.monotonic()
        return True

    def reject(self, where: str, reason: str) -> None:
        """Count (``info.rejected_targets``) and log, at a bounded rate, a refused target."""
        with self._pending_lock:
            self.rejected[where] += 1
            n = self.rejected[where]
        if n <= 5 or n % 100 == 0:
            log.warning("rejected %s (%d so far): %s", where, n, reason)

    def _apply_pending(self) -> int | None:
        """Apply the newest good target (caller holds the simulation lock); its seq."""
        with self._pending_lock:
            q, self._pending = self._pending, None
            seq, self._pending_seq = self._pending_seq, None
        if q is not None:
            self.sim.set_target(q)
            if self._holding:
                self._holding = False
                self._event("resumed", "targets resumed; watchdog released")
        return seq if q is not None else None

    # --- stepping -------------------------------------------------------------------------
    def _step(self, n: int) -> bool:
        """Step under the lock's protection (caller holds it); True if a blow-up reset happened."""
        try:
            self.sim.step(n)
            return False
        except Blowup as exc:
            self._recover(exc)
            return True

    def _recover(self, exc: Blowup) -> None:
        """Reset the scene after a blow-up (caller holds the lock)."""
        self.blowups += 1
        t = self.sim.time
        log.error("numerical blow-up: %s; resetting the scene", exc)
        self.sim.reset_to(self.sim.request)
        self._event("blowup", f"{exc}; scene reset", detail={"t_blowup": t})
        self._reanchor = True

    def _watchdog(self) -> None:
        limit = self.settings.watchdog_s
        if limit <= 0 or self._holding or self._last_target_wall is None:
            return
        if time.monotonic() - self._last_target_wall > limit:
            self.sim.hold()
            self._holding = True
            log.warning("no target for %.2f s: holding the posture", limit)
            self._event("watchdog", f"no target for {limit:g} s; holding the current posture")

    def tick(self) -> HandState | None:
        """One state period of the real-time clock (target, watchdog, steps, state);
        None while a lockstep lease holds the clock (checked under the lock, so no
        period runs after the grant)."""
        with self.lock:
            if self.leases.lockstep():
                return None
            seq = self._apply_pending()
            self._watchdog()
            self._step(self.control_steps)
            state = self.sim.state()
        self.publish_state(state.encode(), None if seq is None else encode_attachment(seq=seq))
        self.meter.published += 1
        return state

    def run_realtime(self, stop: threading.Event) -> None:
        """Pace :meth:`tick` to the wall clock times ``speed`` until ``stop`` is set."""
        speed = self.settings.speed
        report = self.settings.report_s
        anchor_wall = anchor_sim = 0.0
        next_report = time.monotonic() + report
        self.meter = ClockMeter(window_sim=self.sim.time)
        while not stop.is_set():
            if self._reanchor:
                anchor_wall, anchor_sim = time.monotonic(), self.sim.time
                self._reanchor = False
            state = self.tick()
            if state is None:
                # a lockstep lease holds the clock: time moves only on its steps
                self._reanchor = True
                stop.wait(0.005)
                continue
            now = time.monotonic()
            delay = anchor_wall + (state.t - anchor_sim) / speed - now
            if delay > 0:
                stop.wait(delay)
            elif -delay > self.settings.max_lag_s:
                self.overruns += 1
                if self.overruns <= 5 or self.overruns % 100 == 0:
                    self._event(
                        "overrun",
                        f"{-delay * 1e3:.0f} ms behind the wall clock; re-anchored",
                        detail={"overruns": self.overruns, "lag_s": -delay},
                    )
                    log.warning(
                        "overrun %d: %.0f ms behind the wall clock at speed %g; re-anchoring",
                        self.overruns,
                        -delay * 1e3,
                        speed,
                    )
                self._reanchor = True
            if now >= next_report:
                self.meter.roll(now, self.sim.time)
                next_report = now + report
                log.info(
                    "clock: speed %.2fx (asked %gx), state rate %.1f Hz (wall), overruns %d",
                    self.meter.achieved_speed or 0.0,
                    speed,
                    self.meter.achieved_rate or 0.0,
                    self.overruns,
                )

    # --- requests (each returns reply bytes or raises RequestError) --------------------------
    def _admit(self, lease: str | None) -> None:
        try:
            self.leases.check(lease)
        except HandBusy:
            self.refused_requests += 1
            raise

    def handle_lease(self, payload: bytes | None, _lease: str | None = None) -> bytes:
        req = LeaseRequest.parse(payload)
        # under the simulation lock: a lockstep grant waits for a running tick to end,
        # so after the reply the real-time clock does not move again until release
        with self.lock:
            return self.leases.handle(req).encode()

    def _lease_changed(self, what: str, lease: Lease) -> None:
        # (a target that came before the grant may still be applied: the holder's reset
        # clears it, and from the grant on only the holder's targets get in)
        self._reanchor = True
        clock = " (real-time clock held: lockstep)" if lease.lockstep else ""
        log.info("lease %s: %s%s", what, lease.holder, clock)
        self._event("lease", f"lease {what}: {lease.holder}{clock}",
                    detail={"what": what, "holder": lease.holder, "lockstep": lease.lockstep})  # fmt: skip

    def handle_reset(self, payload: bytes | None, lease: str | None = None) -> bytes:
        req = self.reset_request.parse(payload)
        self._admit(lease)
        with self.lock:
            before = self.sim.time
            try:
                self.sim.reset_to(req)
            except InputError as exc:  # e.g. SceneError, a posture of the wrong size
                raise RequestError(str(exc), exc.field or "q") from None
            except ValueError as exc:
                raise RequestError(f"q: {exc}", "q") from None
            # a reset restarts sim time at 0: without this the next clock report was negative
            self.meter.rebase(before, self.sim.time)
            self._holding = False
            with self._pending_lock:
                self._pending = None
                self._last_target_wall = None
            self._reanchor = True
            desc = self.sim.describe()
        summary = desc.model_dump(exclude={"cameras", "timestep", "t"})
        self._event("reset", f"scene reset: {summary}")
        log.info("reset: %s", summary)
        return desc.encode()

    def handle_info(self, _payload: bytes | None = None) -> bytes:
        return self.info().encode()

    def info(self) -> PhysicsInfo:
        s = self.settings
        with self.lock:
            desc = self.sim.describe()
            steps = self.sim.steps
            target = [float(v) for v in self.sim.target]
            timestep = float(self.sim.model.opt.timestep)
        shadow = tuple(self.task.joint_names) == hm.JOINT_NAMES
        lease = self.leases.current()
        return PhysicsInfo(
            hand=s.hand,
            task=self.task.describe(),
            joint_names=list(self.task.joint_names),
            # Shadow Robot's names and signs: for the gymnasium Shadow hand's 24 joints only
            # (checked against that model; the door task's Adroit arm + hand is another)
            shadow_joint_names=list(hm.SHADOW_JOINT_NAMES) if shadow else [],
            shadow_joint_signs=[float(v) for v in hm.SHADOW_SIGNS] if shadow else [],
            joint_ranges=[[float(lo), float(hi)] for lo, hi in self.task.joint_ranges],
            actuated_joints=list(self.sim.actuated_joints),
            fingertips=list(self.sim.fingertips),
            timestep=timestep,
            control_steps=self.control_steps,
            watchdog_s=s.watchdog_s,
            clock=ClockStats(
                clock=s.clock,
                speed=s.speed,
                achieved_speed=self.meter.achieved_speed,
                state_rate_hz=1.0 / (self.control_steps * timestep),
                achieved_state_rate_hz=self.meter.achieved_rate,
                overruns=self.overruns,
                steps=steps,
            ),
            scene=desc,
            target=target,
            rejected_targets=sum(self.rejected.values()),
            blowups=self.blowups,
            lease=None if lease is None else lease.info(time.monotonic(), with_token=False),
            foreign_targets=self.foreign_targets,
            refused_requests=self.refused_requests,
            busy_renders=self.busy_renders,
        )

    def handle_step(self, payload: bytes | None, lease: str | None = None) -> bytes:
        """Advance under the request's targets (JSON or a binary frame); reply the states
        after the targets in ``sample`` (all by default), as JSON or a binary frame."""
        dim = self.task.posture_dim
        if is_frame(payload):
            req, rows = decode_step_request(payload, dim)
        else:
            req = StepRequest.parse(payload)
            for i, q in enumerate(req.targets):
                if len(q) != dim:
                    self._refuse_target(i, q)
            rows = np.asarray(req.targets, dtype=np.float64).reshape(len(req.targets), dim)
        self._check_targets(rows)
        if req.sample and req.sample[-1] >= max(len(rows), 1):
            raise RequestError(
                f"sample: index {req.sample[-1]} is not below {max(len(rows), 1)} "
                "(the number of targets)",
                "sample",
            )
        self._admit(lease)
        sample = None if req.sample is None else np.asarray(req.sample, dtype=np.intp)
        blew = False
        with self.lock:
            if len(rows):
                index, states, blew = self._run(rows, req.n_steps, sample)
            else:
                self._apply_pending()
                blew = self._step(req.n_steps)
                index, states = np.zeros(1, dtype=np.intp), [self.sim.state()]
                if sample is not None and not len(sample):
                    index, states = index[:0], []
            self._reanchor = True
            publish = self.settings.clock == "lockstep" or self.leases.lockstep()
            if publish:  # the state topic follows a lockstep clock (one state per request)
                at_end = states and int(index[-1]) == max(len(rows) - 1, 0)
                last = states[-1] if at_end else self.sim.state()
        if publish:
            self.publish_state(last.encode(), None)
        index_list = None if req.sample is None else [int(i) for i in index]
        if req.encoding == "binary":
            return encode_states(states, index_list, blew)
        return StepReply(states=states, blowup=blew, index=index_list).encode()

    def _check_targets(self, rows: np.ndarray) -> None:
        """All rows at once; the first bad one is refused with the task's own reason."""
        if not len(rows):
            return
        lo = self._target_lo
        hi = self._target_hi
        ok = np.all(np.isfinite(rows), axis=1) & np.all((rows >= lo) & (rows <= hi), axis=1)
        if not ok.all():
            i = int(np.flatnonzero(~ok)[0])
            self._refuse_target(i, rows[i])

    def _refuse_target(self, i: int, q: object) -> None:
        try:
            self.task.check_target(q)
        except ValueError as exc:
            raise RequestError(f"targets.{i}: {exc}", f"targets.{i}") from None
        raise RequestError(f"targets.{i}: not a target of {self.task.name}", f"targets.{i}")

    def _run(
        self, rows: np.ndarray, n_steps: int, sample: np.ndarray | None
    ) -> tuple[np.ndarray, list[HandState], bool]:
        """The rows through the task's batch runner (caller holds the lock); a blow-up
        resets the scene and ends the request."""
        run = getattr(self.sim, "run", None)
        if run is None:  # a task simulation without a batch runner: one row at a time
            blew: list[bool] = []
            want, states = run_rows(self.sim, rows, n_steps, sample,
                                    step=lambda n: blew.append(self._step(n)))  # fmt: skip
            return want, states, any(blew)
        try:
            index, states = run(rows, n_steps, sample)
            return index, states, False
        except Blowup as exc:
            # the request ends here; its reply has the state after the recovery reset
            self._recover(exc)
            if sample is not None and not len(sample):
                return sample, [], True
            return np.array([len(rows) - 1]), [self.sim.state()], True

    def handle_render(self, payload: bytes | None) -> bytes:
        """PNG of the current state; call from one thread only (it owns the GL context)."""
        from shared import render

        req = RenderRequest.parse(payload)
        camera = req.camera or self.task.cameras[0]
        if camera not in self.task.cameras:
            raise RequestError(
                f"camera: {camera!r} is not a camera of {self.task.name} "
                f"({', '.join(self.task.cameras)})",
                "camera",
            )
        size = (req.width, req.height)
        with self.lock:
            model, data = self.sim.model, mujoco.MjData(self.sim.model)
            data.qpos[:] = self.sim.data.qpos
            data.qvel[:] = self.sim.data.qvel
            mujoco.mj_forward(model, data)
            renderer_ok = (
                self._renderer is not None
                and self._renderer.model is model
                and self._renderer.size == size
            )
            if not renderer_ok:
                self.close_renderer()
                self._renderer = self.sim.make_renderer(size)
        return render.to_png(self._renderer.render(data, camera))

    def close_renderer(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- events ------------------------------------------------------------------------------
    def _event(self, kind: str, message: str, detail: dict | None = None) -> None:
        ev = PhysicsEvent(event=kind, t=self.sim.time, message=message, detail=detail or {})
        try:
            self.publish_event(ev.encode())
        except Exception:  # noqa: BLE001 - events are best effort
            log.exception("could not publish event %s", kind)
