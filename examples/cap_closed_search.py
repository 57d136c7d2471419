"""A seeded random search over ``ClosedLoopConfig`` fields, in process, on tuning seeds
apart from the reported ones (docs/controller.md, "Eighth round").

    python examples/cap_closed_search.py --space '{"lift_lead": [0.03, 0.05], ...}' \\
        --draws 16 --draw-seed 2026 --seed 0 --trials 120 --workers 2 \\
        --manifold rec11 --dataset rec11.npz

Each draw picks one value per field (``random.Random(--draw-seed)``, fields in the order
given); every draw's trials run as ``examples/cap_closed_ablation.py`` runs them. Prints a
line per draw as it ends (successes, the config as JSON, the failed seeds), then the
defaults' tally for comparison and the best draws.
"""

from __future__ import annotations

import argparse
import json
import random
import sys

from services.controller import cap, closed_loop, evaluate_cap
from shared.dataset import Dataset
from shared.errors import InputError


def draw_configs(space: dict[str, list], draws: int, seed: int) -> list[dict]:
    """``draws`` combinations, one value of each field's list each."""
    rng = random.Random(seed)
    return [{k: rng.choice(v) for k, v in space.items()} for _ in range(draws)]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--space", required=True, help="JSON: field -> list of values")
    p.add_argument("--draws", type=int, default=16)
    p.add_argument("--draw-seed", type=int, default=0)
    p.add_argument("--seed", type=int, default=0, help="first trial seed")
    p.add_argument("--trials", type=int, default=120)
    p.add_argument("--perturb", default="default")
    p.add_argument("--dataset", default=evaluate_cap.DEFAULT_DATASET)
    p.add_argument("--manifold", default=evaluate_cap.DEFAULT_MANIFOLD)
    p.add_argument("--workers", type=int, default=1, help="trials on N processes (1)")
    args = p.parse_args()
    if args.draws < 1 or args.trials < 1:
        p.error("--draws and --trials must be at least 1")
    try:
        space = json.loads(args.space)
    except json.JSONDecodeError as exc:
        p.error(f"--space is not JSON: {exc}")
    if not isinstance(space, dict) or not all(isinstance(v, list) and v for v in space.values()):
        p.error("--space must map each field to a non-empty list of values")
    for name, values in space.items():
        for value in values:  # each value on its own: a bad one is named before any trial
            try:
                closed_loop.config_from_json(json.dumps({name: value}))
            except InputError as exc:
                p.error(f"--space: {exc}")
    manifolds, _ = evaluate_cap.load_manifolds(args.manifold, ["structured-closed"])
    demo = cap.demonstrated_degrees(Dataset.load(args.dataset))
    settings = cap.TrialSettings(perturb=args.perturb, cycles=3, demonstrated=demo)
    seeds = list(range(args.seed, args.seed + args.trials))

    def tally(config: dict) -> tuple[int, list[int]]:
        run = evaluate_cap.evaluate_inprocess(
            manifolds, ["structured-closed"], seeds, settings, workers=args.workers,
            closed=closed_loop.config_from_json(json.dumps(config)),
        )  # fmt: skip
        trials = run.results["structured-closed"]
        return sum(t.success for t in trials), [t.seed for t in trials if not t.success]

    results = []
    for i, config in enumerate(draw_configs(space, args.draws, args.draw_seed)):
        k, failed = tally(config)
        results.append((k, config))
        print(f"draw {i + 1}/{args.draws}: {k}/{len(seeds)} {json.dumps(config)} "
              f"failed: {' '.join(map(str, failed))}", flush=True)  # fmt: skip
    k0, failed0 = tally({})
    print(f"defaults: {k0}/{len(seeds)} failed: {' '.join(map(str, failed0))}")
    best = max(k for k, _ in results)
    for k, config in results:
        if k == best:
            print(f"best: {k}/{len(seeds)} {json.dumps(config)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
