"""``make soak``: the whole system under continuous use for a bounded time.

``manifolds up`` (router, store, physics, trainer, controller) runs as a user
starts it; this process trains one structured manifold in-process (the default
dataset, recorded lockstep), stores it over HTTP, then until the time is up
after one first turn alternates a grasp-and-turn at a seeded random radius with store
traffic (list, JSON read, evaluate, project). It prints the hand-state rate per minute
(wall clock), every failure, and each service's RSS: at the start (after the first
turn), after the warm-up (the first ``--warmup-turns`` turns of the loop: by then
physics' scene cache, ``shared.sim.SCENE_CACHE_SIZE`` compiled scenes, is full, as every
random radius is a new scene), every ``--sample-minutes`` and at the end; then a summary
table. Growth is judged from the warm-up sample to the end (what a system that has
filled its caches still gains); growth from the start is printed beside it. Not part of
``make test``: it takes as long as it is told (``--minutes``, default 30).

    python -m bench.soak --minutes 30 [--seed 0] [--warmup-turns 8] [--sample-minutes 5]
                         [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from bench._procs import REPO, free_port
from shared import bus, keys
from shared.controller_client import turn
from shared.messages.controller import TurnRequest
from shared.settings import BusSettings
from shared.sim import SCENE_CACHE_SIZE
from shared.tasks.cap_turning import CAP_RADIUS_CM_RANGE
from shared.util import rss_mb

SERVICES = ("store", "physics", "trainer", "controller")
MANIFOLD = "soak"
STATE_RATE_HZ = 250.0
RSS_GROWTH_GOAL = 0.10  # issue 17: < 10 % from the warm-up sample to the end


def _children(pid: int) -> list[int]:
    out: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        text = (task / "children").read_text().split()
        for child in map(int, text):
            out += [child, *_children(child)]
    return out


def _service_pids(up_pid: int) -> dict[str, int]:
    """Service name -> pid among the children of ``manifolds up`` (by their command line)."""
    found: dict[str, int] = {}
    for pid in _children(up_pid):
        try:
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except FileNotFoundError:
            continue
        for arg in argv:
            name = arg.decode(errors="replace")
            if name.startswith("services."):
                short = name.removeprefix("services.").removesuffix(".__main__")
                found["router" if short == "cli.router" else short] = pid
    return found


def _rss(pids: dict[str, int]) -> dict[str, float]:
    """Service -> RSS [MB] (a service that is gone is left out)."""
    out = {}
    for name, pid in sorted(pids.items()):
        try:
            out[name] = rss_mb(pid)
        except (OSError, RuntimeError):
            continue
    return out


class StateRate:
    """Counts hand states per wall-clock window (the subscriber does nothing else)."""

    def __init__(self) -> None:
        self.count = 0
        self.lock = threading.Lock()

    def on_sample(self, _sample: object) -> None:
        with self.lock:
            self.count += 1

    def take(self) -> int:
        with self.lock:
            n, self.count = self.count, 0
        return n


def _train_and_store(store_url: str) -> None:
    from services.datasource.local import LocalPhysics
    from services.datasource.recorder import record_dataset
    from shared.construction import build
    from shared.messages.demos import RecordRequest
    from shared.store_client import StoreClient

    defaults = RecordRequest()
    dataset, _ = record_dataset(
        LocalPhysics(), defaults.radii_cm, defaults.sequences, defaults.seed
    )
    built = build(dataset, "structured")
    with StoreClient(url=store_url) as store:
        store.upload(MANIFOLD, built.manifold.to_dict(), method="structured")


def _store_traffic(store_url: str, rng: np.random.Generator) -> None:
    from shared.store_client import StoreClient

    with StoreClient(url=store_url) as store:
        store.list()
        store.get(MANIFOLD)
        store.evaluate(MANIFOLD, rng.uniform(0, 1, size=(64, 2)))
        store.project(MANIFOLD, rng.normal(0, 0.1, size=(8, 24)))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=30.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--cycles", type=int, default=3)
    parser.add_argument(
        "--warmup-turns",
        type=int,
        default=SCENE_CACHE_SIZE,
        help="turns before the warm-up RSS sample (default %(default)s: physics' scene "
        "cache is full by then)",
    )
    parser.add_argument(
        "--sample-minutes", type=float, default=5.0, help="RSS sample interval [min]"
    )
    parser.add_argument("--json", type=Path, default=None, help="also write the numbers here")
    args = parser.parse_args(argv)

    tmp = Path(tempfile.mkdtemp(prefix="mm-soak-"))
    port, store_port = free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    store_url = f"http://127.0.0.1:{store_port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    env |= {
        "MM_ROUTER_LISTEN": endpoint,
        "MM_BUS_CONNECT": endpoint,
        "MM_STORE_PORT": str(store_port),
        "MM_STORE_DATA_DIR": str(tmp / "store"),
        "MM_STORE_URL": store_url,
        "MM_DATA_DIR": str(tmp / "data"),
    }
    log_path = tmp / "up.log"
    print(f"soak: {args.minutes:g} min, logs in {log_path}", flush=True)
    with log_path.open("w") as log_file:
        up = subprocess.Popen(
            [sys.executable, "-m", "services.cli", "up", "--services", ",".join(SERVICES)],
            env=env,
            cwd=REPO,
            stdout=log_file,
            stderr=subprocess.STDOUT,
        )
    try:
        deadline = time.monotonic() + 120
        while "all up" not in log_path.read_text():
            if up.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"manifolds up did not come up; see {log_path}")
            time.sleep(0.2)
        os.environ.update({"MM_BUS_CONNECT": endpoint})
        print("soak: training the manifold in-process", flush=True)
        _train_and_store(store_url)
        # One turn first: RSS at start is that of a system that has loaded what it uses
        # (the manifold in the controller and the store's cache, physics' first reset).
        with bus.open_session(BusSettings(connect=[endpoint])) as session:
            turn(session, TurnRequest(manifold=MANIFOLD, cycles=1), radius_cm=2.5)
        pids = _service_pids(up.pid)
        samples: list[dict] = []

        def sample(label: str, minute: float) -> dict[str, float]:
            rss = _rss(_service_pids(up.pid))
            samples.append({"label": label, "minute": round(minute, 2), "rss_mb": rss})
            shown = json.dumps({k: round(v) for k, v in rss.items()})
            print(f"soak: RSS {label} [MB]: {shown}", flush=True)
            return rss

        rss_start = sample("at start (after the first turn)", 0.0)
        rss_warm: dict[str, float] | None = None

        rng = np.random.default_rng(args.seed)
        rate = StateRate()
        turns = failures = 0
        failure_lines: list[str] = []
        windows: list[float] = []
        degrees: list[float] = []
        with bus.open_session(BusSettings(connect=[endpoint])) as session:
            sub = session.declare_subscriber(keys.hand_state(), rate.on_sample)
            t_start = time.monotonic()
            t_end = t_start + args.minutes * 60
            t_window = t_sample = t_start
            rate.take()
            while time.monotonic() < t_end:
                radius = float(rng.uniform(*CAP_RADIUS_CM_RANGE))
                request = TurnRequest(manifold=MANIFOLD, cycles=args.cycles)
                try:
                    reply = turn(session, request, radius_cm=radius)
                    turns += 1
                    degrees.append(sum(reply.degrees_per_cycle))
                    if not reply.success:
                        failures += 1
                        failure_lines.append(f"turn {turns} at r={radius:.2f}: not successful")
                    _store_traffic(store_url, rng)
                except Exception as exc:  # noqa: BLE001 - a soak counts failures and goes on
                    turns += 1
                    failures += 1
                    failure_lines.append(f"turn {turns} at r={radius:.2f}: {exc}")
                    print(f"soak: FAILURE {failure_lines[-1]}", flush=True)
                now = time.monotonic()
                if rss_warm is None and turns >= args.warmup_turns:
                    label = (
                        f"after the warm-up ({turns} turns, {(now - t_start) / 60:.1f} min; "
                        f"physics' scene cache of {SCENE_CACHE_SIZE} full)"
                    )
                    rss_warm = sample(label, (now - t_start) / 60)
                    t_sample = now
                elif now - t_sample >= args.sample_minutes * 60:
                    sample(
                        f"at {(now - t_start) / 60:.1f} min ({turns} turns)", (now - t_start) / 60
                    )
                    t_sample = now
                if now - t_window >= 60:
                    windows.append(rate.take() / (now - t_window))
                    t_window = now
                    print(
                        f"soak: {turns} turns, {failures} failures, "
                        f"state rate {windows[-1]:.1f} Hz, "
                        f"{(t_end - now) / 60:.1f} min left",
                        flush=True,
                    )
            sub.undeclare()
            minutes_run = (time.monotonic() - t_start) / 60
        if not windows:  # a run shorter than a minute
            windows.append(rate.take() / max(time.monotonic() - t_window, 1e-9))
        pids_end = _service_pids(up.pid)
        rss_end = sample(f"at the end ({turns} turns)", minutes_run)
        restarted = sorted(n for n in pids if pids_end.get(n) != pids[n])
    finally:
        up.terminate()
        try:
            up.wait(30)
        except subprocess.TimeoutExpired:
            up.kill()

    rates = np.asarray(windows)
    if rss_warm is None:
        print(f"\nsoak: the run ended before {args.warmup_turns} warm-up turns: growth is "
              "judged from the start sample (use --minutes or --warmup-turns)")  # fmt: skip
    base = rss_warm if rss_warm is not None else rss_start
    rss_table = {
        n: {"start": rss_start[n], "warmup": (rss_warm or {}).get(n), "end": rss_end.get(n)}
        for n in rss_start
    }
    summary = {
        "minutes": args.minutes,
        "turns": turns,
        "failed_turns": failures,
        "failures": failure_lines,
        "net_degrees_mean": float(np.mean(degrees)) if degrees else None,
        "state_rate_hz": {
            "mean": float(rates.mean()),
            "min": float(rates.min()),
            "max": float(rates.max()),
        },
        "warmup_turns": args.warmup_turns,
        "rss_mb": rss_table,
        "rss_growth_judged_from": "warmup" if rss_warm is not None else "start",
        "rss_samples": samples,
        "restarted": restarted,
    }

    def pct(end: float | None, start: float | None) -> str:
        return "-" if end is None or not start else f"{100 * (end / start - 1):+.1f} %"

    def mb(v: float | None) -> str:
        return "-" if v is None else f"{v:.0f}"

    print(
        f"\nRSS growth is judged from the warm-up sample (after {args.warmup_turns} turns) to "
        f"the end, goal < {100 * RSS_GROWTH_GOAL:.0f} %; from the start is shown beside it."
    )
    print("\n| service | RSS start [MB] | after warm-up [MB] | end [MB] | growth since "
          "warm-up | since start |")  # fmt: skip
    print("|---|---:|---:|---:|---:|---:|")
    over = []
    for name, r in rss_table.items():
        growth = pct(r["end"], base.get(name))
        if r["end"] is None:
            growth = "gone"
        elif r["end"] / base[name] - 1 >= RSS_GROWTH_GOAL:
            over.append(name)
        print(f"| {name} | {mb(r['start'])} | {mb(r['warmup'])} | {mb(r['end'])} | {growth} | "
              f"{pct(r['end'], r['start'])} |")  # fmt: skip
    print(
        f"\nturns {turns}, failed {failures}; state rate per minute: mean "
        f"{rates.mean():.1f} Hz, min {rates.min():.1f}, max {rates.max():.1f} "
        f"(target {STATE_RATE_HZ:g}); restarted: {', '.join(restarted) or 'none'}; "
        f"RSS growth goal met by {'all' if not over else 'all but ' + ', '.join(over)}"
    )
    if args.json:
        args.json.write_text(json.dumps(summary, indent=2))
    return 0 if failures == 0 and not restarted else 1


if __name__ == "__main__":
    sys.exit(main())
