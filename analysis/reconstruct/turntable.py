"""Turntable fusion (ISSUE 7 deliverable 3): initial per-view poses from the recorded angles about the
calibrated (or estimated) axis, colored ICP in a pose graph, merge.

Turntable frame ("tt"): origin on the axis, z = the axis pointing up (away from the plate), x = the
first view's camera x projected onto the horizontal plane; metres. A view's pose maps its colour
camera frame into it: pose_i = cam2tt @ R_axis(-(angle_i - angle_0)), i.e. the plant's rotation since
the first view is undone.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from phenorig.analysis.reconstruct.axis import TurntableAxis


def cam2tt(axis: TurntableAxis) -> np.ndarray:
    """4x4 from the (first view's) colour camera frame into the turntable frame (module doc)."""
    z = axis.up / np.linalg.norm(axis.up)
    x = np.array([1.0, 0.0, 0.0]) - z[0] * z
    if np.linalg.norm(x) < 1e-6:
        x = np.array([0.0, 0.0, 1.0]) - z[2] * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: tt axes in camera coordinates
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = -R @ axis.point
    return T


def initial_poses(axis: TurntableAxis, angles_deg: np.ndarray) -> list[np.ndarray]:
    """Per-view camera -> tt poses from the recorded angles (module doc)."""
    base = cam2tt(axis)
    a0 = float(angles_deg[0])
    return [base @ axis.rotation(-(float(a) - a0)) for a in angles_deg]


def crop_cylinder(
    cloud: o3d.geometry.PointCloud, radius: float, z_range: tuple[float, float]
) -> np.ndarray:
    """Mask of points (already in the tt frame) inside the vertical cylinder about the axis."""
    p = np.asarray(cloud.points)
    r = np.hypot(p[:, 0], p[:, 1])
    return (r <= radius) & (p[:, 2] >= z_range[0]) & (p[:, 2] <= z_range[1])


def angular_coverage_deg(angles_deg: np.ndarray) -> float:
    """Covered span of the recorded angles, counting a full turn as 360."""
    a = np.sort(np.mod(np.asarray(angles_deg, float), 360.0))
    if len(a) < 2:
        return 0.0
    gaps = np.diff(np.concatenate([a, [a[0] + 360.0]]))
    return float(360.0 - gaps.max() + np.median(gaps))


def merge(clouds: list[o3d.geometry.PointCloud], poses: list[np.ndarray], voxel: float, backend: str = "open3d") -> o3d.geometry.PointCloud:
    """Transform every view by its pose, concatenate and voxel down-sample. ``backend="numpy"``:
    the same voxel means ~8x faster in another point order (``filters.voxel_means``; the moving
    platforms' merges of tens of millions of points use it)."""
    if backend not in ("open3d", "numpy"):
        msg = f"merge backend {backend!r} is not one of open3d, numpy"
        raise ValueError(msg)
    pts, cols = [], []
    for c, T in zip(clouds, poses, strict=True):
        p = np.asarray(c.points)
        pts.append(p @ T[:3, :3].T + T[:3, 3])
        if c.has_colors():
            cols.append(np.asarray(c.colors))
    allp = np.concatenate(pts) if pts else np.zeros((0, 3))
    allc = np.concatenate(cols) if cols and len(cols) == len(pts) else None
    if backend == "numpy" and voxel > 0:
        from phenorig.analysis.filters.voxel import voxel_means

        allp, allc = voxel_means(allp, allc, voxel)
        voxel = 0.0  # done
    out = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(allp))
    if allc is not None:
        out.colors = o3d.utility.Vector3dVector(allc)
    return out.voxel_down_sample(voxel) if voxel > 0 else out
