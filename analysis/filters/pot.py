"""Pot and plate removal on a levelled cloud (plant frame: soil plane at z = 0, z up).

Everything at or below the soil (the soil itself, the pot's outer wall, the turntable plate) is cut at
``soil_tolerance``; the pot rim, which stands a little above the soil, is found as a ring: a circle
fitted by RANSAC to the points of the low slab 0 < z < ``rim_height`` (algebraic Kasa fit). Points
within ``rim_tolerance`` of that circle in the slab are removed, with everything outside the circle
up to the rim's measured top (98th percentile of the ring's heights): low sugar-beet blades lying
out over the rim stay. A plant's stem is thin and sits at the centre, so it never supports a
pot-sized circle.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from phenorig.analysis.filters._util import points_of, select


def _circle_from_3(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    a = np.c_[2 * p[:, :2], np.ones(3)]
    b = (p[:, :2] ** 2).sum(axis=1)
    if abs(np.linalg.det(a)) < 1e-12:
        return None
    cx, cy, c = np.linalg.solve(a, b)
    r2 = c + cx**2 + cy**2
    return (np.array([cx, cy]), float(np.sqrt(r2))) if r2 > 0 else None


def fit_rim_circle(
    xy: np.ndarray, tolerance: float = 0.004, min_radius: float = 0.03, iterations: int = 300, seed: int = 0
) -> tuple[np.ndarray, float, np.ndarray] | None:
    """RANSAC circle (centre, radius, inlier mask) in 2-D points, or None when none of >= min_radius fits."""
    if len(xy) < 20:
        return None
    rng = np.random.default_rng(seed)
    best: tuple[np.ndarray, float, np.ndarray] | None = None
    pts3 = np.c_[xy, np.zeros(len(xy))]
    for _ in range(iterations):
        c = _circle_from_3(pts3[rng.choice(len(xy), 3, replace=False)])
        if c is None or c[1] < min_radius or c[1] > 1.0:
            continue
        inl = np.abs(np.linalg.norm(xy - c[0], axis=1) - c[1]) < tolerance
        if best is None or inl.sum() > best[2].sum():
            best = (c[0], c[1], inl)
    return best


def remove_pot(
    cloud: o3d.geometry.PointCloud,
    soil_tolerance: float = 0.005,
    rim_height: float = 0.04,
    rim_tolerance: float = 0.006,
    min_rim_fraction: float = 0.3,
) -> o3d.geometry.PointCloud:
    """Drop soil, pot and plate from a levelled cloud (see module doc); returns the plant points."""
    pts = points_of(cloud)
    if len(pts) == 0:
        return o3d.geometry.PointCloud(cloud)
    keep = pts[:, 2] > soil_tolerance
    slab = keep & (pts[:, 2] < rim_height)
    fit = fit_rim_circle(pts[slab, :2], tolerance=rim_tolerance)
    if fit is not None and fit[2].mean() >= min_rim_fraction:
        centre, radius, _ = fit
        ring = np.abs(np.linalg.norm(pts[:, :2] - centre, axis=1) - radius) < rim_tolerance
        # the rim and everything outside it up to the rim's top (pot lip, plate edge); a blade lying
        # out over the rim is above it, so the slab is cut only to the rim's measured top
        rim_top = float(np.quantile(pts[slab & ring, 2], 0.98)) + rim_tolerance / 2
        outside = np.linalg.norm(pts[:, :2] - centre, axis=1) > radius - rim_tolerance
        keep &= ~(slab & (ring | outside) & (pts[:, 2] <= rim_top))
    return select(cloud, keep)
