"""Region growing on normals and curvature with Euclidean recovery (seeds 001 and 002).

seed 001 §2.5 / seed 002 §2.2.3: sort points by curvature, grow from the flattest unassigned point;
a neighbour joins the region when its normal is within ``angle_deg`` of the current seed's normal;
it becomes a new seed when its curvature is also below ``curvature``. seed 002 then puts the points
region growing discarded (curved parts of leaves) back by Euclidean clustering onto the region they
touch. Used by :mod:`phenorig.analysis.segment.organs` to split Euclidean clusters that hold more
than one leaf.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from phenorig.analysis.segment.geometry import normals_and_curvature


@dataclass(frozen=True)
class RegionGrowingParams:
    k: int = 16  # neighbourhood for normals and for growing (PCL default 30 on denser clouds)
    angle_deg: float = 12.0  # smoothness threshold (PCL tutorial: 3 deg on dense scans; leaves are curved)
    curvature: float = 0.05  # curvature threshold for a point to become a seed
    min_region: int = 30  # regions smaller than this are dissolved and recovered
    recovery_radius_m: float = 0.004  # Euclidean recovery distance (seed 002)


def region_growing(points: np.ndarray, params: RegionGrowingParams = RegionGrowingParams()) -> np.ndarray:
    """Label per point (0..R-1), with every point recovered onto a region when one is in reach; -1 otherwise."""
    n = len(points)
    labels = np.full(n, -1, dtype=np.int64)
    if n < params.k + 1:
        return labels
    normals, curv = normals_and_curvature(points, params.k)
    _, nbrs = cKDTree(points).query(points, k=params.k + 1)
    cos_t = np.cos(np.radians(params.angle_deg))
    order = np.argsort(curv)
    region = 0
    for start in order:
        if labels[start] != -1:
            continue
        labels[start] = region
        seeds = deque([start])
        while seeds:
            s = seeds.popleft()
            for q in nbrs[s, 1:]:
                if labels[q] != -1:
                    continue
                if abs(normals[s] @ normals[q]) < cos_t:  # normals are unoriented
                    continue
                labels[q] = region
                if curv[q] < params.curvature:
                    seeds.append(q)
        region += 1
    # dissolve small regions, then Euclidean recovery (seed 002 §2.2.3)
    sizes = np.bincount(labels, minlength=region)
    labels[sizes[labels] < params.min_region] = -1
    _, labels = np.unique(labels, return_inverse=True)
    labels = labels.ravel() - (1 if (sizes < params.min_region).any() else 0)
    return recover(points, labels, params.recovery_radius_m)


def recover(points: np.ndarray, labels: np.ndarray, radius_m: float, max_rounds: int = 50) -> np.ndarray:
    """Give unlabelled points (-1) the label of their nearest labelled neighbour within ``radius_m``,
    repeated so recovery propagates along curved strips (seed 002's Euclidean clustering of discarded points)."""
    labels = labels.copy()
    for _ in range(max_rounds):
        todo = np.flatnonzero(labels < 0)
        done = np.flatnonzero(labels >= 0)
        if len(todo) == 0 or len(done) == 0:
            break
        d, j = cKDTree(points[done]).query(points[todo], distance_upper_bound=radius_m)
        hit = np.isfinite(d)
        if not hit.any():
            break
        labels[todo[hit]] = labels[done[j[hit]]]
    return labels
