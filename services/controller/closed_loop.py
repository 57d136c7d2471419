"""The closed-loop turn: contact-aware phase advance, re-estimation, slip and release.

The open-loop turn (``runner.TurnRunner`` with ``closed_loop=False``) advances the
manifold's time at a fixed rate and radius once the grasp is made. This one decides,
state by state, from what physics reports (contacts, joint angles, the cap angle):

* **where contact is expected**: forward kinematics of the manifold's postures at the
  turn radius gives the mean fingertip distance from the cap axis over a cycle; the
  demonstrated contact window is where it stays within ``window_cm`` of its minimum
  (the squeeze). The manifold itself says when contact should be there.
* **contact-aware phase advance**: inside that window time only moves on while thumb and
  a finger hold the cap; without the grip it waits and closes further (a smaller
  radius command), up to ``max_close_cm``, and after ``max_wait_s`` moves on anyway.
* **online re-estimation**: while the grip holds inside the window the measured
  postures are projected onto the manifold at the commanded phase (the radius at a
  known phase, :func:`~.grasp_phases.radius_at_phase`); their median over the first
  contact window replaces the grasp's estimate of the radius.
* **slip**: the cap not following the twist (less than ``slip_deg`` gained after
  ``slip_check`` of the window with a grip) is a slip; the regrasp waits, presses
  ``regrasp_cm`` further and goes on (counted).
* **release**: after the window the hand opens by ``lift_cm`` of radius before it moves
  back, so the fingers leave the cap instead of dragging it back; it closes again just
  before the next window. If the cap still follows backwards the lift grows.

Everything here is a pure function of the manifold and the states fed in (no transport).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from pydantic import ConfigDict, TypeAdapter, ValidationError

from services.controller.grasp_phases import fingertip_axis_distance, radius_at_phase
from services.controller.policy import GraspPlan, finger_on, opposing, smoothstep
from shared.capturn import FINGERS as IK_TIPS
from shared.capturn import FingertipIK
from shared.errors import InputError
from shared.scene import CAP_CENTRE, SceneParams, build_scene, open_posture


@dataclass(frozen=True)
class ClosedLoopConfig:
    """The closed loop's knobs. Defaults: what measured best on the tuning seeds
    (``--seed 0``, 120 trials until the ninth round, seeds 120-359 since the tenth;
    ``--perturb default``, in process, on the manifolds of two recordings;
    docs/controller.md): the contact window, the Cartesian release
    (``release_ik``), holding the phase while the cap falls back in the window
    (``back_hold_deg``), the grasp's own radius (re-estimation off: the grasp's projection
    was the more accurate), in the grasp freezing the tips that touch once the cap has gone
    0.5 deg back until the grip is made (``grasp_freeze_deg``; a frozen tip off the cap
    closes on, ``grasp_freeze_follow``; closing beyond the trained radii, the wrist's
    tracking offset held meanwhile, ``grasp_hold_wrist``) and then blending them onto the
    grip's command (``grasp_unfreeze_s``), ending the grasp's hold once its squeeze winds the
    cap back (``hold_back_deg``), and in the turn localising the cap from the grasp's
    contacts (``localise``, from 2 cm), limiting each tip's pressing force, the command
    giving way (``tip_force_limit_n``, ``force_yield``), and beyond the trained radii
    turning at most ``extrapolate_max_cm`` past the border; the tips landing on the cap at
    a third of the phase's speed (``land_speed``), and with that the backward guard in every
    phase (``guard_deg``, 4 deg; alone it turned fewer trials), firing on where the cap is
    heading (``guard_predict_s``); the localised shift sparing the thumb
    (``localise_spare_thumb``); in the window, waiting and closing further while no finger
    touches a cap that is not localised (``max_wait_s``, ``wait_fingerless``). Slip
    regrasp, the early release, the radius-coordinate lift and the release pause are
    implemented but off: each turned fewer trials."""

    window_cm: float = 0.15  # contact expected within this of the closest fingertip distance
    lift_cm: float = 0.0  # radius opened by after the contact window [cm]
    open_blend: float = 0.0  # and this far towards the open hand (0..1)
    lift_max_cm: float = 2.5
    lift_lead: float = 0.02  # the lift starts this much of a cycle before the window ends
    lift_ramp: float = 0.05  # and takes this long (cycles) to open or close
    close_lead: float = 0.10  # closing back starts this long before the next window
    grace: float = 0.04  # phase into the window before a missing grip counts
    close_rate_cm_s: float = 1.0  # re-closing speed while waiting for the grip
    max_close_cm: float = 0.6
    # the contact-aware wait (on since the thirteenth round, off before): only while no
    # finger touches, only at turn radii below wait_max_radius_cm (None: localise_min_cm,
    # the caps not localised) and inside the trained ones. A small cap off towards the thumb was
    # held by the thumb and one finger at the grasp, projected 0.2 cm too large, and the
    # fingers never reached it in the turn; waiting wherever the grip was missing, or at
    # extrapolated radii, wound the smallest caps back instead (468 of 480 against 472)
    max_wait_s: float = 0.3
    wait_fingerless: bool = True
    wait_max_radius_cm: float | None = None
    wait_extrapolated: bool = False
    slip_check: float = 0.5  # share of the window after which the gain is checked
    slip_deg: float = -math.inf
    regrasp_cm: float = 0.15
    regrasp_hold_s: float = 0.15
    max_regrasps: int = 6
    reestimate_every: int = 5  # project every n-th state in the window
    back_deg: float = 1.0  # backward motion after the window that widens the lift
    release_s: float = 0.0  # the hand opens this long, time standing still, before moving back
    early_release: float = math.inf  # a grip lost this far into the window ends it
    reset_offset: bool = False  # drop the tracker's pressing offset at the release
    restore_offset: bool = True  # and give it back when the next window begins
    start_at_grasp_command: bool = False  # start at the phase commanded at the grasp
    reestimate: bool = False  # the grasp's projection measured better (docs/controller.md)
    back_hold_deg: float = 2.0  # the cap this far below its best in the window: hold and close
    back_wait_s: float = 0.5
    # in the turn, a tip pressing harder than this lets its pressing offset go (decaying
    # with time constant ``force_limit_tau_s``): the thumb, stronger than the fingers, pressed an
    # off-centre cap with 12-16 N against their 0.5-1.5 N and wound it back as the fingers
    # closed on at each window's start (8 N until the twelfth round)
    tip_force_limit_n: float = 6.0
    force_limit_tau_s: float = 0.08
    # and its command gives way towards where the tip is, from a turn radius of
    # force_yield_min_cm: the manifold's posture alone pressed the thumb into an
    # off-centre cap with 30 N, and lifting off from that dragged it back 3-5 deg a cycle
    # (the small caps, turned at a radius extrapolated beyond the data, need the squeeze;
    # 2.3 cm until the twelfth round: at 2.0-2.3 cm the thumb pressed 10-17 N against the
    # fingers' 0.2-2 N with the bottle off away from it, and the caps turned too little)
    force_yield: bool = True
    force_yield_min_cm: float = 2.0
    # the Cartesian release: at the window's end the phase stands still while every
    # fingertip moves straight out from the cap axis (and up), by IK; then the hand
    # blends back onto the manifold's return
    release_ik: bool = True
    release_out_mm: float = 8.0
    release_up_mm: float = 4.0
    release_ik_s: float = 0.12  # time the lift-off takes
    release_blend: float = 0.15  # phase over which the lifted posture blends into the manifold's
    release_drop_offset: bool = True  # the tracker's pressing offset goes at the lift-off
    release_restore_offset: bool = False  # and comes back when the next window begins
    # the backward guard, in every phase: the cap this far below its running best (since
    # the first contact) lifts every fingertip off it (the release's lift-off, from the
    # measured posture, the pressing offset dropped) and holds, time standing still, until
    # the cap stops; then the cycle goes on from the window's end (inside it) or from where
    # it stood, blending onto the manifold as the release does
    # (tenth round: 4 deg with the landing below; without it the guard fired on the cap's
    # ordinary recoil after the tips land, 2-4 deg, and cost the turning)
    guard_deg: float = 4.0
    guard_lift_s: float = 0.04  # the lift-off takes this long
    guard_min_s: float = 0.1  # held at least this long
    guard_max_s: float = 0.6  # and at most this long
    guard_still_deg_s: float = 5.0  # the cap slower than this [deg/s] has stopped
    guard_rearm_deg: float = 1.0  # after a hold the next guard fires this far below the cap
    guard_resume_end: bool = True  # a guard inside the window ends the window
    guard_window_only: bool = False  # fire only inside the contact window
    # per turn; after that the guard is off (6 until the eleventh round: a 1.44 cm cap that
    # never turned used them up by the last window and then went 37 deg back in it)
    max_guards: int = 20
    # the guard fires on where the cap will be this much later at its present (smoothed)
    # backward speed: a cap wound back at 50-70 deg/s by the grasp's squeeze (small caps off
    # towards the fingers) went on 1-2 deg while the tips lifted off (eleventh round)
    guard_predict_s: float = 0.06
    # localise the cap at the grasp: the touching tips lie on its rim, so their mean
    # shift from the nominal rim (thumb side and finger side weighted alike) is the
    # bottle's offset; every commanded posture is shifted by the joint change (IK, once,
    # at the grasp posture) that moves each fingertip by it
    localise: bool = True
    localise_gain: float = 1.0  # share of the estimated offset the fingertips move by
    # the shift never moves the thumb in towards the cap: of an offset away from the thumb
    # only the part across the thumb's direction is followed (eleventh round: the thumb,
    # far stronger than the fingers, pressed a cap off towards the fingers with 30-48 N
    # against their 1-3 N when shifted after it, and turned it backwards; without the shift
    # it lands short, the fingers make up the rest)
    localise_spare_thumb: bool = True
    # the offset as the centre of a circle fitted through the touching tips (off: each
    # tip's shift onto a rim of the estimated radius, which ignores the pads' thickness and
    # erred by 2-4 mm across the opposition axis)
    localise_circle: bool = True
    # below this turn radius the shift broke more trials than it fixed (the oracle offset
    # on the tuning seeds: the caps of 1.4-1.8 cm went back by 10-125 deg)
    localise_min_cm: float = 2.0
    # the grasp: the cap this far below its best since the first contact freezes every
    # touching tip where it is, its pressing offset dropped, while the rest closes on
    grasp_freeze_deg: float = 0.5  # (1 deg until the eleventh round)
    grasp_freeze_thumb: bool = True  # the thumb too (the one that winds it back, mostly)
    grasp_unfreeze: bool = True  # only until the grip is made (the squeeze as demonstrated)
    # and then blend onto the grip's command over this long (twelfth round; until then at
    # once: the frozen tips jumped to the command and wound small off-centre caps back at
    # 50-70 deg/s, 5-7 deg in all; kept frozen through the hold the grip was too weak)
    grasp_unfreeze_s: float = 0.3
    # a frozen tip off the cap closes on from where it is
    grasp_freeze_follow: bool = True
    # a tip frozen and the grasp closing beyond the trained radii: the wrist's tracking
    # offset stands still (fourteenth round; it pressed the frozen fingers round the cap)
    grasp_hold_wrist: bool = True
    # the grasp's hold: the cap this far below where it stood when the hold began ends the
    # hold (the turn begins) instead of letting the squeeze wind it back for settle_s
    hold_back_deg: float = 1.5
    # beyond the trained border the turn radius goes at most this far out: the grasp
    # closes on a small cap at a deeply extrapolated radius (0.5-0.8 cm for caps of
    # 1.4-1.7), and turning there wound the cap back 20-120 deg
    extrapolate_max_cm: float = 0.5
    # landing: from land_before (cycles) before the window's start to land_after into it the
    # phase runs at land_speed of its speed. The tips reaching the cap at the demonstrated
    # speed flicked it forward (up to 70 deg/s) and it recoiled 2-4 deg: most trials' largest
    # backward motion (tenth round)
    land_speed: float = 0.3
    land_before: float = 0.06
    land_after: float = 0.08

    def __post_init__(self) -> None:
        if not self.land_speed > 0:  # the phase would stand still at every window's start
            raise ValueError(f"land_speed must be > 0, got {self.land_speed}")
        if not self.grasp_unfreeze_s >= 0:
            raise ValueError(f"grasp_unfreeze_s must be >= 0 s, got {self.grasp_unfreeze_s}")
        for name in ("land_before", "land_after"):
            if not 0 <= getattr(self, name) <= 0.5:
                raise ValueError(f"{name} must be within 0..0.5 cycles, got {getattr(self, name)}")

    # for config_from_json: an unknown field or a value of the wrong type is an error
    # (no "0.5" -> 0.5, no 1 -> True)
    __pydantic_config__ = ConfigDict(extra="forbid", strict=True)


def config_from_json(text: str) -> ClosedLoopConfig:
    """The defaults with the fields of a JSON object overridden, each checked against its
    type (an int serves for a float). :class:`~shared.errors.InputError` naming the field
    for an unknown field, a value of the wrong type or text that is not a JSON object."""
    try:
        return _CONFIG_ADAPTER.validate_json(text)
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(part) for part in err["loc"])
        if err["type"] == "unexpected_keyword_argument":
            raise InputError(f"{where}: not a ClosedLoopConfig field", field=where) from None
        got = f" (got {err['input']!r})" if where else ""
        raise InputError(f"{where or 'config'}: {err['msg']}{got}", field=where or None) from None


_CONFIG_ADAPTER = TypeAdapter(ClosedLoopConfig)


def contact_window(plan: GraspPlan, radius_cm: float, window_cm: float, steps: int = 200):
    """(grid phases, expected-contact mask) of one cycle at ``radius_cm``."""
    phases = np.arange(steps) / steps
    d = fingertip_axis_distance(plan.postures(phases, radius_cm)) * 100.0
    return phases, d <= d.min() + window_cm


def _window_bounds(mask: np.ndarray) -> tuple[float, float]:
    """(start, end) phase of the longest circular run of True in ``mask``."""
    n = len(mask)
    if mask.all():
        return 0.0, 1.0
    shift = int(np.argmin(mask))  # start the scan on a False so no run wraps
    rolled = np.roll(mask, -shift)
    best, start, best_len = (0, 0), None, 0
    for i, v in enumerate(np.append(rolled, False)):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - start > best_len:
                best, best_len = (start, i), i - start
            start = None
    return ((best[0] + shift) % n) / n, ((best[1] + shift) % n) / n


def _since(p: float, start: float) -> float:
    """Phase elapsed from ``start`` to ``p`` going forward (0..1)."""
    return (p - start) % 1.0


@dataclass
class ClosedLoopTurn:
    """Feed it every state of the turn (``step``); it says what to command."""

    plan: GraspPlan
    manifold: object
    phase0: float
    radius_cm: float
    cycle_s: float
    cycles: int
    config: ClosedLoopConfig = field(default_factory=ClosedLoopConfig)
    phase_commanded: float | None = None  # the phase commanded when the grasp was made
    cap_best: float | None = None  # the cap's highest angle since the first contact [rad]

    def __post_init__(self) -> None:
        c = self.config
        if c.start_at_grasp_command and self.phase_commanded is not None:
            self.phase0 = self.phase_commanded
        self.phase = self.phase0
        self.end_phase = math.floor(self.phase0) + 1 + self.cycles
        self._set_radius(self.radius_cm)
        self.close_cm = 0.0  # extra closing while the grip is missing / after a slip
        self.lift_cm = c.lift_cm
        self.q_open = open_posture()
        self.regrasps = 0
        self.waited_s = 0.0
        self.hold_until: float | None = None
        self._t: float | None = None
        self._estimates: list[float] = []
        self._estimated = False
        self._n = 0
        self._cycle_key: int | None = None
        self._cap_at_window: float | None = None
        self._cap_max = -math.inf
        self._win_best = -math.inf
        self.back_waited_s = 0.0
        self._slip_checked = False
        self.radius_samples = 0
        self.estimate_cm: float | None = None  # the re-estimated radius, once made
        self._released_key: int | None = None  # the window whose release has begun
        self.release_t: float | None = None
        self.reset_tracking = False  # True once per release: drop the grip's target offset
        self.restore_tracking = False  # True once per window after one: give it back
        self._lift_off: tuple | None = None  # (t, phase, q from, q lifted) of a Cartesian release
        self._last_cmd = self.plan.posture(self.phase, self.radius_cm)
        self.guards = 0  # backward guards fired
        self._best = self.cap_best  # the guard's running best and the angle that fires it
        self._floor = (
            -math.inf if self.cap_best is None else self.cap_best - math.radians(c.guard_deg)
        )
        self._guard: tuple | None = None  # (t, q from, q lifted) of a guard's hold
        self._guard_cap = 0.0
        self._guard_speed = math.inf
        self._guard_prev: float | None = None
        self._cap_vel = 0.0  # the cap's angular velocity, smoothed [rad/s]
        self.centre = CAP_CENTRE.copy()  # where the cap is believed to be
        self._shift_q: np.ndarray | None = None  # the joint change localising the cap

    def _set_radius(self, radius: float) -> None:
        self.radius_cm = radius
        _, mask = contact_window(self.plan, radius, self.config.window_cm)
        self.w_start, self.w_end = _window_bounds(mask)
        self.w_len = _since(self.w_end, self.w_start) or 1.0

    @property
    def done(self) -> bool:
        return self.phase >= self.end_phase

    def _lift(self, t: float, p: float) -> float:
        """How far the hand is opened, 0..1 (0 inside the window): it opens in time after
        the release begins and closes again, in phase, before the next window."""
        if self.release_t is None:
            return 0.0
        c = self.config
        opening = smoothstep((t - self.release_t) / c.release_s) if c.release_s > 0 else 1.0
        closing = smoothstep(_since(self.w_start, p) / c.close_lead)
        return min(opening, closing)

    def step(self, t: float, q: np.ndarray, cap_angle: float, touching: dict[str, bool]):
        """(posture to command, unwrapped phase, commanded radius) for this state."""
        c = self.config
        if self._t is None and c.localise:
            self._localise(np.asarray(q, dtype=float), touching)
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        if c.guard_deg < math.inf:
            held = self._guard_step(t, dt, q, cap_angle, touching)
            if held is not None:
                return held
        p = self.phase % 1.0
        key = math.floor(self.phase - self.w_start)  # one key per contact window
        into = _since(p, self.w_start)
        grip = opposing(touching)
        if (
            self._released_key != key
            and into < self.w_len
            and (
                into >= self.w_len - c.lift_lead
                or (not grip and into > c.early_release * self.w_len)
            )
        ):
            self._released_key = key  # the window is over (or the grip went late in it)
            self.release_t = t
            self.reset_tracking = c.reset_offset
            if c.release_ik:
                # from where the hand is (not where it was commanded): the command ran
                # ahead of the fingers and the tracker's offset pressed on in the twist;
                # letting either go while touching pulls the cap back. Both go, and the
                # tips leave along the radius only.
                q_now = np.asarray(q, dtype=float)
                self._lift_off = (t, self.phase, q_now, self._lifted(q_now, touching))
                self.reset_tracking = c.release_drop_offset
        released = self._released_key == key
        in_window = into < self.w_len and not released
        if self.release_t is not None and in_window:
            self.release_t = None  # the next window: closed again
            self.restore_tracking = (c.reset_offset and c.restore_offset) or (
                c.release_ik and c.release_drop_offset and c.release_restore_offset
            )
        if key != self._cycle_key:  # a new cycle's window: reset the per-window checks
            self._cycle_key = key
            self._cap_at_window = None
            self._slip_checked = False
            self._win_best = cap_angle
            self.back_waited_s = 0.0
        advance = True
        if self.hold_until is not None:
            if t < self.hold_until:
                advance = False
            else:
                self.hold_until = None
        if released and self.release_t is not None and t < self.release_t + c.release_s:
            advance = False  # open first, move back after
        if self._lift_off is not None and t < self._lift_off[0] + c.release_ik_s:
            advance = False  # lift off first, move back after
        if in_window:
            self._win_best = max(self._win_best, cap_angle)
            if (
                self._win_best - cap_angle > math.radians(c.back_hold_deg)
                and self.back_waited_s < c.back_wait_s
            ):  # the twist drives the cap back: stop and press until it holds
                advance = False
                self.back_waited_s += dt
                self.close_cm = min(c.max_close_cm, self.close_cm + c.close_rate_cm_s * dt)
            if grip:
                self.waited_s = 0.0
                if self._cap_at_window is None:
                    self._cap_at_window = cap_angle
                self._n += 1
                if c.reestimate and not self._estimated and self._n % c.reestimate_every == 0:
                    self._estimates.append(radius_at_phase(self.manifold, q, p))
                # slip: the cap does not follow the twist
                if not self._slip_checked and into >= c.slip_check * self.w_len:
                    self._slip_checked = True
                    gained = math.degrees(cap_angle - self._cap_at_window)
                    if gained < c.slip_deg and self.regrasps < c.max_regrasps:
                        self.regrasps += 1
                        self.close_cm = min(c.max_close_cm, self.close_cm + c.regrasp_cm)
                        self.hold_until = t + c.regrasp_hold_s
                        advance = False
            elif (
                into > c.grace
                and self.waited_s < c.max_wait_s
                and not (c.wait_fingerless and finger_on(touching))
                and self.radius_cm < self._wait_below_cm
                and (c.wait_extrapolated or self._inside_trained())
            ):
                # contact should be there and is not: wait, and close further
                advance = False
                self.waited_s += dt
                self.close_cm = min(c.max_close_cm, self.close_cm + c.close_rate_cm_s * dt)
        else:
            if self._estimates and not self._estimated:
                # the first window with a grip is over: its median is the new estimate
                self._estimated = True
                self.radius_samples = len(self._estimates)
                r_new = float(np.median(self._estimates))
                self.estimate_cm = r_new
                lo, hi = self.manifold.radius_range
                if lo + 1e-6 < r_new < hi - 1e-6:  # at the border it only says "or beyond"
                    self._set_radius(r_new)
            # the cap following the hand back: open further
            if self._cap_max - cap_angle > math.radians(c.back_deg) and any(touching.values()):
                self.lift_cm = min(c.lift_max_cm, self.lift_cm + 5.0 * dt)
        # the highest cap angle since the window ended (inside it: the present one)
        self._cap_max = cap_angle if in_window else max(self._cap_max, cap_angle)
        if advance:
            self.phase += self._phase_rate() * dt / self.cycle_s
        lift = self._lift(t, self.phase % 1.0)  # 0..1 of the release
        r_cmd = self.radius_cm - self.close_cm + lift * self.lift_cm
        q_cmd = self.plan.posture(self.phase, r_cmd)
        if self._shift_q is not None:
            q_cmd = q_cmd + self._shift_q
        if c.open_blend > 0 and lift > 0:
            w = c.open_blend * lift
            q_cmd = (1 - w) * q_cmd + w * self.q_open
        if self._lift_off is not None:
            t0, ph0, q_from, q_lift = self._lift_off
            if t < t0 + c.release_ik_s:  # lifting off, time standing still
                s = smoothstep((t - t0) / c.release_ik_s)
                q_cmd = (1 - s) * q_from + s * q_lift
            elif self.phase - ph0 < c.release_blend:  # onto the manifold's return
                s = smoothstep((self.phase - ph0) / c.release_blend)
                q_cmd = (1 - s) * q_lift + s * q_cmd
            else:
                self._lift_off = None
        self._last_cmd = q_cmd
        return q_cmd, self.phase, r_cmd

    @property
    def _wait_below_cm(self) -> float:
        c = self.config
        return c.localise_min_cm if c.wait_max_radius_cm is None else c.wait_max_radius_cm

    def _inside_trained(self) -> bool:
        """The turn radius within the trained radii (not extrapolated)."""
        lo, hi = self.manifold.radius_range
        return lo - 1e-6 <= self.radius_cm <= hi + 1e-6

    def _phase_rate(self) -> float:
        """The share of the phase's speed at this phase: ``land_speed`` around the window's
        start, where the tips land on the cap, else 1."""
        c = self.config
        to_start = (self.phase % 1.0 - self.w_start + 0.5) % 1.0 - 0.5  # signed, in cycles
        return c.land_speed if -c.land_before <= to_start < c.land_after else 1.0

    def _guard_step(self, t: float, dt: float, q, cap_angle: float, touching: dict[str, bool]):
        """The backward guard: the command while it holds the hand off the cap, else None."""
        c = self.config
        if self._best is None or cap_angle > self._best:  # a new best raises the floor
            self._best = cap_angle
            self._floor = max(self._floor, cap_angle - math.radians(c.guard_deg))
        if dt > 0 and self._guard_prev is not None:
            v = (cap_angle - self._guard_prev) / dt
            self._cap_vel = 0.7 * self._cap_vel + 0.3 * v
        self._guard_prev = cap_angle
        if self._guard is None:
            ahead = cap_angle + min(0.0, self._cap_vel) * c.guard_predict_s
            if ahead >= self._floor or self.guards >= c.max_guards:
                return None
            key = math.floor(self.phase - self.w_start)
            inside = _since(self.phase % 1.0, self.w_start) < self.w_len
            if c.guard_window_only and (not inside or self._released_key == key):
                return None
            q_now = np.asarray(q, dtype=float)
            self._guard = (t, q_now, self._lifted(q_now, touching))
            self._guard_cap, self._guard_speed = cap_angle, math.inf
            self.guards += 1
            self.reset_tracking = True  # the pressing offset goes with the lift-off
        t0, q_from, q_lift = self._guard
        if dt > 0:
            v = abs(math.degrees(cap_angle - self._guard_cap)) / dt
            self._guard_speed = (
                v if math.isinf(self._guard_speed) else 0.8 * self._guard_speed + 0.2 * v
            )
        self._guard_cap = cap_angle
        held = t - t0
        if held < c.guard_max_s and (
            held < c.guard_min_s or self._guard_speed > c.guard_still_deg_s
        ):
            s = smoothstep(held / c.guard_lift_s) if c.guard_lift_s > 0 else 1.0
            q_cmd = (1 - s) * q_from + s * q_lift
            self._last_cmd = q_cmd
            return q_cmd, self.phase, self.radius_cm
        # the cap has stopped: the next guard fires a little below where it stands
        self._guard = None
        self._floor = min(self._floor, cap_angle - math.radians(c.guard_rearm_deg))
        key = math.floor(self.phase - self.w_start)
        if _since(self.phase % 1.0, self.w_start) < self.w_len and self._released_key != key:
            self._released_key = key  # the window is over
            self.release_t = t
            if c.guard_resume_end:
                self.phase = self.w_start + key + self.w_len
        # from the lifted posture onto the manifold's, as after a release's lift-off
        self._lift_off = (t - c.release_ik_s, self.phase, q_lift, q_lift)
        return None

    def _localise(self, q: np.ndarray, touching: dict[str, bool]) -> None:
        """The cap's centre from the grasp's touching tips, and the posture shift to it."""
        if self.radius_cm < self.config.localise_min_cm:
            return
        ik = _release_ik()
        tips = {k: v for k, v in ik.tip_positions(q).items() if k in IK_TIPS}
        offset = _circle_offset(tips, touching) if self.config.localise_circle else None
        if offset is None:
            offset = _rim_offset(tips, touching, self.radius_cm, balanced=True)
        if offset is None:
            return
        self.centre[:2] += offset
        move = self.config.localise_gain * offset
        if self.config.localise_spare_thumb and "th" in tips:
            move = spare_thumb(move, tips["th"][:2] - CAP_CENTRE[:2])
        goals = {k: p + np.array([move[0], move[1], 0.0]) for k, p in tips.items()}
        # the difference of two solves, so the IK's own residual is not part of the shift
        stay = ik.solve(tips, q, iterations=30)
        self._shift_q = ik.solve(goals, q, iterations=30) - stay

    def _lifted(self, q: np.ndarray, touching: dict[str, bool]) -> np.ndarray:
        """The posture with every fingertip moved radially off the cap by ``release_out_mm``
        and up by ``release_up_mm``. The cap's centre is known only nominally (the bottle
        may be off): the touching tips, which lie on the rim, correct it."""
        c = self.config
        ik = _release_ik()
        tips = {
            k: v for k, v in ik.tip_positions(np.asarray(q, dtype=float)).items() if k in IK_TIPS
        }
        centre = CAP_CENTRE.copy()
        offset = _rim_offset(tips, touching, self.radius_cm)
        if offset is not None:
            centre[:2] += offset
        goals = {}
        for k, p in tips.items():
            d = p[:2] - centre[:2]
            n = float(np.linalg.norm(d)) or 1.0
            g = p.copy()
            g[:2] += c.release_out_mm / 1000.0 * d / n
            g[2] += c.release_up_mm / 1000.0
            goals[k] = g
        return ik.solve(goals, np.asarray(q, dtype=float), iterations=30)


def spare_thumb(move: np.ndarray, thumb_dir: np.ndarray) -> np.ndarray:
    """``move`` (x, y) without its part along ``-thumb_dir``: a shift that would carry the
    thumb in towards the cap keeps only its part across the thumb's direction."""
    n = float(np.linalg.norm(thumb_dir))
    if n < 1e-9:
        return move
    u = thumb_dir / n
    along = float(move @ u)
    return move - along * u if along < 0 else move


def _rim_offset(
    tips: dict[str, np.ndarray], touching: dict[str, bool], radius_cm: float, balanced: bool = False
) -> np.ndarray | None:
    """The cap centre's (x, y) offset from the nominal one [m] implied by the touching tips
    lying on a rim of ``radius_cm``, or None without a touching tip. ``balanced``: the
    thumb's estimate and the fingers' mean count alike (they err oppositely)."""
    r = radius_cm / 100.0
    shifts: dict[str, np.ndarray] = {}
    for k, v in touching.items():
        if v and k in tips:
            d = tips[k][:2] - CAP_CENTRE[:2]
            n = float(np.linalg.norm(d))
            if n > 1e-6:
                shifts[k] = tips[k][:2] - r * d / n - CAP_CENTRE[:2]
    if not shifts:
        return None
    fingers = [v for k, v in shifts.items() if k != "th"]
    if balanced and "th" in shifts and fingers:
        mean = 0.5 * (shifts["th"] + np.mean(fingers, axis=0))
    else:
        mean = np.mean(list(shifts.values()), axis=0)
    return np.clip(mean, -0.006, 0.006)  # at most the bottle offset the perturbations allow


def _circle_offset(tips: dict[str, np.ndarray], touching: dict[str, bool]) -> np.ndarray | None:
    """The cap centre's (x, y) offset [m] as the centre of the circle through the touching
    tips (radius free: the pads hold the tips a few millimetres off the rim), or None with
    fewer than three."""
    pts = np.array([tips[k][:2] for k, v in touching.items() if v and k in tips])
    if len(pts) < 3:
        return None
    # algebraic (Kasa) fit: |p|^2 = 2 c.p + k, linear in (c, k)
    a = np.column_stack([2.0 * pts, np.ones(len(pts))])
    sol, *_ = np.linalg.lstsq(a, (pts**2).sum(axis=1), rcond=None)
    return np.clip(sol[:2] - CAP_CENTRE[:2], -0.006, 0.006)


@lru_cache(maxsize=1)
def _release_ik() -> FingertipIK:
    # the hand's kinematics do not depend on the cap: one nominal scene serves all
    return FingertipIK(build_scene(SceneParams()))
