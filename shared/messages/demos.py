"""Datasource messages: the record request/reply and the recorded demonstrations.

A recorded sequence travels on ``mm/demos/<task>/<sequence-id>`` as
:class:`DemoSequence` (the trainer's schema, field names as in
:class:`shared.dataset.Sequence`); after the last one ``mm/demos/<task>/done``
carries :class:`DemosDone`.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

from shared.messages.core import FiniteFloat, Message, Request
from shared.messages.trainer import DemoSequence

RADIUS_RANGE_CM = (1.5, 4.0)  # what the scripted demonstrator turns (tested)
DEFAULT_RADII_CM = (1.5, 2.0, 2.5, 3.0, 3.5)
TaskName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_.\-]+$")]
Radius = Annotated[FiniteFloat, Field(ge=RADIUS_RANGE_CM[0], le=RADIUS_RANGE_CM[1])]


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
    task: TaskName = "cap-turning"
    out: str | None = Field(default=None, description="also write the dataset file here (.npz)")
    source: Literal["scripted"] = "scripted"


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
    "DEFAULT_RADII_CM",
    "RADIUS_RANGE_CM",
    "DemoSequence",
    "DemosDone",
    "RadiusSummary",
    "RecordReply",
    "RecordRequest",
]
