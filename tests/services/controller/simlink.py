"""The in-process HandLink, plus a switch to make physics vanish (the fault tests)."""

from __future__ import annotations

from services.controller.local import LocalHandLink


class SimLink(LocalHandLink):
    def __init__(self, cap_radius_cm: float, steps_per_state: int = 2, seed: int = 0) -> None:
        super().__init__(cap_radius_cm, steps_per_state, seed)
        self.alive = True
        self.stop_after_t: float | None = None  # simulate physics vanishing

    def next_state(self, timeout_s: float):
        if self.stop_after_t is not None and self.sim.time >= self.stop_after_t:
            self.alive = False
            return None
        return super().next_state(timeout_s)

    def physics_alive(self) -> bool:
        return self.alive
