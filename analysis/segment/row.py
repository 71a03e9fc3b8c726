"""Split a row cloud into individual plants, each with its position along the row and its plant id.

seed 003 §2.3 clusters the levelled row by density (DBSCAN, min 40 points, 0.04 m) and merges
over-segmented clusters whose along-row centre lies inside another cluster's bounding box
(``method="density_bbox"``). Seedlings at 0.13 m spacing (seed 004) with leaves longer than the
spacing touch their neighbours, and then DBSCAN returns one cluster for several plants. The
default ``method="stem_geodesic"`` does better: plants are anchored at their stem feet (clusters
of points just above the ground, which are a few cm apart even when the canopies overlap) and every
point goes to the plant it is connected to by the shortest path through the plant surface
(multi-source Dijkstra on a radius graph); points not connected to any foot go to the horizontally
nearest one. When fewer feet than plants are seen (occluded stems under a top-down camera) the
density method is used instead.

The row frame is the reconstruction's: metres, z up, ground at z = 0, the row roughly along +x.
Plants are numbered along the row direction and take their ids from the session metadata order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from phenorig.analysis.errors import SegmentationError
from phenorig.analysis.segment.geometry import geodesic_assign, radius_components, voxel_down


@dataclass(frozen=True)
class RowParams:
    method: str = "stem_geodesic"  # or "density_bbox" (seed 003)
    voxel_m: float = 0.003  # seed 003 down-samples before clustering
    soil_tolerance_m: float = 0.003
    foot_height_m: float = 0.02  # slab above the ground where stems are looked for
    max_foot_height_m: float = 0.08  # raised up to this when fewer feet than plants are seen
    foot_cluster_m: float = 0.012
    min_foot_points: int = 5
    min_spacing_m: float = 0.05  # feet closer than this are one plant
    graph_radius_m: float = 0.0055
    dbscan_eps_m: float = 0.04  # seed 003
    dbscan_min_points: int = 40  # seed 003
    bbox_margin_m: float = 0.002  # seed 003: cluster boxes + 0.002
    min_plant_points: int = 200


@dataclass(frozen=True)
class RowPlant:
    plant_id: str
    index: int  # 0-based along the row
    position_m: float  # along-row coordinate of the stem foot (or cluster centre)
    foot_xy: np.ndarray
    mask: np.ndarray  # (N,) bool over the input points


@dataclass(frozen=True)
class RowSplit:
    plants: list[RowPlant]
    direction_xy: np.ndarray  # unit vector along the row
    method: str
    problems: list[str]


def _row_direction(xy: np.ndarray) -> np.ndarray:
    c = xy - xy.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    d = vt[0]
    return d if d[0] >= 0 else -d


def _feet(v: np.ndarray, params: RowParams, expected: int | None = None) -> list[np.ndarray]:
    """Stem feet, biggest first. With ``expected`` plants and fewer feet found in the ground slab,
    the slab is raised step by step (up to ``max_foot_height_m``) and the new clusters far enough
    from every kept foot are added, biggest first, until ``expected`` are found: under a top-down
    camera a tall plant's leaves hide its stem's lowest centimetres (the 6-7 leaf maize of a
    simulated row showed no point below 3 cm), but the stem shows a little higher."""
    kept = _feet_in_slab(v, params, params.foot_height_m, [])
    h = params.foot_height_m
    while expected is not None and len(kept) < expected and h < params.max_foot_height_m - 1e-9:
        h = min(h + params.foot_height_m, params.max_foot_height_m)
        kept = _feet_in_slab(v, params, h, kept, limit=expected)
    return [k[1] for k in kept]


def _feet_in_slab(v: np.ndarray, params: RowParams, height: float, kept: list[tuple[np.ndarray, np.ndarray]],
                  limit: int | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    kept = list(kept)
    z = v[:, 2]
    slab = (z >= params.soil_tolerance_m) & (z < params.soil_tolerance_m + height)
    comp = radius_components(v[:, :2], params.foot_cluster_m, slab) if slab.any() else np.full(len(v), -1)
    feet = []
    for c in np.unique(comp[comp >= 0]):
        sel = comp == c
        if sel.sum() >= params.min_foot_points:
            feet.append((int(sel.sum()), np.median(v[sel, :2], axis=0), np.flatnonzero(sel)))
    feet.sort(key=lambda f: -f[0])
    for _, xy, idx in feet:  # biggest first; drop feet too close to a kept one
        if limit is not None and len(kept) >= limit:
            break
        if all(np.linalg.norm(xy - k[0]) >= params.min_spacing_m for k in kept):
            kept.append((xy, idx))
    return kept


def _density_bbox(v: np.ndarray, along: np.ndarray, params: RowParams) -> np.ndarray:
    """seed 003 §2.3: DBSCAN, then merge clusters whose along-row centre lies in another's box."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(v))
    lab = np.asarray(pc.cluster_dbscan(eps=params.dbscan_eps_m, min_points=params.dbscan_min_points), dtype=np.int64)
    ids = [c for c in np.unique(lab) if c >= 0]
    boxes = {c: (along[lab == c].min(), along[lab == c].max()) for c in ids}
    changed = True
    while changed:
        changed = False
        for ci in list(boxes):
            centre = 0.5 * (boxes[ci][0] + boxes[ci][1])
            for cj in list(boxes):
                if ci == cj or ci not in boxes or cj not in boxes:
                    continue
                lo, hi = boxes[cj]
                if lo <= centre <= hi and (hi - lo) >= (boxes[ci][1] - boxes[ci][0]):
                    lab[lab == ci] = cj
                    boxes[cj] = (min(lo, boxes[ci][0]), max(hi, boxes[ci][1]))
                    del boxes[ci]
                    changed = True
                    break
    return lab


def split_row(points: np.ndarray, plant_ids: list[str] | None = None, params: RowParams = RowParams()) -> RowSplit:
    """Split a levelled row cloud (N, 3) into plants ordered along the row (module doc)."""
    pts = np.asarray(points, dtype=np.float64)
    above = pts[:, 2] >= params.soil_tolerance_m
    if above.sum() < params.min_plant_points:
        msg = f"row cloud has {int(above.sum())} points above the ground, fewer than {params.min_plant_points}; nothing to split"
        raise SegmentationError(msg)
    idx_above = np.flatnonzero(above)
    vx = voxel_down(pts[idx_above], params.voxel_m)
    v = vx.points
    direction = _row_direction(v[:, :2])
    along = v[:, :2] @ direction
    problems: list[str] = []
    method = params.method
    expected = len(plant_ids) if plant_ids else None
    lab = None
    if method == "stem_geodesic":
        feet = _feet(v, params, expected)
        if len(feet) == 0 or (expected is not None and len(feet) < expected):
            problems.append(f"found {len(feet)} stem feet for {expected} plants; fell back to density_bbox (seed 003)")
            method = "density_bbox"
        else:
            lab = geodesic_assign(v, feet, params.graph_radius_m)
            foot_xy = np.array([np.median(v[f, :2], axis=0) for f in feet])
            miss = lab < 0
            if miss.any():  # not connected to any foot: the horizontally nearest foot
                d = np.linalg.norm(v[miss, None, :2] - foot_xy[None], axis=2)
                lab[miss] = d.argmin(axis=1)
    if method == "density_bbox":
        lab = _density_bbox(v, along, params)
    elif method != "stem_geodesic":
        msg = f"unknown row split method {params.method!r}; use 'stem_geodesic' or 'density_bbox'"
        raise SegmentationError(msg)
    assert lab is not None
    full = np.full(len(pts), -1, dtype=np.int64)
    full[idx_above] = lab[vx.inverse]
    groups = []
    for c in np.unique(lab[lab >= 0]):
        sel = lab == c
        if method == "stem_geodesic":
            low = sel & (v[:, 2] < params.soil_tolerance_m + params.foot_height_m)
            foot = np.median(v[low if low.any() else sel, :2], axis=0)
        else:
            foot = np.median(v[sel, :2], axis=0)
        groups.append((float(foot @ direction), foot, c))
    groups.sort(key=lambda g: g[0])
    groups = [g for g in groups if (full == g[2]).sum() >= params.min_plant_points] or groups
    if expected is not None and len(groups) != expected:
        problems.append(f"found {len(groups)} plants, the session metadata lists {expected}; ids assigned in row order")
    plants = []
    for i, (pos, foot, c) in enumerate(groups):
        pid = plant_ids[i] if plant_ids and i < len(plant_ids) else f"plant_{i + 1:02d}"
        plants.append(RowPlant(pid, i, pos, foot, full == c))
    return RowSplit(plants, direction, method, problems)
