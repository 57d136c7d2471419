"""Datasource messages: the record request/reply and the recorded demonstrations.

A recorded sequence travels on ``mm/demos/<task>/<sequence-id>`` as
:class:`DemonstrationMessage` (the trainer's schema, field names as in
:class:`shared.dataset.Demonstration`); after the last one ``mm/demos/<task>/done``
carries :class:`DemosDone`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field, model_validator

from shared.keys import DEFAULT_TASK
from shared.messages.core import FiniteFloat, KeyChunk, Message, Request
from shared.messages.trainer import DemonstrationMessage
from shared.tasks.cap_turning import DEFAULT_RADII_CM, DEMONSTRATOR_RADIUS_RANGE_CM

Radius = Annotated[
    FiniteFloat,
    Field(ge=DEMONSTRATOR_RADIUS_RANGE_CM[0], le=DEMONSTRATOR_RADIUS_RANGE_CM[1]),
]


class RecordRequest(Request):
    """Query payload of ``mm/datasource/record`` (empty payload = all defaults).

    The reply (:class:`RecordReply`) comes when the recording is finished; use
    a query timeout of about 5 s per sequence.
    """

    radii_cm: Annotated[list[Radius], Field(min_length=1, max_length=20)] = Field(
        default_factory=lambda: list(DEFAULT_RADII_CM)
    )
    sequences: Annotated[int, Field(ge=1, le=50)] = Field(
        default=5, description="sequences per radius"
    )
    seed: Annotated[int, Field(ge=0, le=2**31 - 1)] = 0
    task: KeyChunk = DEFAULT_TASK
    out: str | None = Field(default=None, description="also write the dataset file here (.npz)")
    source: Literal["scripted", "mcap", "dapg"] = Field(
        default="scripted",
        description="scripted: the demonstrator drives physics; mcap: import the `mcap` files "
        "(sensor_msgs/JointState, Shadow names; no physics needed); dapg: import the task's "
        "vendored DAPG demonstrations (task door-opening)",
    )
    dapg: str | None = Field(
        default=None,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9._-]*\.(pickle|pkl|npz)$",
        max_length=128,
        description="with source dapg: a file of the task's vendored demonstrations folder "
        "(a name, not a path; default door-v0-human-demos.npz)",
    )
    replay: bool = Field(
        default=False,
        description="with source dapg: replay each demonstration's actions through physics "
        "(hand `hand`) and keep the physics-corrected postures",
    )
    hand: KeyChunk | None = Field(
        default=None, description="with replay: the physics to replay through (a door physics)"
    )
    mcap: Annotated[list[str], Field(max_length=100)] = Field(
        default_factory=list, description="with source mcap: MCAP files readable by the datasource"
    )
    mcap_radius_cm: Annotated[list[Radius], Field(max_length=100)] = Field(
        default_factory=list,
        description="with source mcap, for files that do not say their radius: one for all "
        "files or one per file",
    )
    samples: Annotated[int, Field(ge=2, le=10_000)] = Field(
        default=40, description="with source mcap: postures per imported topic"
    )

    @model_validator(mode="after")
    def _source_fields(self) -> RecordRequest:
        if self.source == "mcap" and not self.mcap:
            raise ValueError("source mcap needs the mcap files")
        if self.source == "scripted" and (self.mcap or self.mcap_radius_cm):
            raise ValueError("mcap and mcap_radius_cm need source mcap")
        if (self.dapg or self.replay or self.hand) and self.source != "dapg":
            raise ValueError("dapg, replay and hand need source dapg")
        if self.replay and not self.hand:
            raise ValueError("replay needs hand: the physics (of the task) to replay through")
        if len(self.mcap_radius_cm) not in (0, 1, len(self.mcap)):
            raise ValueError(f"mcap_radius_cm: one radius or one per file ({len(self.mcap)})")
        return self


class RadiusSummary(Message):
    radius_cm: FiniteFloat
    sequences: int
    postures: int
    turned_deg_min: FiniteFloat
    turned_deg_mean: FiniteFloat
    attempts: int = Field(description="demonstrations tried (failed ones are redone)")


class DemosDone(Message):
    """Published on ``mm/demos/<task>/done`` after the last sequence of a recording."""

    task: str
    sequence_ids: list[int]
    seed: int | None
    demonstrator_version: str
    summary: list[RadiusSummary]
    out: str | None = None


class RecordReply(DemosDone):
    """Reply of ``mm/datasource/record``: the same as the completion message."""

    record_time_s: FiniteFloat


__all__ = [
    "DemonstrationMessage",
    "DemosDone",
    "RadiusSummary",
    "RecordReply",
    "RecordRequest",
]
