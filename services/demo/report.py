"""The demo report: ``README.md`` and ``index.html`` from the results of one run.

Both are rendered from the same list of blocks (headings, paragraphs, tables, images,
a video), so they always say the same thing. Every number comes from ``results``
(``<out>/results.json``); the comparison with the paper is worded from them too.
"""

from __future__ import annotations

import html
import math
import statistics
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from services.demo.charts import PAPER_WINDOWS
from shared.tasks.cap_turning import SPEC as CAP_TURNING

#: real-time turns whose controller sent fewer commands than this share of the physics'
#: state rate (median over the turns) were short of CPU: the report says so. Measured in
#: full demos on 2 cores: medians of 104-110 a second (of 250) with 1-4 of 18 turns
#: failed, 189-244 with 0-1 (README, "Again on 2026-12-24").
STARVED_SHARE = 0.6

# Blocks: ("h1"|"h2"|"h3", text) ("p", text) ("ul", [items]) ("table", headers, rows)
# ("img", src, caption) ("video", src, caption) ("code", text)
Block = tuple


def _f(x: Any, fmt: str = "{:.2f}", none: str = "—") -> str:
    if x is None:
        return none
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    return fmt.format(v) if math.isfinite(v) else none


def _turn_clock(system: dict) -> str:
    """How the turns' physics ran: "at 4x real time" or "in lockstep" (results of runs
    before the clock was a choice were real time)."""
    if system.get("turn_clock", "realtime") == "lockstep":
        return "in lockstep"
    return f"at {system['physics_speed']:g}x real time"


def _win(w: Any) -> str:
    return "—" if not w else f"{w[0]:.0f}–{w[1]:.0f} %"


def _mean(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def _turn_at(results: dict, method: str, r: float) -> dict | None:
    for t in results.get("turns", {}).get("methods", {}).get(method, []):
        if abs(t["true_radius_cm"] - r) < 1e-9:
            return t
    return None


def _play_at(results: dict, model: str, r: float) -> dict | None:
    for x in results.get("playback", {}).get("models", {}).get(model, []):
        if abs(x["radius_cm"] - r) < 1e-9:
            return x
    return None


def _deg_cell(entry: dict | None) -> str:
    if entry is None:
        return "—"
    if entry.get("error"):
        return "failed: " + entry["error"].split(":")[0]
    d = entry.get("degrees_per_cycle") or []
    if not d:
        return "no full cycle"
    per = " / ".join(f"{x:.1f}" for x in d)
    return f"{_mean(d):.1f} ({per})"


def _first_cycle(entry: dict | None) -> dict | None:
    if not entry or entry.get("error"):
        return None
    c = entry.get("cycles") or []
    return c[0] if c else None


# --- tables ------------------------------------------------------------------------------
def headline(results: dict) -> tuple[list[str], list[list[str]]]:
    methods = list(results.get("turns", {}).get("methods", {}))
    trained = set(results["dataset"]["radii_cm"])
    radii = sorted({t["true_radius_cm"] for m in methods for t in results["turns"]["methods"][m]})
    headers = ["r [cm]", ""]
    for m in methods:
        headers += [f"{m}: est. r [cm]", f"{m}: deg/cycle", f"{m}: contact (thumb+finger / any)"]
    headers += ["ProMP open loop: deg/cycle"]
    rows = []
    for r in radii:
        row = [f"{r:g}", "trained" if r in trained else "intermediate"]
        for m in methods:
            t = _turn_at(results, m, r)
            c = _first_cycle(t)
            est = None if not t or t.get("error") else t.get("estimated_radius_cm")
            row += [
                _f(est),
                _deg_cell(t),
                "—"
                if c is None
                else f"{_win(c.get('opposing_window_pct'))} / {_win(c.get('contact_window_pct'))}",
            ]
        row.append(_deg_cell(_play_at(results, "promp", r)))
        rows.append(row)
    return headers, rows


def trainer_table(results: dict) -> tuple[list[str], list[list[str]]]:
    """The trainer's evaluation of each manifold, as the trainer formats it."""
    from shared.evaluation import table_cells

    methods = list(results["manifolds"])
    labels, cells = table_cells({m: results["manifolds"][m]["metrics"] for m in methods})
    return ["metric", *methods], [
        [label] + [cells[label].get(m, "") for m in methods] for label in labels
    ]


def baseline_table(results: dict) -> tuple[list[str], list[list[str]]]:
    b = results["baseline"]
    methods = list(b["manifold_loro"])
    radii = sorted(float(r) for r in b["loro"])
    headers = ["held-out radius", "contextual ProMP"] + [f"{m} manifold" for m in methods]
    rows = []
    for r in radii:
        key = str(r)
        rows.append([f"{r:g} cm", _f(b["loro"].get(key))]
                    + [_f(b["manifold_loro"][m].get(key)) for m in methods])  # fmt: skip
    rows.append(
        ["mean", _f(b["loro_mean"])]
        + [_f(_mean(list(b["manifold_loro"][m].values()))) for m in methods]
    )
    return headers, rows


def success_counts(results: dict) -> dict[str, dict[str, Any]]:
    """Per approach: radii where every cycle turned (> 0.5 deg), mean deg/cycle."""
    out: dict[str, dict[str, Any]] = {}
    for m, turns in results.get("turns", {}).get("methods", {}).items():
        ok = [t for t in turns if not t.get("error") and t.get("success")]
        out[f"{m} manifold, controller (radius inferred)"] = {
            "turned": len(ok),
            "of": len(turns),
            "mean": _mean(
                [_mean(t.get("degrees_per_cycle") or []) for t in turns if not t.get("error")]
            ),  # fmt: skip
            "failed": [
                t["true_radius_cm"] for t in turns if t.get("error") or not t.get("success")
            ],
        }
    for model, runs in results.get("playback", {}).get("models", {}).items():
        label = "contextual ProMP" if model == "promp" else f"{model} manifold"
        ok = [x for x in runs if x.get("turned")]
        out[f"{label}, open loop (true radius given)"] = {
            "turned": len(ok),
            "of": len(runs),
            "mean": _mean([_mean(x.get("degrees_per_cycle") or []) for x in runs]),
            "failed": [x["radius_cm"] for x in runs if not x.get("turned")],
        }
    return out


def success_table(results: dict) -> tuple[list[str], list[list[str]]]:
    rows = []
    for label, s in success_counts(results).items():
        failed = ", ".join(f"{r:g}" for r in s["failed"]) or "none"
        rows.append([label, f"{s['turned']}/{s['of']}", _f(s["mean"], "{:.1f}"), failed])
    return ["approach", "radii turned every cycle", "mean deg/cycle", "not turned at [cm]"], rows


def timings_table(results: dict) -> tuple[list[str], list[list[str]]]:
    def note(t: dict) -> str:
        # a stage run beside the others (services/demo/pipeline.py) overlaps their times
        beside = f"beside, from {t.get('start_s', 0):.0f} s; " if t.get("beside") else ""
        return beside + t.get("note", "")

    rows = [[t["stage"], f"{t['seconds']:.1f}", note(t)] for t in results["timings"]]
    rows.append(["**total (wall)**", f"**{results.get('wall_time_s', 0):.1f}**", ""])
    return ["stage", "seconds", "what happened"], rows


# --- the comparison with the paper -----------------------------------------------------------
def comparison(results: dict) -> list[Block]:
    blocks: list[Block] = []
    turns = results.get("turns", {}).get("methods", {})
    rows = []
    for r, (opp, anyc) in PAPER_WINDOWS.items():
        for m in turns:
            c = _first_cycle(_turn_at(results, m, r))
            rows.append([
                f"{r:g} cm", m, f"{opp[0]}–{opp[1]} % / up to {anyc[1]} %",
                "—" if c is None else f"{_win(c.get('opposing_window_pct'))} / "
                f"{_win(c.get('contact_window_pct'))}",
                _deg_cell(_turn_at(results, m, r)),
            ])  # fmt: skip
    blocks.append(("h3", "Fig. 5: contact windows and turning at r = 2 cm and 2.75 cm"))
    blocks.append((
        "table",
        ["radius", "our method", "paper: thumb+finger / any contact",
         "ours: thumb+finger / any contact (1st cycle)", "ours: deg/cycle"],
        rows,
    ))  # fmt: skip
    notes = []
    for m in turns:
        c2 = _first_cycle(_turn_at(results, m, 2.0))
        c275 = _first_cycle(_turn_at(results, m, 2.75))
        if c2 and c275 and c2.get("contact_fraction") is not None:
            f2, f275 = c2["contact_fraction"], c275["contact_fraction"]
            if f2 > f275 + 0.05:
                same = "longer for the smaller cap, as in the paper"
            elif f275 > f2 + 0.05:
                same = "shorter for the smaller cap, unlike the paper"
            else:
                same = "about the same for both caps, unlike the paper"
            notes.append(
                f"{m}: fingertips touch the cap for {f2:.0%} of the first cycle at 2 cm and "
                f"{f275:.0%} at 2.75 cm: {same} (14–42 % vs 36–50 % of the cycle there)."
            )
    if notes:
        blocks.append(("ul", notes))
    b = results["baseline"]
    ms = results["manifolds"]
    paper_m = ms.get("paper", {}).get("metrics", {})
    struct_m = ms.get("structured", {}).get("metrics", {})
    items = [
        "**Hand and simulator.** The paper drives its own hand model in Vortex from a "
        "CyberGlove II; we use the Shadow Dexterous Hand model of MuJoCo (gymnasium-robotics "
        "MJCF, 24 joints, 20 position actuators with coupled distal joints) and a hinged cap "
        "with small friction. Contacts, friction cones and actuator strength differ, so "
        "degrees per cycle and contact windows are not comparable in absolute terms.",
        "**Demonstrations.** The paper records five human demonstrations per radius with a "
        "data glove; we record a seeded scripted demonstrator (fingertip goals on the rim, IK, "
        "human-like variation and tremor) through the same physics, keeping the "
        "physics-corrected joint angles, 30–45 postures per sequence as in the paper. Our "
        "demonstrations are more alike than a person's, which flatters every learner, and "
        "they contain a long still hold while squeezing, which a person's need not.",
        "**Fig. 3.** Reproduced: the paper method's latent parameters lie on the "
        "discrete training radii, time horizontally. " + _order_note(paper_m, struct_m),
        "**Fig. 4.** Reproduced with the MuJoCo hand at the trained radii and the ones "
        "between them (the store draws the intermediate rows from the manifold at radii it "
        "has no data for). The paper judges the generalisation by eye; we also measure it: "
        f"leave-one-radius-out error {_f(paper_m.get('loro_rms_deg'))} deg (paper method), "
        f"{_f(struct_m.get('loro_rms_deg'))} deg (structured), "
        f"{_f(b.get('loro_mean'))} deg (contextual ProMP).",
        "**Fig. 5 and turning.** The paper shows one turn at each of 2 and 2.75 cm, both "
        "successful, with a longer contact period for the smaller cap. " + _turn_note(results),
        "**Border jump.** The paper notes the abrupt 100 % → 0 % jump and calls it irrelevant "
        f"for turning; we measure {_f(paper_m.get('border_jump_deg'), '{:.1f}')} deg for the "
        f"paper method and {_f(struct_m.get('border_jump_deg'), '{:.1f}')} deg for the "
        "structured (periodic) manifold, which is the follow-up the paper's conclusion asks for.",
        "**Grasp and radius.** The paper grasps with its Experience-based Grasping algorithm "
        "and projects the grasp posture into the manifold; we close the hand along the "
        "manifold itself until thumb and a finger touch, then project the physics-corrected "
        "posture (same idea, simpler grasp). The paper shows two radii; we run nine. The "
        "paper's radius coordinate is the radius in cm with a unit kernel bandwidth, which "
        "blends neighbouring radii: its postures at 1.5 cm are those of a ~2.1 cm cap and at "
        "3.5 cm of a ~2.9 cm cap, so its estimates saturate at the ends of the range "
        "(docs/controller.md); the structured manifold spaces the radii 1.5 bandwidths apart.",
    ]
    blocks.append(("h3", "What we changed and where we differ"))
    blocks.append(("ul", items))
    # Where the manifold loses.
    losses = []
    for m, v in b["manifold_loro"].items():
        for r, e in v.items():
            p = b["loro"].get(r)
            if p is not None and e > p:
                losses.append(
                    f"leave-one-radius-out at {float(r):g} cm: the {m} manifold {e:.2f} deg vs "
                    f"the contextual ProMP {p:.2f} deg"
                )
    counts = success_counts(results)
    promp = next((v for k, v in counts.items() if k.startswith("contextual ProMP")), None)
    for k, v in counts.items():
        if promp is not None and "controller" in k and v["turned"] < promp["turned"]:
            losses.append(
                f"turning: {k} turned at {v['turned']}/{v['of']} radii, the open-loop ProMP at "
                f"{promp['turned']}/{promp['of']}"
            )
        manifold_open = promp is not None and "open loop" in k and "ProMP" not in k
        if manifold_open and None not in (v["mean"], promp["mean"]) and v["mean"] < promp["mean"]:
            losses.append(
                f"open-loop turning: {k} {v['mean']:.1f} deg/cycle on average, the ProMP "
                f"{promp['mean']:.1f} deg/cycle"
            )
    for k, v in counts.items():
        if v["failed"]:
            losses.append(f"{k}: did not turn every cycle at " +
                          ", ".join(f"{r:g}" for r in v["failed"]) + " cm")  # fmt: skip
    blocks.append(("h3", "Where our manifolds lose"))
    blocks.append(("ul", losses or ["Nowhere in this run's numbers."]))
    return blocks


def _order_note(paper_m: dict, struct_m: dict) -> str:
    frac = paper_m.get("monotonic_fraction")
    if frac is None:
        return ""
    s = struct_m.get("monotonic_fraction", float("nan"))
    if frac < 0.9:
        return (
            f"Unlike the paper's picture, their time order does not survive our recorded data: "
            f"only {frac:.0%} of the sequences keep a strictly increasing latent time (the "
            "near-identical postures of the hold phase end up in arbitrary order); the "
            f"structured method's chronological-order hint keeps {s:.0%}."
        )
    return (
        f"{frac:.0%} of the sequences keep a strictly increasing latent time ({s:.0%} "
        "structured): the paper method's UKR trainings keep every latent between its sequence "
        "neighbours inside the fixed interval (docs/trainer.md); trained without that, the "
        "near-identical postures of our demonstrations' hold phase end up in arbitrary order."
    )


def command_rates(results: dict) -> tuple[float, float] | None:
    """(median, least) commands per second of simulated time the controller sent in the
    turns that ran; None if none ran."""
    rates = [
        t["command_rate_hz"]
        for turns in results.get("turns", {}).get("methods", {}).values()
        for t in turns
        if not t.get("error") and t.get("command_rate_hz") is not None
    ]
    return (float(statistics.median(rates)), float(min(rates))) if rates else None


def starved(results: dict) -> bool:
    """True if the real-time turns' controller fell behind the physics (short of CPU)."""
    rates = command_rates(results)
    realtime = results.get("system", {}).get("turn_clock", "realtime") == "realtime"
    return realtime and rates is not None and rates[0] < STARVED_SHARE * CAP_TURNING.state_rate_hz


def _feed_note(results: dict) -> str:
    rates = command_rates(results)
    if rates is None:
        return ""
    text = (
        f" The controller sent a median {rates[0]:.0f} commands a second of simulated time "
        f"(least {rates[1]:.0f}; physics publishes {CAP_TURNING.state_rate_hz:g} states)."
    )
    if starved(results):
        text += (
            " **The machine was short of CPU for the real-time turns**: the controller fell "
            "behind the physics, so a turn that failed here may have failed for the machine, "
            "not for the method (`--physics-speed 2` asks for half the CPU; "
            "`--turn-clock lockstep` does not depend on the load)."
        )
    return text


def _turn_note(results: dict) -> str:
    parts = []
    for m, turns in results.get("turns", {}).get("methods", {}).items():
        ok = [t for t in turns if not t.get("error") and t.get("success")]
        est = [abs(t["estimated_radius_cm"] - t["true_radius_cm"]) for t in turns
               if not t.get("error")]  # fmt: skip
        mean_err = _mean(est)
        parts.append(
            f"the {m} manifold turned the cap in every cycle at {len(ok)} of {len(turns)} radii"
            + (
                f" (radius estimate off by {mean_err:.2f} cm on average)"
                if mean_err is not None
                else ""
            )  # fmt: skip
        )
    return ("We ran every radius: " + "; ".join(parts) + ".") if parts else ""


# --- the document ------------------------------------------------------------------------
def blocks(results: dict) -> list[Block]:
    cfg = results["config"]
    ds = results["dataset"]
    figs = results.get("figures", {})
    mode = "quick (CI)" if cfg.get("quick") else "full"
    out: list[Block] = [("h1", "Manipulation Manifolds: demo report")]
    out.append((
        "p",
        f"`manifolds demo` ({mode}), {datetime.now(UTC):%Y-%m-%d %H:%M} UTC, wall time "
        f"**{results.get('wall_time_s', 0):.0f} s**. Dataset: {ds['n_sequences']} sequences, "
        f"{ds['n_postures']} postures, radii {', '.join(f'{r:g}' for r in ds['radii_cm'])} cm, "
        f"seed {ds['seed']}, {ds['demonstrator_version']} "
        f"({'reused' if ds['reused'] else 'recorded in this run'}; sha256 {ds['sha256'][:12]}). "
        f"Turns: {results['turns']['cycles']} cycles per radius, physics "
        f"{_turn_clock(results['system'])}.{_feed_note(results)} Open-loop playback: "
        f"{results['playback']['cycles']} cycles.",
    ))  # fmt: skip
    out.append(("h2", "Headline: grasp, estimate the radius, turn"))
    out.append(
        (
            "p",
            "Per cap radius (only physics knows it): the radius the controller inferred by "
            "projecting its grasp posture into the manifold, the cap degrees gained per full "
            "cycle (mean, then each cycle), and the first cycle's contact windows "
            "(thumb + finger / any fingertip, % of the cycle). Last column: the contextual ProMP "
            "baseline played open loop at the true radius.",
        )
    )
    out.append(("table", *headline(results)))
    out.append(("h2", "The paper's figures, from this run"))
    store = figs.get("store", {})
    for m, f in store.items():
        out.append(("img", f"figures/{f['latent']}",
                    f"Fig. 3 ({m}): latent parameters, time horizontally, radius vertically."))  # fmt: skip
    for m, f in store.items():
        out.append(("img", f"figures/{f['grid']}",
                    f"Fig. 4 ({m}): postures on a grid over time × radius, MuJoCo Shadow hand, "
                    "trained and intermediate radii; the smallest cap in every cell."))  # fmt: skip
    for m, f in figs.get("fig5", {}).items():
        for r, name in f.items():
            out.append(("img", f"figures/{name}",
                        f"Fig. 5 ({m}, r = {r} cm): one cycle, the contact period, the contacts "
                        "(green border: thumb + finger, yellow: any fingertip)."))  # fmt: skip
    if figs.get("video"):
        v = results.get("video_of", {})
        out.append(("video", f"figures/{figs['video']}",
                    f"The hand grasping and turning the cap ({v.get('method')} manifold, "
                    f"r = {v.get('radius_cm')} cm), sim time."))  # fmt: skip
    for key, caption in (
        ("turning", "Degrees per cycle at every radius: controller (closed loop) and open loop."),
        ("radius", "Estimated against true radius."),
        ("contacts", "Contact windows of the first cycle, with the paper's for 2 and 2.75 cm."),
        ("loro", "Leave-one-radius-out error: manifolds and contextual ProMP."),
    ):
        if key in figs.get("charts", {}):
            out.append(("img", f"figures/{figs['charts'][key]}", caption))
    out.append(("h2", "Trainer evaluation"))
    out.append(
        (
            "p",
            "As stored with each manifold (docs/trainer.md): leave-one-out reconstruction, "
            "leave-one-radius-out (each inner radius held out, the method re-run, held-out "
            "postures phase-aligned by projection at that radius), the 100 % → 0 % border jump.",
        )
    )
    out.append(("table", *trainer_table(results)))
    out.append(("h2", "Baseline: contextual ProMP"))
    b = results["baseline"]
    out.append(
        (
            "p",
            f"{b['method']}: one ProMP per demonstration (time-normalised), a GMM over "
            "[radius, PCA of the weights], conditioned on the radius. Same leave-one-radius-out "
            "folds and the same phase alignment and RMS as the trainer's metric "
            f"(shared/promp.py); fitting all radii took {b['fit_time_s']:.2f} s, the folds "
            f"{b['loro_time_s']:.2f} s.",
        )
    )
    out.append(("h3", "Joint-space error, held-out radius [deg RMS]"))
    out.append(("table", *baseline_table(results)))
    out.append(("h3", "Turning success"))
    out.append(
        (
            "p",
            "Closed loop: the controller grasps, infers the radius and turns (manifolds only: "
            "the ProMP has no radius inference). Open loop: each model's movement at the true "
            "radius played through the lockstep physics (services/demo/playback.py: the scene reset "
            "with the hand in the model's 0 % posture, 2.2 s per cycle, no feedback), the same "
            "protocol for all three.",
        )
    )
    out.append(("table", *success_table(results)))
    if results.get("cap_trials"):
        out += cap_trial_blocks(results["cap_trials"])
    if results.get("door"):
        out += door_blocks(results["door"])
    out.append(("h2", "Comparison with Steffen, Haschke, Ritter (IROS 2008)"))
    out += comparison(results)
    out.append(("h2", "Timings"))
    out.append(("table", *timings_table(results)))
    out.append(("h2", "How this was run"))
    sysinfo = results["system"]
    out.append(("ul", [
        f"router {sysinfo['router']}, store {sysinfo['store']} (SQLite under data/store), "
        "physics-rec (lockstep, hand rec) for recording and open-loop playback, physics "
        f"({_turn_clock(sysinfo)}, hand rh) and controller for the turns, datasource, trainer",
        "manifolds: " + ", ".join(
            f"{v['name']} v{v['version']} ({'reused' if v['reused'] else 'trained now'})"
            for v in results["manifolds"].values()
        ),
        "raw results: results.json; service logs: data/logs/; telemetry: data/telemetry/",
    ]))  # fmt: skip
    return out


def cap_trial_blocks(ev: dict) -> list[Block]:
    """Randomised cap-turning trials: every method on the same seeded, perturbed scenes."""
    out: list[Block] = [("h2", "Randomised trials: success rates with intervals")]
    out.append((
        "p",
        f"Every method ran the same {ev['trials']} seeded scenes (seeds {ev['seed']}.."
        f"{ev['seed'] + ev['trials'] - 1}, --perturb {ev['perturb']}: "
        + ", ".join(f"{k} {lo:g}..{hi:g}" for k, (lo, hi) in ev["perturbation"].items())
        + f"), {ev['cycles']} cycles; success: {ev['success_rule']} "
        f"(manifolds evaluate --task cap-turning, {ev['runner']} runner).",
    ))  # fmt: skip
    head = ["method", "succeeded", "rate", "95 % Wilson", "net deg/cycle (median)",
            "max backward [deg] (median / max)", "radius within 0.2 cm", "regrasps"]  # fmt: skip
    rows = []
    for name, r in ev["methods"].items():
        lo, hi = r["wilson95"]
        w, n = r["radius_within_tolerance"]
        b = r["max_backward_deg"] or {}
        rows.append([
            name, f"{r['successes']}/{r['trials']}", _f(r["success_rate"]), f"{lo:.2f}-{hi:.2f}",
            _f((r["net_deg_per_cycle"] or {}).get("median"), "{:.1f}"),
            f"{_f(b.get('median'), '{:.1f}')} / {_f(b.get('max'), '{:.1f}')}",
            f"{w}/{n}" if n else "—", _f(r["regrasps_mean"]),
        ])  # fmt: skip
    out.append(("table", head, rows))
    if ev.get("plot"):
        out.append(("img", f"figures/{ev['plot']}",
                    "Success rate over cap radius, bottle offset and cap friction, per method."))  # fmt: skip
    return out


def door_blocks(door: dict) -> list[Block]:
    """The door-opening section: DAPG's 25 human demonstrations, every method's episodes."""
    ev, tr = door["evaluation"], door["trained"]
    m = tr["metrics"]
    out: list[Block] = [("h2", "Second task: opening a door from 25 human demonstrations")]
    out.append((
        "p",
        f"The door manifold (time x door position x, y, z) was trained from DAPG's 25 "
        f"human demonstrations (Adroit hand on a 4-DoF arm, 28 joints; data/dapg-door) "
        f"and stored as {door['human']['name']} v{door['human']['version']} (method "
        f"manifold-human); {tr['name']} v{tr['version']} (method manifold) adds the "
        f"{m.get('practice_successes', 0):.0f} successful of "
        f"{m.get('practice_episodes', 0):.0f} practice episodes of its own strategy on env seeds "
        f"0..{m.get('practice_episodes', 1) - 1:.0f}, which no evaluation uses. "
        f"Leave-one-demonstration-out error over "
        f"the 24 hand joints: **{m['lodo_rms_deg']:.2f} deg** RMS (contextual ProMP "
        f"{m['lodo_rms_deg_promp']:.2f} deg). Every method ran the same {ev['trials']} "
        f"env-seeded episodes (seeds {ev['seed']}..{ev['seed'] + ev['trials'] - 1}, 200 steps "
        f"of 10 ms) through a lockstep door physics; success: {ev['success_rule']}.",
    ))  # fmt: skip
    head = ["method", "opened", "rate", "95 % Wilson", "max hinge [rad]", "steps to open",
            "DAPG rule (>25 steps open)"]  # fmt: skip
    rows = []
    for name, r in ev["methods"].items():
        lo, hi = r["wilson95"]
        rows.append([
            name, f"{r['successes']}/{r['trials']}", _f(r["success_rate"]), f"{lo:.2f}-{hi:.2f}",
            _f(r["max_hinge_mean"]), _f(r["steps_to_success_median"], "{:.0f}"),
            f"{r['dapg_successes']}/{r['trials']}",
        ])  # fmt: skip
    out.append(("table", head, rows))
    out.append(("img", f"figures/{door['plot']}",
                "Success over door position (x horizontally, z vertically), one panel per "
                "method: green opened, red failed."))  # fmt: skip
    for outcome, v in door.get("videos", {}).items():
        out.append(("video", f"figures/{v['file']}",
                    f"The manifold strategy, a {outcome} (seed {v['seed']}, hinge reached "
                    f"{v['max_hinge']:.2f} rad)."))  # fmt: skip
    return out


# --- rendering ------------------------------------------------------------------------------
def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def to_markdown(doc: list[Block]) -> str:
    lines: list[str] = []
    for b in doc:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            lines += ["#" * int(kind[1]) + " " + b[1], ""]
        elif kind == "p":
            lines += [b[1], ""]
        elif kind == "ul":
            lines += [f"- {item}" for item in b[1]] + [""]
        elif kind == "table":
            headers, rows = b[1], b[2]
            lines.append("| " + " | ".join(_md_cell(h) for h in headers) + " |")
            lines.append("| " + " | ".join("---" for _ in headers) + " |")
            lines += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in rows]
            lines.append("")
        elif kind == "img":
            lines += [f"![{b[2]}]({b[1]})", "", f"*{b[2]}*", ""]
        elif kind == "video":
            lines += [f"[{b[2]}]({b[1]})", ""]
        elif kind == "code":
            lines += ["```", b[1], "```", ""]
    return "\n".join(lines)


def _inline(text: str) -> str:
    """Escape, then the little inline markdown we use: **bold**, `code`."""
    import re

    t = html.escape(str(text), quote=False)
    t = re.sub(r"\*\*(.+?)\*\*", r"<b>\1</b>", t)
    return re.sub(r"`(.+?)`", r"<code>\1</code>", t)


CSS = """
body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;
line-height:1.45;color:#222}
table{border-collapse:collapse;margin:0.5em 0 1.2em;font-size:0.9em}
th,td{border:1px solid #ccc;padding:3px 8px;text-align:left}
th{background:#f3f3f3}
figure{margin:1em 0}figcaption{font-size:0.9em;color:#555}
img,video{max-width:100%;border:1px solid #ddd}
code{background:#f5f5f5;padding:0 3px}
"""


def to_html(doc: list[Block]) -> str:
    parts = ["<!doctype html><html><head><meta charset='utf-8'>",
             "<title>Manipulation Manifolds: demo report</title>",
             f"<style>{CSS}</style></head><body>"]  # fmt: skip
    for b in doc:
        kind = b[0]
        if kind in ("h1", "h2", "h3"):
            parts.append(f"<{kind}>{_inline(b[1])}</{kind}>")
        elif kind == "p":
            parts.append(f"<p>{_inline(b[1])}</p>")
        elif kind == "ul":
            parts.append("<ul>" + "".join(f"<li>{_inline(i)}</li>" for i in b[1]) + "</ul>")
        elif kind == "table":
            head = "".join(f"<th>{_inline(h)}</th>" for h in b[1])
            body = "".join(
                "<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in row) + "</tr>" for row in b[2]
            )
            parts.append(f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>")
        elif kind == "img":
            parts.append(
                f"<figure><img src='{html.escape(b[1])}' alt='{html.escape(b[2])}'>"
                f"<figcaption>{_inline(b[2])}</figcaption></figure>"
            )
        elif kind == "video":
            parts.append(
                f"<figure><video src='{html.escape(b[1])}' controls loop muted autoplay></video>"
                f"<figcaption>{_inline(b[2])}</figcaption></figure>"
            )
        elif kind == "code":
            parts.append(f"<pre><code>{html.escape(b[1])}</code></pre>")
    parts.append("</body></html>")
    return "\n".join(parts)


def rewrite(out: Path) -> tuple[Path, Path]:
    """Write the report again from ``<out>/results.json`` (no services needed)."""
    import json

    return write(json.loads((Path(out) / "results.json").read_text()), Path(out))


def write(results: dict, out: Path) -> tuple[Path, Path]:
    out = Path(out)
    doc = blocks(results)
    md = out / "README.md"
    page = out / "index.html"
    md.write_text(to_markdown(doc))
    page.write_text(to_html(doc))
    return md, page


if __name__ == "__main__":  # python -m services.demo.report REPORT_DIR
    import sys

    for path in rewrite(Path(sys.argv[1] if len(sys.argv) > 1 else "report")):
        print(path)
