"""What a demo run does: the full run (``make demo``) or the ``--quick`` one (CI)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

from shared.messages.trainer import METHODS
from shared.tasks.cap_turning import DEFAULT_RADII_CM, TURN_RADII_CM

FIG5_RADII = (2.0, 2.75)  # the paper's Fig. 5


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
    methods: tuple[str, ...] = METHODS
    router_port: int | None = None
    store_port: int | None = None
    timeout_s: float = 90.0  # per child, to be alive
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
            )
            base.update({k: v for k, v in kw.items() if v is not None})
            return cls(quick=True, **base)
        return cls(**{k: v for k, v in kw.items() if v is not None})

    @property
    def data_dir(self) -> Path:
        return self.out / "data"

    def describe(self) -> dict:
        d = asdict(self)
        d["out"] = str(self.out)
        return d
