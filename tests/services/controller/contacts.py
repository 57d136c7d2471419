"""Which fingertips touch the cap, as the hand state reports it, for the closed loop's tests."""

from __future__ import annotations

from shared.hand_model import FINGERTIPS


def touching(*tips: str) -> dict[str, bool]:
    """Every fingertip -> whether it is one of ``tips``."""
    unknown = set(tips) - set(FINGERTIPS)
    if unknown:
        raise ValueError(f"unknown fingertips {sorted(unknown)}; one of {FINGERTIPS}")
    return {tip: tip in tips for tip in FINGERTIPS}
