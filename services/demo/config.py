"""What a demo run does: the full run (``make demo``) or the ``--quick`` one (CI)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import get_args

from shared.messages.physics import Clock
from shared.messages.trainer import METHODS
from shared.tasks.cap_turning import DEFAULT_RADII_CM, TURN_RADII_CM
from shared.tasks.cap_turning import TASK as CAP_TASK
from shared.tasks.door_opening import TASK as DOOR_TASK

FIG5_RADII = (2.0, 2.75)  # the paper's Fig. 5
TURN_CLOCKS: tuple[str, ...] = get_args(Clock)  # the physics service's clocks


@dataclass
class DemoConfig:
    out: Path = Path("report")
    quick: bool = False
    fresh: bool = False
    radii: tuple[float, ...] = DEFAULT_RADII_CM
    sequences: int = 5
    seed: int = 0
    turn_radii: tuple[float, ...] = TURN_RADII_CM
    cycles: int = 3
    playback_cycles: int = 2
    physics_speed: float = 4.0
    #: the turns' physics clock: "realtime" (at physics_speed, the controller racing the
    #: simulation as on a robot) or "lockstep" (each state one step request: the same turns
    #: whatever the load; --quick's default, so CI checks every turn exactly)
    turn_clock: Clock = "realtime"
    methods: tuple[str, ...] = METHODS
    #: an authenticated, access-controlled bus (shared.bus_access; like `manifolds up --secure`)
    secure: bool = False
    router_port: int | None = None
    store_port: int | None = None
    timeout_s: float = 90.0  # per child, to be alive
    #: the tasks run: cap turning (the paper's, always) and door opening (DAPG's human data)
    tasks: tuple[str, ...] = (CAP_TASK, DOOR_TASK)
    door_trials: int = 50  # seeded episodes per method
    door_seed: int = 1000
    cap_trials: int = 10  # randomised cap-turning trials per method (manifolds evaluate)
    cap_seed: int = 1000
    cap_perturb: str = "default"
    #: real-time physics + controller pairs (hands rh, rh1, ...) that share the turns. One
    #: on two cores: two halved the turn stage (53 -> 33 s, cap task alone) but beside the
    #: door and the trials starved the real-time controllers (net turning down by a third
    #: at some radii; a quick run's structured turn failed in 2 of 3) and made the full
    #: run slower (146 against 135 s); for machines with cores to spare
    turn_pairs: int = 1
    extra: dict = field(default_factory=dict)

    @classmethod
    def make(cls, *, quick: bool = False, **kw) -> DemoConfig:
        if quick:
            base = dict(
                radii=(2.0, 2.5, 3.0),
                sequences=3,
                turn_radii=(2.0, 2.75, 3.0),
                cycles=2,
                playback_cycles=1,
                tasks=(CAP_TASK,),
                door_trials=10,
                cap_trials=2,
                turn_clock="lockstep",
            )
            base.update({k: v for k, v in kw.items() if v is not None})
            return cls(quick=True, **base)
        return cls(**{k: v for k, v in kw.items() if v is not None})

    def __post_init__(self) -> None:
        if not 0 <= self.cap_trials <= 1000:
            raise ValueError(f"cap trials must be within 0..1000, got {self.cap_trials}")
        if not 1 <= self.door_trials <= 10_000:
            raise ValueError(f"door trials must be within 1..10000, got {self.door_trials}")
        if self.turn_clock not in TURN_CLOCKS:
            raise ValueError(
                f"turn clock must be one of {', '.join(TURN_CLOCKS)}, got {self.turn_clock!r}"
            )
        if not 1 <= self.turn_pairs <= 8:
            raise ValueError(f"turn pairs must be within 1..8, got {self.turn_pairs}")
        self.tasks = tuple(dict.fromkeys(self.tasks))
        unknown = set(self.tasks) - {CAP_TASK, DOOR_TASK}
        if unknown:
            raise ValueError(f"unknown tasks {sorted(unknown)}; tasks: {CAP_TASK}, {DOOR_TASK}")
        if CAP_TASK not in self.tasks:
            # the report is built around the paper's task; the door adds a section to it
            raise ValueError(f"the demo always runs {CAP_TASK}; add {DOOR_TASK} to it")

    @property
    def data_dir(self) -> Path:
        return self.out / "data"

    def describe(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        return d
