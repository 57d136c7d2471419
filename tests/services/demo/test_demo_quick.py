"""``manifolds demo --quick --secure`` end to end: real router (authenticated and
access-controlled: every service as its own user, the demo as ``evaluation``), services,
physics, store (SQLite).

The secured bus costs nothing extra here, so CI's one demo run proves the demo works under
the rules too (an open bus is what every other service test runs on). One run for the module (a few minutes on two cores), then its report is checked: the
files exist, the tables are there, the figures are valid PNGs, the numbers are finite
and the estimated radii are near the truth. A second run on the same directory must
reuse the dataset, the manifolds and the turns.
"""

from __future__ import annotations

import json
import math
import os
import re
import sys
from pathlib import Path

import pytest
from PIL import Image

from shared import bus_access
from shared.tasks.cap_turning import TURNED_DEG
from tests.utils import Proc

STAGES = ["services", "record", "train", "baseline", "playback", "turn", "trials", "figures",
          "shutdown", "report"]  # fmt: skip


def _demo(out: Path) -> Proc:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MM_")}
    proc = Proc([sys.executable, "-m", "services.cli", "demo", "--quick", "--secure",
                 "--out", str(out)], env=env, name="demo")  # fmt: skip
    proc.start()
    proc.proc.wait(timeout=1500)
    proc.stop()
    return proc


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory) -> tuple[Path, Proc]:
    out = tmp_path_factory.mktemp("demo") / "report"
    proc = _demo(out)
    assert proc.proc.returncode == 0, proc.output[-6000:]
    return out, proc


@pytest.fixture(scope="module")
def results(demo_run) -> dict:
    out, _ = demo_run
    return json.loads((out / "results.json").read_text())


def _finite(x) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def test_progress_and_wall_time_printed(demo_run):
    _, proc = demo_run
    for i, stage in enumerate(STAGES, start=1):
        assert f"[{i}/{len(STAGES)}] {stage}" in proc.output
    last = [line for line in proc.lines if line.strip()][-1]
    assert re.fullmatch(r"demo finished in \d+\.\d s", last), last


def test_the_bus_was_secured(demo_run, results):
    out, _ = demo_run
    system = results["system"]
    assert system["secure"] is True
    assert system["turn_clock"] == "lockstep"  # --quick's turns: the same whatever the load
    # the router's start line is read back from the config Zenoh parsed, not from our flag
    router_log = (out / "data" / "logs" / "router.log").read_text()
    assert "open bus" not in router_log
    line = next(ln for ln in router_log.splitlines() if "secured bus" in ln)
    assert system["router_config"] in line, line
    assert "user/password authentication" in line and "access control, default deny" in line
    secrets = out / "data" / "secrets"
    assert Path(system["router_config"]).parent == secrets
    for user in ("store", "physics", "datasource", "trainer", "controller", "evaluation"):
        assert (secrets / bus_access.password_file_name(user)).stat().st_mode & 0o077 == 0, user


def test_report_files_and_tables(demo_run, results):
    out, _ = demo_run
    md = (out / "README.md").read_text()
    page = (out / "index.html").read_text()
    for text in (md, page):
        for heading in ("Headline", "The paper's figures", "Trainer evaluation",
                        "Baseline: contextual ProMP", "Comparison with Steffen", "Where our "
                        "manifolds lose", "Timings"):  # fmt: skip
            assert heading in text
        for stage in STAGES[:-1]:
            assert stage in text
        assert "leave-one-radius-out" in text
        assert f"{results['wall_time_s']:.0f} s" in text
    assert page.startswith("<!doctype html>") and page.rstrip().endswith("</html>")
    # The headline table has one row per turn radius.
    for r in results["config"]["turn_radii"]:
        assert re.search(rf"^\| {r:g} \| (trained|intermediate) \|", md, re.M), r


def test_figures_are_valid_pngs(demo_run, results):
    out, _ = demo_run
    figs = results["figures"]
    names = [f for m in figs["store"].values() for f in m.values()]
    names += [f for m in figs["fig5"].values() for f in m.values()]
    names += list(figs["charts"].values())
    assert len(figs["store"]) == 2 and all(
        set(v) == {"latent", "grid"} for v in figs["store"].values()
    )
    assert figs["fig5"], "no Fig. 5 panel: no turn at 2 or 2.75 cm produced telemetry"
    for name in names:
        path = out / "figures" / name
        with Image.open(path) as img:
            img.verify()
        with Image.open(path) as img:
            assert img.format == "PNG" and img.width > 100 and img.height > 100, name
        assert f"figures/{name}" in (out / "README.md").read_text()
    video = out / "figures" / figs["video"]
    assert video.stat().st_size > 10_000
    assert video.read_bytes()[4:8] == b"ftyp"  # an MP4 container


def test_numbers_are_finite_and_sane(results):
    ds = results["dataset"]
    cfg = results["config"]
    assert ds["n_sequences"] == len(cfg["radii"]) * cfg["sequences"]
    assert ds["radii_cm"] == sorted(cfg["radii"])
    for method, m in results["manifolds"].items():
        assert m["version"] >= 1
        for key in ("loo_rms_deg", "loro_rms_deg", "border_jump_deg"):
            assert _finite(m["metrics"][key]) and m["metrics"][key] >= 0, (method, key)
            assert m["metrics"][key] < 90, (method, key)
    b = results["baseline"]
    assert b["loro"] and all(_finite(v) and 0 <= v < 90 for v in b["loro"].values())
    for v in b["manifold_loro"].values():
        assert v.keys() == b["loro"].keys()
    for method, turns in results["turns"]["methods"].items():
        assert [t["true_radius_cm"] for t in turns] == list(cfg["turn_radii"])
        if method == "structured":
            # the structured manifold grasps at every radius and turns forward every cycle
            # (--quick turns in lockstep, so a starved CPU cannot starve the controller)
            for t in turns:
                assert not t.get("error") and t["success"], t
                assert min(t["degrees_per_cycle"]) > TURNED_DEG, t
        for t in turns:
            if t.get("error"):  # a paper-method failure is reported with its reason
                assert isinstance(t["error"], str) and t["error"], t
                continue
            assert _finite(t["estimated_radius_cm"])
            # Every estimate is a radius the manifold was trained on or between them.
            r_lo, r_hi = min(cfg["radii"]), max(cfg["radii"])
            assert r_lo - 1e-6 <= t["estimated_radius_cm"] <= r_hi + 1e-6, (method, t)
            if method == "structured":
                # The paper construction's estimate is reported, not relied on (its time
                # axis is unordered on recorded data, issue 6); the structured one is used.
                assert abs(t["estimated_radius_cm"] - t["true_radius_cm"]) < 0.5, t
            assert all(_finite(d) for d in t["degrees_per_cycle"])
            for c in t["cycles"]:
                for w in (c["opposing_window_pct"], c["contact_window_pct"]):
                    assert w is None or (0 <= w[0] <= w[1] <= 100)
    for runs in results["playback"]["models"].values():
        assert len(runs) == len(cfg["turn_radii"])
        assert all(_finite(d) for x in runs for d in x["degrees_per_cycle"])
    trials = results["cap_trials"]  # the randomised trials: every method, counted honestly
    for r in trials["methods"].values():
        assert r["trials"] == cfg["cap_trials"] and 0 <= r["successes"] <= r["trials"]
        assert r["wilson95"][0] <= r["success_rate"] <= r["wilson95"][1]
    assert trials["plot"] == "cap-trials.png" and trials["runner"] == "inprocess"
    assert {t["stage"] for t in results["timings"]} == set(STAGES)
    assert all(_finite(t["seconds"]) and t["seconds"] >= 0 for t in results["timings"])
    assert _finite(results["wall_time_s"])


def test_rerun_reuses_what_is_valid(demo_run, results):
    out, _ = demo_run
    again = _demo(out)
    assert again.proc.returncode == 0, again.output[-6000:]
    assert "matches (radii, sequences, seed, demonstrator): reused" in again.output
    assert again.output.count("already in the store, reused") == 2
    second = json.loads((out / "results.json").read_text())
    assert second["dataset"]["sha256"] == results["dataset"]["sha256"]
    assert all(m["reused"] for m in second["manifolds"].values())
    turns = [t for ts in results["turns"]["methods"].values() for t in ts]
    ok = [t for t in turns if not t.get("error")]  # failed turns are tried again
    assert f"{len(turns)} turns ({len(ok)} reused)" in again.output
    for method, ts in results["turns"]["methods"].items():
        for before, after in zip(ts, second["turns"]["methods"][method], strict=True):
            if not before.get("error"):
                assert after == before
