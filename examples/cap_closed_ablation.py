"""Closed-loop cap-turning trials in process with ``ClosedLoopConfig`` overrides, for
tuning on seeds apart from the reported ones (docs/controller.md, "Closed loop").

    python examples/cap_closed_ablation.py --seed 0 --trials 40 [--workers 2] \\
        --dataset data/demos.npz --config '{"release_ik": false, "reestimate": true}'

The manifolds come from the store (``<manifold>-structured``, as ``manifolds evaluate``
loads them); prints every failed trial and the tally. ``--workers N``: the trials on N
processes (the same outcomes). ``--offsets``: also the bottle offset the closed loop
localised at the grasp against the scene's, per trial, and the RMS error (in this
process: one worker).
"""

from __future__ import annotations

import argparse
import functools
import json

import numpy as np

from services.controller import cap, closed_loop, evaluate_cap, runner
from shared.dataset import Dataset
from shared.errors import InputError
from shared.scene import CAP_CENTRE


class _NotingCentre(closed_loop.ClosedLoopTurn):
    """The closed loop, noting the cap centre it localised at its first state."""

    centres: list[np.ndarray | None] = []

    def step(self, t, q, cap_angle, touching):
        first = self._t is None
        out = super().step(t, q, cap_angle, touching)
        if first:
            localised = self._shift_q is not None
            type(self).centres.append(self.centre.copy() if localised else None)
        return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=40)
    p.add_argument("--perturb", default="default")
    p.add_argument("--dataset", default=evaluate_cap.DEFAULT_DATASET)
    p.add_argument("--manifold", default=evaluate_cap.DEFAULT_MANIFOLD)
    p.add_argument("--config", default="{}", help="ClosedLoopConfig fields as JSON")
    p.add_argument("--workers", type=int, default=1, help="trials on N processes (1)")
    p.add_argument("--offsets", action="store_true", help="the localised bottle offsets too")
    args = p.parse_args()
    if args.offsets and args.workers != 1:
        p.error("--offsets notes the centres in this process: use --workers 1")
    try:
        config = closed_loop.config_from_json(args.config)
    except InputError as exc:
        p.error(f"--config: {exc}")
    if args.offsets:
        runner.ClosedLoopTurn = functools.partial(_NotingCentre, config=config)
    manifolds, _ = evaluate_cap.load_manifolds(args.manifold, ["structured-closed"])
    demo = cap.demonstrated_degrees(Dataset.load(args.dataset))
    settings = cap.TrialSettings(perturb=args.perturb, cycles=3, demonstrated=demo)
    seeds = list(range(args.seed, args.seed + args.trials))
    run = evaluate_cap.evaluate_inprocess(manifolds, ["structured-closed"], seeds, settings,
                                          workers=args.workers, closed=config)  # fmt: skip
    trials = run.results["structured-closed"]
    for t in trials:
        if not t.success:
            print(f"seed {t.seed} r={t.scene['cap_radius_cm']:.2f} est={t.estimated_radius_cm} "
                  f"net={t.net_rotation_deg:.1f}/{t.needed_deg:.1f} back={t.max_backward_deg:.1f} "
                  f"bottle=({t.scene['bottle_x_mm']:+.1f}, {t.scene['bottle_y_mm']:+.1f}) mm")  # fmt: skip
    if args.offsets:
        errors = []
        for t, centre in zip(trials, _NotingCentre.centres, strict=True):
            truth = np.array([t.scene["bottle_x_mm"], t.scene["bottle_y_mm"]])
            if centre is None:
                print(f"seed {t.seed}: not localised (r={t.scene['cap_radius_cm']:.2f})")
                continue
            found = 1000.0 * (centre[:2] - CAP_CENTRE[:2])
            errors.append(found - truth)
            print(f"seed {t.seed}: bottle ({truth[0]:+.1f}, {truth[1]:+.1f}) mm, "
                  f"localised ({found[0]:+.1f}, {found[1]:+.1f}) mm")  # fmt: skip
        if errors:
            rms = np.sqrt(np.mean(np.square(errors), axis=0))
            print(f"localised {len(errors)}/{len(trials)}: RMS error x {rms[0]:.2f} mm, "
                  f"y {rms[1]:.2f} mm")  # fmt: skip
    print(json.dumps(evaluate_cap.summarise(trials)))


if __name__ == "__main__":
    main()
