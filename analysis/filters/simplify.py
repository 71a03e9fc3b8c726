"""Curvature-adaptive grid simplification (seed 000 §2.4.1, eq. 1-8).

The bounding box (eq. 1) and the point count give a base grid side D' = beta * cbrt(gamma * V / N)
(eq. 4; eq. 2 as printed is garbled, eq. 4 is the consistent form: the side of a cube holding
``gamma`` points at the cloud's mean volume density). Every point gets the surface variation
sigma = l0 / (l0 + l1 + l2) of its k-neighbourhood (eq. 5-6); the global mean sigma is the threshold
(eq. 7) and each grid cell's mean sigma (eq. 8) classifies it: a cell with D_i <= D is a non-detail
cell simplified on a coarse grid (``beta_flat``), a detail cell (D_i > D) keeps a fine grid
(``beta_detail``). Each (sub-)cell keeps its original point nearest to the cell centroid, so no
coordinates are invented (unlike a voxel centroid).

Seed 000 reports ~25 % fewer points at preserved shape (Table 1, rate = (P - P_i) / P, eq. 18 as the
table's numbers imply) but does not print gamma or beta. Our defaults (gamma = 1, beta_flat = 0.105,
beta_detail = 0.0525) were chosen on simulated maize sampled at Table 1's raw counts so the median rate lands near 25 %;
``bench/filters.py`` measures the rate and the shape error against random decimation at the same rate.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from phenorig.analysis.filters._util import knn, pca_normals_curvature, points_of, select


def point_curvature(cloud: o3d.geometry.PointCloud, k: int = 16) -> np.ndarray:
    """Surface variation sigma = l0 / (l0 + l1 + l2) of every point over its k nearest neighbours
    (seed 000 eq. 5-6); 0 on a plane, 1/3 for isotropic scatter."""
    pts = points_of(cloud)
    if len(pts) < 4:
        return np.zeros(len(pts))
    _, idx = knn(pts, k)
    return pca_normals_curvature(pts, idx)[1]


def _nearest_to_cell_centroid(pts: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Indices (into pts) of the point nearest to its cell's centroid, one per distinct key row."""
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    n_cells = inv.max() + 1
    counts = np.bincount(inv, minlength=n_cells).astype(float)
    centroid = np.stack([np.bincount(inv, weights=pts[:, j], minlength=n_cells) for j in range(3)], axis=1)
    centroid /= counts[:, None]
    d2 = ((pts - centroid[inv]) ** 2).sum(axis=1)
    order = np.lexsort((d2, inv))  # by cell, then by distance
    first = np.ones(len(order), dtype=bool)
    first[1:] = inv[order][1:] != inv[order][:-1]
    return order[first]


def curvature_adaptive_simplify(
    cloud: o3d.geometry.PointCloud,
    gamma: float = 1.0,
    beta_flat: float = 0.105,
    beta_detail: float = 0.0525,
    k: int = 16,
) -> o3d.geometry.PointCloud:
    """Seed 000 §2.4.1 simplification; returns the kept subset of the input points (colours kept).

    Raises ValueError for non-positive parameters.
    """
    if gamma <= 0 or beta_flat <= 0 or beta_detail <= 0 or k < 3:
        msg = f"gamma, beta_flat, beta_detail must be > 0 and k >= 3 (got {gamma}, {beta_flat}, {beta_detail}, {k})"
        raise ValueError(msg)
    pts = points_of(cloud)
    n = len(pts)
    if n < k + 1:
        return o3d.geometry.PointCloud(cloud)
    lo = pts.min(axis=0)
    box = np.maximum(pts.max(axis=0) - lo, 1e-6)  # seed 000 eq. 1
    base = np.cbrt(gamma * float(np.prod(box)) / n)  # seed 000 eq. 2/4 without beta
    sigma = point_curvature(cloud, k)  # seed 000 eq. 6
    threshold = float(sigma.mean())  # seed 000 eq. 7
    coarse = np.floor((pts - lo) / (beta_flat * base)).astype(np.int64)
    _, inv = np.unique(coarse, axis=0, return_inverse=True)
    inv = inv.ravel()
    cell_mean = np.bincount(inv, weights=sigma) / np.bincount(inv)  # seed 000 eq. 8
    detail = cell_mean[inv] > threshold
    fine = np.floor((pts - lo) / (beta_detail * base)).astype(np.int64)
    # detail cells on the fine grid, the rest on the coarse grid; a flag column keeps the grids apart
    keys = np.where(detail[:, None], fine, coarse)
    keys = np.concatenate([keys, detail[:, None].astype(np.int64)], axis=1)
    keep = _nearest_to_cell_centroid(pts, keys)
    return select(cloud, np.sort(keep))
