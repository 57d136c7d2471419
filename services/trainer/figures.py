"""Figures (PNG, matplotlib Agg): the latent distribution (the paper's Fig. 3) and the table."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from shared.evaluation import table_cells  # noqa: E402
from shared.manifold import RADIUS_DIM, TIME_DIM, Manifold  # noqa: E402


def _png(fig: plt.Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def latent_distribution(manifold: Manifold, title: str | None = None) -> bytes:
    """Latent parameters: time/phase horizontally, radius [cm] vertically (cf. Fig. 3)."""
    u = manifold.ukr
    X = u.X_
    ids = u.sequence_ids_ if u.sequence_ids_ is not None else np.zeros(len(X), dtype=int)
    phase = manifold.latent_to_phase(X[:, TIME_DIM]) * 100.0
    radius = manifold.latent_to_radius(X[:, RADIUS_DIM])
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    radii = np.unique(np.round(radius, 6))
    cmap = plt.get_cmap("viridis")
    for k, s in enumerate(np.unique(ids)):
        rows = ids == s
        r = float(np.mean(radius[rows]))
        colour = cmap(np.searchsorted(radii, np.round(r, 6)) / max(len(radii) - 1, 1))
        # a small vertical offset per sequence so the sequences of one radius are visible
        offset = ((k % 5) - 2) * 0.03
        ax.plot(phase[rows], radius[rows] + offset, ".", ms=3.5, color=colour, alpha=0.85)
    ax.set_xlabel("time within the movement [%]" + (" (periodic)" if manifold.is_periodic else ""))
    ax.set_ylabel("cap radius [cm]")
    ax.set_xlim(-2, 102)
    ax.set_title(title or f"latent parameters ({manifold.method} method, N={len(X)})")
    ax.grid(alpha=0.3)
    return _png(fig)


def evaluation_table(evaluations: dict[str, dict[str, float]], title: str = "evaluation") -> bytes:
    """The evaluation table of one or more methods as an image."""
    methods = list(evaluations)
    labels, cells = table_cells(evaluations)
    rows = [[cells[label].get(m, "") for m in methods] for label in labels]
    fig, ax = plt.subplots(figsize=(3.2 + 1.6 * len(methods), 0.32 * len(labels) + 0.8))
    ax.axis("off")
    t = ax.table(cellText=rows, rowLabels=labels, colLabels=methods, loc="center", cellLoc="right")
    t.auto_set_font_size(False)
    t.set_fontsize(9)
    t.scale(1.0, 1.25)
    ax.set_title(title)
    return _png(fig)


def write(
    directory: str | Path,
    name: str,
    manifold: Manifold,
    evaluations: dict[str, dict[str, float]],
) -> list[Path]:
    """Write ``<name>-latent.png`` and ``<name>-evaluation.png``; return the paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    paths = [directory / f"{name}-latent.png", directory / f"{name}-evaluation.png"]
    paths[0].write_bytes(latent_distribution(manifold))
    paths[1].write_bytes(evaluation_table(evaluations, title=f"evaluation: {name}"))
    return paths
