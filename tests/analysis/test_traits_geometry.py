"""Trait primitives on synthetic shapes with known answers: height, stem cylinder, canopy, leaf strip."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from phenorig.analysis.errors import TraitError
from phenorig.analysis.traits.canopy import (
    CanopyParams,
    canopy_breadth,
    convex_hull_volume,
    max_canopy_area,
    projected_area,
    projected_area_outlines,
    smooth_outline,
)
from phenorig.analysis.traits.height import HeightParams, height_soil_plane, height_sphere, height_zrange, plant_height
from phenorig.analysis.traits.leaf import LeafParams, blade_start, leaf_traits
from phenorig.analysis.traits.stem import fit_cylinder, stem_diameter, stem_height

RNG = np.random.default_rng(0)


def test_heights() -> None:
    pts = np.c_[RNG.uniform(-0.05, 0.05, 2000), RNG.uniform(-0.05, 0.05, 2000), RNG.uniform(0.004, 0.3, 2000)]
    pts[0] = [0.0, 0.0, 0.35]
    assert height_zrange(pts) == pytest.approx(0.35 - pts[:, 2].min())
    assert height_soil_plane(pts) == pytest.approx(0.35)
    # a plane tilted by nothing but shifted 1 cm: distance of the top to it
    assert height_soil_plane(pts, (np.array([0, 0, 1.0]), -0.01)) == pytest.approx(0.34)
    assert height_sphere(pts) == pytest.approx(0.35)  # seed 000: top to the soil below it
    assert plant_height(pts, HeightParams(method="zrange")) == pytest.approx(height_zrange(pts))
    with pytest.raises(TraitError, match="unknown height method"):
        plant_height(pts, HeightParams(method="laser"))
    with pytest.raises(TraitError, match="at least 3"):
        height_zrange(pts[:2])


def cylinder(r: float, z0: float, z1: float, n: int, noise: float, tilt: float = 0.0) -> np.ndarray:
    a = RNG.uniform(0, 2 * np.pi, n)
    z = RNG.uniform(z0, z1, n)
    p = np.c_[r * np.cos(a) + 0.01, r * np.sin(a) - 0.02, z] + RNG.normal(0, noise, (n, 3))
    p[:, 0] += tilt * p[:, 2]
    return p


def test_cylinder_fit_recovers_radius_and_axis() -> None:
    c = fit_cylinder(cylinder(0.005, 0.0, 0.06, 4000, 0.0003, tilt=0.1))
    assert c.diameter_m == pytest.approx(0.010, rel=0.04)
    assert abs(c.axis @ (np.array([0.1, 0, 1.0]) / np.linalg.norm([0.1, 0, 1.0]))) > 0.99


def test_cylinder_fit_ignores_a_sheath() -> None:
    stem = cylinder(0.006, 0.0, 0.05, 3000, 0.0003)
    sheath = np.c_[RNG.uniform(0.016, 0.03, 400), RNG.uniform(-0.025, -0.015, 400), RNG.uniform(0.0, 0.05, 400)]
    d, prov = stem_diameter(np.vstack([stem, sheath]), [0.01, 0.02, 0.03, 0.045])
    assert d == pytest.approx(0.012, rel=0.06)
    assert prov["internode"] == 3 and prov["z_range_m"][0] >= 0.03


def test_stem_height_ransac_line() -> None:
    h, prov = stem_height(cylinder(0.004, 0.002, 0.12, 3000, 0.0003))
    assert h == pytest.approx(0.12, abs=0.004)
    assert prov["method"] == "ransac_line"


def test_canopy_on_a_box_and_a_disc() -> None:
    box = RNG.uniform([-0.1, -0.05, 0.0], [0.1, 0.05, 0.2], (20000, 3))
    assert canopy_breadth(box)[0] == pytest.approx(np.hypot(0.2, 0.1), rel=0.01)
    area, prov = max_canopy_area(box)
    assert prov["length_m"] * prov["width_m"] == pytest.approx(area)
    assert convex_hull_volume(box)[0] == pytest.approx(0.2 * 0.1 * 0.2, rel=0.02)
    r = np.sqrt(RNG.uniform(0, 1, 200_000)) * 0.05
    a = RNG.uniform(0, 2 * np.pi, 200_000)
    disc = np.c_[r * np.cos(a), r * np.sin(a), np.full(200_000, 0.1)]
    pa, prov = projected_area(disc)
    assert pa == pytest.approx(np.pi * 0.05**2, rel=0.03)
    assert prov["grid_m"] == 0.001
    with pytest.raises(TraitError, match="degenerate"):
        convex_hull_volume(np.c_[RNG.random((50, 2)), np.zeros(50)])


def test_lone_points_off_a_dense_surface_do_not_count_as_projected_area() -> None:
    # a disc of r = 5 cm sampled at ~6 points per 1 mm cell, and 400 stray points (0.8 %) scattered
    # up to 4 mm outside its edge, as a fused top-down row's off-surface points are
    r = np.sqrt(RNG.uniform(0, 1, 48_000)) * 0.05
    a = RNG.uniform(0, 2 * np.pi, 48_000)
    disc = np.c_[r * np.cos(a), r * np.sin(a), np.zeros(48_000)]
    rs, b = RNG.uniform(0.0505, 0.054, 400), RNG.uniform(0, 2 * np.pi, 400)
    cloud = np.vstack([disc, np.c_[rs * np.cos(b), rs * np.sin(b), np.zeros(400)]])
    true = np.pi * 0.05**2
    pa, prov = projected_area(cloud)
    assert prov["min_cell_points"] == 2 and pa == pytest.approx(true, rel=0.03)
    every = projected_area(cloud, CanopyParams(min_cell_points=1))[0]
    assert every > 1.05 * true
    # a sparse cloud (about one point per cell) keeps every cell
    sparse = disc[:7500]
    pa_s, prov_s = projected_area(sparse)
    assert prov_s["min_cell_points"] == 1 and pa_s == pytest.approx(projected_area(sparse, CanopyParams(min_cell_points=1))[0])


def test_the_middle_of_a_sparse_blades_outline_fills_the_grid() -> None:
    # a 10 x 2 cm blade seen from above; over its middle 4 cm the pass recorded a point every 4 mm
    # only, which the closing (from the cloud's median spacing) does not join
    dense = RNG.uniform([0.0, -0.01, 0.0], [0.1, 0.01, 0.0], (40_000, 3))
    dense = dense[(dense[:, 0] < 0.03) | (dense[:, 0] > 0.07)]
    gx, gy = np.meshgrid(np.arange(0.031, 0.07, 0.004), np.arange(-0.009, 0.0091, 0.004))
    sparse = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    cloud = np.vstack([dense, sparse])
    x = np.arange(0.0025, 0.1, 0.005)
    outline = np.stack([np.c_[x, np.full_like(x, -0.01), np.zeros_like(x)], np.c_[x, np.full_like(x, 0.01), np.zeros_like(x)]], axis=1)
    true = 0.1 * 0.02
    points_only, _ = projected_area(cloud, CanopyParams(outline_fill=0.0))
    filled, prov = projected_area(cloud, outlines=[outline])
    assert points_only < 0.7 * true  # the sparse middle is mostly empty cells
    assert prov["outline_fill"] == 0.7 and prov["outline_fill_m2"] == pytest.approx(filled - points_only)
    # the middle 70 % of the chords fill; the sparse stretch's margins stay the points' (its outer
    # 3 mm either side keeps only the cells its points hold)
    gap = 0.04 * 0.02
    assert true - 0.32 * gap < filled < true - 0.2 * gap
    # a well-seen blade gains nothing from its outline
    whole = RNG.uniform([0.0, -0.01, 0.0], [0.1, 0.01, 0.0], (40_000, 3))
    assert projected_area(whole, outlines=[outline])[0] == pytest.approx(projected_area(whole)[0])
    with pytest.raises(ValueError, match="outline_fill"):
        CanopyParams(outline_fill=1.5)


def test_outlines_closed_to_the_midrib_ends_cover_the_tapered_tip() -> None:
    # a flat maize-like blade 10 cm long tapering from 2 cm at the stem to a point, whose measured
    # chords run from 1 to 9 cm only (the slices at the ends held too few points)
    s = np.arange(0.01, 0.0901, 0.005)
    w = 0.02 * (1 - s / 0.1)
    outline = np.stack([np.c_[s, -w / 2, np.zeros_like(s)], np.c_[s, w / 2, np.zeros_like(s)]], axis=1)
    outline = np.concatenate([outline, np.full((2, 2, 3), np.nan)])  # empty slices are skipped
    true = 0.5 * 0.1 * 0.02
    open_a, prov = projected_area_outlines([outline], np.empty((0, 3)))
    closed_a, prov_c = projected_area_outlines([outline], np.empty((0, 3)), ends=[(np.zeros(3), np.array([0.1, 0.0, 0.0]))])
    assert not prov["ends_closed"] and prov_c["ends_closed"]
    assert open_a < closed_a < true * 1.01
    assert abs(closed_a / true - 1) < 0.6 * abs(open_a / true - 1)  # -20 % open, -10 % closed (the base wedge to a point)


def strip(length: float, width: float, tilt_deg: float, az_deg: float, n: int, noise: float) -> np.ndarray:
    """A flat blade from the origin outward along azimuth ``az``, tilted up by ``tilt``."""
    s = RNG.uniform(0, length, n)
    t = RNG.uniform(-width / 2, width / 2, n)
    az, tl = np.radians(az_deg), np.radians(tilt_deg)
    d = np.array([np.cos(az) * np.cos(tl), np.sin(az) * np.cos(tl), np.sin(tl)])
    lat = np.array([-np.sin(az), np.cos(az), 0.0])
    return 0.01 * np.array([np.cos(az), np.sin(az), 0]) + np.array([0, 0, 0.05]) + s[:, None] * d + t[:, None] * lat + RNG.normal(0, noise, (n, 3))


def test_smooth_outline_takes_the_noise_bias_off_the_hull() -> None:
    """A flat 100 x 20 mm blade whose 20 chord ends each carry 1 mm of noise: the convex hull of the
    raw margins is too wide (the maximum over noisy slices); three-slice averages cut that bias by
    about 1/sqrt(3)."""
    x = np.linspace(0.0, 0.1, 20)
    rng = np.random.default_rng(3)
    raw_err, smooth_err = [], []
    for _ in range(20):
        left = np.c_[x, 0.01 + rng.normal(0, 0.001, 20), np.zeros(20)]
        right = np.c_[x, -0.01 + rng.normal(0, 0.001, 20), np.zeros(20)]
        outline = np.stack([left, right], axis=1)
        outline = np.vstack([outline, np.full((1, 2, 3), np.nan), np.repeat(np.array([[[0.11, 0.0, 0.0]]]), 2, axis=1)])
        sm = smooth_outline(outline, 3)
        assert np.isnan(sm[-2]).all() and np.array_equal(sm[-1], outline[-1])  # gaps and the tip are kept
        for o, errs in ((outline, raw_err), (sm, smooth_err)):
            p = o.reshape(-1, 3)
            p = p[np.isfinite(p).all(axis=1)]
            errs.append(p[:, 1].max() - p[:, 1].min() - 0.02)
    assert np.median(raw_err) > 0.002  # ~2 sigma too wide
    assert 0.0 < np.median(smooth_err) < 0.65 * np.median(raw_err)
    assert np.array_equal(smooth_outline(outline, 1), outline, equal_nan=True)


def test_leaf_strip_length_width_area_angles() -> None:
    pts = strip(0.30, 0.04, 30.0, 120.0, 40_000, 0.0005)
    lt = leaf_traits(pts, np.zeros(2))
    assert lt.length_m == pytest.approx(0.30, rel=0.03)
    assert lt.max_width_m == pytest.approx(0.04, rel=0.05)
    assert lt.area_m2 == pytest.approx(0.012, rel=0.04)
    assert lt.inclination_deg == pytest.approx(30.0, abs=2.0)
    assert lt.azimuth_deg == pytest.approx(120.0, abs=2.0)
    assert lt.area_lxw_m2 == pytest.approx(lt.length_m * lt.max_width_m)
    assert lt.area_075lxw_m2 == pytest.approx(0.75 * lt.area_lxw_m2)
    poly = leaf_traits(pts, np.zeros(2), LeafParams(midrib="polynomial"))
    assert poly.length_m == pytest.approx(0.30, rel=0.03)


def test_leaf_poisson_area_method() -> None:
    pts = strip(0.15, 0.04, 10.0, 0.0, 20_000, 0.0003)
    lt = leaf_traits(pts, np.zeros(2), LeafParams(area="poisson", poisson_depth=8))
    assert lt.area_m2 == pytest.approx(0.006, rel=0.25)
    assert lt.provenance["area_m2"]["method"] == "poisson_trimmed"


def test_leaf_too_small_is_a_typed_error() -> None:
    with pytest.raises(TraitError, match="too small"):
        leaf_traits(RNG.random((10, 3)) * 0.01, np.zeros(2))


def test_lateral_noise_ratio_takes_anisotropic_noise_off_the_width() -> None:
    """A 20 mm blade rising at 40 deg under a top-down camera: 3 mm of depth noise along the
    vertical, 0.5 mm across. The blade-normal scatter then holds most of the vertical noise; taking
    as much off the across-blade spread (isotropic, ratio 1) reads the blade ~8 % narrow, the ray
    geometry's ratio (var across / var normal) reads it right."""
    rng = np.random.default_rng(7)
    n = 30_000
    s, t = rng.uniform(0, 0.15, n), rng.uniform(-0.01, 0.01, n)
    tl = np.radians(40.0)
    pts = np.c_[0.01 + s * np.cos(tl), t, 0.05 + s * np.sin(tl)]
    pts += np.c_[rng.normal(0, 0.0005, (n, 2)), rng.normal(0, 0.003, n)]
    var_across = 0.0005**2
    var_normal = 0.003**2 * np.cos(tl) ** 2 + 0.0005**2 * np.sin(tl) ** 2
    iso = leaf_traits(pts, np.zeros(2))
    aniso = leaf_traits(pts, np.zeros(2), LeafParams(lateral_noise_ratio=var_across / var_normal))
    assert iso.max_width_m < 0.02 * 0.95
    assert aniso.max_width_m == pytest.approx(0.02, rel=0.04)
    assert aniso.area_m2 > iso.area_m2
    assert aniso.provenance["max_width_m"]["lateral_noise_ratio"] == pytest.approx(var_across / var_normal)
    with pytest.raises(ValueError, match="lateral_noise_ratio"):
        LeafParams(lateral_noise_ratio=-0.1)


def test_stray_trim_drops_points_beside_the_blade_and_keeps_a_clean_blade() -> None:
    """A 12 mm blade under 1.5 mm of normal noise, with a tenth of its points strewn in its plane up
    to 12 mm beyond either margin (a row blade's stray fringe, traits.leaf._trim_strays): with no
    noise taken off (row widths) the strays widen it; the trim at 1.5 scatters reads it within 6 %,
    and leaves a blade without strays within 3 % of its untrimmed width."""
    rng = np.random.default_rng(3)
    n = 20_000
    s, t = rng.uniform(0, 0.10, n), rng.uniform(-0.006, 0.006, n)
    tl = np.radians(35.0)
    clean = np.c_[0.01 + s * np.cos(tl), t, 0.05 + s * np.sin(tl)]
    normal = np.array([-np.sin(tl), 0.0, np.cos(tl)])
    clean += np.outer(rng.normal(0, 0.0015, n), normal)
    k = n // 10
    side = rng.choice([-1.0, 1.0], k) * rng.uniform(0.006, 0.018, k)
    ss = rng.uniform(0, 0.10, k)
    strays = np.c_[0.01 + ss * np.cos(tl), side, 0.05 + ss * np.sin(tl)] + np.outer(rng.normal(0, 0.0015, k), normal)
    noisy = np.vstack([clean, strays])
    row = LeafParams(lateral_noise_ratio=0.0)
    trimmed = LeafParams(lateral_noise_ratio=0.0, stray_trim_sigmas=1.5)
    assert leaf_traits(noisy, np.zeros(2), row).max_width_m > 0.012 * 1.15
    assert leaf_traits(noisy, np.zeros(2), trimmed).max_width_m == pytest.approx(0.012, rel=0.06)
    assert leaf_traits(noisy, np.zeros(2), trimmed).area_m2 < leaf_traits(noisy, np.zeros(2), row).area_m2
    assert leaf_traits(clean, np.zeros(2), trimmed).max_width_m == pytest.approx(leaf_traits(clean, np.zeros(2), row).max_width_m, rel=0.03)
    lt = leaf_traits(noisy, np.zeros(2), trimmed)
    assert lt.provenance["max_width_m"]["stray_trim_sigmas"] == lt.provenance["area_m2"]["stray_trim_sigmas"] == 1.5
    with pytest.raises(ValueError, match="stray_trim_sigmas"):
        LeafParams(stray_trim_sigmas=float("nan"))


def test_extend_down_stem_takes_a_base_at_the_stem_top_down_its_sheath() -> None:
    """A base at the tracked stem top (the youngest leaf) goes down the stem surface to the
    insertion height; a base below the stem top (an older leaf, on its node) or already at its
    insertion stays."""
    from phenorig.analysis.traits.leaf import Midrib, extend_down_stem

    poly = np.array([[0.004, 0.0, 0.090], [0.010, 0.0, 0.12], [0.03, 0.0, 0.16]])
    mid = Midrib(poly, float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum()), "geodesic")
    out, ext = extend_down_stem(mid, np.zeros(2), 0.003, insertion_z=0.067, stem_top_z=0.088, tolerance_m=0.005)
    assert out.polyline[0] == pytest.approx([0.003, 0.0, 0.067])
    assert ext == pytest.approx(np.hypot(0.023, 0.001)) and out.length_m == pytest.approx(mid.length_m + ext)
    assert out.method == "geodesic+sheath"
    for kw in ({"insertion_z": 0.067, "stem_top_z": 0.12}, {"insertion_z": 0.087, "stem_top_z": 0.088}):
        same, e = extend_down_stem(mid, np.zeros(2), 0.003, tolerance_m=0.005, **kw)
        assert e == 0.0 and same is mid
    # a midrib that first runs 2 cm down the outside of the sheath starts at the bottom of that run
    descent = np.vstack([[[0.004, 0.0, 0.090], [0.006, 0.0, 0.080], [0.007, 0.0, 0.070]], poly[1:]])
    dmid = Midrib(descent, float(np.linalg.norm(np.diff(descent, axis=0), axis=1).sum()), "geodesic")
    down2, ext2 = extend_down_stem(dmid, np.zeros(2), 0.003, insertion_z=0.060, stem_top_z=0.088, tolerance_m=0.005)
    tail = float(np.linalg.norm(np.diff(descent[2:], axis=0), axis=1).sum())
    assert down2.polyline[0] == pytest.approx([0.003, 0.0, 0.060])
    assert down2.length_m == pytest.approx(tail + np.hypot(0.010, 0.004))
    assert down2.length_m < dmid.length_m  # not the descent and the prolongation both
    # a blade drooping from the stem top all the way (row seedlings) has no descent to cut
    droop = np.array([[0.004, 0.0, 0.090], [0.02, 0.0, 0.085], [0.05, 0.0, 0.075], [0.08, 0.0, 0.060]])
    dr = Midrib(droop, float(np.linalg.norm(np.diff(droop, axis=0), axis=1).sum()), "geodesic")
    kept, _ = extend_down_stem(dr, np.zeros(2), 0.003, insertion_z=0.086, stem_top_z=0.088, tolerance_m=0.005)
    assert kept is dr
    longer, e3 = extend_down_stem(dr, np.zeros(2), 0.003, insertion_z=0.070, stem_top_z=0.088, tolerance_m=0.005)
    assert len(longer.polyline) == 5 and longer.length_m == pytest.approx(dr.length_m + e3) and e3 > 0.019
    # through leaf_traits: the length grows by the sheath, and the area by the strip of blade down
    # the stem at sheath_width_fraction of the max width (0: length only); from the base point's
    # prolongation, the one the area's strips follow (extend_to_stem's midline start is tested below)
    pts = strip(0.15, 0.02, 70.0, 0.0, 20_000, 0.0003)
    bp = LeafParams(stem_extension_start_m=0.0)
    plain = leaf_traits(pts, np.zeros(2), bp, stem_radius_m=0.003)
    z0 = float(plain.base[2])
    down = leaf_traits(pts, np.zeros(2), bp, stem_radius_m=0.003, sheath=(z0 - 0.02, z0))
    added = down.length_m - plain.length_m
    assert added == pytest.approx(0.02, abs=0.003)
    assert down.area_m2 == pytest.approx(plain.area_m2 + added * 0.5 * plain.max_width_m, rel=1e-9)
    assert down.provenance["area_m2"]["sheath_strip_m2"] == pytest.approx(added * 0.5 * plain.max_width_m, abs=1e-8)
    narrow = leaf_traits(pts, np.zeros(2), replace(bp, sheath_width_fraction=0.0), stem_radius_m=0.003, sheath=(z0 - 0.02, z0))
    assert narrow.area_m2 == pytest.approx(plain.area_m2) and narrow.length_m == pytest.approx(down.length_m)
    assert down.insertion_height_m == pytest.approx(z0 - 0.02)
    with pytest.raises(ValueError, match="sheath_width_fraction must be within 0..1"):
        LeafParams(sheath_width_fraction=1.5)
    off = leaf_traits(pts, np.zeros(2), replace(bp, sheath_tolerance_m=0.0), stem_radius_m=0.003, sheath=(z0 - 0.02, z0))
    assert off.length_m == pytest.approx(plain.length_m)


def test_a_stem_within_its_own_noise_is_not_observable() -> None:
    """A 2 mm stem under 3.5 mm of noise is a blob, no ring: the fitted radius comes out inside the
    noise and is not reported (a top-down row view gave a "0 mm" stem so); the same stem under
    0.3 mm of noise is measured."""
    from phenorig.analysis.errors import NotObservableError

    nodes = [0.0, 0.02, 0.04, 0.08, 0.10]
    rng = np.random.default_rng(11)
    n = 400
    a, z = rng.uniform(-np.pi, np.pi, n), rng.uniform(0.0, 0.10, n)
    ring = np.c_[0.002 * np.cos(a), 0.002 * np.sin(a), z]
    with pytest.raises(NotObservableError, match="cross-section is not resolved"):
        stem_diameter(ring + rng.normal(0, 0.0035, (n, 3)), nodes)
    full = cylinder(0.002, 0.0, 0.10, 3000, 0.0003)
    d, _ = stem_diameter(full, nodes)
    assert d == pytest.approx(0.004, rel=0.1)


def test_blade_start_ignores_a_crossing_bump_and_a_missing_petiole() -> None:
    """Beet chord profiles of the benchmark (mm, 5 mm slices): a 9 mm petiole with another petiole
    crossing it near the crown (D435i B201) starts its blade after the petiole, not at the bump;
    a leaf whose petiole went to a neighbour (D435i B204) is blade from its first slice."""
    crossing = np.array([7, 7, 14, 23, 20, 8, 7, 9, 9, 9, 9, 10, 9, 9, 10, 6, 9, 9, 5, 8, 8, 9, 21, 35, 43, 51, 53, 56, 58, 58, 60, 55, 52, 46, 40, 35, 29, 22, 16, 9]) / 1000
    assert blade_start(crossing, 1.8, 0.025) == 22
    no_petiole = np.array([43, 52, 40, 34, 53, 73, 83, 70, 49, 76, 80, 69, 61, 79, 92, 65, 78, 89, 90, 88, 89, 80, 60, 67, 49, 54, 45, 39, 32, 24, 18, 10, 4]) / 1000
    assert blade_start(no_petiole, 1.8, 0.025) == 0
    assert blade_start(no_petiole, 1.8) > 10  # without the petiole width bound: 8.6 cm of blade lost
    plain = np.r_[np.full(10, 0.008), np.linspace(0.02, 0.06, 10), np.linspace(0.06, 0.01, 10)]
    assert blade_start(plain, 1.8, 0.025) == 10
    holed = plain.copy()
    holed[14] = 0.008  # one slice across a hole in the blade
    assert blade_start(holed, 1.8, 0.025) == 10


def test_leaf_width_profile_ignores_a_piece_apart_from_the_leaf() -> None:
    """A strip of another leaf's petiole the segmentation gave this leaf, 3 cm to its side and not
    connected to it: the midrib never runs through it, and the widths along the midrib leave it out."""
    pts = strip(0.20, 0.03, 20.0, 0.0, 30_000, 0.0005)
    side = strip(0.08, 0.006, 20.0, 0.0, 1_500, 0.0005) + [0.02, 0.035, 0.0]
    clean = leaf_traits(pts, np.zeros(2), LeafParams(petiole=False))
    with_piece = leaf_traits(np.vstack([pts, side]), np.zeros(2), LeafParams(petiole=False))
    assert with_piece.max_width_m == pytest.approx(clean.max_width_m, rel=0.02)
    assert with_piece.length_m == pytest.approx(clean.length_m, rel=0.01)


def test_stem_extension_follows_the_midline_down_to_the_node_not_a_margin_point() -> None:
    """A blade rising at 45 deg from its node (on a 4 mm stem at 8 mm) whose first 16 mm hug the stem
    (labelled stem) and whose nearest point to the axis is a margin wrapping the stem at 30 mm: from
    that margin point the extension runs level at 30 mm (its length right only by the zig-zag across
    the blade); from the first midline vertex it runs down
    the blade's slope to the node. The lower end is kept."""
    from phenorig.analysis.traits.leaf import Midrib, extend_to_stem

    r, node_z = 0.004, 0.008
    s = np.arange(0.016, 0.12, 0.01)  # radial distance from the stem surface along the midline
    midline = np.stack([r + s, np.zeros_like(s), node_z + s], -1)  # 45 deg: dz = dr
    margin = np.array([0.008, 0.008, 0.030])  # wrapped round the stem, off the midline, higher up
    poly = np.vstack([margin, midline])
    mid = Midrib(poly, float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum()), "geodesic")
    true_length = float(np.hypot(s[-1], s[-1]))
    old, _ = extend_to_stem(mid, np.zeros(2), r, start_m=0.0)
    new, gained = extend_to_stem(mid, np.zeros(2), r)
    assert old.polyline[0][2] == pytest.approx(margin[2], abs=0.003)  # level from the margin point
    assert new.polyline[0] == pytest.approx([r, 0.0, node_z], abs=5e-4)  # down the slope to the node
    assert abs(new.length_m - true_length) < 0.002  # the old one is right only by its zig-zag's luck
    assert new.method == "geodesic+stem_extension"
    assert gained == pytest.approx(new.length_m - mid.length_m)
    # a base point that already reaches lower than the midline's own extension keeps its extension
    low = np.vstack([[0.010, 0.0, 0.004], midline])
    lmid = Midrib(low, float(np.linalg.norm(np.diff(low, axis=0), axis=1).sum()), "geodesic")
    kept, _ = extend_to_stem(lmid, np.zeros(2), r)
    assert kept.polyline[0][2] <= 0.004 + 1e-9 and kept.length_m > lmid.length_m
    # through leaf_traits: a 45 deg blade from 1 cm off a 3 mm stem, with a clump of blade wrapped
    # round the stem just above its start (the nearest points to the axis): the midline's
    # prolongation reaches the stem lower and the length nearer the truth; the area is the same
    blade = strip(0.10, 0.02, 45.0, 0.0, 20_000, 0.0003)
    n = 1500
    clump = np.stack([RNG.uniform(0.004, 0.010, n), RNG.uniform(-0.002, 0.003, n), RNG.uniform(0.052, 0.056, n)], -1)
    pts = np.vstack([blade, clump])
    true_len = 0.10 + 0.007 * np.sqrt(2.0)  # from the stem surface along the blade
    lower = leaf_traits(pts, np.zeros(2), stem_radius_m=0.003)
    margin = leaf_traits(pts, np.zeros(2), LeafParams(stem_extension_start_m=0.0), stem_radius_m=0.003)
    assert lower.base[2] < margin.base[2] - 0.003
    assert abs(lower.length_m - true_len) < 0.4 * abs(margin.length_m - true_len)
    assert lower.area_m2 == pytest.approx(margin.area_m2, rel=1e-12)
    assert lower.provenance["length_m"]["stem_extension_start_m"] == 0.005
