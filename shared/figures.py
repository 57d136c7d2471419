"""Figures of a fitted manifold that more than one service draws (matplotlib, no pyplot).

:func:`latent_png` is the paper's Fig. 3: the latent parameters, time horizontally and
the task parameter (the cap radius) vertically; the trainer writes it next to its
evaluation and the store serves it (``GET /manifolds/<name>/figures/latent.png``).
Drawn with ``matplotlib.figure.Figure`` (no global pyplot state), so it is safe in a
server's worker threads.
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np


def png(fig: Any) -> bytes:
    """A matplotlib Figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def latent_png(ukr: Any, manifold: Any | None = None, *, title: str) -> bytes:
    """Fig. 3: every training sample's latent position, one colour per sequence.

    With the manifold's conventions (``shared.manifold.Manifold``) the axes are the phase
    of the movement [%] and the cap radius [cm] (each sequence of one radius a little
    apart, so that they can be told from each other); without them, the raw latent dims.
    """
    from matplotlib import colormaps
    from matplotlib.figure import Figure  # imported on first use: it is slow to import

    X = np.asarray(ukr.X_, dtype=np.float64)
    seq = getattr(ukr, "sequence_ids_", None)
    ids = np.zeros(len(X), dtype=int) if seq is None else np.asarray(seq)
    if manifold is not None:
        x = np.asarray(manifold.latent_to_phase(X[:, 0])) * 100.0
        axis = manifold.axes[0]  # the first parameter (the cap radius, the door's x)
        y = np.asarray(axis.from_latent(X[:, axis.dim]), dtype=np.float64)
        xlabel = "time within the movement [%]" + (" (periodic)" if manifold.is_periodic else "")
        ylabel = "cap radius [cm]" if axis.name == "radius_cm" else axis.name
    elif X.shape[1] >= 2:
        x, y, xlabel, ylabel = X[:, 0], X[:, 1], "latent dim 0 (time)", "latent dim 1"
    else:
        x, y, xlabel, ylabel = X[:, 0], ids.astype(float), "latent dim 0 (time)", "sequence id"
    fig = Figure(figsize=(7.5, 4.2))
    ax = fig.add_subplot()
    sequences = np.unique(ids)
    cmap = colormaps["viridis"]
    colours = np.linspace(0.0, 1.0, max(len(sequences), 1))
    for k, (s, c) in enumerate(zip(sequences, colours, strict=True)):
        rows = ids == s
        offset = ((k % 5) - 2) * 0.03 if manifold is not None else 0.0
        ax.plot(x[rows], y[rows] + offset, ".", ms=3.5, color=cmap(c), alpha=0.85)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if manifold is not None:
        ax.set_xlim(-2, 102)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return png(fig)


__all__ = ["latent_png", "png"]
