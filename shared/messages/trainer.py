"""Trainer messages: the train request and reply, progress, and incoming demonstrations."""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from shared.keys import DEFAULT_TASK
from shared.messages.core import (
    FiniteFloat,
    KeyChunk,
    ManifoldName,
    Message,
    MessageError,
    Posture,
    Request,
)

if TYPE_CHECKING:
    from shared.dataset import Demonstration

#: the manifold constructions (shared.construction)
METHODS = ("paper", "structured")
Method = Literal[METHODS]
MAX_DEMO_POSTURES = 10_000


class TrainRequest(Request):
    """Query payload of ``mm/trainer/train``.

    Without ``dataset`` the trainer uses the sequences it collected from
    ``mm/demos/<task>/<sequence-id>``.
    """

    name: ManifoldName = Field(description="store name of the manifold")
    method: Method = "paper"
    dataset: str | None = Field(
        default=None,
        min_length=1,
        description="path of a dataset file (.npz) readable by the trainer",
    )
    task: KeyChunk = DEFAULT_TASK
    evaluate: bool = Field(default=True, description="run the evaluation (LOO, LORO, ...)")
    upload: bool = Field(default=True, description="store the manifold (if the trainer may upload)")
    practice: Annotated[int, Field(ge=0, le=10_000)] | None = Field(
        default=None,
        description="tasks learned from vendored demonstrations (door-opening): practice "
        "episodes on env seeds 0..N-1 (default: the task's, 100)",
    )


class TrainReply(Message):
    """Reply of ``mm/trainer/train`` once the manifold is built (and stored)."""

    name: str
    version: int | None = Field(description="store version; None if not uploaded")
    method: Method
    task: str
    uploaded: bool
    n_sequences: int
    n_samples: int
    radii_cm: list[FiniteFloat]
    parameters: list[str] = Field(
        default_factory=list, description="what latent dims 1..k mean (radius_cm; door_x ...)"
    )
    train_time_s: FiniteFloat
    metrics: dict[str, FiniteFloat] = Field(description="the evaluation, as stored")


class TrainProgress(Message):
    """Published on ``mm/trainer/progress`` while a job runs (at most a few per second)."""

    job: str = Field(description="job id (the manifold name and a counter)")
    stage: str = Field(
        description="load | validate | construct | evaluate | upload | done | failed"
    )
    fraction: Annotated[FiniteFloat, Field(ge=0.0, le=1.0)]
    message: str = ""


class DemonstrationMessage(Message):
    """One recorded demonstration as the trainer accepts it on ``mm/demos/<task>/<id>``.

    Field names follow :class:`shared.dataset.Demonstration`; the datasource publishes it
    (re-exported by ``shared.messages.demos``). Without ``time_s`` the trainer assumes
    20 Hz; without ``cap_angle``, zeros.
    """

    max_bytes = 8 << 20  # MAX_DEMO_POSTURES imported postures of 24 (~5 MB) with room to spare

    sequence_id: Annotated[int, Field(ge=0)]
    radius_cm: Annotated[FiniteFloat, Field(gt=0.0, le=100.0)] | None = Field(
        default=None, description="cap turning's parameter (required for that task)"
    )
    postures: Annotated[list[Posture], Field(min_length=2, max_length=MAX_DEMO_POSTURES)] = Field(
        description="the task's joints per sample [rad] (24 cap turning, 28 door opening)"
    )
    time_s: (
        Annotated[list[FiniteFloat], Field(min_length=2, max_length=MAX_DEMO_POSTURES)] | None
    ) = None
    cap_angle: (
        Annotated[list[FiniteFloat], Field(min_length=2, max_length=MAX_DEMO_POSTURES)] | None
    ) = None
    seed: int = 0
    source: str = "demo"
    params: Annotated[dict[KeyChunk, FiniteFloat], Field(max_length=16)] = Field(
        default_factory=dict,
        description="the task's parameters by name (door opening: door_x, door_y, door_z [m])",
    )
    signals: Annotated[
        dict[KeyChunk, Annotated[list[FiniteFloat], Field(max_length=MAX_DEMO_POSTURES)]],
        Field(max_length=16),
    ] = Field(
        default_factory=dict,
        description="per-sample task signals (door opening: hinge, latch [rad])",
    )

    @model_validator(mode="after")
    def _same_lengths(self) -> DemonstrationMessage:
        n = len(self.postures)
        if len({len(q) for q in self.postures}) != 1:
            raise ValueError("postures: every posture must have the same length")
        for name, values in (("time_s", self.time_s), ("cap_angle", self.cap_angle),
                             *((f"signals.{k}", v) for k, v in self.signals.items())):  # fmt: skip
            if values is not None and len(values) != n:
                raise ValueError(f"{name}: {len(values)} values for {n} postures")
        return self

    @classmethod
    def from_demonstration(cls, seq: Demonstration) -> DemonstrationMessage:
        """The message for a recorded :class:`shared.dataset.Demonstration`."""
        return cls(
            sequence_id=seq.sequence_id,
            radius_cm=seq.radius_cm,
            postures=seq.postures.tolist(),
            time_s=seq.time_s.tolist(),
            cap_angle=seq.cap_angle.tolist(),
            seed=seq.seed,
            source=seq.source,
        )

    def to_demonstration(self) -> Demonstration:
        """The :class:`shared.dataset.Demonstration` (raises MessageError where it is invalid)."""
        from shared.dataset import DatasetError, Demonstration

        if self.radius_cm is None:
            raise MessageError("radius_cm: required for a cap-turning demonstration")
        n = len(self.postures)
        try:
            return Demonstration(
                sequence_id=self.sequence_id,
                radius_cm=self.radius_cm,
                postures=np.asarray(self.postures, dtype=np.float64),
                time_s=np.asarray(self.time_s if self.time_s is not None else np.arange(n) * 0.05),
                cap_angle=np.asarray(self.cap_angle if self.cap_angle is not None else np.zeros(n)),
                seed=self.seed,
                source=self.source,
            )
        except DatasetError as exc:
            raise MessageError(str(exc)) from None
