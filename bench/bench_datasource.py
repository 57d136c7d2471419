"""Datasource speed: recording time per sequence through the physics service.

Starts a router and a physics service with the real-time clock (what ``manifolds up``
runs), then records one scripted sequence per default radius with the bus client the
datasource uses (``PhysicsClient`` holding a lockstep lease, so the clock is the
recorder's): IK for the seeded variation, lead-in and one cycle of ~550 targets x 2
steps, only the 30-45 sampled states sent back.

Run: ``make bench`` or ``.venv/bin/python -m bench.run_all datasource``.
"""

from __future__ import annotations

import os
import time

from bench._procs import free_port, service


def main() -> None:
    from services.datasource import recorder as rec
    from shared import bus
    from shared.physics_client import PhysicsClient
    from shared.settings import BusSettings
    from shared.tasks.cap_turning import DEFAULT_RADII_CM

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    base = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    base.update(MM_ROUTER_LISTEN=endpoint, MM_BUS_CONNECT=endpoint, PYTHONUNBUFFERED="1")
    env = dict(base, MM_PHYSICS_HAND="bench")
    rows = []
    with (
        service("services.cli.router", base, "router ready"),
        service("services.physics", env, "physics ready"),
        bus.open_session(BusSettings(connect=[endpoint])) as session,
    ):
        physics = PhysicsClient(session, "bench")
        t_all = time.perf_counter()
        with physics.lease(rec.LEASE_HOLDER, lockstep=True):
            for sid, radius in enumerate(DEFAULT_RADII_CM):
                r = rec.record_scripted(physics, radius, sid, seed=0)
                rows.append((radius, r))
        total = time.perf_counter() - t_all
    print("| radius [cm] | time [s] | attempts | s per attempt | postures | cap turned [deg] |")
    print("|---:|---:|---:|---:|---:|---:|")
    for radius, r in rows:
        n = len(r.attempts)
        print(
            f"| {radius:.1f} | {r.seconds:.2f} | {n} | {r.seconds / n:.2f} | "
            f"{len(r.sequence)} | {r.sequence.turned_deg:.1f} |"
        )
    print(
        f"\n{len(rows)} sequences in {total:.1f} s: {total / len(rows):.2f} s per sequence "
        f"(the default 25-sequence dataset: ~{25 * total / len(rows):.0f} s)"
    )


if __name__ == "__main__":
    main()
