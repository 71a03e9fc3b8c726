"""Clustering: Euclidean clusters for background removal (seed 001 §2.3) and density clusters that
split a row into plants (seed 003 §2.3: "minimum of 40 points and a critical distance of 0.04 m")."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from phenorig.analysis.filters._util import points_of, select


def euclidean_clusters(cloud: o3d.geometry.PointCloud, tolerance: float = 0.01, min_points: int = 1) -> np.ndarray:
    """Label of every point (-1 = too small a cluster): points closer than ``tolerance`` (m) are joined.

    Seed 001 grows clusters from a KD-tree neighbourhood with a distance threshold it does not print;
    1 cm joins a maize leaf to its stem at D435i density while separating the plant from a wall.
    Computed as the connected components of the ``tolerance``-ball graph (what PCL's Euclidean
    cluster extraction computes); clusters with fewer than ``min_points`` are labelled -1.
    """
    if len(cloud.points) == 0:
        return np.zeros(0, dtype=np.int64)
    # DBSCAN with min_points = 1 makes every point a core point: its clusters are exactly the
    # connected components of the tolerance-ball graph
    # dense clouds: cluster a tolerance/3 voxel copy (same connectivity up to a third of the
    # tolerance) and give every point the label of its voxel's representative
    work = cloud.voxel_down_sample(tolerance / 3) if len(cloud.points) > 20000 else cloud
    labels = np.asarray(work.cluster_dbscan(eps=tolerance, min_points=1), dtype=np.int64)
    if work is not cloud:
        from scipy.spatial import cKDTree

        _, nearest = cKDTree(np.asarray(work.points)).query(np.asarray(cloud.points), workers=-1)
        labels = labels[nearest]
    counts = np.bincount(labels)
    labels = np.where(counts[labels] >= min_points, labels, -1)
    return labels.astype(np.int64)


def density_clusters(cloud: o3d.geometry.PointCloud, eps: float = 0.04, min_points: int = 40) -> np.ndarray:
    """DBSCAN labels (-1 = noise) with seed 003's parameters (0.04 m, 40 points)."""
    if len(cloud.points) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.asarray(cloud.cluster_dbscan(eps=eps, min_points=min_points), dtype=np.int64)


def remove_background(
    cloud: o3d.geometry.PointCloud,
    tolerance: float = 0.01,
    min_points: int = 50,
    anchor: np.ndarray | None = None,
    anchor_radius: float = 0.05,
    reattach_m: float = 0.0,
    reattach_min_z: float = -np.inf,
) -> o3d.geometry.PointCloud:
    """Keep the plant: the largest Euclidean cluster, plus every cluster of >= ``min_points`` that comes
    within ``anchor_radius`` of ``anchor`` (e.g. the turntable axis point) when one is given (seed 001).

    ``reattach_m`` > 0: a cluster of >= ``min_points`` that comes within this distance of the kept
    ones joins them too (repeatedly, so a chain of them does). A petiole thinner than the camera
    resolves leaves its blade as a cluster of its own: a D435i at 0.8 m samples 2 mm per depth pixel
    and its one-pixel edge erosion removes a 4 mm petiole altogether, so a sugar-beet blade lies a
    few cm from its crown with nothing in between (B204 of the accuracy benchmark lost 15 % of its
    points that way). A wall or a stake beyond the crop is farther than a petiole's length. Only
    clusters reaching above ``reattach_min_z`` rejoin (in a levelled cloud: the height above the
    soil): the pot rim and soil clods that the pot cut leaves stay low; a petiole holds its blade up.
    """
    labels = euclidean_clusters(cloud, tolerance, min_points)
    valid = labels[labels >= 0]
    if valid.size == 0:
        return o3d.geometry.PointCloud()
    keep = {int(np.bincount(valid).argmax())}
    pts = points_of(cloud)
    if anchor is not None:
        near = np.linalg.norm(pts[:, :2] - np.asarray(anchor, float)[:2], axis=1) < anchor_radius
        keep |= {int(v) for v in np.unique(labels[near & (labels >= 0)])}
    if reattach_m > 0:
        from scipy.spatial import cKDTree

        rest = {int(v) for v in np.unique(valid) if pts[labels == v, 2].max() > reattach_min_z} - keep
        while rest:
            tree = cKDTree(pts[np.isin(labels, list(keep))])
            joined = {c for c in rest if np.isfinite(tree.query(pts[labels == c], distance_upper_bound=reattach_m)[0]).any()}
            if not joined:
                break
            keep |= joined
            rest -= joined
    return select(cloud, np.isin(labels, list(keep)))
