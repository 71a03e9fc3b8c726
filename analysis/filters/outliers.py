"""Outlier removal: statistical (SOR) and radius (ROR) filters.

Defaults: SOR with 20 neighbours and a 1 sigma multiplier (seed 004 §2.2: "20 points for the mean
distance estimation with a standard deviation multiplier threshold nsigma equal to 1"); ROR with 12
neighbours within 2 mm (seed 003 §2.3: "points with fewer than 12 neighbouring points within 0.002 m").
Seed 004's field-scale ROR (5 cm, 800 neighbours) is reachable through the parameters.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from phenorig.analysis.filters._util import select


def statistical_outlier_removal(
    cloud: o3d.geometry.PointCloud, nb_neighbors: int = 20, std_ratio: float = 1.0
) -> o3d.geometry.PointCloud:
    """Drop points whose mean distance to their ``nb_neighbors`` neighbours exceeds the global mean by more
    than ``std_ratio`` standard deviations (seed 004: 20, 1.0; seed 002 and seed 003 use the same filter)."""
    if len(cloud.points) <= nb_neighbors:
        return o3d.geometry.PointCloud(cloud)
    _, idx = cloud.remove_statistical_outlier(nb_neighbors=nb_neighbors, std_ratio=std_ratio)
    return select(cloud, np.asarray(idx, dtype=np.int64))


def radius_outlier_removal(
    cloud: o3d.geometry.PointCloud, nb_points: int = 12, radius: float = 0.002
) -> o3d.geometry.PointCloud:
    """Drop points with fewer than ``nb_points`` neighbours within ``radius`` metres (seed 003: 12 in 2 mm).

    The neighbour count is only meaningful at the density it was chosen for: seed 003 applies it to
    full-density D435i clouds *before* the 1 mm voxel grid.
    """
    if len(cloud.points) == 0:
        return o3d.geometry.PointCloud(cloud)
    _, idx = cloud.remove_radius_outlier(nb_points=nb_points, radius=radius)
    return select(cloud, np.asarray(idx, dtype=np.int64))
