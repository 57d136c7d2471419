"""Physics speed: steps per second and real-time factor, and the real-time state stream.

Measures (one after another, on an otherwise idle machine):

1. the simulation alone (``HandSim``, one thread) for idle / grasp / turning;
2. the service in lockstep through a real router (``step`` requests of 110
   targets x 2 steps, i.e. what the datasource does, and single-target
   requests, which are bound by the round trip);
3. the service in real-time mode for ``MM_BENCH_PHYSICS_SECONDS`` (default 60) s:
   state messages per wall second, and the drift between the sim clock in the
   states and the wall clock; then a short run at speed 10.

Run: ``make bench`` or ``.venv/bin/python -m bench.run_all physics``.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from bench._procs import free_port, service

STEP_S = 0.002


def bench_sim() -> list[tuple[str, float]]:
    from shared.capturn import CapTurnCycle
    from shared.sim import HandSim

    cycle = CapTurnCycle(cap_radius_cm=2.5)
    _, plan = cycle.postures(rate_hz=250, n_cycles=3)
    grasp = cycle.posture_at(0.40)
    rows = []

    sim = HandSim()
    t0 = time.perf_counter()
    for _ in range(len(plan)):
        sim.step(2)
    rows.append(("idle", 2 * len(plan) / (time.perf_counter() - t0)))

    sim = HandSim()
    for q in cycle.closing_grasp(250, 1.0):
        sim.set_target(q)
        sim.step(2)
    sim.set_target(grasp)
    t0 = time.perf_counter()
    for _ in range(len(plan)):
        sim.step(2)
    rows.append(("grasp (static)", 2 * len(plan) / (time.perf_counter() - t0)))

    sim = HandSim()
    t0 = time.perf_counter()
    for q in plan:
        sim.set_target(q)
        sim.step(2)
    rows.append(("turning", 2 * len(plan) / (time.perf_counter() - t0)))

    sim = HandSim()
    t0 = time.perf_counter()
    for q in plan:
        sim.set_target(q)
        sim.step(2)
        sim.state()
    rows.append(("turning + a state per target", 2 * len(plan) / (time.perf_counter() - t0)))
    return rows


def bench_service(seconds: float) -> dict[str, object]:
    import zenoh

    from shared import bus, keys
    from shared.capturn import CapTurnCycle
    from shared.messages import HandState, PhysicsInfo
    from shared.settings import BusSettings

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    base = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    base.update(MM_ROUTER_LISTEN=endpoint, MM_BUS_CONNECT=endpoint, PYTHONUNBUFFERED="1")
    out: dict[str, object] = {}
    _, plan = CapTurnCycle(cap_radius_cm=2.5).postures(rate_hz=250, n_cycles=3)
    with (
        service("services.cli.router", base, "router ready"),
        bus.open_session(BusSettings(connect=[endpoint])) as session,
    ):
        # --- lockstep -------------------------------------------------------------
        env = dict(base, MM_PHYSICS_CLOCK="lockstep", MM_PHYSICS_HAND="ls")
        with service("services.physics", env, "physics ready"):
            bus.query(session, keys.physics_reset("ls"), b'{"cap_radius_cm": 2.5}')
            t0 = time.perf_counter()
            for chunk in np.array_split(plan, len(plan) // 110):
                payload = json.dumps({"targets": chunk.tolist(), "n_steps": 2}).encode()
                bus.query(session, keys.physics_step("ls"), payload)
            out["lockstep_batch"] = 2 * len(plan) / (time.perf_counter() - t0)
            t0 = time.perf_counter()
            n = 300
            for q in plan[:n]:
                payload = json.dumps({"targets": [q.tolist()], "n_steps": 2}).encode()
                bus.query(session, keys.physics_step("ls"), payload)
            out["lockstep_single"] = 2 * n / (time.perf_counter() - t0)

        # --- real time --------------------------------------------------------------
        for speed, duration in ((1.0, seconds), (10.0, min(10.0, seconds))):
            env = dict(base, MM_PHYSICS_SPEED=str(speed), MM_PHYSICS_WATCHDOG_S="0")
            with service("services.physics", env, "physics ready"):
                sub = session.declare_subscriber(
                    keys.hand_state(), zenoh.handlers.FifoChannel(1 << 16)
                )
                time.sleep(1.0)  # settle
                while sub.try_recv() is not None:
                    pass
                first = sub.recv()
                w0 = time.monotonic()
                s0 = HandState.decode(first.payload.to_bytes()).t
                count, drift, last_t, gaps = 0, [], s0, []
                w_last = w0
                while True:
                    sample = sub.recv()
                    w = time.monotonic()
                    t = HandState.decode(sample.payload.to_bytes()).t
                    count += 1
                    gaps.append(w - w_last)
                    w_last = w
                    drift.append((t - s0) / speed - (w - w0))
                    last_t = t
                    if w - w0 >= duration:
                        break
                sub.undeclare()
                info = PhysicsInfo.decode(bus.query(session, keys.physics_info()))
                wall = w_last - w0
                out[f"rt{speed:g}"] = {
                    "seconds": wall,
                    "rate": count / wall,
                    "speed": (last_t - s0) / wall,
                    "drift_end_ms": 1e3 * drift[-1],
                    "drift_max_ms": 1e3 * max(abs(d) for d in drift),
                    "gap_p99_ms": 1e3 * float(np.percentile(gaps, 99)),
                    "overruns": info.clock.overruns,
                }
    return out


def main() -> None:
    seconds = float(os.environ.get("MM_BENCH_PHYSICS_SECONDS", "60"))
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"(load average at start: {load:.2f} on {os.cpu_count()} cores)\n")
    print("| scenario | steps/s | real-time factor |")
    print("|---|---:|---:|")
    for name, sps in bench_sim():
        print(f"| sim only, {name} | {sps:,.0f} | {sps * STEP_S:.1f}x |")
    res = bench_service(seconds)
    for key, label in (
        ("lockstep_batch", "service lockstep, turning, 110 targets x 2 steps per request"),
        ("lockstep_single", "service lockstep, 1 target x 2 steps per request"),
    ):
        sps = res[key]
        print(f"| {label} | {sps:,.0f} | {sps * STEP_S:.1f}x |")
    print()
    print(
        "| real-time mode | wall s | states/s (wall) | achieved speed | drift at end | "
        "max drift | p99 gap | overruns |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for speed in ("1", "10"):
        r = res[f"rt{speed}"]
        print(
            f"| speed {speed} (250 Hz sim) | {r['seconds']:.1f} | {r['rate']:.1f} | "
            f"{r['speed']:.3f}x | {r['drift_end_ms']:+.1f} ms | {r['drift_max_ms']:.1f} ms | "
            f"{r['gap_p99_ms']:.1f} ms | {r['overruns']} |"
        )


if __name__ == "__main__":
    main()
