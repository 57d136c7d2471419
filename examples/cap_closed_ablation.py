"""Closed-loop cap-turning trials in process with ``ClosedLoopConfig`` overrides, for
tuning on seeds apart from the reported ones (docs/controller.md, "Closed loop").

    python examples/cap_closed_ablation.py --seed 0 --trials 40 \\
        --dataset data/demos.npz --config '{"release_ik": false, "reestimate": true}'

The manifolds come from the store (``<manifold>-structured``, as ``manifolds evaluate``
loads them); prints every failed trial and the tally.
"""

from __future__ import annotations

import argparse
import json

from services.controller import cap, closed_loop, evaluate_cap
from shared.dataset import Dataset


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=40)
    p.add_argument("--perturb", default="default")
    p.add_argument("--dataset", default=evaluate_cap.DEFAULT_DATASET)
    p.add_argument("--manifold", default=evaluate_cap.DEFAULT_MANIFOLD)
    p.add_argument("--config", default="{}", help="ClosedLoopConfig fields as JSON")
    args = p.parse_args()
    config = closed_loop.ClosedLoopConfig(**json.loads(args.config))
    manifolds, _ = evaluate_cap.load_manifolds(args.manifold, ["structured-closed"])
    demo = cap.demonstrated_degrees(Dataset.load(args.dataset))
    settings = cap.TrialSettings(perturb=args.perturb, cycles=3, demonstrated=demo)
    backend = cap.InProcess(manifolds, closed=config)  # the grasp's knobs too
    trials = [cap.run_trial(backend, s, "structured-closed", settings)
              for s in range(args.seed, args.seed + args.trials)]  # fmt: skip
    for t in trials:
        if not t.success:
            print(f"seed {t.seed} r={t.scene['cap_radius_cm']:.2f} est={t.estimated_radius_cm} "
                  f"net={t.net_rotation_deg:.1f}/{t.needed_deg:.1f} back={t.max_backward_deg:.1f} "
                  f"bottle=({t.scene['bottle_x_mm']:+.1f}, {t.scene['bottle_y_mm']:+.1f}) mm")  # fmt: skip
    print(json.dumps(evaluate_cap.summarise(trials)))


if __name__ == "__main__":
    main()
