"""Point-cloud filters, one small module per family (ISSUE 7 deliverable 5).

Every filter is a pure function: it takes an ``open3d.geometry.PointCloud`` (metres) and returns a
new one (or a boolean mask / a fitted model), never mutating its input. Parameters default to the
papers' values and cite them. Public names (stable; analysis.segment / analysis.traits use them):

- :func:`statistical_outlier_removal`, :func:`radius_outlier_removal` (seed 003, seed 004)
- :func:`voxel_down_sample` (seed 003: 1 mm; seed 004: 3 mm)
- :func:`curvature_adaptive_simplify` (seed 000 §2.4.1) and :func:`point_curvature` (seed 000 eq. 6)
- :func:`bilateral_denoise` (seed 000 §2.4.2), :func:`laplacian_smooth` (its baseline)
- :func:`table1_color_mask`, :func:`g_minus_r_mask`, :func:`exg_otsu_mask`, :func:`apply_mask`
- :func:`euclidean_clusters`, :func:`remove_background`, :func:`density_clusters`
- :func:`fit_plane_ransac`, :func:`rodrigues_rotation`, :func:`level_to_plane`, :class:`Plane`
- :func:`remove_pot`
"""

from __future__ import annotations

from phenorig.analysis.filters.cluster import density_clusters, euclidean_clusters, remove_background
from phenorig.analysis.filters.color import apply_mask, exg_otsu_mask, g_minus_r_mask, otsu_threshold, table1_color_mask
from phenorig.analysis.filters.denoise import bilateral_denoise, laplacian_smooth
from phenorig.analysis.filters.outliers import radius_outlier_removal, statistical_outlier_removal
from phenorig.analysis.filters.plane import Plane, fit_plane_ransac, level_to_plane, rodrigues_rotation
from phenorig.analysis.filters.pot import remove_pot
from phenorig.analysis.filters.simplify import curvature_adaptive_simplify, point_curvature
from phenorig.analysis.filters.voxel import voxel_down_sample

__all__ = [
    "Plane",
    "apply_mask",
    "bilateral_denoise",
    "curvature_adaptive_simplify",
    "density_clusters",
    "euclidean_clusters",
    "exg_otsu_mask",
    "fit_plane_ransac",
    "g_minus_r_mask",
    "laplacian_smooth",
    "level_to_plane",
    "otsu_threshold",
    "point_curvature",
    "radius_outlier_removal",
    "remove_background",
    "remove_pot",
    "rodrigues_rotation",
    "statistical_outlier_removal",
    "table1_color_mask",
    "voxel_down_sample",
]
