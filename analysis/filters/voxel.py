"""Voxel-grid down-sampling: the points of each cubic voxel are replaced by their centroid.

Default voxel 1 mm (seed 003 §2.3: "packed into a 0.001 m side voxel grid ... coordinate positions of
the points in each voxel were averaged"); seed 004 merges passes with 3 mm; seed 001 uses the same
filter as its last pre-processing step.
"""

from __future__ import annotations

import open3d as o3d


def voxel_down_sample(cloud: o3d.geometry.PointCloud, voxel_size: float = 0.001) -> o3d.geometry.PointCloud:
    """Centroid of every occupied ``voxel_size`` (m) cube; colours and normals are averaged too."""
    if voxel_size <= 0:
        msg = f"voxel_size must be > 0 m, got {voxel_size}; pass e.g. 0.001 (seed 003) or 0.003 (seed 004)"
        raise ValueError(msg)
    return cloud.voxel_down_sample(voxel_size)
