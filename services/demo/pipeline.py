"""The demo's stages, each with a progress bar and a timing.

services -> record -> train -> baseline -> playback -> turn -> figures -> shutdown ->
report, with two stages beside them (in threads, on physics of their own), both at the
lowest CPU priority: nothing of the cap task waits for them, their lockstep results do
not depend on timing, and the real-time turns get the cores they need:

* ``door`` from when the services are up (its own trainer and evaluator commands, the
  evaluation in process on the lockstep door physics), joined before the shutdown;
* ``trials`` from the end of ``train`` (the randomised cap-turning trials, in process on
  the stored manifolds, lockstep, on two worker processes: when the door is done they
  take both cores), joined after ``figures``.

The open-loop playbacks (the lockstep ``rec`` physics) run before the turns (the
real-time ``rh`` physics and the controller), not beside them.

Everything the run produces lives under ``<out>``: the report (``README.md``,
``index.html``, ``figures/``) and, under ``<out>/data/``, the working data that a
re-run reuses while it is still valid:

* ``dataset.npz`` — reused if its radii, sequences per radius, seed and demonstrator
  version are those asked for;
* ``store/`` — the demo store's SQLite file: a manifold named
  ``demo-<dataset sha256[:12]>-<method>`` is reused if the store has it;
* ``cache/`` — turns, playbacks and figures, keyed by the manifold versions and the
  parameters that produced them;
* ``telemetry/`` — the controller's per-sample CSVs (Fig. 5, the MP4);
* ``logs/`` — one log per child process.

``--fresh`` deletes ``<out>/data`` first.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import shutil
import signal
import sys
import threading
import time
from contextlib import nullcontext
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from services.demo.config import FIG5_RADII, DemoConfig
from services.demo.progress import Progress, Stage
from services.demo.system import LOCKSTEP_PRIORITY, REC_HAND, DemoSystem
from shared.errors import OperationError
from shared.keys import DEFAULT_TASK
from shared.tasks.cap_turning import CYCLE_S, TURNED_DEG
from shared.tasks.door_opening import TASK as DOOR_TASK
from shared.trial_pool import StaticWorkers, run_trials

log = logging.getLogger("mm.demo")

STAGES = [
    "services", "record", "train", "baseline", "playback", "turn", "trials", "figures", "door",
    "shutdown", "report",
]  # fmt: skip
TASK = DEFAULT_TASK  # the demo's task
PLAYBACK_STEPS = 200  # postures per cycle asked of each model (resampled to 250 Hz)
#: worker threads / processes of the in-process door and cap-trial evaluations (2 cores)
INPROCESS_WORKERS = "2"


class DemoError(OperationError):
    pass


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _finite(x: Any) -> float | None:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


TRANSIENT = ("no reply from", "without a reply", "busy: a turn is already running")


def retry(fn, what: str, stage: Stage, attempts: int = 3, wait_s: float = 2.0):
    """``fn()``, tried again when the bus lost the reply (a saturated 2-core machine can
    miss the 1 s link lease) or the controller is still busy with the lost request."""
    from shared.bus import BusError

    for attempt in range(1, attempts + 1):
        try:
            return fn()
        except BusError as exc:
            if attempt == attempts or not any(t in str(exc) for t in TRANSIENT):
                raise
            stage.log(f"{what}: {exc}; trying again ({attempt + 1}/{attempts})")
            time.sleep(wait_s)
    raise AssertionError("unreachable")


class JsonCache:
    """A small JSON file of results keyed by what produced them."""

    def __init__(self, path: Path) -> None:
        self.path = path
        try:
            self.data = json.loads(path.read_text())
        except (OSError, ValueError):
            self.data = {}

    def get(self, key: str) -> Any:
        return self.data.get(key)

    def put(self, key: str, value: Any) -> None:
        self.data[key] = value
        self.path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.data, indent=1, default=_json_default))
        tmp.replace(self.path)


class Pipeline:
    def __init__(self, cfg: DemoConfig, stream: TextIO | None = None) -> None:
        self.cfg = cfg
        self.out = Path(cfg.out).resolve()
        self.data = self.out / "data"
        skipped = {"door"} if DOOR_TASK not in cfg.tasks else set()
        if not cfg.cap_trials:
            skipped.add("trials")
        self.progress = Progress([st for st in STAGES if st not in skipped], stream=stream)
        self.stop = threading.Event()
        self.results: dict[str, Any] = {"config": cfg.describe()}
        self.system: DemoSystem | None = None

    # --- the run ------------------------------------------------------------------------
    def run(self) -> int:
        t0 = time.monotonic()
        p = self.progress
        previous = signal.signal(signal.SIGTERM, _raise_interrupt)
        code = 1
        # The progress bars say what happens; per-request and per-child INFO lines would
        # only break them up (the children's own logs are in <out>/data/logs/).
        for name in ("httpx", "OpenGL", "mm.demo"):
            logging.getLogger(name).setLevel(logging.WARNING)
        try:
            if self.cfg.fresh and self.data.exists():
                shutil.rmtree(self.data)
            self.data.mkdir(parents=True, exist_ok=True)
            mode = "quick" if self.cfg.quick else "full"
            p.line(
                f"manifolds demo ({mode}): {len(self.cfg.radii)} radii x {self.cfg.sequences} "
                f"sequences, turns at {len(self.cfg.turn_radii)} radii x "
                f"{len(self.cfg.methods)} methods, {self.cfg.cycles} cycles; out {self.out}"
            )
            with p.stage("services") as s:
                self.stage_services(s)
            door = None
            if DOOR_TASK in self.cfg.tasks:
                door = self._beside("door", self.stage_door)
            with p.stage("record") as s:
                self.stage_record(s)
            with p.stage("train") as s:
                self.stage_train(s)
            trials = self._beside("trials", self.stage_trials) if self.cfg.cap_trials else None
            with p.stage("baseline") as s:
                self.stage_baseline(s)
            # Before the turns, not beside them: beside, even at the lowest priority, the
            # lockstep playbacks took the real-time controller from ~235 to ~100 commands
            # a second and turns failed (docs/demo.md); the door and the trials leave
            # the cores to both.
            with p.stage("playback") as s:
                self.stage_playback(s)
            with p.stage("turn") as s:
                self.stage_turn(s)
            with p.stage("figures") as s:
                self.stage_figures(s)
            if trials is not None:
                self._join(trials)
            if door is not None:
                p.line("waiting for the door stage")
                self._join(door)
            with p.stage("shutdown") as s:
                self.shutdown(s)
            with p.stage("report") as s:
                self.results["wall_time_s"] = time.monotonic() - t0
                self.stage_report(s)
            # Once more with the report stage's own timing and the final wall time.
            self.results["wall_time_s"] = time.monotonic() - t0
            self._write_report()
            code = 0
        except KeyboardInterrupt:
            p.line("interrupted: stopping the services")
            code = 130
        except Exception as exc:  # noqa: BLE001 - report, stop everything, exit 1
            log.debug("demo failed", exc_info=True)
            p.line(f"error: {exc}")
            code = 1
        finally:
            self.stop.set()  # a stage still running beside stops waiting
            if self.system is not None:
                self.system.stop()
            signal.signal(signal.SIGTERM, previous)
            p.close()
        wall = time.monotonic() - t0
        if code == 0:
            p.line(f"report: {self.out / 'index.html'} and {self.out / 'README.md'}")
            p.line(f"demo finished in {wall:.1f} s")
        else:
            p.line(f"demo failed after {wall:.1f} s (logs in {self.data / 'logs'})")
        return code

    def _check(self) -> None:
        if self.system is not None:
            self.system.check()

    def _beside(self, name: str, fn) -> tuple[threading.Thread, list]:
        """Run stage ``name`` (``fn(stage)``) in a thread beside the next ones."""
        error: list[BaseException] = []

        def body() -> None:
            try:
                with self.progress.background(name) as s:
                    fn(s)
            except BaseException as exc:  # noqa: BLE001 - raised again by _join
                error.append(exc)

        thread = threading.Thread(target=body, daemon=True, name=f"demo-{name}")
        thread.start()
        return thread, error

    def _join(self, beside: tuple[threading.Thread, list]) -> None:
        """Wait for a stage run beside (a dead child ends the wait); raise its error."""
        thread, error = beside
        while thread.is_alive():
            thread.join(0.2)
            self._check()
        if error:
            raise DemoError(f"{thread.name.removeprefix('demo-')}: {error[0]}") from error[0]

    # --- services ---------------------------------------------------------------------------
    def stage_services(self, s: Stage) -> None:
        cfg = self.cfg
        self.system = system = DemoSystem(
            self.data, physics_speed=cfg.physics_speed, router_port=cfg.router_port,
            store_port=cfg.store_port, secure=cfg.secure,
        )  # fmt: skip
        prefix = system.env.get("PYTHONPYCACHEPREFIX")
        if prefix:  # this process too: its stages import what the children compile
            sys.pycache_prefix, sys.dont_write_bytecode = prefix, False
        children = system.core_children()
        total = len(children) + 1
        s.update(0, total, f"router on {system.endpoint}")
        system.start_router(cfg.timeout_s, self.stop)
        s.update(1, total, "starting " + ", ".join(c.name for c in children))

        def alive(i: int, child) -> None:
            s.update(1 + i, total, f"{child.name} alive")

        system.start(children, cfg.timeout_s, self.stop, on_alive=alive)
        s.log(f"router {system.endpoint}, store {system.store_url} (SQLite {self.data / 'store'})")
        if system.security is not None:
            s.log(f"secured bus: router config {system.security.router_config}, each service "
                  f"as itself, the demo as {system.user}")  # fmt: skip
        s.log("running: " + ", ".join(system.running()))
        s.note = f"{len(system.running())} processes up"
        self.results["system"] = {
            "router": system.endpoint,
            "store": system.store_url,
            "physics_speed": cfg.physics_speed,
            "turn_clock": cfg.turn_clock,
            "secure": system.security is not None,
            "router_config": str(system.security.router_config) if system.security else None,
        }

    # --- record -------------------------------------------------------------------------------
    def _dataset_valid(self) -> str | None:
        """Why the existing dataset cannot be reused (None = reuse it)."""
        from shared.dataset import Dataset, DatasetError
        from shared.tasks.cap_turning import DEMONSTRATOR_VERSION

        path = self.data / "dataset.npz"
        if not path.exists():
            return "no dataset yet"
        try:
            ds = Dataset.load(path)
        except DatasetError as exc:
            return f"unreadable ({exc})"
        by = ds.by_radius()
        if sorted(by) != sorted(self.cfg.radii):
            return f"radii {sorted(by)} != {sorted(self.cfg.radii)}"
        if any(len(v) != self.cfg.sequences for v in by.values()):
            return "a different number of sequences per radius"
        if ds.seed != self.cfg.seed:
            return f"seed {ds.seed} != {self.cfg.seed}"
        if ds.demonstrator_version != DEMONSTRATOR_VERSION:
            return f"demonstrator {ds.demonstrator_version!r} != {DEMONSTRATOR_VERSION!r}"
        return None

    def stage_record(self, s: Stage) -> None:
        from shared import keys
        from shared.bus import query
        from shared.dataset import Dataset
        from shared.messages.demos import RecordReply, RecordRequest

        cfg = self.cfg
        path = self.data / "dataset.npz"
        total = len(cfg.radii) * cfg.sequences
        why = self._dataset_valid()
        record_time = None
        if why is None:
            s.note = f"reused {path.name}"
            s.log(f"dataset {path} matches (radii, sequences, seed, demonstrator): reused")
        else:
            s.log(f"recording: {why}")
            got: set[str] = set()

            def on_demo(sample: Any) -> None:
                key = str(sample.key_expr)
                if not key.endswith("/done"):
                    got.add(key)
                    s.update(len(got), total, f"sequence {len(got)}/{total} recorded")

            sub = self.system.session.declare_subscriber(keys.demos_any(TASK), on_demo)
            s.update(0, total, f"datasource drives physics-rec: {total} sequences")
            try:
                request = RecordRequest(
                    radii_cm=list(cfg.radii), sequences=cfg.sequences, seed=cfg.seed,
                    task=TASK, out=path.name,  # a name in the data folder (MM_DATA_DIR)
                )  # fmt: skip
                raw = query(
                    self.system.session, keys.DATASOURCE_RECORD, request.encode(),
                    # A deadline for a lost datasource only (it has its own per-step
                    # timeout): loose, as the door stage may record beside on a busy machine.
                    timeout_s=120.0 + 30.0 * total,
                )  # fmt: skip
            finally:
                sub.undeclare()
            reply = RecordReply.decode(raw)
            record_time = reply.record_time_s
            s.note = f"{total} sequences recorded in {record_time:.1f} s"
        ds = Dataset.load(path)
        sha = sha256_file(path)
        self.dataset = ds
        self.results["dataset"] = {
            "path": str(path),
            "sha256": sha,
            "reused": why is None,
            "record_time_s": record_time,
            "n_sequences": len(ds.sequences),
            "n_postures": int(sum(len(q) for q in ds.sequences)),
            "radii_cm": ds.radii,
            "seed": ds.seed,
            "demonstrator_version": ds.demonstrator_version,
            "summary": ds.summary(),
        }
        self.base_name = f"demo-{sha[:12]}"

    # --- train ----------------------------------------------------------------------------------
    def stage_train(self, s: Stage) -> None:
        from shared import keys
        from shared.bus import query
        from shared.messages.trainer import TrainProgress, TrainReply, TrainRequest
        from shared.store_client import StoreClient, StoreNotFound

        methods = self.cfg.methods
        manifolds: dict[str, dict] = {}
        self.results["manifolds"] = manifolds
        with StoreClient(url=self.system.store_url, timeout_s=60) as store:
            for i, method in enumerate(methods):
                name = f"{self.base_name}-{method}"
                try:
                    detail = store.get(name, arrays=False)
                except StoreNotFound:
                    detail = None
                if detail is not None:
                    manifolds[method] = {
                        "name": name,
                        "version": int(detail["version"]),
                        "reused": True,
                        "metrics": detail.get("metrics", {}),
                        "train_wall_s": None,
                    }
                    s.update(i + 1, len(methods), f"{name} v{detail['version']} in the store")
                    s.log(f"{name} v{detail['version']}: already in the store, reused")
                    continue

                def on_progress(sample: Any, i=i, name=name) -> None:
                    try:
                        msg = TrainProgress.decode(sample.payload.to_bytes())
                    except Exception:  # noqa: BLE001 - progress is cosmetic
                        return
                    s.update(i + msg.fraction, len(methods), f"{name}: {msg.stage} {msg.message}")

                sub = self.system.session.declare_subscriber(keys.TRAINER_PROGRESS, on_progress)
                t0 = time.monotonic()
                try:
                    request = TrainRequest(
                        name=name, method=method, dataset="dataset.npz", task=TASK
                    )
                    raw = query(
                        self.system.session, keys.TRAINER_TRAIN, request.encode(), timeout_s=600
                    )
                finally:
                    sub.undeclare()
                reply = TrainReply.decode(raw)
                manifolds[method] = {
                    "name": name,
                    "version": reply.version,
                    "reused": False,
                    "metrics": reply.metrics,
                    "train_wall_s": time.monotonic() - t0,
                }
                s.update(i + 1, len(methods), f"{name} v{reply.version} stored")
                s.log(f"{name}: trained ({method}) and stored as version {reply.version}")
                self._check()
        reused = sum(1 for m in manifolds.values() if m["reused"])
        s.note = f"{len(methods) - reused} trained, {reused} reused"
        # Fig. 3 / Fig. 4 are drawn by the store (Fig. 4: ~100 MuJoCo renders, 10-40 s):
        # fetch them in the background while the baseline and the playback run.
        self._store_figures = threading.Thread(
            target=self._fetch_store_figures, daemon=True, name="store-figures"
        )
        self._store_figures.start()

    def _store_figure_path(self, method: str, kind: str) -> Path:
        m = self.results["manifolds"][method]
        return self.data / "cache" / "figures" / f"{m['name']}-v{m['version']}-{kind}.png"

    def _fetch_store_figures(self) -> None:
        from shared.store_client import StoreClient

        self._store_figures_error = None
        try:
            with StoreClient(url=self.system.store_url, timeout_s=600) as store:
                for method in self.cfg.methods:
                    m = self.results["manifolds"][method]
                    for kind in ("latent", "grid"):
                        path = self._store_figure_path(method, kind)
                        if not path.exists():
                            path.parent.mkdir(parents=True, exist_ok=True)
                            data = store.figure(m["name"], kind, m["version"])
                            tmp = path.with_suffix(".tmp")
                            tmp.write_bytes(data)
                            tmp.replace(path)
        except Exception as exc:  # noqa: BLE001 - reported by the figures stage
            self._store_figures_error = exc

    def _manifold(self, method: str):
        from shared.store_client import StoreClient

        m = self.results["manifolds"][method]
        with StoreClient(url=self.system.store_url, timeout_s=60) as store:
            manifold, _ = store.load_manifold(m["name"], m["version"])
        return manifold

    # --- baseline ----------------------------------------------------------------------------
    def stage_baseline(self, s: Stage) -> None:
        from shared.evaluation import leave_one_radius_out
        from shared.promp import ContextualProMP

        ds = self.dataset
        inner = ds.radii[1:-1]
        total = len(inner) + 1
        done = [0]
        t0 = time.monotonic()

        def fit(train):
            s.update(
                done[0], total, f"ProMP fold {done[0] + 1}/{len(inner)} (leave one radius out)"
            )
            m = ContextualProMP().fit(train)
            done[0] += 1
            return m

        loro = leave_one_radius_out(ds, fit)
        loro_time = time.monotonic() - t0
        s.update(len(inner), total, "ProMP on all radii")
        full = ContextualProMP().fit(ds)
        self.promp = full
        manifold_loro = {
            method: {
                float(k.removeprefix("loro_rms_deg_r")): float(v)
                for k, v in m["metrics"].items()
                if k.startswith("loro_rms_deg_r")
            }
            for method, m in self.results["manifolds"].items()
        }
        self.results["baseline"] = {
            "method": "contextual ProMP (movement_primitives ProMP + gmr GMM, radius as context)",
            "loro": {str(r): e for r, e in loro.items()},
            "loro_mean": float(sum(loro.values()) / len(loro)),
            "loro_time_s": loro_time,
            "fit_time_s": full.fit_time_s_,
            "manifold_loro": {
                m: {str(r): e for r, e in v.items()} for m, v in manifold_loro.items()
            },
        }
        best = {m: sum(v.values()) / max(1, len(v)) for m, v in manifold_loro.items()}
        s.note = "LORO mean [deg]: ProMP {:.2f}, ".format(self.results["baseline"]["loro_mean"]) + (
            ", ".join(f"{m} {e:.2f}" for m, e in best.items())
        )

    # --- open-loop playback ---------------------------------------------------------------
    def stage_playback(self, s: Stage) -> None:
        """Every model at every turn radius, open loop at the true radius (services.demo.playback)."""
        from services.demo import playback

        cfg = self.cfg
        cache = JsonCache(self.data / "cache" / "playback.json")
        models: dict[str, Any] = {"promp": self.promp}
        versions = {"promp": self.base_name}
        for method in cfg.methods:
            models[method] = self._manifold(method)
            m = self.results["manifolds"][method]
            versions[method] = f"{m['name']}@v{m['version']}"
        jobs = [(name, r) for name in models for r in cfg.turn_radii]
        out: dict[str, list] = {name: [] for name in models}
        reused = 0
        for i, (name, r) in enumerate(jobs):
            key = f"{versions[name]}|r{r:g}|c{cfg.playback_cycles}|{CYCLE_S:g}s|pb1"
            hit = cache.get(key)
            if hit is None:
                s.update(i, len(jobs), f"{name} at r = {r:g} cm, open loop ({i + 1}/{len(jobs)})")
                res = retry(
                    lambda name=name, r=r: playback.play_model(
                        self.system.session, models[name], r, steps=PLAYBACK_STEPS,
                        cycles=cfg.playback_cycles, cycle_s=CYCLE_S, hand=REC_HAND,
                    ),
                    f"{name} at {r:g} cm", s,
                )  # fmt: skip
                d = res.turned_deg_per_cycle
                hit = {
                    "radius_cm": r,
                    "degrees_per_cycle": d,
                    "turned": bool(d) and all(x > TURNED_DEG for x in d),
                    "grasp_fraction": res.grasp_fraction,
                    "contact_fraction": res.contact_fraction,
                    "clamped_deg": res.clamped_deg,
                }
                cache.put(key, hit)
                self._check()
            else:
                reused += 1
            out[name].append(hit)
        self.results["playback"] = {"cycles": cfg.playback_cycles, "models": out}
        s.note = f"{len(jobs)} playbacks ({reused} reused)"

    # --- turn ------------------------------------------------------------------------------------
    def stage_turn(self, s: Stage) -> None:
        from services.demo import report
        from shared.bus import BusError
        from shared.controller_client import turn
        from shared.messages.controller import TurnRequest

        cfg = self.cfg
        cache = JsonCache(self.data / "cache" / "turns.json")
        jobs = [(m, r) for m in cfg.methods for r in cfg.turn_radii]
        keys_ = {}
        clock = f"x{cfg.physics_speed:g}" if cfg.turn_clock == "realtime" else "lockstep"
        for m, r in jobs:
            man = self.results["manifolds"][m]
            keys_[(m, r)] = f"{man['name']}@v{man['version']}|r{r:g}|c{cfg.cycles}|{clock}"

        def valid(hit: dict | None) -> bool:
            if hit is None or hit.get("error"):
                return False  # a failed turn is tried again
            tel = hit.get("telemetry")
            return tel is None or Path(tel).exists()

        todo = [j for j in jobs if not valid(cache.get(keys_[j]))]
        children: list = []
        hands: list[str] = []
        if todo:
            pairs = max(1, min(cfg.turn_pairs, len(todo)))
            hands, children = self.system.turn_children(pairs, cfg.turn_clock)
            what = (f"real time x{cfg.physics_speed:g}" if cfg.turn_clock == "realtime"
                    else "lockstep")  # fmt: skip
            s.update(0, len(todo), f"starting {pairs} physics ({what}) + controller pairs")
            self.system.start(children, cfg.timeout_s, self.stop)
            s.log(f"physics ({what}) and controller up for hands {', '.join(hands)}")

        def turn_on(hand: str, job: tuple[str, float]) -> dict:
            m, r = job
            request = TurnRequest(
                manifold=self.base_name, method=m, cycles=cfg.cycles, speed=1.0, telemetry=True
            )
            t0 = time.monotonic()
            try:
                reply = retry(
                    lambda: turn(self.system.session, request, hand=hand, radius_cm=r),
                    f"{m} at {r:g} cm", s, wait_s=5.0,
                )  # fmt: skip
                hit = {"true_radius_cm": r, "error": None, **reply.model_dump(mode="json")}
            except BusError as exc:
                hit = {"true_radius_cm": r, "error": str(exc).split("refused the request: ")[-1]}
            self._check()  # a dead child ends the stage (the pool raises it again)
            return hit | {"turn_wall_s": time.monotonic() - t0, "hand": hand}

        finished = 0

        def on_turn(_index: int, job: tuple[str, float], hit: dict, hand: str) -> None:
            # one call at a time: the cache file and the bar need no lock of their own
            nonlocal finished
            finished += 1
            cache.put(keys_[job], hit)
            s.update(finished, len(todo), f"{job[0]}: r = {job[1]:g} cm turned on {hand} "
                     f"({finished}/{len(todo)})")  # fmt: skip

        # each pair takes the next turn when it is free (shared.trial_pool, as the evaluation)
        run_trials(todo, StaticWorkers(hands), nullcontext, turn_on, progress=on_turn)
        turns: dict[str, list] = {m: [] for m in cfg.methods}
        failures = 0
        for m, r in jobs:  # in the order of the methods and radii, whichever pair turned it
            hit = cache.get(keys_[(m, r)])
            if hit.get("error") or not hit.get("success"):
                failures += 1
            turns[m].append(hit)
        self.results["turns"] = {"cycles": cfg.cycles, "methods": turns}
        # Their work is done; the door stage may still run beside and can use the CPU.
        self.system.stop_children(children)
        reused = len(jobs) - len(todo)
        s.note = f"{len(jobs)} turns ({reused} reused), {len(jobs) - failures} turned every cycle"
        rates = report.command_rates(self.results)
        if rates is not None:
            s.note += f"; {rates[0]:.0f} commands/s (median)"
        if report.starved(self.results):
            s.log(
                f"the controller sent a median {rates[0]:.0f} commands a second of the "
                f"physics' {report.CAP_TURNING.state_rate_hz:g}: the machine was short of "
                "CPU for the real-time turns (the report says so)"
            )

    # --- figures ------------------------------------------------------------------------------
    def stage_figures(self, s: Stage) -> None:
        from services.demo import charts, fig5

        fig_dir = self.out / "figures"
        fig_dir.mkdir(parents=True, exist_ok=True)
        cache_dir = self.data / "cache" / "figures"
        cache_dir.mkdir(parents=True, exist_ok=True)
        figures: dict[str, Any] = {"store": {}, "fig5": {}, "charts": {}}
        self.results["figures"] = figures
        methods = self.cfg.methods
        steps = 4
        s.update(0, steps, "Fig. 3 and Fig. 4 (MuJoCo renders) from the store")
        while self._store_figures.is_alive():
            self._store_figures.join(0.2)
            self._check()
        if self._store_figures_error is not None:
            raise DemoError(f"the store's figures: {self._store_figures_error}")
        for method in methods:
            for kind in ("latent", "grid"):
                target = fig_dir / f"fig{3 if kind == 'latent' else 4}-{kind}-{method}.png"
                shutil.copyfile(self._store_figure_path(method, kind), target)
                figures["store"].setdefault(method, {})[kind] = target.name
        k = 0
        # Fig. 5 and the video, from the controller's telemetry.
        k += 1
        s.update(k, steps, "Fig. 5: grasp-and-turn sequences from the telemetry")
        for method, turns in self.results["turns"]["methods"].items():
            for r in FIG5_RADII:
                t = next((t for t in turns if abs(t["true_radius_cm"] - r) < 1e-9), None)
                if t is None or not t.get("telemetry"):
                    continue
                name = f"fig5-{method}-r{r:g}.png"
                title = f"{method}: r = {r:g} cm (estimated {t['estimated_radius_cm']:.2f} cm)"
                try:
                    fig5.figure5(
                        Path(t["telemetry"]), fig_dir / name, cache_dir=cache_dir,
                        cap_radius_cm=r, title=title,
                    )  # fmt: skip
                except ValueError as exc:
                    s.log(f"no Fig. 5 for {method} at {r:g} cm: {exc}")
                    continue
                figures["fig5"].setdefault(method, {})[f"{r:g}"] = name
        k += 1
        s.update(k, steps, "MP4 of the hand turning the cap")
        try:
            video = self._video(fig_dir, cache_dir)
        finally:
            fig5.close_renderers()
        if video:
            figures["video"] = video
        k += 1
        s.update(k, steps, "charts")
        figures["charts"] = charts.write_all(self.results, fig_dir)
        s.note = f"{len(list(fig_dir.iterdir()))} files in {fig_dir}"

    def _video(self, fig_dir: Path, cache_dir: Path) -> str | None:
        from services.demo import fig5

        turns = self.results["turns"]["methods"]
        # The structured manifold at 2.75 cm (an intermediate radius) if it turned, else any.
        order = [(m, r) for m in ("structured", "paper") for r in (2.75, 2.5, 2.0, 3.0)]
        for m, r in order:
            t = next((t for t in turns.get(m, []) if abs(t["true_radius_cm"] - r) < 1e-9), None)
            if t and t.get("telemetry") and t.get("success"):
                break
        else:
            t = next((t for ts in turns.values() for t in ts if t.get("telemetry")), None)
            if t is None:
                return None
            m = next(k for k, ts in turns.items() if t in ts)
            r = t["true_radius_cm"]
        name = f"turn-{m}-r{r:g}.mp4"
        fig5.video(Path(t["telemetry"]), fig_dir / name, cap_radius_cm=r, cache_dir=cache_dir)
        self.results["video_of"] = {"method": m, "radius_cm": r}
        return name

    # --- randomised cap-turning trials ------------------------------------------------------
    def stage_trials(self, s: Stage) -> None:
        """Seeded randomised trials of every cap-turning method (``manifolds evaluate --task
        cap-turning``, in process on the stored manifolds: the bus runner is the same
        procedure, checked by its test), with the success plots."""
        cfg = self.cfg
        fig_dir = self.out / "figures"
        fig_dir.mkdir(parents=True, exist_ok=True)
        plot = fig_dir / "cap-trials.png"
        s.update(0, 1, f"{cfg.cap_trials} trials per method, --perturb {cfg.cap_perturb}")
        report = json.loads(self.system.run_cli(
            "evaluate", "--task", TASK, "--runner", "inprocess", "--workers", INPROCESS_WORKERS,
            "--trials", str(cfg.cap_trials), "--seed", str(cfg.cap_seed),
            "--perturb", cfg.cap_perturb, "--cycles", str(cfg.cycles),
            "--manifold", self.base_name, "--dataset", str(self.data / "dataset.npz"),
            "--trials-file", str(self.data / "cap-trials.json"), "--plot", str(plot), "--json",
            priority=LOCKSTEP_PRIORITY,
        ))  # fmt: skip
        report["plot"] = plot.name
        self.results["cap_trials"] = report
        c = report["methods"].get("structured-closed", {})
        s.note = f"structured-closed {c.get('successes')}/{c.get('trials')}"

    # --- door opening ---------------------------------------------------------------------
    def stage_door(self, s: Stage) -> None:
        """Door opening from DAPG's human demonstrations: train, evaluate every method over
        seeded episodes through a lockstep door physics, replay a success and a failure."""
        from shared import render
        from shared.door_sim import render_replay

        cfg, system = self.cfg, self.system
        fig_dir = self.out / "figures"
        fig_dir.mkdir(parents=True, exist_ok=True)
        steps = 3
        s.update(0, steps, "training the door manifold: 25 human demonstrations, 100 practice")
        trained, human = json.loads(
            system.run_cli("train", "--task", DOOR_TASK, "--json", priority=LOCKSTEP_PRIORITY)
        )
        s.log(
            f"door manifold v{trained['version']}: leave-one-demonstration-out "
            f"{trained['metrics']['lodo_rms_deg']:.2f} deg (ProMP "
            f"{trained['metrics']['lodo_rms_deg_promp']:.2f} deg)"
        )
        s.update(1, steps, f"{cfg.door_trials} seeded episodes per method (in process)")
        plot = fig_dir / "door-evaluation.png"
        # In process: the same trials as on physics workers over the bus (their test), at
        # two thirds of the CPU (no round trip per env step); two threads, so the BC fit and
        # the trials use the second core when the cap stages leave it.
        report = json.loads(system.run_cli(
            "evaluate", "--task", DOOR_TASK, "--trials", str(cfg.door_trials),
            "--seed", str(cfg.door_seed), "--runner", "inprocess", "--workers", INPROCESS_WORKERS,
            "--json", "--plot", str(plot),
            "--trajectories", str(self.data / "door-trajectories"), priority=LOCKSTEP_PRIORITY,
        ))  # fmt: skip
        s.update(2, steps, "MP4 of a success and a failure of the manifold")
        videos = {}
        for outcome, path in report.get("trajectories", {}).get("manifold", {}).items():
            with np.load(path) as t:
                frames = render_replay(t["qpos"], t["door_pos"], size=(480, 360), every=4)
                name = f"door-manifold-{outcome}.mp4"
                render.write_mp4(frames, fig_dir / name, fps=25)  # 50 frames of a 2 s episode
                videos[outcome] = {"file": name, "seed": int(t["seed"]),
                                   "max_hinge": float(t["max_hinge"])}  # fmt: skip
        for m in report["methods"].values():
            m.pop("per_trial", None)  # the report keeps the summary; the plot shows each trial
        self.results["door"] = {
            "trained": trained, "human": human, "evaluation": report, "plot": plot.name,
            "videos": videos,
        }  # fmt: skip
        k = report["methods"].get("manifold", {})
        s.note = f"manifold {k.get('successes')}/{k.get('trials')} opened"

    # --- shutdown and report ----------------------------------------------------------------
    def shutdown(self, s: Stage) -> None:
        system = self.system
        names = system.running()
        s.update(0, 1, "stopping " + ", ".join(reversed(names)))
        system.stop()
        self.system = None
        s.note = f"{len(names)} processes stopped"

    def _write_report(self) -> None:
        from services.demo import report

        order = {name: i for i, name in enumerate(STAGES)}
        self.results["timings"] = [
            {"stage": t.stage, "seconds": t.seconds, "note": t.note, "start_s": t.start_s,
             "beside": t.background}
            for t in sorted(self.progress.timings, key=lambda t: order.get(t.stage, len(order)))
        ]  # fmt: skip
        (self.out / "results.json").write_text(
            json.dumps(self.results, indent=1, default=_json_default)
        )
        report.write(self.results, self.out)

    def stage_report(self, s: Stage) -> None:
        s.update(0, 1, "results.json, README.md, index.html")
        self._write_report()
        s.note = f"{self.out / 'README.md'}, {self.out / 'index.html'}"


def _raise_interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


def run(cfg: DemoConfig, stream: TextIO | None = None) -> int:
    return Pipeline(cfg, stream).run()
