"""PNG preview of segmented plants: side view (x-z) and top view (x-y), organs coloured.

Drawn on the Agg backend (:mod:`phenorig.analysis.figures`), so previews render headless on a cluster node. The stem is grey, each
leaf gets a colour of tab20 in bottom-up order (leaf 1 = first colour), unassigned points are
light; the leaf index is written at each leaf's tip so a user can match rows of ``leaves.csv``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from phenorig.analysis.figures import new_figure, save_figure
from phenorig.analysis.segment.organs import LABEL_SCENE, LABEL_STEM


def label_colors(labels: np.ndarray) -> np.ndarray:
    """RGB in [0, 1] per point: scene light grey, stem dark grey, leaves tab20 bottom-up."""
    from matplotlib import colormaps

    cmap = colormaps["tab20"]
    col = np.tile(np.array([0.82, 0.82, 0.82]), (len(labels), 1))
    col[labels == LABEL_STEM] = (0.35, 0.35, 0.35)
    leaf = labels > LABEL_STEM
    col[leaf] = np.asarray(cmap((labels[leaf] - 2) % 20))[:, :3]
    return col


def render_preview(
    path: str | Path, points: np.ndarray, labels: np.ndarray, title: str = "", max_points: int = 60000
) -> Path:
    """Write the side + top view PNG of ``points`` coloured by organ ``labels``."""
    pts = np.asarray(points)
    lab = np.asarray(labels)
    if len(pts) > max_points:
        idx = np.random.default_rng(0).choice(len(pts), max_points, replace=False)
        pts, lab = pts[idx], lab[idx]
    col = label_colors(lab)
    order = np.argsort(lab == LABEL_SCENE)[::-1]  # scene first, organs drawn on top
    fig, (a, b) = new_figure((12, 6), dpi=100, ncols=2)
    for ax, (i, j, name) in zip((a, b), ((0, 2, "side (x-z)"), (0, 1, "top (x-y)")), strict=True):
        if len(pts):
            ax.scatter(pts[order, i], pts[order, j], c=col[order], s=0.5, linewidths=0)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("z [m]" if j == 2 else "y [m]")
        ax.set_title(name)
        for k in np.unique(lab[lab > LABEL_STEM]) if len(lab) else []:
            p = pts[lab == k]
            tip = p[np.argmax(np.linalg.norm(p[:, :2] - np.median(pts[:, :2], axis=0), axis=1))]
            ax.annotate(str(int(k) - 1), (tip[i], tip[j]), fontsize=8)
    fig.suptitle(title)
    return save_figure(fig, path, dpi=90)
