"""Offscreen rendering to PNG and MP4 (headless EGL)."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from shared import render
from shared.capturn import CapTurnCycle


def hand_pixel_fraction(frame: np.ndarray) -> float:
    """Share of light, colourless pixels: the hand's material (the scene has no other)."""
    f = frame.astype(int)
    light = f.min(axis=2) > 150
    grey = (f.max(axis=2) - f.min(axis=2)) < 30
    return float(np.mean(light & grey))


def test_render_postures_png_and_mp4(tmp_path: Path) -> None:
    cycle = CapTurnCycle(cap_radius_cm=2.5)
    postures = np.array([cycle.posture_at(p) for p in (0.0, 0.4)])
    frames = render.render_postures(postures, cap_radius_cm=2.5, camera="closeup", size=(160, 120))
    assert [f.shape for f in frames] == [(120, 160, 3)] * 2
    assert all(hand_pixel_fraction(f) > 0.05 for f in frames)
    assert not np.array_equal(frames[0], frames[1])
    png = render.to_png(frames[1])
    assert Image.open(io.BytesIO(png)).size == (160, 120)
    out = render.write_mp4(frames * 5, tmp_path / "cycle.mp4", fps=10)
    assert out.stat().st_size > 1000
    tiled = render.grid(frames, columns=2)
    assert tiled.shape[1] > 2 * 160
