"""What ``manifolds up`` answers on ``mm/up/status``: the children it supervises."""

from __future__ import annotations

from pydantic import Field

from shared.messages.core import Message, Request


class ChildStatus(Message):
    name: str
    service: str | None = Field(description="liveliness service name; null for the router")
    instance: str
    pid: int | None
    alive: bool
    restarts: int = Field(ge=0, description="restarts since `manifolds up` started it")
    last_exit_code: int | None = Field(description="exit code of its last death (-9: SIGKILL)")


class UpStatusRequest(Request):
    """No fields: an empty payload or ``{}``."""


class UpStatus(Message):
    children: list[ChildStatus]
