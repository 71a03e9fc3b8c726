"""Small helpers shared by the filter modules (not public)."""

from __future__ import annotations

import numpy as np
import open3d as o3d


def points_of(cloud: o3d.geometry.PointCloud) -> np.ndarray:
    """The cloud's points as an (N, 3) float64 array (a copy)."""
    return np.asarray(cloud.points, dtype=np.float64).copy()


def select(cloud: o3d.geometry.PointCloud, mask_or_index: np.ndarray) -> o3d.geometry.PointCloud:
    """A new cloud with the points (and colours/normals) selected by a boolean mask or an index array."""
    idx = np.asarray(mask_or_index)
    if idx.dtype == bool:
        idx = np.flatnonzero(idx)
    return _select_fast(cloud, idx.astype(np.int64))


def _select_fast(cloud: o3d.geometry.PointCloud, idx: np.ndarray) -> o3d.geometry.PointCloud:
    out = o3d.geometry.PointCloud()
    out.points = o3d.utility.Vector3dVector(np.asarray(cloud.points)[idx])
    if cloud.has_colors():
        out.colors = o3d.utility.Vector3dVector(np.asarray(cloud.colors)[idx])
    if cloud.has_normals():
        out.normals = o3d.utility.Vector3dVector(np.asarray(cloud.normals)[idx])
    return out


def with_points(cloud: o3d.geometry.PointCloud, points: np.ndarray) -> o3d.geometry.PointCloud:
    """A copy of ``cloud`` whose points are replaced by ``points`` (same order; colours kept, normals dropped)."""
    out = o3d.geometry.PointCloud()
    out.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    if cloud.has_colors():
        out.colors = o3d.utility.Vector3dVector(np.asarray(cloud.colors))
    return out


def knn(points: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """k nearest neighbours of every point (itself excluded): distances (N, k) and indices (N, k)."""
    from scipy.spatial import cKDTree

    k_eff = min(k + 1, len(points))
    dist, idx = cKDTree(points).query(points, k=k_eff, workers=-1)
    return dist[:, 1:], idx[:, 1:]


def pca_normals_curvature(points: np.ndarray, idx: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-point normal (smallest-eigenvalue eigenvector) and surface variation over the neighbourhood
    ``idx`` (the point itself plus its neighbours), seed 000 eq. 5-6: sigma = l0 / (l0 + l1 + l2)."""
    nb = np.concatenate([points[:, None, :], points[idx]], axis=1)
    centred = nb - nb.mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", centred, centred) / nb.shape[1]  # seed 000 eq. 5
    evals, evecs = np.linalg.eigh(cov)  # ascending eigenvalues
    total = evals.sum(axis=1)
    curv = np.where(total > 0, evals[:, 0] / np.where(total > 0, total, 1.0), 0.0)  # seed 000 eq. 6
    return evecs[:, :, 0], curv
