"""Point-cloud denoising: seed 000 §2.4.2 bilateral filter, and Laplacian smoothing as its baseline.

Bilateral (seed 000 eq. 9-15, after Jones / Fleishman): each point of the feature-rich region moves
along its normal, p' = p + alpha * n (eq. 10), with

    alpha = sum_i w1(|p - p_i|) w2(<p_i - p, n>) <p_i - p, n> / sum_i w1(|p - p_i|) w2(<p_i - p, n>)  (eq. 11)

(eq. 11 as printed repeats w1 and the inner product; this is the form of the cited bilateral filter),
w1(x) = exp(-x^2 / 2 sigma1^2), w2(y) = exp(-y^2 / 2 sigma2^2) (eq. 12-13), sigma1 = the neighbourhood
radius max |p - p_i| (eq. 14) and sigma2 = the standard deviation of the projections (eq. 15). The
region split (eq. 9): points whose surface variation is above the mean are "rich" and are filtered;
the others (the paper's "single region") are kept as they are.

Laplacian (the paper's comparison, Table 2): p' = p + lambda * (mean(p_i) - p), iterated; it shrinks
surfaces and rounds edges, which is why the bilateral filter beats it (15.57 / 1.57 mm vs 19.74 / 2.54 mm
max / mean error).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from phenorig.analysis.filters._util import knn, pca_normals_curvature, points_of, with_points


def bilateral_denoise(
    cloud: o3d.geometry.PointCloud, k: int = 16, iterations: int = 2, rich_region_only: bool = False
) -> o3d.geometry.PointCloud:
    """Seed 000 §2.4.2 bilateral point-cloud filter (see module doc); returns moved points, same order.

    Seed 000 prints no k or iteration count. With RGB-D noise the surface variation of flat leaf
    parts is noise-dominated, so restricting the filter to the "rich" region (eq. 9 split,
    ``rich_region_only=True``) leaves most of the noise in place; by default every point is
    filtered, twice, over 16 neighbours (bench/filters.py compares both against the truth).
    """
    pts = points_of(cloud)
    if len(pts) <= k:
        return o3d.geometry.PointCloud(cloud)
    for _ in range(max(1, iterations)):
        dist, idx = knn(pts, k)
        normals, curv = pca_normals_curvature(pts, idx)
        diff = pts[idx] - pts[:, None, :]  # p_i - p
        h = np.einsum("nkj,nj->nk", diff, normals)  # <p_i - p, n>
        sigma1 = np.maximum(dist.max(axis=1, keepdims=True), 1e-12)  # seed 000 eq. 14
        sigma2 = np.maximum(h.std(axis=1, ddof=1, keepdims=True), 1e-12)  # seed 000 eq. 15
        w = np.exp(-(dist**2) / (2 * sigma1**2)) * np.exp(-(h**2) / (2 * sigma2**2))  # eq. 12-13
        alpha = (w * h).sum(axis=1) / np.maximum(w.sum(axis=1), 1e-12)  # seed 000 eq. 11
        if rich_region_only:
            alpha = np.where(curv > curv.mean(), alpha, 0.0)  # seed 000 eq. 9 region split
        pts = pts + alpha[:, None] * normals  # seed 000 eq. 10
    return with_points(cloud, pts)


def laplacian_smooth(
    cloud: o3d.geometry.PointCloud, k: int = 20, lam: float = 0.5, iterations: int = 3
) -> o3d.geometry.PointCloud:
    """Umbrella-operator Laplacian smoothing over k neighbours (seed 000's baseline, Table 2)."""
    pts = points_of(cloud)
    if len(pts) <= k:
        return o3d.geometry.PointCloud(cloud)
    for _ in range(max(1, iterations)):
        _, idx = knn(pts, k)
        pts = pts + lam * (pts[idx].mean(axis=1) - pts)
    return with_points(cloud, pts)
