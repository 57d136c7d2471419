"""One closed-loop cap-turning trial in process, state by state: what the diagnoses in
docs/controller.md ("Closed loop") were read from.

    python examples/cap_closed_trace.py --seed 84 --manifold rec0 [--config '{...}'] \\
        [--from 4.9 --to 5.2] [--every 2]

The manifold comes from the store (``<manifold>-structured``, as ``manifolds evaluate``
loads it); the scene is ``draw_perturbation(seed, --perturb)``, the trial's. Prints the
scene, then per state: sim time, stage (grasp / turn), the commanded phase and radius, the
cap angle and velocity, and each fingertip's normal force (0: not touching); then the
grasp's hold (how far the cap fell in it, how long it lasted), every lift-off's fall, and
the trial's net rotation and largest backward motion.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import tempfile
from pathlib import Path

import numpy as np

from services.controller import closed_loop, evaluate_cap
from services.controller.grasp_phases import find_grasp_phases
from services.controller.local import LocalHandLink
from services.controller.runner import TurnRunner, grasp_hold_fall
from services.controller.settings import ControllerSettings
from shared import scene as sc
from shared.errors import InputError
from shared.hand_model import FINGERTIPS
from shared.tasks.cap_turning import draw_perturbation


class _Recording(LocalHandLink):
    """The in-process link, keeping every state it hands out."""

    def __init__(self, params: sc.SceneParams) -> None:
        super().__init__(params)
        self.states: list = []

    def next_state(self, timeout_s: float):
        state = super().next_state(timeout_s)
        if state is not None:
            self.states.append(state)
        return state


def _lift_off_falls(rows: list[dict], window: int = 60) -> list[float]:
    """The cap's fall [deg] in the ``window`` states after each lift-off (the turn's phase
    standing still after it moved, late in a cycle)."""
    turn = [r for r in rows if r["stage"] == "turn"]
    phase = np.array([float(r["phase"]) for r in turn])
    caps = np.degrees([float(r["cap_angle"]) for r in turn])
    falls = []
    for i in range(2, len(turn) - 1):
        still, moved = phase[i] == phase[i - 1], phase[i - 1] != phase[i - 2]
        if still and moved and 0.5 < phase[i] % 1.0 < 0.75:
            falls.append(float(caps[i] - caps[i : i + window].min()))
    return falls


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, required=True)
    p.add_argument("--perturb", default="default")
    p.add_argument("--manifold", default=evaluate_cap.DEFAULT_MANIFOLD)
    p.add_argument("--config", default="{}", help="ClosedLoopConfig fields as JSON")
    p.add_argument("--cycles", type=int, default=3)
    p.add_argument("--from", dest="t_from", type=float, default=0.0, help="first sim time [s]")
    p.add_argument("--to", dest="t_to", type=float, default=math.inf, help="last sim time [s]")
    p.add_argument("--every", type=int, default=1, help="print every n-th state")
    args = p.parse_args()
    try:
        config = closed_loop.config_from_json(args.config)
    except InputError as exc:
        p.error(f"--config: {exc}")
    manifolds, _ = evaluate_cap.load_manifolds(args.manifold, ["structured-closed"])
    manifold = manifolds["structured"]
    scene = draw_perturbation(args.seed, args.perturb)
    print(json.dumps(scene))
    link = _Recording(sc.SceneParams(**scene))
    phases = find_grasp_phases(manifold)
    with tempfile.TemporaryDirectory() as tmp:
        telemetry = Path(tmp) / "turn.csv"
        result = TurnRunner(link, ControllerSettings(), closed=config).run(
            manifold, name="structured", version=None, periodic=manifold.is_periodic,
            phase_pre=phases.pre, phase_contact=phases.contact,
            radius_range=manifold.radius_range, cycles=args.cycles, closed_loop=True,
            telemetry_path=telemetry,
        )  # fmt: skip
        with telemetry.open() as f:
            rows = list(csv.DictReader(f))
    # the telemetry has a row per state the runner commanded on, in the same order
    forces = {s.t: s.contacts for s in link.states}
    print("t [s]  stage  phase  r_cmd [cm]  cap [deg]  cap [deg/s]  " +
          "  ".join(f"{tip} [N]" for tip in FINGERTIPS))  # fmt: skip
    for i, row in enumerate(rows):
        t = float(row["t"])
        if not args.t_from <= t <= args.t_to or i % args.every:
            continue
        contacts = forces.get(t, {})
        f = "  ".join(f"{contacts[k].force if k in contacts else 0.0:5.1f}" for k in FINGERTIPS)
        print(f"{t:6.3f}  {row['stage']:5}  {float(row['phase']):6.3f}  "
              f"{float(row['radius_cm']):5.2f}  {math.degrees(float(row['cap_angle'])):8.2f}  "
              f"{math.degrees(float(row['cap_velocity'])):6.0f}  {f}")  # fmt: skip
    fall, held = grasp_hold_fall(rows)
    print(f"grasp's hold: the cap fell {fall:.2f} deg in {held:.3f} s")
    print(
        "lift-offs, the cap's fall [deg]: " + ", ".join(f"{x:.2f}" for x in _lift_off_falls(rows))
    )
    print(f"estimated radius {result.estimated_radius_cm:.2f} cm "
          f"(true {scene['cap_radius_cm']:.2f}); net {result.net_rotation_deg:.1f} deg, "
          f"largest backward {result.max_backward_deg:.1f} deg")  # fmt: skip


if __name__ == "__main__":
    main()
