"""The manifold's figures: ``latent.png`` (paper Fig. 3) and ``grid.png`` (Fig. 4).

``latent.png`` is drawn with matplotlib (Agg, no pyplot state). ``grid.png``
renders hand postures over a regular grid of the latent space (time in
columns, radius in rows with the intermediate radii between the trained ones)
with the MuJoCo Shadow hand through :mod:`shared.render`; when that cannot
render, :class:`FigureUnavailable` says why (the route answers 503).
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np

from services.store import compute
from shared import figures as shared_figures
from shared.errors import UnavailableError
from shared.hand_model import N_JOINTS

CELL_W, CELL_H = 200, 150


class FigureUnavailable(UnavailableError):
    """The figure cannot be produced on this machine (renderer missing or failing)."""


def latent_png(loaded: compute.Loaded, *, title: str) -> bytes:
    """Fig. 3 (:func:`shared.figures.latent_png`)."""
    return shared_figures.latent_png(loaded.ukr, loaded.manifold, title=title)


def _renderer() -> Any:
    try:
        from shared import render
    except Exception as exc:  # noqa: BLE001 - ImportError, or MuJoCo/GL failing at import
        raise FigureUnavailable(f"the MuJoCo hand renderer is not available: {exc}") from None
    return render


def grid_png(loaded: compute.Loaded, *, title: str) -> bytes:
    """Fig. 4: postures at t = 0..100% (columns) x radii incl. intermediate ones (rows)."""
    manifold = loaded.manifold
    if manifold is None or manifold.n_params != 1:
        raise compute.Unsupported("grid.png needs a 2-D latent space (time, radius)")
    if manifold.posture_dim != N_JOINTS:
        raise compute.Unsupported(f"grid.png needs {N_JOINTS}-D hand postures")
    render = _renderer()
    phases = compute.GRID_PHASES
    radii = compute.grid_radii(manifold)
    P, R = np.meshgrid(phases, radii)  # rows: radius, columns: time
    postures = np.asarray(manifold.evaluate(P.ravel(), R.ravel()), dtype=np.float64)
    # As in the paper, every cell shows the same (smallest) cap as a comparison aid.
    try:
        frames = render.render_postures(postures, float(radii.min()), size=(CELL_W, CELL_H))
    except Exception as exc:  # noqa: BLE001 - any renderer failure means "unavailable here"
        raise FigureUnavailable(f"rendering the hand with MuJoCo failed: {exc}") from None
    frames = [np.asarray(f, dtype=np.uint8) for f in frames]
    if len(frames) != len(postures):
        raise FigureUnavailable(
            f"renderer returned {len(frames)} frames for {len(postures)} postures"
        )
    return _compose(frames, phases, radii, title)


def _compose(
    frames: list[np.ndarray], fractions: np.ndarray, radii: np.ndarray, title: str
) -> bytes:
    from PIL import Image, ImageDraw

    rows, cols = len(radii), len(fractions)
    h, w = frames[0].shape[:2]
    left, top = 70, 46
    sheet = Image.new("RGB", (left + cols * w, top + rows * h), "white")
    draw = ImageDraw.Draw(sheet)
    draw.text((8, 6), title, fill="black")
    for j, frac in enumerate(fractions):
        draw.text((left + j * w + w // 2 - 14, 26), f"t={frac:.0%}", fill="black")
    for i, radius in enumerate(radii):
        draw.text((6, top + i * h + h // 2 - 6), f"r={radius:.3g}cm", fill="black")
        for j in range(cols):
            frame = frames[i * cols + j][..., :3]
            sheet.paste(Image.fromarray(frame), (left + j * w, top + i * h))
    buf = io.BytesIO()
    sheet.save(buf, format="PNG", optimize=True)
    return buf.getvalue()
