"""Physics speed: steps per second and real-time factor, and the real-time state stream.

Measures (one after another, on an otherwise idle machine):

1. the simulation alone (``HandSim``, one thread) for idle / grasp / turning;
2. the service in lockstep through a real router: JSON ``step`` requests of 110
   targets x 2 steps with every state (the old path) and single-target requests
   (bound by the round trip);
3. side by side, the paths the recorder and the evaluation runner use against the
   bare simulation of the same scene and targets in this process: the recorder's
   (a lockstep lease, binary frames, a cycle of ~550 targets per request, only its
   ~40 sampled states back; bare = ``HandSim.run`` with the same sample) and the door
   evaluation's open-loop trial (200 env steps x 5, every state back; bare =
   ``DoorSim`` set_target + step + state). Best of ``REPEATS`` each; ratio <= 1.25 is
   the goal of issue 18;
4. the control round trip at 250 Hz against real-time physics: a target put with
   ``seq=<n>`` to the first state that physics publishes after applying it
   (p50 / p99 over ``MM_BENCH_RTT_TARGETS`` targets);
5. the service in real-time mode for ``MM_BENCH_PHYSICS_SECONDS`` (default 60) s:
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
from shared.util import rss_mb

STEP_S = 0.002
REPEATS = 3
RECORDER_CHUNK = 550  # targets of one recorded cycle (2.2 s at 250 Hz)
RECORDER_SAMPLES = 40  # the recorder keeps 30-45 postures of a cycle


def _best(run, repeats: int = REPEATS) -> float:
    """The shortest of ``repeats`` timings [s] (the least disturbed by the machine)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_paths(session, door_hand: str, cap_hand: str) -> list[tuple[str, float, float]]:
    """(path, bare steps/s, service steps/s) for the recorder and the door evaluation."""
    from services.datasource.recorder import sample_index
    from shared.capturn import CapTurnCycle
    from shared.door_sim import DoorSim
    from shared.messages import ResetRequest
    from shared.messages.physics import DoorResetRequest
    from shared.physics_client import PhysicsClient
    from shared.sim import HandSim
    from shared.tasks import door_opening as door

    rows = []
    _, plan = CapTurnCycle(cap_radius_cm=2.5).postures(rate_hz=250, n_cycles=3)
    chunks = [plan[i : i + RECORDER_CHUNK] for i in range(0, len(plan), RECORDER_CHUNK)]
    samples = [sample_index(len(c), RECORDER_SAMPLES) for c in chunks]
    n_steps = 2 * len(plan)

    def bare() -> None:
        sim = HandSim()
        sim.reset_to(ResetRequest(cap_radius_cm=2.5, seed=0))
        for c, k in zip(chunks, samples, strict=True):
            sim.run(c, 2, k)

    physics = PhysicsClient(session, cap_hand)

    def service() -> None:
        physics.reset(ResetRequest(cap_radius_cm=2.5, seed=0))
        for c, k in zip(chunks, samples, strict=True):
            physics.step(c, 2, sample=k)

    with physics.lease("bench", lockstep=True):
        service()  # warm: the scene compiled, the connection up
        rows.append(("recorder: cycles of 550 targets, ~40 states back, binary",
                     n_steps / _best(bare), n_steps / _best(service)))  # fmt: skip

    sim = DoorSim()
    hold = np.repeat(np.asarray(sim.state().q)[None, :], door.EPISODE_STEPS, axis=0)
    door_steps = door.FRAME_SKIP * door.EPISODE_STEPS

    def door_bare() -> None:
        sim.reset_to(DoorResetRequest(seed=1))
        for q in hold:
            sim.set_target(q)
            sim.step(door.FRAME_SKIP)
            sim.state()

    dphys = PhysicsClient(session, door_hand)

    def door_service() -> None:
        dphys.reset(DoorResetRequest(seed=1))
        dphys.step(hold, door.FRAME_SKIP)

    with dphys.lease("bench", lockstep=True):
        door_service()
        rows.append(("door evaluation: open-loop trial, 200 x 5 steps, every state, binary",
                     door_steps / _best(door_bare), door_steps / _best(door_service)))  # fmt: skip
    return rows


def bench_reset_memory(session, hand: str, pid: int, n: int) -> list[tuple[int, float]]:
    """(resets done, physics RSS [MB]) every 50 resets over 3 radii, seeds 0.. (the issue's
    1000 resets grew 569 -> 737 MB on main)."""
    from shared import bus, keys

    rows = [(0, rss_mb(pid))]
    for i in range(n):
        radius = (2.0, 2.5, 3.0)[i % 3]
        bus.query(session, keys.physics_reset(hand),
                  json.dumps({"cap_radius_cm": radius, "seed": i}).encode())  # fmt: skip
        if (i + 1) % 50 == 0:
            rows.append((i + 1, rss_mb(pid)))
    return rows


def bench_round_trip(session, hand: str, n: int) -> dict[str, float]:
    """Target -> physics -> state at 250 Hz (real-time physics, the controller's path)."""
    import threading

    import zenoh

    from shared import bus, keys
    from shared.messages import encode_joints
    from shared.messages.physics import decode_attachment, encode_attachment
    from shared.physics_client import PhysicsClient
    from shared.sim import HandSim

    sent: dict[int, float] = {}
    rtt: list[float] = []
    done = threading.Event()

    def on_state(sample: zenoh.Sample) -> None:
        now = time.perf_counter()
        raw = sample.attachment.to_bytes() if sample.attachment is not None else None
        seq = decode_attachment(raw)[1]
        if seq is not None and seq in sent:
            rtt.append(now - sent.pop(seq))
            if len(rtt) >= n:
                done.set()

    physics = PhysicsClient(session, hand)
    sub = session.declare_subscriber(keys.hand_state(hand), on_state)
    pub = bus.hot_publisher(session, keys.hand_target(hand))
    q = HandSim().posture()
    with physics.lease("bench", ttl_s=5.0):
        token = physics.lease_token
        period, t_next = 1 / 250, time.perf_counter()
        seq = 0
        while not done.is_set() and seq < 3 * n:
            seq += 1
            sent[seq] = time.perf_counter()
            pub.put(encode_joints(q), attachment=encode_attachment(lease=token, seq=seq))
            t_next += period
            done.wait(max(0.0, t_next - time.perf_counter()))
    sub.undeclare()
    pub.undeclare()
    ms = 1e3 * np.asarray(rtt)
    # a target waits up to one state period (4 ms) for the next tick: p50 ~ 2 ms + transport
    return {"n": len(ms), "p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99))}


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
            door_env = dict(base, MM_PHYSICS_CLOCK="lockstep", MM_PHYSICS_HAND="door",
                            MM_PHYSICS_TASK="door-opening")  # fmt: skip
            with service("services.physics", door_env, "physics ready"):
                out["paths"] = bench_paths(session, "door", "ls")

        # --- the control round trip -------------------------------------------------------
        env = dict(base, MM_PHYSICS_HAND="rtt")
        with service("services.physics", env, "physics ready") as proc:
            n_rtt = int(os.environ.get("MM_BENCH_RTT_TARGETS", "1000"))
            out["rtt"] = bench_round_trip(session, "rtt", n_rtt)
            n_resets = int(os.environ.get("MM_BENCH_RESETS", "300"))
            out["resets"] = bench_reset_memory(session, "rtt", proc.pid, n_resets)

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
    print("| path (side by side, best of 3) | bare sim steps/s | through the service steps/s "
          "| service / bare time |")  # fmt: skip
    print("|---|---:|---:|---:|")
    for label, bare, svc in res["paths"]:
        print(f"| {label} | {bare:,.0f} | {svc:,.0f} | {bare / svc:.2f}x |")
    r = res["rtt"]
    print()
    print("| control round trip at 250 Hz (target -> physics -> state) | targets | p50 | p99 |")
    print("|---|---:|---:|---:|")
    print(f"| real-time physics, speed 1 | {r['n']} | {r['p50']:.2f} ms | {r['p99']:.2f} ms |")
    print()
    print("| resets through the bus (3 radii) | physics RSS [MB] |")
    print("|---:|---:|")
    for n, mb in res["resets"]:
        print(f"| {n} | {mb:.1f} |")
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
