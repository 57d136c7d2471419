"""Store messages: announcements of new manifold versions."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

from shared.messages.core import Message


class ManifoldAnnouncement(Message):
    """Published on ``mm/store/manifolds/<name>`` when the store has a new version."""

    name: str
    version: Annotated[int, Field(ge=1)]
    task: str
    method: str
