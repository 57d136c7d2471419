"""RSS of one process over resets to new scenes (random radii: the scene cache misses).

    .venv/bin/python examples/reset_memory.py [--resets 200] [--no-trim]

Resets run 25 at a time from a fresh thread each, as the physics service's query
threads do; ``--no-trim`` switches off shared/sim.py's ``malloc_trim`` after a compile
to show what it holds back (docs/physics.md, "Memory across resets").
"""

from __future__ import annotations

import argparse
import threading

import numpy as np

from shared import scene as sc
from shared import sim
from shared.util import rss_mb


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resets", type=int, default=200)
    parser.add_argument("--no-trim", action="store_true")
    args = parser.parse_args()
    if args.no_trim:
        sim._TRIM = None
    hand = sim.HandSim()
    rng = np.random.default_rng(0)
    print(f"| resets | RSS [MB] ({'no trim' if args.no_trim else 'trim'}) |\n|---:|---:|")
    print(f"| 0 | {rss_mb():.0f} |")

    def work(n: int) -> None:
        for _ in range(n):
            hand.reset(sc.SceneParams(cap_radius_cm=float(rng.uniform(1.4, 3.6))))
            hand.step(10)

    for done in range(25, args.resets + 1, 25):
        t = threading.Thread(target=work, args=(25,))
        t.start()
        t.join()
        print(f"| {done} | {rss_mb():.0f} |")


if __name__ == "__main__":
    main()
