"""Stem traits a top-down camera cannot observe are named as such (analysis.segment.row)."""

from __future__ import annotations

import re
from dataclasses import replace

import numpy as np
import pytest

from phenorig.analysis.segment.row import (
    NADIR_DIAMETER_WHY,
    NADIR_STEM_TRAITS,
    ObservabilityParams,
    nadir_unobservable,
    row_plant_params,
    top_down_view,
)
from phenorig.analysis.traits.plant import PlantParams


def _plant(stem_from_m: float, rng: np.random.Generator) -> np.ndarray:
    """A 0.3 m maize-like cloud: a canopy disc of leaves from 0.12 m up, and the stem (r = 8 mm)
    seen from ``stem_from_m`` upwards."""
    n = 20_000
    r, a = 0.2 * np.sqrt(rng.random(n)), rng.uniform(0, 2 * np.pi, n)
    canopy = np.c_[0.5 + r * np.cos(a), r * np.sin(a), 0.12 + 0.18 * rng.random(n)]
    z = rng.uniform(0.0, 0.12, 3000)
    b = rng.uniform(0, 2 * np.pi, 3000)
    stem = np.c_[0.5 + 0.008 * np.cos(b), 0.008 * np.sin(b), z][z >= stem_from_m]
    return np.vstack([canopy, stem])


def test_a_stem_in_view_keeps_its_height_but_not_its_diameter():
    pts = _plant(0.0, np.random.default_rng(1))
    out = nadir_unobservable(pts, np.array([0.5, 0.0]))
    assert out == {"stem_diameter_m": NADIR_DIAMETER_WHY}
    assert nadir_unobservable(pts, np.array([0.5, 0.0]), ObservabilityParams(nadir_stem_diameter=True)) == {}


def test_a_stem_under_the_canopy_is_reported_not_observable():
    pts = _plant(0.09, np.random.default_rng(2))  # only the top 3 cm below the leaves are seen
    out = nadir_unobservable(pts, np.array([0.5, 0.0]))
    assert set(out) == set(NADIR_STEM_TRAITS)
    assert all(v.startswith("not observable from a top-down view: the stem is hidden under the leaves") for v in out.values())
    assert re.search(r"\(\d+ of \d+ 1 cm slabs of the lowest 10 cm", out["stem_diameter_m"])


def test_top_down_view_is_told_from_an_oblique_one():
    down = np.eye(4)
    down[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # seed 003: camera z perpendicular to the ground
    assert top_down_view([down, down])
    oblique = np.eye(4)
    c, s = np.cos(np.radians(45)), np.sin(np.radians(45))
    oblique[:3, 2] = [0.0, c, -s]  # seed 004: 45 deg down from the side
    assert not top_down_view([oblique])
    assert not top_down_view([])


def test_unobservable_stem_replaces_the_segmentation_failure_in_the_status():
    from phenorig.analysis.segment.row import apply_unobservable
    from phenorig.analysis.traits.plant import PlantParams, measure_plant

    from test_segment_organs import plant, sample

    pts, _ = sample(plant("maize", 5, 3), 40_000, 0.001, 3)
    hidden = (np.hypot(pts[:, 0], pts[:, 1]) < 0.03) & (pts[:, 2] < 0.09)  # the stem under the leaves
    pts = pts[~hidden]
    pt = measure_plant(pts, PlantParams(species="maize"), plant_id="R1")
    reasons = nadir_unobservable(pts, np.zeros(2))
    assert set(reasons) == set(NADIR_STEM_TRAITS)
    apply_unobservable(pt, reasons)
    assert np.isnan(pt.stem_diameter_m) and np.isnan(pt.stem_height_m)
    assert pt.status.startswith("partial: ")
    assert "stem_diameter_m: not observable from a top-down view: the stem is hidden under the leaves" in pt.status
    assert "organ segmentation found no stem" not in pt.status
    assert pt.provenance["stem_height_m"]["status"] == "not_observable"
    assert np.isfinite(pt.height_m)  # the other traits are kept


def _looking_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """cam2world pose at ``centre`` with its z axis (optical axis) towards ``target``."""
    z = target - centre
    z = z / np.linalg.norm(z)
    x = np.cross([0.0, 0.0, 1.0], z) if abs(z[2]) < 0.99 else np.array([1.0, 0.0, 0.0])
    x = x / np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.c_[x, np.cross(z, x), z]
    T[:3, 3] = centre
    return T


def test_row_plants_take_no_noise_off_their_widths():
    """Row plants' widths take no noise variance off the blade's spread (the outlier filters strip
    a pass's thin blurred fringe, segment.row.row_plant_params); a plant with no views keeps the
    session's (isotropic) ratio, as a turntable plant does."""
    track = [_looking_at(np.array([x, 0.0, 1.1]), np.array([x, 0.0, 0.0])) for x in np.arange(-0.85, 0.851, 0.05)]
    assert row_plant_params(PlantParams(), track).leaf.lateral_noise_ratio == 0.0
    sides = [_looking_at(np.array([x, y, 0.94]), np.array([x, 0.0, 0.0])) for x in np.arange(-0.85, 0.851, 0.05) for y in (0.94, -0.94)]
    two = row_plant_params(PlantParams(), sides, foot_xy=np.zeros(2))
    assert two.leaf.lateral_noise_ratio == 0.0
    assert row_plant_params(PlantParams(), None).leaf.lateral_noise_ratio == PlantParams().leaf.lateral_noise_ratio == 1.0
    assert two.canopy.projected == "outlines" and two.foot_xy is None  # oblique rays widen the silhouette
    assert not two.organs.detached_leaves  # the stem is in view: a piece off it is a fragment
    nadir = row_plant_params(PlantParams(), track)
    assert nadir.organs.detached_leaves and nadir.height.top_quantile == 0.999  # vertical noise lifts the highest point
    assert two.height.top_quantile == 1.0
    # seen from the side, the blades' stray points are trimmed; from above a sparse blade's margins would go
    assert two.leaf.stray_trim_sigmas == 1.5 and nadir.leaf.stray_trim_sigmas == 0.0
    assert row_plant_params(PlantParams(), None).leaf.stray_trim_sigmas == PlantParams().leaf.stray_trim_sigmas == 0.0
    # seen from the side, a 4-leaf seedling's 3rd internode holds its leaves' bases: not observable
    assert two.stem.wrapped_internode == "unobservable"
    assert nadir.stem.wrapped_internode == row_plant_params(PlantParams(), None).stem.wrapped_internode == "fit"


def test_row_plants_under_a_top_down_camera_take_the_grid_projected_area():
    """``row_plant_params`` under nadir views picks seed 003's grid occupancy for the projected area,
    filled by the middle of the leaf outlines; measure_plant then reports that value and its
    provenance; an unknown choice is an error."""
    from test_segment_organs import plant, sample

    from phenorig.analysis.traits.canopy import CanopyParams
    from phenorig.analysis.traits.plant import measure_plant
    from phenorig.sim.truth import compute_truth

    track = [_looking_at(np.array([x, 0.0, 1.1]), np.array([x, 0.0, 0.0])) for x in np.arange(-0.85, 0.851, 0.05)]
    pts, _ = sample(plant("maize", 4, 3), 30_000, 0.001, 3)
    params = row_plant_params(PlantParams(), track)
    assert params.canopy.projected == "grid" and PlantParams().canopy.projected == "outlines"
    grid = measure_plant(pts, params)
    outl = measure_plant(pts, replace(params, canopy=replace(params.canopy, projected="outlines")))
    assert grid.provenance["projected_area_m2"]["method"] == "grid_occupancy_closed"
    assert outl.provenance["projected_area_m2"]["method"] == "leaf_outline_raster"
    # the points' grid plus what the middle of the outlines fills: the cells the grid's 2-point rule
    # left empty on this 30k-point cloud (grid -10 % of the true 52.8 cm2, filled -2 %)
    prov = grid.provenance["projected_area_m2"]
    points_only = outl.provenance["projected_area_m2"]["alternatives"]["grid_occupancy_1mm"]["value"]
    assert prov["alternatives"]["grid_occupancy_1mm"]["value"] == pytest.approx(points_only)
    assert prov["outline_fill"] == 0.7 and grid.projected_area_m2 == pytest.approx(points_only + prov["outline_fill_m2"])
    true = compute_truth(plant("maize", 4, 3))["projected_area_m2"]
    assert abs(grid.projected_area_m2 / true - 1) < 0.04 < abs(points_only / true - 1)
    off = measure_plant(pts, replace(params, canopy=replace(params.canopy, outline_fill=0.0)))
    assert off.projected_area_m2 == pytest.approx(points_only) and "outline_fill" not in off.provenance["projected_area_m2"]
    with pytest.raises(ValueError, match="outlines, grid"):
        CanopyParams(projected="hull")


def test_the_stem_foot_stands_the_row_plants_hull_on_the_ground():
    """A seedling whose lowest 6 cm the top-down camera does not see: given the foot the row split
    found, the canopy model takes it as its point on the ground and the hull comes closer to the
    whole plant's; without a top-down view the foot is not used."""
    from test_segment_organs import plant, sample

    from phenorig.analysis.traits.plant import measure_plant
    from phenorig.sim.truth import compute_truth

    model = plant("maize", 4, 3)
    pts, _ = sample(model, 30_000, 0.001, 3)
    seen = pts[pts[:, 2] > 0.06]
    track = [_looking_at(np.array([x, 0.0, 1.1]), np.array([x, 0.0, 0.0])) for x in np.arange(-0.85, 0.851, 0.05)]
    foot = np.zeros(2)
    params = row_plant_params(PlantParams(), track, foot)
    assert params.foot_xy == (0.0, 0.0)
    assert row_plant_params(PlantParams(), None, foot).foot_xy is None
    truth = compute_truth(model)["convex_hull_volume_m3"]
    with_foot = measure_plant(seen, params)
    without = measure_plant(seen, replace(params, foot_xy=None))
    assert abs(with_foot.convex_hull_volume_m3 - truth) < abs(without.convex_hull_volume_m3 - truth)
    assert with_foot.provenance["convex_hull_volume_m3"]["points"] == "leaf outlines + stem + stem foot"


def test_a_top_down_leaf_count_says_what_it_may_miss():
    """Every plant's leaf count names its method in the provenance; a row plant measured under
    top-down cameras also carries the caveat of that view (NADIR_LEAF_COUNT_WHY: the benchmark's
    top-down rows count 37 of 80 exact), one seen from the side does not."""
    from test_segment_organs import plant, sample

    from phenorig.analysis.segment.row import NADIR_LEAF_COUNT_WHY, RowPlant, RowSplit
    from phenorig.analysis.session import AnalyzeParams, measure_row

    pts, _ = sample(plant("maize", 4, 3), 30_000, 0.001, 3)
    split = RowSplit([RowPlant("R1", 0, 0.0, np.zeros(2), np.ones(len(pts), dtype=bool))], np.array([1.0, 0.0]), "stem_geodesic", [])
    track = [_looking_at(np.array([x, 0.0, 1.1]), np.array([x, 0.0, 0.0])) for x in np.arange(-0.85, 0.851, 0.05)]
    sides = [_looking_at(np.array([x, y, 0.94]), np.array([x, 0.0, 0.0])) for x in np.arange(-0.85, 0.851, 0.05) for y in (0.94, -0.94)]
    _, (down,) = measure_row(pts, split, track, AnalyzeParams())
    _, (side,) = measure_row(pts, split, sides, AnalyzeParams())
    assert down.leaf_count == side.leaf_count == 4
    assert down.provenance["leaf_count"] == {"method": "organ_segmentation", "source": side.provenance["leaf_count"]["source"],
                                             "caveat": NADIR_LEAF_COUNT_WHY}
    assert side.provenance["leaf_count"]["method"] == "organ_segmentation" and "caveat" not in side.provenance["leaf_count"]
