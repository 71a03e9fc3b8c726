"""Colour filters that keep plant (green) points: seed 001 Table 1, seed 002 G - R > 7, seed 003 ExG + Otsu.

All masks work on 8-bit RGB values (Open3D stores colours in [0, 1]; they are scaled by 255). A cloud
without colours raises ValueError, since a colour filter on it would silently keep or drop everything.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from phenorig.analysis.filters._util import select


@dataclass(frozen=True)
class Table1Thresholds:
    """Seed 001 Table 1 (min, max) ranges of the green colour of maize points, eq. 1-2."""

    s_rgb: tuple[float, float] = (165.0, 642.0)
    abs_rg: tuple[float, float] = (35.0, 255.0)
    abs_bg: tuple[float, float] = (16.0, 255.0)
    r_rg: tuple[float, float] = (0.098, 0.697)
    r_bg: tuple[float, float] = (0.032, 0.670)


def _rgb255(cloud: o3d.geometry.PointCloud) -> np.ndarray:
    if not cloud.has_colors():
        msg = "colour filter on a cloud without colours; deproject with colour or skip the colour stage"
        raise ValueError(msg)
    return np.asarray(cloud.colors, dtype=np.float64) * 255.0


def table1_color_mask(cloud: o3d.geometry.PointCloud, t: Table1Thresholds = Table1Thresholds()) -> np.ndarray:
    """True for points inside every seed 001 Table 1 range and with g > r and g > b (seed 001 §2.3)."""
    rgb = _rgb255(cloud)
    r, g, b = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    s = r + g + b  # seed 001 eq. 1
    abs_rg, abs_bg = np.abs(r - g), np.abs(b - g)
    safe = np.where(s > 0, s, 1.0)
    r_rg, r_bg = abs_rg / safe, abs_bg / safe  # seed 001 eq. 2

    def inside(v: np.ndarray, rng: tuple[float, float]) -> np.ndarray:
        return (v >= rng[0]) & (v <= rng[1])

    return (
        inside(s, t.s_rgb)
        & inside(abs_rg, t.abs_rg)
        & inside(abs_bg, t.abs_bg)
        & inside(r_rg, t.r_rg)
        & inside(r_bg, t.r_bg)
        & (g > r)
        & (g > b)
    )


def g_minus_r_mask(cloud: o3d.geometry.PointCloud, threshold: float = 7.0) -> np.ndarray:
    """True where G - R > ``threshold`` (seed 002 §2.2.3: 7 separates plants from shadows and soil)."""
    rgb = _rgb255(cloud)
    return (rgb[:, 1] - rgb[:, 0]) > threshold


def otsu_threshold(values: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold maximising the between-class variance of a 1-D sample (used by seed 003)."""
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0 or v.min() == v.max():
        return float(v.min()) if v.size else 0.0
    hist, edges = np.histogram(v, bins=bins)
    centres = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(hist).astype(float)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres)
    mu0 = m0 / np.where(w0 > 0, w0, 1)
    mu1 = (m0[-1] - m0) / np.where(w1 > 0, w1, 1)
    between = w0 * w1 * (mu0 - mu1) ** 2
    return float(edges[1:][int(np.argmax(between))])


def exg_otsu_mask(cloud: o3d.geometry.PointCloud) -> np.ndarray:
    """True where the excess green ExG = 2G - R - B is above its Otsu threshold (seed 003 §2.3).

    Otsu splits any sample in two, so on an all-plant cloud it cuts plant in half: use it on scenes
    that still hold soil / pot points.
    """
    rgb = _rgb255(cloud)
    exg = 2 * rgb[:, 1] - rgb[:, 0] - rgb[:, 2]
    return exg > otsu_threshold(exg)


def apply_mask(cloud: o3d.geometry.PointCloud, mask: np.ndarray) -> o3d.geometry.PointCloud:
    """The points of ``cloud`` where ``mask`` is True (a new cloud)."""
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != (len(cloud.points),):
        msg = f"mask has shape {mask.shape}, cloud has {len(cloud.points)} points; build the mask from this cloud"
        raise ValueError(msg)
    return select(cloud, mask)
