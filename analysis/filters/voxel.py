"""Voxel-grid down-sampling: the points of each cubic voxel are replaced by their centroid.

Default voxel 1 mm (seed 003 §2.3: "packed into a 0.001 m side voxel grid ... coordinate positions of
the points in each voxel were averaged"); seed 004 merges passes with 3 mm; seed 001 uses the same
filter as its last pre-processing step.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d


def voxel_down_sample(cloud: o3d.geometry.PointCloud, voxel_size: float = 0.001) -> o3d.geometry.PointCloud:
    """Centroid of every occupied ``voxel_size`` (m) cube; colours and normals are averaged too."""
    if voxel_size <= 0:
        msg = f"voxel_size must be > 0 m, got {voxel_size}; pass e.g. 0.001 (seed 003) or 0.003 (seed 004)"
        raise ValueError(msg)
    return cloud.voxel_down_sample(voxel_size)


def voxel_means(points: np.ndarray, colors: np.ndarray | None, voxel_size: float) -> tuple[np.ndarray, np.ndarray | None]:
    """The same voxel centroids (and mean colours) as :func:`voxel_down_sample`, by sorting integer
    voxel keys in NumPy instead of Open3D's hash map: on 4 M points 1.15 s against 9.8 s here,
    equal values in another point order (the grid starts half a voxel below the points' minimum,
    as Open3D's does). A moving platform's merge holds tens of millions of points (a 1.8 m
    two-sided row: 17 M, 102 s in Open3D)."""
    if voxel_size <= 0:
        msg = f"voxel_size must be > 0 m, got {voxel_size}; pass e.g. 0.001 (seed 003) or 0.003 (seed 004)"
        raise ValueError(msg)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return pts.copy(), None if colors is None else np.zeros((0, 3))
    lo = pts.min(axis=0) - voxel_size / 2
    k = np.floor((pts - lo) / voxel_size).astype(np.int64)
    dims = k.max(axis=0) + 1
    key = (k[:, 0] * dims[1] + k[:, 1]) * dims[2] + k[:, 2]
    _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
    n = len(cnt)

    def mean(v: np.ndarray) -> np.ndarray:
        return np.stack([np.bincount(inv, v[:, j], n) for j in range(3)], axis=1) / cnt[:, None]

    return mean(pts), None if colors is None else mean(np.asarray(colors, dtype=np.float64))
