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
from shared.messages.physics import ClockStats
from shared.sim import Blowup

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
        publish_state: called with the JSON bytes of each state to publish.
        publish_event: called with the JSON bytes of each event.
    """

    def __init__(
        self,
        settings: PhysicsSettings,
        publish_state: Callable[[bytes], None] = lambda _b: None,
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
        self._last_target_wall: float | None = None
        self._holding = False
        self._renderer = None  # created in the render thread (GL contexts are per thread)

    # --- targets --------------------------------------------------------------------------
    def on_target(self, payload: bytes, where: str = "target") -> bool:
        """Validate a raw or JSON target and keep it as the pending target.

        Safe to call from a Zenoh callback: it never blocks on the simulation
        lock (the stepping thread applies the pending target at its next
        period). A bad payload is logged and counted, and the previous good
        target stays in force.
        """
        try:
            q = self.task.check_target(decode_joints_any(payload, self.task.posture_dim))
        except (MessageError, ValueError) as exc:
            self.reject(where, str(exc))
            return False
        except Exception as exc:  # noqa: BLE001 - a bad payload must never kill the service
            self.reject(where, f"{type(exc).__name__}: {exc}")
            return False
        with self._pending_lock:
            self._pending = q
            self._last_target_wall = time.monotonic()
        return True

    def reject(self, where: str, reason: str) -> None:
        """Count (``info.rejected_targets``) and log, at a bounded rate, a refused target."""
        with self._pending_lock:
            self.rejected[where] += 1
            n = self.rejected[where]
        if n <= 5 or n % 100 == 0:
            log.warning("rejected %s (%d so far): %s", where, n, reason)

    def _apply_pending(self) -> None:
        """Apply the newest good target (caller holds the simulation lock)."""
        with self._pending_lock:
            q, self._pending = self._pending, None
        if q is not None:
            self.sim.set_target(q)
            if self._holding:
                self._holding = False
                self._event("resumed", "targets resumed; watchdog released")

    # --- stepping -------------------------------------------------------------------------
    def _step(self, n: int) -> bool:
        """Step under the lock's protection (caller holds it); True if a blow-up reset happened."""
        try:
            self.sim.step(n)
            return False
        except Blowup as exc:
            self.blowups += 1
            t = self.sim.time
            log.error("numerical blow-up: %s; resetting the scene", exc)
            self.sim.reset_to(self.sim.request)
            self._event("blowup", f"{exc}; scene reset", detail={"t_blowup": t})
            self._reanchor = True
            return True

    def _watchdog(self) -> None:
        limit = self.settings.watchdog_s
        if limit <= 0 or self._holding or self._last_target_wall is None:
            return
        if time.monotonic() - self._last_target_wall > limit:
            self.sim.hold()
            self._holding = True
            log.warning("no target for %.2f s: holding the posture", limit)
            self._event("watchdog", f"no target for {limit:g} s; holding the current posture")

    def tick(self) -> HandState:
        """One state period of the real-time clock (target, watchdog, steps, state)."""
        with self.lock:
            self._apply_pending()
            self._watchdog()
            self._step(self.control_steps)
            state = self.sim.state()
        self.publish_state(state.encode())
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
    def handle_reset(self, payload: bytes | None) -> bytes:
        req = self.reset_request.parse(payload)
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
        )

    def handle_step(self, payload: bytes | None) -> bytes:
        req = StepRequest.parse(payload)
        targets = []
        for i, q in enumerate(req.targets):
            try:
                targets.append(self.task.check_target(q))
            except ValueError as exc:
                raise RequestError(f"targets.{i}: {exc}", f"targets.{i}") from None
        states = []
        blew = False
        with self.lock:
            if not req.targets:
                self._apply_pending()
            for q in targets or [None]:
                if q is not None:
                    self.sim.set_target(q)
                blew = self._step(req.n_steps) or blew
                states.append(self.sim.state())
            self._reanchor = True
        if self.settings.clock == "lockstep":
            self.publish_state(states[-1].encode())
        return StepReply(states=states, blowup=blew).encode()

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
