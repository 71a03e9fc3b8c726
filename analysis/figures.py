"""Headless matplotlib figures: one place that picks the Agg backend and writes PNGs.

Plots are made on cluster workers and in CI without a display, so the backend is forced to Agg
before pyplot is imported, and every figure is closed after saving (a season's worth of plots
would otherwise pile up in pyplot's figure manager).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any


def new_figure(figsize: tuple[float, float], dpi: int = 110, **subplots: Any) -> tuple[Any, Any]:
    """``plt.subplots`` on the Agg backend: (figure, axes)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt.subplots(figsize=figsize, dpi=dpi, **subplots)


def save_figure(fig: Any, path: str | os.PathLike[str], *, dpi: int | None = None) -> Path:
    """Lay out, write ``path`` (creating its folder) and close ``fig``; returns the path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, **({"dpi": dpi} if dpi else {}))
    plt.close(fig)
    return path
