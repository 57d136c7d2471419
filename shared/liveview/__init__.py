"""A live view of the simulated hand from the bus: the state stream mirrored into a
MuJoCo model of its own, drawn offscreen, plus a short history of the joints and the
task's progress (cap angle, door hinge) for plots.

Transport-free apart from the Zenoh session it is given: :class:`LiveView` subscribes to
``mm/hand/<hand>/state`` and ``mm/physics/<hand>/events``, asks ``mm/physics/<hand>/info``
which task and scene physics simulates, builds that task's simulation
(``Task.sim_class().from_request``) and shows each state in it (``sim.show(state)``;
kinematics only, no stepping). A render thread owns the GL context and draws at most
``fps`` frames per second, and only while someone asked for a frame in the last
``idle_s`` seconds. ``shared.liveview.http`` serves it (the viewer service and the
store's ``/live`` page).

Example (a live session and physics running)::

    view = LiveView(session, "rh")
    view.start()
    frame = view.frame(after=0, timeout_s=5.0)   # Frame(jpeg=..., t=..., seq=...)
    seq, states = view.states_since(0)
    view.close()
"""

from __future__ import annotations

import contextlib
import io
import logging
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from shared import keys, tasks
from shared.bus import DropCounter, decode_sample
from shared.errors import ManifoldsError
from shared.messages import HandState, PhysicsEvent, PhysicsInfo
from shared.physics_client import PhysicsClient

log = logging.getLogger("mm.liveview")

__all__ = ["Frame", "LiveView", "Status", "mirror_sim"]


@dataclass(frozen=True)
class Frame:
    """One drawn frame: JPEG bytes of the state at simulation time ``t`` [s]."""

    jpeg: bytes
    t: float
    seq: int  # increases with every frame drawn


@dataclass(frozen=True)
class Status:
    """What the view knows: the task and joints physics reported, and its trouble, if any."""

    hand: str
    task: str | None
    title: str | None
    joint_names: list[str]
    joint_ranges: list[list[float]]
    progress_name: str | None
    progress_unit: str | None
    states: int
    dropped: int
    frames: int
    error: str | None

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


def mirror_sim(info: PhysicsInfo) -> Any:
    """A simulation of the task and scene ``info`` describes (the cap's radius, the door's
    position), to show states in. Raises InputError for an unknown task."""
    task = tasks.get(str(info.task.get("name")))
    request_cls = task.reset_request_class()
    scene = info.scene.model_dump()
    request = request_cls.model_validate(
        {k: v for k, v in scene.items() if k in request_cls.model_fields}
    )
    return task.sim_class().from_request(request)


def _jpeg(frame: np.ndarray, quality: int) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.asarray(frame, dtype=np.uint8)).save(buf, format="JPEG", quality=quality)
    return buf.getvalue()


class LiveView:
    """The live view of one hand (see the module docstring).

    Args:
        session: an open Zenoh session (the caller closes it, after :meth:`close`).
        hand: the hand's key chunk (``MM_PHYSICS_HAND``).
        fps: frames drawn per second at most.
        size: (width, height) of a frame [px].
        camera: a camera of the task (default: the task's first).
        plot_rate_hz: states kept for the plots per second of simulation time.
        history_s: how much simulation time the plots' history covers [s].
        idle_s: stop drawing when nobody asked for a frame for this long [s].
    """

    def __init__(
        self,
        session: Any,
        hand: str = keys.DEFAULT_HAND,
        *,
        fps: float = 10.0,
        size: tuple[int, int] = (480, 360),
        camera: str | None = None,
        plot_rate_hz: float = 50.0,
        history_s: float = 10.0,
        idle_s: float = 5.0,
        jpeg_quality: int = 85,
    ) -> None:
        self.session = session
        self.hand = hand
        self.fps = fps
        self.size = size
        self.camera = camera
        self.plot_period = 1.0 / plot_rate_hz
        self.idle_s = idle_s
        self.jpeg_quality = jpeg_quality
        self._drops = DropCounter(log)
        self._cond = threading.Condition()
        self._history: deque[tuple[int, dict[str, Any]]] = deque(
            maxlen=max(2, int(history_s * plot_rate_hz))
        )
        self._state: HandState | None = None
        self._state_seq = 0  # every state received
        self._kept_seq = 0  # states kept for the plots
        self._last_kept_t = -np.inf
        self._info: PhysicsInfo | None = None
        self._info_stale = True
        self._info_gen = 0
        self._progress: str | None = None
        self._frame: Frame | None = None
        self._frames = 0
        self._error: str | None = None
        self._wanted_at = -np.inf
        self._closed = threading.Event()
        self._thread: threading.Thread | None = None
        self._subs: list[Any] = []

    # --- life cycle ------------------------------------------------------------------------
    def start(self) -> LiveView:
        self._subs = [
            self.session.declare_subscriber(keys.hand_state(self.hand), self._on_state),
            self.session.declare_subscriber(keys.physics_events(self.hand), self._on_event),
        ]
        return self

    def close(self) -> None:
        self._closed.set()
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for sub in self._subs:
            with contextlib.suppress(Exception):  # the session may be closing already
                sub.undeclare()
        self._subs = []

    def __enter__(self) -> LiveView:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- bus callbacks (no Zenoh calls, no blocking) -----------------------------------------
    def _on_state(self, sample: Any) -> None:
        state = decode_sample(sample, HandState.decode, self._drops)
        if state is None:
            return
        with self._cond:
            if state.t < self._last_kept_t:  # physics was reset or restarted: a new history
                self._history.clear()
                self._last_kept_t = -np.inf
                self._info_stale = True
            if self._info is not None and len(state.q) != len(self._info.joint_names):
                self._info_stale = True  # another task now: ask physics again
            self._state = state
            self._state_seq += 1
            if state.t - self._last_kept_t >= self.plot_period * 0.999:
                self._last_kept_t = state.t
                self._kept_seq += 1
                self._history.append((self._kept_seq, self._point(state)))
            self._cond.notify_all()

    def _on_event(self, sample: Any) -> None:
        event = decode_sample(sample, PhysicsEvent.decode, self._drops)
        if event is not None and event.event in ("reset", "ready"):
            with self._cond:
                self._info_stale = True
                self._cond.notify_all()

    def _point(self, state: HandState) -> dict[str, Any]:
        progress = None
        if self._progress is not None:
            try:
                progress = round(state.progress(self._progress), 5)
            except ValueError:
                progress = None
        return {"t": round(state.t, 4), "q": [round(v, 4) for v in state.q], "p": progress}

    # --- what the HTTP side asks ---------------------------------------------------------------
    def states_since(self, seq: int) -> tuple[int, list[dict[str, Any]]]:
        """The kept states after ``seq`` (oldest first) and the newest seq (pass it next)."""
        with self._cond:
            items = [p | {"seq": s} for s, p in self._history if s > seq]
            return self._kept_seq, items

    def status(self) -> Status:
        """What the view knows (asks physics first if it has not yet or its scene changed)."""
        with self._cond:
            stale = self._info_stale or self._info is None
        if stale:
            self.load_info()
        with self._cond:
            info, error = self._info, self._error
            states, frames = self._state_seq, self._frames
        task = tasks.get(str(info.task.get("name"))) if info is not None else None
        return Status(
            hand=self.hand,
            task=task.name if task else None,
            title=task.title if task else None,
            joint_names=list(info.joint_names) if info else [],
            joint_ranges=[list(r) for r in info.joint_ranges] if info else [],
            progress_name=task.progress_name if task else None,
            progress_unit=task.progress_unit if task else None,
            states=states,
            dropped=self._drops.total,
            frames=frames,
            error=error,
        )

    def frame(self, after: int = 0, timeout_s: float = 2.0) -> Frame | None:
        """The newest frame, waiting up to ``timeout_s`` for one newer than ``after``;
        None if there is none (see :meth:`status` for why). Starts the render thread."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            self._wanted_at = time.monotonic()
            if self._thread is None and not self._closed.is_set():
                self._thread = threading.Thread(
                    target=self._render_loop, name=f"liveview-{self.hand}", daemon=True
                )
                self._thread.start()
            self._cond.notify_all()
            while self._frame is None or self._frame.seq <= after:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closed.is_set() or self._thread is None:
                    break  # (no thread: drawing failed, status().error says why)
                self._cond.wait(remaining)
                self._wanted_at = time.monotonic()
            return self._frame

    # --- the render thread (owns the GL context) -----------------------------------------------
    def _wanted(self, drawn_seq: int) -> bool:
        """A frame should be drawn: a newer state, and someone asked lately (or closing)."""
        return self._closed.is_set() or (
            self._state_seq != drawn_seq and time.monotonic() - self._wanted_at < self.idle_s
        )

    def _render_loop(self) -> None:
        sim = renderer = None
        built_gen = -1
        drawn_seq = 0
        next_at = 0.0
        try:
            while not self._closed.is_set():
                with self._cond:
                    # Wait for a state newer than the last one drawn, while someone watches.
                    self._cond.wait_for(lambda seen=drawn_seq: self._wanted(seen), timeout=0.5)
                    if self._closed.is_set() or self._state_seq == drawn_seq:
                        continue
                    if time.monotonic() - self._wanted_at >= self.idle_s:
                        continue
                    stale = self._info_stale
                if (stale or self._info is None) and not self.load_info():
                    self._closed.wait(1.0)  # physics not there yet: ask again soon
                    continue
                if sim is None or built_gen != self._info_gen:
                    if renderer is not None:
                        renderer.close()
                    sim = renderer = None
                    with self._cond:
                        info, built_gen = self._info, self._info_gen
                    sim = mirror_sim(info)  # type: ignore[arg-type]
                    renderer = sim.make_renderer(self.size, shadows=False)
                with self._cond:
                    state, drawn_seq = self._state, self._state_seq
                try:
                    sim.show(state)
                except ValueError as exc:  # a state that is not this scene's: ask again
                    with self._cond:
                        self._error = f"state does not fit the scene: {exc}"
                        self._info_stale = True
                    self._closed.wait(1.0)  # not a query per state while it lasts
                    continue
                rgb = renderer.render(sim.data, self.camera or sim.task.cameras[0])
                jpeg = _jpeg(rgb, self.jpeg_quality)
                with self._cond:
                    self._frames += 1
                    self._frame = Frame(jpeg=jpeg, t=float(state.t), seq=self._frames)
                    self._error = None
                    self._cond.notify_all()
                now = time.monotonic()
                next_at = max(next_at + 1.0 / self.fps, now)
                self._closed.wait(max(0.0, next_at - now))
        except Exception as exc:  # noqa: BLE001 - say why there are no frames; plots go on
            if isinstance(exc, ManifoldsError):  # e.g. RenderError: no GL, an unknown camera
                log.warning("live view of %s: drawing failed: %s", self.hand, exc)
            else:
                log.exception("live view of %s: drawing failed", self.hand)
            with self._cond:
                self._error = f"drawing failed: {type(exc).__name__}: {exc}"
                self._thread = None  # the next frame request starts a new one
                self._cond.notify_all()
        finally:
            if renderer is not None:
                renderer.close()

    def load_info(self) -> bool:
        """Ask physics which task and scene it simulates; False (and the reason in
        ``status().error``) if it does not answer."""
        try:
            info = PhysicsClient(self.session, self.hand).info(timeout_s=2.0)
            progress = tasks.get(str(info.task.get("name"))).progress_name
        except Exception as exc:  # noqa: BLE001 - BusError, a foreign reply, an unknown task
            with self._cond:
                self._error = f"waiting for physics: {exc}"
                self._cond.notify_all()
            return False
        with self._cond:
            self._info, self._progress, self._info_stale = info, progress, False
            self._info_gen += 1

            self._error = None
        return True
