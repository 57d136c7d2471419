"""Physics messages: hand state, scene reset, info, render and lockstep step."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from shared.hand_model import FINGERTIPS
from shared.messages.core import FiniteFloat, Joints, Message


# --- physics ------------------------------------------------------------------------
class FingertipContact(Message):
    touching: bool
    force: FiniteFloat = Field(ge=0.0, description="normal force on the cap [N]")


class HandState(Message):
    """Published on ``mm/hand/<hand>/state`` (JSON) at the state rate."""

    t: FiniteFloat = Field(description="simulation time [s]")
    q: Joints = Field(description="24 joint angles [rad], JOINT_NAMES order")
    cap_angle: FiniteFloat = Field(description="cap angle [rad], unwrapped")
    cap_velocity: FiniteFloat = Field(description="cap angular velocity [rad/s]")
    contacts: dict[Literal["ff", "mf", "rf", "lf", "th"], FingertipContact]

    def touching(self) -> dict[str, bool]:
        return {tip: self.contacts[tip].touching for tip in FINGERTIPS if tip in self.contacts}
