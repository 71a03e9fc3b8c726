"""Maize leaf insertion heights (analysis.segment.organs._insertion_z): the lowest height at which
the blade leaves the stem zone, not the height of the leaf voxel nearest the axis; and the stem
shell those heights are measured from (``_refine_rings``: the rings' noisy-circle radius, the
stem-diameter fit's band)."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.errors import SegmentationError
from phenorig.analysis.segment.organs import LABEL_STEM, OrganParams, _insertion_z, _stem_frame, segment_organs, stem_fit_mask, track_stem
from phenorig.sim.plants import build_plant
from phenorig.sim.spec import PlantSpec


def _sample(model, n: int, noise_m: float, seed: int) -> np.ndarray:
    """Area-weighted surface samples of the plant triangles with isotropic Gaussian noise."""
    return model.sample_surface(n, noise_m, np.random.default_rng(seed))[0]


def test_steep_blade_along_the_stem_keeps_its_node() -> None:
    # a blade leaving its node at z = 20 mm, 20 deg from vertical, tangent to a 3 mm stem: it hugs the
    # stem shell for ~2 cm, and its point nearest the axis is high on that strip (the stem tapers)
    s = np.linspace(0.0, 0.08, 400)
    th = np.radians(20)
    d = 0.003 + s * np.sin(th)
    z = 0.020 + s * np.cos(th)
    p = np.c_[d, np.zeros_like(d), z]
    r = np.interp(z, [0.0, 0.1], [0.003, 0.0015])  # taper: the shell is nearest the axis high up
    edge = 0.004
    keep = d - r >= edge  # the cluster was cut at the zone edge
    ins = _insertion_z(p[keep], d[keep], r[keep], "maize", edge, 0.002)
    z_nearest = float(p[keep][np.argmin(d[keep]), 2])
    true_exit = float(z[keep].min())
    assert ins == pytest.approx(true_exit, abs=1e-9)
    assert ins <= z_nearest
    # sugar beet keeps the point nearest the axis
    assert _insertion_z(p[keep], d[keep], r[keep], "sugar_beet", edge) == pytest.approx(z_nearest)


def test_too_few_points_near_the_stem_fall_back_to_the_nearest() -> None:
    p = np.array([[0.02, 0, 0.05], [0.03, 0, 0.04], [0.04, 0, 0.03]])
    d = p[:, 0]
    r = np.full(3, 0.003)
    assert _insertion_z(p, d, r, "maize", 0.004, 0.002) == pytest.approx(0.05)


@pytest.mark.parametrize(("leaves", "seed"), [(4, 2), (6, 3)])
def test_maize_insertions_near_the_simulated_nodes(leaves: int, seed: int) -> None:
    """On a simulated seedling sampled with D435i-like noise (2 mm), every insertion, the youngest
    leaf's too (it rises from the whorl and was 13-16 mm high with the nearest-voxel rule), lies
    within 5 mm of its node (the old rule: up to 21 mm on the 4-leaf plant)."""
    model = build_plant(PlantSpec(id=f"p{seed}", species="maize", leaves=leaves), np.random.default_rng(seed))
    pts = _sample(model, 60_000, 0.002, seed)
    seg = segment_organs(pts, OrganParams(species="maize"))
    assert seg.leaf_count == leaves
    true = np.sort([lf.base[2] for lf in model.leaves])
    err = np.asarray(seg.insertions_z) - true
    assert np.max(np.abs(err)) < 0.005, f"insertion errors mm {np.round(err * 1e3, 1)}"


def _noisy_stem(r: float, noise: float, n: int, rng: np.random.Generator, z1: float = 0.06) -> np.ndarray:
    """A vertical stem of radius ``r`` whose cross-section is blurred by isotropic noise (a fused
    turntable cloud), from the soil tolerance up to ``z1``."""
    a = rng.uniform(0, 2 * np.pi, n)
    xy = np.c_[r * np.cos(a), r * np.sin(a)] + rng.normal(0, noise, (n, 2))
    return np.c_[xy, rng.uniform(0.004, z1, n)]


def test_the_rings_radius_and_shell_come_from_the_noisy_circle_fit() -> None:
    # a 2.6 mm stem under 2 mm of noise (R301_9 of the two-sided row) with a blade base hugging one
    # side: the median residual reads the noisy surface, ~1 mm wide of the stem; the Rice + clutter
    # fit reads the stem, and the shell it gives reaches less far out. The shell before the
    # correction is kept as the stem-diameter fit's band, to the same distance from the axis
    rng = np.random.default_rng(4)
    stem = _noisy_stem(0.0026, 0.002, 6000, rng)
    t = rng.uniform(0, 1, 1500)
    base = np.c_[0.005 + 0.004 * t, rng.uniform(-0.003, 0.003, 1500), 0.004 + 0.05 * rng.uniform(0, 1, 1500)]
    pts = np.vstack([stem, base])
    old = track_stem(pts, OrganParams(species="maize", ring_radius="median"))
    new = track_stem(pts, OrganParams(species="maize"))
    assert old.fit_band_m == 0.0
    assert abs(new.radius_m - 0.0026) < 0.6e-3 < abs(old.radius_m - 0.0026)
    assert new.radius_m + new.surface_tolerance_m < old.radius_m + old.surface_tolerance_m
    assert new.surface_tolerance_m == pytest.approx(2.5 * 0.002, rel=0.25)
    outer_old = old.slabs[:, 3] + old.surface_tolerance_m
    outer_new = new.slabs[:, 3] + new.zone_shell_m
    assert np.allclose(outer_new, outer_old, atol=0.1e-3)
    assert new.zone_shell_m == pytest.approx(new.surface_tolerance_m + new.fit_band_m) and old.zone_shell_m == old.surface_tolerance_m


def test_sugar_beet_crowns_and_the_median_rule_keep_their_shell() -> None:
    rng = np.random.default_rng(5)
    pts = _noisy_stem(0.004, 0.0015, 4000, rng)
    for p in (OrganParams(species="maize", ring_radius="median"), OrganParams(species="sugar_beet")):
        assert track_stem(pts, p).fit_band_m == 0.0
    with pytest.raises(SegmentationError, match="ring_radius 'mean' is unknown"):
        track_stem(pts, OrganParams(species="maize", ring_radius="mean"))


def test_the_stem_fit_takes_the_band_beyond_the_labelled_shell() -> None:
    rng = np.random.default_rng(6)
    model = build_plant(PlantSpec(id="p6", species="maize", leaves=5), rng)
    pts = _sample(model, 60_000, 0.002, 6)
    seg = segment_organs(pts, OrganParams(species="maize"))
    assert seg.stem.fit_band_m > 0
    fit = stem_fit_mask(pts, seg, 0.003)
    stem = seg.labels == LABEL_STEM
    assert np.all(fit[stem]) and fit.sum() > stem.sum()
    d, r = _stem_frame(pts, seg.stem)
    extra = fit & ~stem
    assert np.all(d[extra] - r[extra] < seg.stem.surface_tolerance_m + seg.stem.fit_band_m)
    assert np.all(pts[extra, 2] <= seg.stem.top_z)
    # the labels' shell reaches less far into the blades than the median rule's: fewer true leaf
    # samples are called stem
    truth = model.sample_surface(60_000, 0.002, np.random.default_rng(6))[1]
    old = segment_organs(pts, OrganParams(species="maize", ring_radius="median"))
    leaf = truth >= 2
    assert (seg.labels[leaf] == LABEL_STEM).sum() < (old.labels[leaf] == LABEL_STEM).sum()


def test_insertions_skip_the_stem_fringe_inside_the_band() -> None:
    # leaf voxels closer to the stem than inner_m (the stem's own fringe, given to the leaf beside
    # it with the margin's points) do not pull its insertion down the stem
    blade = np.c_[np.linspace(0.006, 0.03, 50), np.zeros(50), np.linspace(0.02, 0.05, 50)]
    fringe = np.c_[np.full(20, 0.0045), np.zeros(20), np.linspace(0.0, 0.02, 20)]
    p = np.vstack([fringe, blade])
    d, r = p[:, 0], np.full(len(p), 0.002)
    assert _insertion_z(p, d, r, "maize", 0.004, 0.002) == pytest.approx(0.0)
    assert _insertion_z(p, d, r, "maize", 0.004, 0.002, inner_m=0.003) == pytest.approx(0.02)
