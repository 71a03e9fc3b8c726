"""Registration test scenes shared by the reconstruction tests: views of a small turning plant with
their true poses, and a stand-in for colored ICP that returns the true relative pose (off on chosen
edges), so the pose-graph logic is tested without ICP's own noise."""

from __future__ import annotations

import numpy as np
import open3d as o3d

from phenorig.analysis.reconstruct import registration
from phenorig.analysis.reconstruct.axis import axis_rotation
from phenorig.analysis.reconstruct.registration import Edge, prepare


def turning_views(n=12, seed=0, lengths=(0.08, 0.05), half_widths=(0.01, 0.008), strip_points=600, stem_points=300, noise=0.0):
    """n views of a small asymmetric plant (two inclined strips of the given lengths and half-widths,
    a stem) turning about the z axis, each with Gaussian ``noise`` of its own; and the true poses
    (view -> common frame)."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 1, strip_points)
    a = np.c_[lengths[0] * t, half_widths[0] * rng.uniform(-1, 1, strip_points), 0.03 + 0.08 * t]
    b = np.c_[-lengths[1] * t, half_widths[1] * rng.uniform(-1, 1, strip_points), 0.05 + 0.06 * t]
    stem = np.c_[rng.normal(0, 0.002, (stem_points, 2)), rng.uniform(0, 0.1, stem_points)]
    plant = np.vstack([a, b, stem])
    truth = [axis_rotation(np.zeros(3), np.array([0.0, 0.0, 1.0]), -360.0 * i / n) for i in range(n)]
    views = []
    for T in truth:
        inv = np.linalg.inv(T)
        p = plant @ inv[:3, :3].T + inv[:3, 3]
        if noise > 0:
            p = p + rng.normal(0, noise, plant.shape)
        views.append(prepare(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p)), 0.004))
    return views, truth


def fake_icp(truth, wander):
    """A stand-in for colored ICP that converges to the true relative pose, except on the ``wander``
    edges, where it is off by the given 4x4 (sparse noisy views: ICP slides along a leaf)."""

    def icp(source, target, init, params, s=0, t=0):
        T = np.linalg.inv(truth[t]) @ truth[s]
        if (s, t) in wander:
            T = wander[(s, t)] @ T
        info = registration.reg.get_information_matrix_from_point_clouds(source, target, 0.006, T)
        return Edge(s, t, T, info, 0.9, 0.002, True)

    return icp
