"""One grasp-then-turn run against a hand, through an abstract link to physics.

:class:`TurnRunner` drives the whole Section VI procedure of the paper from
physics states: each state received advances the simulation clock, and a
command is sent whenever the fixed-rate :class:`~.policy.CommandClock` says
one is due, so the controller stays correct when physics runs faster than
real time. The link is a small protocol so that the runner is tested
without Zenoh, and the service (``__main__``) supplies the Zenoh one.
"""

from __future__ import annotations

import csv
import logging
import math
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from services.controller.closed_loop import ClosedLoopConfig, ClosedLoopTurn
from services.controller.grasp_phases import radius_at_phase
from services.controller.policy import (
    CommandClock,
    CycleResult,
    CycleTable,
    GraspPlan,
    ManifoldView,
    PostureTracker,
    Sample,
    TurnPlan,
    analyse_cycles,
    opposing,
    rate_stats,
)
from services.controller.settings import ControllerSettings
from shared.errors import OperationError
from shared.hand_model import (
    FINGERTIPS,
    JOINT_NAMES,
    clamp_to_ranges,
    finger_joints,
    wrist_joints,
)
from shared.messages import HandState

log = logging.getLogger("mm.controller")
_FINGER_JOINTS = {tip: finger_joints(tip) for tip in FINGERTIPS}
_WRIST_JOINTS = wrist_joints()


class ControllerError(OperationError):
    """A turn that could not be carried out; the message says why."""


class PhysicsGone(ControllerError):
    pass


class HandLink(Protocol):
    def next_state(self, timeout_s: float) -> HandState | None:
        """The next state published by physics (in order), or None on timeout."""

    def send(self, q: np.ndarray) -> None:
        """Command a 24-D joint target."""

    def physics_alive(self) -> bool:
        """False once physics' liveliness token has been gone for the configured time."""


@dataclass
class TurnResult:
    manifold: str
    version: int | None
    periodic: bool
    estimated_radius_cm: float
    turn_radius_cm: float  # the estimate, or beyond the border the grasp's radius
    grasp_phase_pct: float
    free_projection_radius_cm: float  # the plain 2-D projection, for comparison
    free_projection_phase_pct: float
    projection_residual: float
    grasp_contacts: dict[str, bool]
    grasp_time_s: float
    initial_turn_deg: float  # from the grasp to the first 0 %
    cycles: list[CycleResult]
    command_rate_hz: float
    command_jitter_ms: float
    command_max_gap_ms: float
    commands: int
    sim_time_s: float
    wall_time_s: float
    telemetry: str | None = None
    states_skipped: int = 0  # stale states the link passed over (it fell behind)
    closed_loop: bool = False
    net_rotation_deg: float = 0.0  # cap angle gained from the first contact to the end
    max_backward_deg: float = 0.0  # largest drop of the cap angle below its running maximum
    regrasps: int = 0
    success: bool = field(init=False)

    def __post_init__(self) -> None:
        self.success = bool(self.cycles) and all(c.turned for c in self.cycles)

    @property
    def degrees_per_cycle(self) -> list[float]:
        return [c.degrees for c in self.cycles]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["degrees_per_cycle"] = self.degrees_per_cycle
        return d


class _Telemetry:
    def __init__(self) -> None:
        self.rows: list[list] = []

    def add(
        self, stage: str, state: HandState, phase: float, radius: float, cmd: np.ndarray
    ) -> None:
        touching = state.touching()
        self.rows.append(
            [stage, state.t, phase, radius, state.cap_angle, state.cap_velocity]
            + [int(touching.get(t, False)) for t in FINGERTIPS]
            + list(state.q)
            + list(cmd)
        )

    def write(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(
                ["stage", "t", "phase", "radius_cm", "cap_angle", "cap_velocity"]
                + [f"touch_{t}" for t in FINGERTIPS]
                + [f"q_{n}" for n in JOINT_NAMES]
                + [f"cmd_{n}" for n in JOINT_NAMES]
            )
            w.writerows(self.rows)


def grasp_hold_fall(rows: list[dict]) -> tuple[float, float]:
    """(deg the cap fell below where it stood when the grasp's hold began, the hold's
    length [s]) from a turn's telemetry rows (``csv.DictReader`` of ``telemetry_path``): the
    hold is the grasp's last rows, its commanded radius standing still."""
    grasp = [r for r in rows if r["stage"] == "grasp"]
    radius = [float(r["radius_cm"]) for r in grasp]
    start = len(grasp) - 1
    while start > 0 and radius[start - 1] == radius[-1]:
        start -= 1
    caps = np.degrees([float(r["cap_angle"]) for r in grasp[start:]])
    return float(caps[0] - caps.min()), float(grasp[-1]["t"]) - float(grasp[start]["t"])


class TurnRunner:
    """``stop``: when set, the run ends at the next state with a ControllerError (shutdown);
    ``deadline`` (``time.monotonic()``): then too, when the requester has stopped waiting
    (a turn nobody waits for would hold the hand's lease for nothing). ``closed``: the
    closed loop's knobs (its defaults unless given)."""

    def __init__(
        self,
        link: HandLink,
        settings: ControllerSettings,
        stop: threading.Event | None = None,
        deadline: float | None = None,
        closed: ClosedLoopConfig | None = None,
    ) -> None:
        self.link = link
        self.settings = settings
        self.stop = stop
        self.deadline = deadline
        self.closed = closed or ClosedLoopConfig()
        self.telemetry = _Telemetry()
        self.command_times: list[float] = []
        self._clock = CommandClock(settings.rate_hz)
        self._tracker = PostureTracker(len(JOINT_NAMES), settings.track_gain, settings.track_limit)
        self._record = False
        self._force_t: float | None = None  # the last state the force limit saw
        self._freeze_anchor: dict[int, float] = {}  # frozen joint -> its last command
        self._wrist_offset: np.ndarray | None = None  # the wrist's offset, held in the grasp
        self._yield = np.zeros(len(JOINT_NAMES))  # the force limit's give in the command

    # --- the clock -------------------------------------------------------------------------
    def _state(self) -> HandState:
        deadline = time.monotonic() + self.settings.state_timeout_s
        while True:
            if self.stop is not None and self.stop.is_set():
                raise ControllerError("the controller is shutting down: turn aborted")
            if self.deadline is not None and time.monotonic() > self.deadline:
                raise ControllerError(
                    "the requester's timeout ran out: turn abandoned, the hand released"
                )
            if not self.link.physics_alive():
                raise PhysicsGone("physics disappeared (liveliness lost): stopped streaming")
            state = self.link.next_state(timeout_s=min(0.1, self.settings.physics_timeout_s / 4))
            if state is not None:
                return state
            if time.monotonic() > deadline:
                raise ControllerError(
                    f"no hand state for {self.settings.state_timeout_s} s: is physics running?"
                )

    def _command(self, state: HandState, q: np.ndarray, stage: str, phase: float, r: float) -> None:
        # within the joint ranges: physics clamps a target to them anyway (and refuses one
        # far beyond), and the force limit's give can reach past them
        q_cmd = clamp_to_ranges(
            self._tracker.command(state.t, q, np.asarray(state.q)) + self._yield
        )
        if self._record:
            self.telemetry.add(stage, state, phase, r, q_cmd)
        if self._clock.due(state.t):
            self.link.send(q_cmd)
            self.command_times.append(state.t)

    def _limit_force(self, state: HandState, desired: np.ndarray, give: bool = True) -> None:
        """A tip pressing harder than ``tip_force_limit_n`` lets its pressing offset go
        (exponentially, time constant ``force_limit_tau_s``); with ``force_yield`` its
        command gives way further, towards where the tip is, and comes back (as fast) once
        it presses less."""
        dt = 0.0 if self._force_t is None else max(0.0, state.t - self._force_t)
        self._force_t = state.t
        limit = self.closed.tip_force_limit_n
        if math.isinf(limit) or dt == 0.0:
            return
        decay = math.exp(-dt / self.closed.force_limit_tau_s)
        over = np.zeros(len(self._yield), dtype=bool)
        for tip, contact in state.contacts.items():
            if contact.touching and contact.force > limit and tip in _FINGER_JOINTS:
                self._tracker.offset[_FINGER_JOINTS[tip]] *= decay
                over[_FINGER_JOINTS[tip]] = True
        if self.closed.force_yield and give:
            # the command the tracker would give, moved towards the measured posture
            towards = np.asarray(state.q) - (desired + self._tracker.offset)
            self._yield = decay * self._yield + (1.0 - decay) * np.where(over, towards, 0.0)

    def _freeze_touching(
        self, q: np.ndarray, state: HandState, back_rad: float, frozen: dict[int, float]
    ) -> np.ndarray:
        """The grasp's command with the tips that touch the cap held where they are once it
        has gone back by ``grasp_freeze_deg``: closing on, a tip that meets an off-centre
        cap before the opposing ones (and the tracker's offset) winds it back."""
        if back_rad > np.radians(self.closed.grasp_freeze_deg):
            for tip, on in state.touching().items():
                if on and (tip != "th" or self.closed.grasp_freeze_thumb):
                    for j in _FINGER_JOINTS[tip]:
                        if j not in frozen:
                            frozen[j] = float(state.q[j])
                            self._tracker.offset[j] = 0.0
        if not frozen:
            return q
        q = np.array(q, dtype=float)
        if self.closed.grasp_freeze_follow:
            # a frozen tip that has come off the cap closes on from where it is, by the
            # command's own increments (no jump): frozen off the cap, the thumb kept the
            # grip from forming while the wrist dragged the frozen fingers round it
            touching = state.touching()
            held = {j for tip, on in touching.items() if on and tip in _FINGER_JOINTS
                    for j in _FINGER_JOINTS[tip]}  # fmt: skip
            anchors = self._freeze_anchor
            for j in frozen:
                if j not in held and j in anchors:
                    frozen[j] += q[j] - anchors[j]
                anchors[j] = float(q[j])
        for j, v in frozen.items():
            q[j] = v
            self._tracker.offset[j] = 0.0
        return q

    def _hold_wrist_offset(self) -> None:
        """With a tip frozen and the grasp closing beyond the trained radii (a small or
        off-centre cap the thumb has yet to reach), the wrist's tracking offset stands
        still from then on (``grasp_hold_wrist``): blocked by the frozen fingers on the cap,
        it grew towards its bound and pressed them round it."""
        if not self.closed.grasp_hold_wrist:
            return
        if self._wrist_offset is None:
            self._wrist_offset = self._tracker.offset[_WRIST_JOINTS].copy()
        self._tracker.offset[_WRIST_JOINTS] = self._wrist_offset

    def _unfreeze(self, q: np.ndarray, frozen: dict[int, float], held_s: float) -> np.ndarray:
        """The grip's command with the frozen joints blended onto it over
        ``grasp_unfreeze_s`` from the hold's start: let go at once, they jumped to the
        command, and the squeeze wound off-centre caps back at 50-70 deg/s."""
        span = self.closed.grasp_unfreeze_s
        if held_s >= span:
            return q
        w = max(held_s, 0.0) / span
        q = np.array(q, dtype=float)
        joints = np.fromiter(frozen, dtype=int, count=len(frozen))
        held = np.fromiter(frozen.values(), dtype=float, count=len(frozen))
        q[joints] = (1.0 - w) * held + w * q[joints]
        return q

    # --- the procedure ---------------------------------------------------------------------------
    def run(
        self,
        manifold: ManifoldView,
        *,
        name: str,
        version: int | None,
        periodic: bool,
        phase_pre: float,
        phase_contact: float,
        radius_range: tuple[float, float],
        cycles: int,
        speed: float = 1.0,
        telemetry_path: Path | None = None,
        closed_loop: bool = False,
    ) -> TurnResult:
        wall0 = time.monotonic()
        self._record = telemetry_path is not None  # per-sample rows only when asked for
        state = self._state()
        t_start = state.t
        r_lo, r_hi = radius_range
        plan = GraspPlan(
            manifold,
            q_start=np.asarray(state.q),
            phase_pre=phase_pre,
            phase_contact=phase_contact,
            r_open=r_hi + self.settings.open_beyond_cm,
            r_closed=r_lo - self.settings.close_beyond_cm,
            r_data_min=r_lo,
            r_data_max=r_hi,
            approach_s=self.settings.approach_s,
            close_s=self.settings.close_s,
        )
        # Grasp: close until thumb + finger touch, press on by squeeze_cm, hold settle_s.
        contact_since: float | None = None
        hold: tuple[np.ndarray, float, float] | None = None
        caps: list[float] = []  # cap angle of every state from the first contact on
        frozen: dict[int, float] = {}  # joint -> value held while the cap creeps back
        cap_hold: float | None = None  # the cap angle when the hold began
        hold_t0 = math.inf  # sim time the hold began
        while True:
            state = self._state()
            if caps or any(state.touching().values()):
                caps.append(float(state.cap_angle))
            t = state.t - t_start
            if hold is None:
                q, phase, r = plan.target(t)
                if t > plan.approach_s and opposing(state.touching()):
                    contact_since = state.t if contact_since is None else contact_since
                    if state.t - contact_since >= 0.02:
                        # press on as the demonstrations did: their grasp postures were
                        # recorded while squeezing a few millimetres inside the rim
                        r_hold = r - self.settings.squeeze_cm
                        hold = (plan.posture(phase, r_hold), phase, r_hold)
                        hold_t0 = state.t
                else:
                    contact_since = None
                if hold is None and t > plan.duration_s:
                    raise ControllerError(
                        "grasp failed: no thumb + finger contact with the cap after closing "
                        f"to radius {plan.r_closed:.2f} cm"
                    )
            else:
                q, phase, r = hold
            if closed_loop and caps and not (hold is not None and self.closed.grasp_unfreeze):
                q = self._freeze_touching(q, state, max(caps) - caps[-1], frozen)
            elif closed_loop and frozen:
                q = self._unfreeze(q, frozen, state.t - hold_t0)
            if closed_loop and frozen and r < r_lo:
                self._hold_wrist_offset()
            self._command(state, q, "grasp", phase, r)
            if hold is not None:
                cap_hold = caps[-1] if cap_hold is None else cap_hold
                if state.t - contact_since >= self.settings.settle_s:
                    break
                if closed_loop and cap_hold - caps[-1] > math.radians(self.closed.hold_back_deg):
                    break
        grasp_state = state
        grasp_time = state.t - t_start
        # Radius and phase: pull the physics-corrected grasp posture onto the manifold.
        # The free 2-D projection can trade time against radius (an earlier phase of a
        # larger cap looks like a later phase of a smaller one), so the radius is
        # projected at the phase commanded when contact was made, then the phase at
        # that radius.
        q_grasp = np.asarray(grasp_state.q)
        free_phase, free_radius, _ = (float(v) for v in manifold.project(q_grasp))
        grasp_phase_cmd = hold[1] if hold is not None else phase_contact
        radius = radius_at_phase(manifold, q_grasp, grasp_phase_cmd)
        phase_fit, residual_fit = manifold.project_phase(q_grasp[None, :], radius)
        phase_g, residual = float(phase_fit[0]), float(residual_fit[0])
        log.info(
            "grasp after %.2f s: radius %.2f cm, phase %.1f %% (residual %.3f); "
            "free 2-D projection: %.2f cm at %.1f %%",
            grasp_time, radius, 100 * phase_g, residual, free_radius, 100 * free_phase,
        )  # fmt: skip
        # Turn: advance time at fixed radius.
        # A projection at the border of the trained radii says only "this far or beyond":
        # then turn at the (extrapolated) radius the grasp closed at, if that lies beyond
        # (the closed loop: at most ``extrapolate_max_cm`` beyond).
        turn_radius = radius
        r_hold = hold[2] if hold is not None else radius
        if (radius <= r_lo + 1e-6 and r_hold < r_lo) or (radius >= r_hi - 1e-6 and r_hold > r_hi):
            turn_radius = r_hold
            if closed_loop:
                reach = self.closed.extrapolate_max_cm
                turn_radius = min(max(turn_radius, r_lo - reach), r_hi + reach)
        samples: list[Sample] = []
        regrasps = 0
        if closed_loop:
            # from the phase commanded at the grasp, where the hand is (the projected
            # phase can lie ahead of it: starting there jumps the posture)
            loop = ClosedLoopTurn(
                plan, manifold, phase0=phase_g, phase_commanded=grasp_phase_cmd,
                radius_cm=turn_radius,
                cycle_s=self.settings.cycle_s / speed, cycles=cycles,
                cap_best=max(caps) if caps else None, config=self.closed,
            )  # fmt: skip
            grip_offset = self._tracker.offset.copy()
            while True:
                state = self._state()
                touching = state.touching()
                q, phase, r_cmd = loop.step(state.t, np.asarray(state.q), state.cap_angle, touching)
                if loop.reset_tracking:  # the release: the grip's pressing offset goes
                    loop.reset_tracking = False
                    grip_offset = self._tracker.offset.copy()
                    self._tracker.offset[:] = 0.0
                if loop.restore_tracking:  # the next window: press as the last one did
                    loop.restore_tracking = False
                    self._tracker.offset[:] = grip_offset
                samples.append(Sample(state.t, phase, state.cap_angle, touching))
                caps.append(float(state.cap_angle))
                self._limit_force(state, q, give=loop.radius_cm >= self.closed.force_yield_min_cm)
                self._command(state, q, "turn", phase, r_cmd)
                if loop.done:
                    break
            regrasps = loop.regrasps + loop.guards  # a guard lets go and grasps anew
            if loop.estimate_cm is not None:  # the contact window's projections
                radius = loop.estimate_cm
            turn_radius = loop.radius_cm
        else:
            turn = TurnPlan(
                phase0=phase_g, radius_cm=turn_radius, cycle_s=self.settings.cycle_s / speed
            )
            cycle = CycleTable(plan, turn_radius)
            t_turn = state.t
            t_end = turn.end_time(cycles)
            while True:
                state = self._state()
                t = state.t - t_turn
                phase = turn.phase_at(t)
                q = cycle(phase)
                samples.append(Sample(state.t, phase, state.cap_angle, state.touching()))
                caps.append(float(state.cap_angle))
                self._command(state, q, "turn", phase, turn_radius)
                if t >= t_end:
                    break
        results = analyse_cycles(samples)
        net, backward = net_and_backward(caps)
        first_full = next((i for i, s in enumerate(samples) if s.phase >= int(phase_g) + 1), 0)
        initial = float(np.degrees(samples[first_full].cap_angle - samples[0].cap_angle))
        rates = rate_stats(self.command_times)
        telemetry = None
        if telemetry_path is not None:
            self.telemetry.write(telemetry_path)
            telemetry = str(telemetry_path)
        return TurnResult(
            manifold=name,
            version=version,
            periodic=periodic,
            estimated_radius_cm=float(radius),
            turn_radius_cm=float(turn_radius),
            grasp_phase_pct=float(100 * (phase_g % 1.0)),
            free_projection_radius_cm=free_radius,
            free_projection_phase_pct=100 * free_phase,
            projection_residual=float(residual),
            grasp_contacts=grasp_state.touching(),
            grasp_time_s=float(grasp_time),
            initial_turn_deg=initial,
            cycles=results,
            command_rate_hz=rates.rate_hz,
            command_jitter_ms=rates.jitter_ms,
            command_max_gap_ms=rates.max_gap_ms,
            commands=rates.commands,
            sim_time_s=float(state.t - t_start),
            wall_time_s=time.monotonic() - wall0,
            telemetry=telemetry,
            closed_loop=closed_loop,
            net_rotation_deg=net,
            max_backward_deg=backward,
            regrasps=regrasps,
        )


def net_and_backward(caps: list[float]) -> tuple[float, float]:
    """(net rotation, largest backward motion) [deg] of a cap-angle series [rad]: the
    last angle minus the first, and the largest drop below the running maximum."""
    if not caps:
        return 0.0, 0.0
    a = np.degrees(np.asarray(caps))
    return float(a[-1] - a[0]), float((np.maximum.accumulate(a) - a).max())
