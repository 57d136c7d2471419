"""The paper's Fig. 5 and the turning video, from the controller's telemetry CSV.

The telemetry (``services/controller/runner.py``) has one row per physics state:
``stage`` (grasp / turn), sim time ``t``, the commanded ``phase`` (unwrapped, in
cycles), ``radius_cm`` (the controller's estimate), ``cap_angle``, ``touch_<tip>``
and the physics-corrected posture ``q_<joint>``. Fig. 5 of the paper shows, per
radius, one whole movement cycle (0 % - 100 %) in its first row and the contact period
in detail in its second; here a third row shows which fingertips touch the cap over the
cycle, the opposing-contact window (thumb + a finger, green) and the any-contact window
(yellow), and the cap angle. Frames are drawn with the MuJoCo hand (``shared/render.py``)
in the simulated posture with the cap at its simulated angle; a frame's border is green
when thumb and a finger touch, yellow when only some fingertip does.
"""

from __future__ import annotations

import csv
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from shared.hand_model import JOINT_NAMES
from shared.render import SceneRenderer

TIPS = ("ff", "mf", "rf", "lf", "th")
LAYOUT = "v3"  # part of the cache names: bump when the drawing changes
GREEN = np.array([40, 170, 60], np.uint8)
YELLOW = np.array([230, 180, 20], np.uint8)


@dataclass
class Telemetry:
    stage: np.ndarray  # (n,) str
    t: np.ndarray
    phase: np.ndarray
    radius_cm: np.ndarray
    cap_angle: np.ndarray
    touch: dict[str, np.ndarray]
    q: np.ndarray  # (n, 24)

    @classmethod
    def load(cls, path: Path) -> Telemetry:
        with Path(path).open(newline="") as f:
            rows = list(csv.DictReader(f))
        if not rows:
            raise ValueError(f"{path}: empty telemetry")

        def col(name: str) -> np.ndarray:
            return np.array([float(r[name]) for r in rows])

        return cls(
            stage=np.array([r["stage"] for r in rows]),
            t=col("t"),
            phase=col("phase"),
            radius_cm=col("radius_cm"),
            cap_angle=col("cap_angle"),
            touch={tip: col(f"touch_{tip}").astype(bool) for tip in TIPS},
            q=np.array([[float(r[f"q_{n}"]) for n in JOINT_NAMES] for r in rows]),
        )

    @property
    def opposing(self) -> np.ndarray:
        fingers = self.touch["ff"] | self.touch["mf"] | self.touch["rf"] | self.touch["lf"]
        return self.touch["th"] & fingers

    @property
    def any_contact(self) -> np.ndarray:
        return np.any(np.stack([self.touch[t] for t in TIPS]), axis=0)

    def first_cycle(self) -> np.ndarray:
        """Row indices of the first full turning cycle (phase k .. k+1 after the grasp)."""
        turn = np.flatnonzero(self.stage == "turn")
        if len(turn) == 0:
            raise ValueError("telemetry has no turn rows")
        k = np.floor(self.phase[turn[0]]) + 1
        rows = turn[(self.phase[turn] >= k) & (self.phase[turn] < k + 1)]
        return rows if len(rows) > 1 else turn


def _window(mask: np.ndarray, pct: np.ndarray) -> tuple[float, float] | None:
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return None
    # The longest run, like the controller's windows.
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    run = max(runs, key=len)
    return float(pct[run[0]]), float(pct[run[-1]])


_SCENES: dict[tuple[float, tuple[int, int]], tuple] = {}


def _render(frames_q: np.ndarray, caps: np.ndarray, radius_cm: float, size=(240, 180),
            camera: str = "closeup") -> list[np.ndarray]:  # fmt: skip
    """Frames of the hand in each posture with the cap at its angle.

    Building the scene costs seconds on a busy 2-core machine: one scene and renderer
    per (radius, size) is kept for the process (GL contexts belong to their thread:
    call this from one thread only).
    """
    import mujoco  # noqa: I001

    from shared import scene as sc

    key = (round(float(radius_cm), 6), tuple(size))
    if key not in _SCENES:
        scene = sc.build_scene(sc.SceneParams(cap_radius_cm=float(radius_cm)))
        # No shadows and reflections: 4-5x faster with the software GL of a headless
        # 2-core machine, and the hand and the cap's stripe stay as clear.
        renderer = SceneRenderer(scene, size, shadows=False)
        _SCENES[key] = (scene, mujoco.MjData(scene.model), renderer)
    scene, data, renderer = _SCENES[key]
    out = []
    for q, cap in zip(frames_q, caps, strict=True):
        sc.set_posture(scene, data, q)
        data.qpos[scene.cap_qpos] = cap
        mujoco.mj_forward(scene.model, data)
        out.append(renderer.render(data, camera))
    return out


def close_renderers() -> None:
    for _, _, renderer in _SCENES.values():
        renderer.close()
    _SCENES.clear()


def _border(frame: np.ndarray, colour: np.ndarray | None, w: int = 5) -> np.ndarray:
    if colour is None:
        return frame
    f = frame.copy()
    f[:w], f[-w:], f[:, :w], f[:, -w:] = colour, colour, colour, colour
    return f


def figure5(
    telemetry: Path,
    out: Path,
    *,
    cap_radius_cm: float,
    title: str = "",
    cache_dir: Path | None = None,
) -> dict:
    """Write the Fig. 5 panel for one turn; returns the windows it marks [% of the cycle]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tel = Telemetry.load(telemetry)
    rows = tel.first_cycle()
    k = np.floor(tel.phase[rows[0]])
    pct = (tel.phase[rows] - k) * 100.0
    opp, anyc = tel.opposing[rows], tel.any_contact[rows]
    w_opp, w_any = _window(opp, pct), _window(anyc, pct)
    info = {"opposing_window_pct": w_opp, "contact_window_pct": w_any}
    cached = None
    if cache_dir is not None:
        cached = Path(cache_dir) / f"fig5-{LAYOUT}-{Path(telemetry).stem}.png"
        if cached.exists():
            shutil.copyfile(cached, out)
            return info

    def nearest(p: float) -> int:
        return int(np.argmin(np.abs(pct - p)))

    top = [nearest(p) for p in np.linspace(0, 100, 11)]
    lo, hi = w_any if w_any else (20.0, 50.0)
    margin = max(2.0, 0.1 * (hi - lo))
    detail = [nearest(p) for p in np.linspace(max(0, lo - margin), min(100, hi + margin), 8)]
    sel = top + detail
    frames = _render(tel.q[rows][sel], tel.cap_angle[rows][sel], cap_radius_cm)
    colours = [GREEN if opp[i] else (YELLOW if anyc[i] else None) for i in sel]
    frames = [_border(f, c) for f, c in zip(frames, colours, strict=True)]

    fig = plt.figure(figsize=(16.5, 5.8))
    gs = fig.add_gridspec(3, 11, height_ratios=[1.0, 1.35, 0.9], hspace=0.22, wspace=0.04)
    for j in range(11):
        ax = fig.add_subplot(gs[0, j])
        ax.imshow(frames[j])
        ax.set_axis_off()
        ax.set_title(f"{pct[top[j]]:.0f} %", fontsize=9)
    sub = gs[1, :].subgridspec(1, 8, wspace=0.04)
    for j in range(8):
        ax = fig.add_subplot(sub[0, j])
        ax.imshow(frames[11 + j])
        ax.set_axis_off()
        ax.set_title(f"{pct[detail[j]]:.0f} %", fontsize=9)
    ax = fig.add_subplot(gs[2, :])
    for y, tip in enumerate(TIPS):
        m = tel.touch[tip][rows]
        ax.fill_between(pct, y - 0.35, y + 0.35, where=m, step="mid", color="0.35", lw=0)
    if w_any:
        ax.axvspan(*w_any, color=YELLOW / 255, alpha=0.25, lw=0, label="any contact")
    if w_opp:
        ax.axvspan(*w_opp, color=GREEN / 255, alpha=0.3, lw=0, label="thumb + finger")
    ax.set_yticks(range(len(TIPS)), [t.upper() for t in TIPS])
    ax.set_xlim(0, 100)
    ax.set_xlabel("movement cycle [%]")
    ax.legend(loc="upper right", fontsize=8)
    ax2 = ax.twinx()
    cap_deg = np.degrees(tel.cap_angle[rows] - tel.cap_angle[rows][0])
    ax2.plot(pct, cap_deg, color="tab:blue", lw=1.5)
    ax2.set_ylabel("cap angle [deg]", color="tab:blue")

    def fmt(w):
        return "none" if w is None else f"{w[0]:.0f}-{w[1]:.0f} %"

    fig.suptitle(
        f"{title}\nrow 1: one whole cycle; row 2: the contact period; "
        f"thumb + finger {fmt(w_opp)}, any contact {fmt(w_any)}, cap +{cap_deg[-1]:.1f} deg",
        fontsize=11,
    )
    fig.savefig(out, dpi=80, bbox_inches="tight")
    plt.close(fig)
    if cached is not None:
        shutil.copyfile(out, cached)
    return info


def video(
    telemetry: Path,
    out: Path,
    *,
    cap_radius_cm: float,
    fps: float = 25.0,
    size=(320, 240),
    cache_dir: Path | None = None,
) -> Path:
    """An MP4 of the whole run (grasp and turn) at real sim speed, labelled."""
    from PIL import Image, ImageDraw

    from shared.render import write_mp4

    if cache_dir is not None:
        cached = Path(cache_dir) / f"video-{LAYOUT}-{Path(telemetry).stem}.mp4"
        if cached.exists():
            shutil.copyfile(cached, out)
            return out
    tel = Telemetry.load(telemetry)
    times = np.arange(tel.t[0], tel.t[-1], 1.0 / fps)
    idx = np.searchsorted(tel.t, times).clip(0, len(tel.t) - 1)
    frames = _render(tel.q[idx], tel.cap_angle[idx], cap_radius_cm, size=size)
    cap0 = tel.cap_angle[0]
    labelled = []
    for f, i in zip(frames, idx, strict=True):
        img = Image.fromarray(_border(f, GREEN if tel.opposing[i] else
                                      (YELLOW if tel.any_contact[i] else None), 4))  # fmt: skip
        d = ImageDraw.Draw(img)
        stage = tel.stage[i]
        phase = (tel.phase[i] % 1.0) * 100
        text = f"{stage} {phase:3.0f} %  cap {np.degrees(tel.cap_angle[i] - cap0):+6.1f} deg"
        d.rectangle([0, 0, size[0], 16], fill=(255, 255, 255))
        d.text((6, 2), text, fill=(0, 0, 0))
        labelled.append(np.asarray(img))
    write_mp4(labelled, out, fps=fps)
    if cache_dir is not None:
        shutil.copyfile(out, cached)
    return out
