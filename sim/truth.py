"""Ground-truth traits computed from the plant geometry itself (the very triangles that are rendered).

Names and units are ARCHITECTURE.md's outputs; each definition is spelled out in docs/sim.md,
because the accuracy benchmarks compare analysis results to these numbers:

- ``height_m``: highest plant vertex above the soil surface (z = 0) — seed 001 eq. 1 / seed 003 §3.4.1.
- ``stem_diameter_m``: diameter of the stem at the middle of the 3rd internode (seed 000 §2.5.2),
  from the stem radius profile (vertices lie on that circle).
- ``stem_height_m``: top of the stem organ (highest vertex labelled stem), the point a RANSAC line
  through the stem ends (seed 001 §2.4.2).
- ``canopy_breadth_m``: largest horizontal distance between two plant points (diameter of the
  projection on the soil plane; seed 000 §2.5.3 takes left-most to right-most point).
- ``max_canopy_area_m2``: that largest extent times the extent perpendicular to it in the
  projection (seed 002 §2.4.4, "max length x max width").
- ``convex_hull_volume_m3``: volume of the 3D convex hull of the plant (quickhull, seed 002).
- ``projected_area_m2``: area of the union of the plant's vertical projection (seed 003 §3.4.3),
  sampled on a 0.5 mm grid by vertical rays.
- ``leaf_count``; ``total_leaf_area_m2``: sum of the leaves' ``area_m2``.
- per leaf: ``length_m`` along the midrib (base to tip), ``max_width_m`` the largest margin-to-margin
  distance across the blade, ``area_m2`` the one-sided blade surface (sum of triangle areas,
  seed 004 §2.6), ``inclination_deg`` the area-weighted mean angle between the blade surface and
  the horizontal (0 flat, 90 upright), ``azimuth_deg`` the direction of the base-to-tip vector
  projected on the soil plane, counter-clockwise from the plant frame's +x, in [0, 360).
- ``mean_leaf_inclination_deg``: area-weighted mean inclination over all blades.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from phenorig.sim.plants._mesh import LABEL_STEM, triangle_areas, triangle_normals
from phenorig.sim.plants.model import PlantModel

PROJECTION_GRID_M = 0.0005


def _inclination(v: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """(area-weighted mean inclination in degrees, total area) of triangles ``t``."""
    a = triangle_areas(v, t)
    n = triangle_normals(v, t)
    inc = np.degrees(np.arccos(np.clip(np.abs(n[:, 2]), 0, 1)))
    total = float(a.sum())
    return (float((inc * a).sum() / total) if total > 0 else 0.0), total


def projected_area(v: np.ndarray, t: np.ndarray, grid_m: float = PROJECTION_GRID_M) -> float:
    """Area of the union of the triangles' projections on the xy plane, by vertical ray casting."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
    lo, hi = v[:, :2].min(0) - grid_m, v[:, :2].max(0) + grid_m
    xs = np.arange(lo[0], hi[0], grid_m) + grid_m / 2
    ys = np.arange(lo[1], hi[1], grid_m) + grid_m / 2
    hits = 0
    z0 = float(v[:, 2].max() + 1.0)
    for y_chunk in np.array_split(ys, max(1, len(ys) * len(xs) // 2_000_000 + 1)):
        gx, gy = np.meshgrid(xs, y_chunk)
        rays = np.zeros((gx.size, 6), np.float32)
        rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = gx.ravel(), gy.ravel(), z0, -1.0
        th = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        hits += int(np.isfinite(th).sum())
    return hits * grid_m * grid_m


def _hull_volume(p: np.ndarray) -> float:
    try:
        return float(ConvexHull(p).volume)
    except QhullError:  # flat or collinear: no volume
        return 0.0


def _projection_extents(xy: np.ndarray) -> tuple[float, float]:
    """(max extent, extent perpendicular to it) of 2D points."""
    try:
        hull = xy[ConvexHull(xy).vertices]
    except QhullError:  # collinear projection (a vertical flat leaf seen from above)
        hull = xy
    d = hull[:, None, :] - hull[None, :, :]
    dist = np.linalg.norm(d, axis=-1)
    i, j = np.unravel_index(np.argmax(dist), dist.shape)
    length = float(dist[i, j])
    u = d[i, j] / length
    perp = hull @ np.array([-u[1], u[0]])
    return length, float(perp.max() - perp.min())


def compute_truth(model: PlantModel) -> dict[str, Any]:
    """The truth dict for ``truth.json`` (plant frame; transforms are added by the writers)."""
    v, t, lab = model.vertices, model.triangles, model.labels
    plant_t = t[lab >= LABEL_STEM]
    used = np.unique(plant_t)
    pv = v[used]
    breadth, width = _projection_extents(pv[:, :2])
    leaves = []
    blade_tris = []
    for leaf in model.leaves:
        bt = t[leaf.blade]
        blade_tris.append(bt)
        inc, area = _inclination(v, bt)
        tip = leaf.midrib[-1]
        dxy = tip[:2] - leaf.base[:2]
        leaves.append({
            "leaf_index": leaf.leaf_index,
            "length_m": float(np.linalg.norm(np.diff(leaf.midrib, axis=0), axis=1).sum()),
            "max_width_m": float(np.linalg.norm(leaf.left - leaf.right, axis=1).max()),
            "area_m2": area,
            "inclination_deg": inc,
            "azimuth_deg": float(np.degrees(np.arctan2(dxy[1], dxy[0])) % 360.0),
            "base_m": [float(x) for x in leaf.base],
            "tip_m": [float(x) for x in tip],
        })
    mean_inc, total_area = _inclination(v, np.concatenate(blade_tris)) if blade_tris else (0.0, 0.0)
    stem_v = v[np.unique(t[lab == LABEL_STEM])]
    is_maize = model.stem is not None
    return {
        "plant_id": model.plant_id,
        "species": model.species,
        "height_m": float(pv[:, 2].max()),
        "stem_diameter_m": float(model.stem.diameter_3rd_internode) if is_maize else None,
        "stem_height_m": float(stem_v[:, 2].max()) if is_maize else None,
        "canopy_breadth_m": breadth,
        "max_canopy_area_m2": breadth * width,
        "convex_hull_volume_m3": _hull_volume(pv),
        "projected_area_m2": projected_area(v, plant_t),
        "leaf_count": len(model.leaves),
        "total_leaf_area_m2": float(sum(lf["area_m2"] for lf in leaves)),
        "mean_leaf_inclination_deg": mean_inc,
        "leaves": leaves,
        "units": "SI: m, m2, m3, deg",
        "frame": "plant: metres, z up, soil surface at z = 0, stem / rosette centre on the z axis",
        "labels": "per-triangle organ label in truth.ply: 0 scene, 1 stem/crown, leaf_index + 1 for each leaf",
        "generator": {"species_params": model.params},
    }
