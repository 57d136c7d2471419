"""The trainer's figures (PNG): the latent distribution (the paper's Fig. 3, :mod:`shared.figures`)
and the evaluation table."""

from __future__ import annotations

from pathlib import Path

from shared.evaluation import table_cells
from shared.figures import latent_png, png
from shared.manifold import Manifold


def evaluation_table(evaluations: dict[str, dict[str, float]], title: str = "evaluation") -> bytes:
    """The evaluation table of one or more methods as an image."""
    methods = list(evaluations)
    labels, cells = table_cells(evaluations)
    rows = [[cells[label].get(m, "") for m in methods] for label in labels]
    from matplotlib.figure import Figure

    fig = Figure(figsize=(3.2 + 1.6 * len(methods), 0.32 * len(labels) + 0.8))
    ax = fig.add_subplot()
    ax.axis("off")
    t = ax.table(cellText=rows, rowLabels=labels, colLabels=methods, loc="center", cellLoc="right")
    t.auto_set_font_size(False)
    t.set_fontsize(9)
    t.scale(1.0, 1.25)
    ax.set_title(title)
    return png(fig)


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
    title = f"latent parameters ({manifold.method} method, N={manifold.n_samples})"
    paths[0].write_bytes(latent_png(manifold.ukr, manifold, title=title))
    paths[1].write_bytes(evaluation_table(evaluations, title=f"evaluation: {name}"))
    return paths
