"""Charts of the demo's results (matplotlib, Agg): turning, radius estimates, LORO, contacts."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

# The paper's Fig. 5 windows [% of the cycle]: (opposing contact, any contact).
PAPER_WINDOWS = {2.0: ((14, 34), (14, 42)), 2.75: ((36, 46), (36, 50))}
COLOURS = {"paper": "tab:orange", "structured": "tab:blue", "promp": "tab:green"}


def _mean_deg(entry: dict) -> float:
    d = entry.get("degrees_per_cycle") or []
    return float(np.mean(d)) if d else np.nan


def _save(fig, path: Path) -> str:
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)
    return path.name


def turning(results: dict, path: Path) -> str:
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    trained = set(results["dataset"]["radii_cm"])
    for method, turns in results.get("turns", {}).get("methods", {}).items():
        r = [t["true_radius_cm"] for t in turns]
        y = [_mean_deg(t) if not t.get("error") else np.nan for t in turns]
        ax.plot(r, y, "o-", color=COLOURS.get(method), label=f"{method} manifold, controller")
    for model, runs in results.get("playback", {}).get("models", {}).items():
        label = "contextual ProMP" if model == "promp" else f"{model} manifold"
        ax.plot([x["radius_cm"] for x in runs], [_mean_deg(x) for x in runs], "s--",
                color=COLOURS.get(model), alpha=0.6, label=f"{label}, open loop")  # fmt: skip
    for r in trained:
        ax.axvline(r, color="0.85", lw=0.8, zorder=0)
    ax.axhline(0, color="0.5", lw=0.8)
    ax.set_xlabel("cap radius [cm] (grey lines: trained radii)")
    ax.set_ylabel("cap turned per cycle [deg]")
    ax.legend(fontsize=8)
    ax.set_title("turning: mean degrees per cycle")
    return _save(fig, path)


def radius_estimates(results: dict, path: Path) -> str:
    fig, ax = plt.subplots(figsize=(4.8, 4.2))
    lo, hi = 1.0, 4.0
    for method, turns in results.get("turns", {}).get("methods", {}).items():
        ok = [t for t in turns if not t.get("error")]
        ax.plot([t["true_radius_cm"] for t in ok], [t["estimated_radius_cm"] for t in ok], "o",
                color=COLOURS.get(method), label=method)  # fmt: skip
    ax.plot([lo, hi], [lo, hi], color="0.5", lw=0.8)
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("true cap radius [cm]")
    ax.set_ylabel("estimated by projection [cm]")
    ax.legend(fontsize=8)
    ax.set_title("radius from the grasp posture")
    return _save(fig, path)


def loro(results: dict, path: Path) -> str:
    b = results["baseline"]
    series = {"promp": b["loro"], **b["manifold_loro"]}
    radii = sorted({float(r) for v in series.values() for r in v})
    fig, ax = plt.subplots(figsize=(6, 3.8))
    width = 0.8 / len(series)
    for i, (name, v) in enumerate(series.items()):
        x = np.arange(len(radii)) + (i - (len(series) - 1) / 2) * width
        y = [v.get(f"{r}", v.get(str(r), np.nan)) for r in radii]
        label = "contextual ProMP" if name == "promp" else f"{name} manifold"
        ax.bar(x, y, width, color=COLOURS.get(name), label=label)
    ax.set_xticks(np.arange(len(radii)), [f"{r:g} cm" for r in radii])
    ax.set_ylabel("held-out RMS error [deg]")
    ax.set_title("leave-one-radius-out (joint space)")
    ax.legend(fontsize=8)
    return _save(fig, path)


def contact_windows(results: dict, path: Path) -> str:
    fig, ax = plt.subplots(figsize=(8, 4.6))
    rows, labels = [], []
    for method, turns in results.get("turns", {}).get("methods", {}).items():
        for t in turns:
            c = (t.get("cycles") or [None])[0]
            rows.append((c, COLOURS.get(method)))
            labels.append(f"{method} r={t['true_radius_cm']:g}")
    for r, (opp, anyc) in PAPER_WINDOWS.items():
        rows.append(({"opposing_window_pct": opp, "contact_window_pct": anyc}, "0.3"))
        labels.append(f"paper (IROS'08) r={r:g}")
    for y, (c, colour) in enumerate(rows):
        if not c:
            continue
        if c.get("contact_window_pct"):
            a, b = c["contact_window_pct"]
            ax.barh(y, b - a, left=a, height=0.6, color=colour, alpha=0.3)
        if c.get("opposing_window_pct"):
            a, b = c["opposing_window_pct"]
            ax.barh(y, b - a, left=a, height=0.6, color=colour)
    ax.set_yticks(range(len(labels)), labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlim(0, 100)
    ax.set_xlabel("movement cycle [%] (dark: thumb + finger; light: any contact; first cycle)")
    ax.set_title("contact windows")
    return _save(fig, path)


def write_all(results: dict, out_dir: Path) -> dict[str, str]:
    out_dir = Path(out_dir)
    charts = {}
    for name, fn in (("turning", turning), ("radius", radius_estimates), ("loro", loro),
                     ("contacts", contact_windows)):  # fmt: skip
        charts[name] = fn(results, out_dir / f"chart-{name}.png")
    return charts
