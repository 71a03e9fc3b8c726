"""MLS + marching cubes leaf area (analysis/traits/surface.py, seed 002) and the leaf area methods."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.errors import TraitError
from phenorig.analysis.traits.canopy import convex_hull_volume, projected_area_outlines, slab_discs
from phenorig.analysis.traits.leaf import LeafParams, area_method, leaf_traits
from phenorig.analysis.traits.surface import MLSParams, _clip_fraction, _margin_blur, mls_area, mls_mesh, orient_normals, triangle_areas

R = 0.05
DISC_AREA = np.pi * R**2


def disc(n: int, noise: float, seed: int = 1, centre: tuple[float, float, float] = (0.06, 0.0, 0.1)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    r = R * np.sqrt(rng.random(n))
    t = rng.random(n) * 2 * np.pi
    p = np.c_[r * np.cos(t), r * np.sin(t), np.zeros(n)] + np.asarray(centre)
    return p + rng.normal(0, noise, p.shape)


def test_mls_disc_area_within_3_percent_at_sensor_noise() -> None:
    for noise in (0.0005, 0.002):
        m = mls_mesh(disc(20000, noise))
        assert m.area_m2 == pytest.approx(DISC_AREA, rel=0.03), noise
        # the raw sheet runs past the margin; the density clip takes it back
        assert triangle_areas(m.vertices, m.triangles).sum() > m.area_m2
        assert ((m.keep >= 0) & (m.keep <= 1)).all()


def test_curved_margin_term_takes_out_the_small_blade_inset() -> None:
    """Half density sits k sigma^2 / 2 inside a margin of curvature k: a 1.5 cm disc loses ~3 %.
    The Gauss-Bonnet term pi sigma^2 puts it back, with sigma read from the data (kernel and
    in-plane noise together), one term per blade."""
    small = 0.015
    off, on, sig = [], [], []
    for seed in (11, 12, 13, 14):
        rng = np.random.default_rng(seed)
        r, t = small * np.sqrt(rng.random(2600)), rng.random(2600) * 2 * np.pi
        p = np.c_[r * np.cos(t), r * np.sin(t), np.zeros_like(r)] + rng.normal(0, 0.001, (2600, 3))
        off.append(mls_mesh(p, MLSParams(curved_margin=False)).area_m2)
        m = mls_mesh(p)
        on.append(m.area_m2)
        sig.append(m.margin_sigma_m)
        assert m.blades == 1
    true = np.pi * small**2
    assert np.mean(off) / true - 1 < -0.025
    assert np.mean(on) == pytest.approx(true, rel=0.02)
    assert np.mean(sig) == pytest.approx(np.hypot(MLSParams().kernel_m, 0.001), rel=0.1)
    rng = np.random.default_rng(15)
    r, t = np.sqrt(rng.uniform(0.015**2, R**2, 20000)), rng.random(20000) * 2 * np.pi
    ring = mls_mesh(np.c_[r * np.cos(t), r * np.sin(t), np.zeros_like(r)] + rng.normal(0, 0.001, (20000, 3)))
    assert ring.blades == 1
    assert ring.area_m2 == pytest.approx(np.pi * (R**2 - 0.015**2), rel=0.02)


def test_margin_blur_is_read_from_the_ratio_slope_and_bounded() -> None:
    """A ratio falling linearly across a 4 x 4 cm sheet: sigma = 1 / (slope sqrt(2 pi)), within
    [1, 3] kernels; one piece is one blade."""
    n, h = 21, 0.002
    gx, gy = np.meshgrid(np.arange(n) * h, np.arange(n) * h, indexing="ij")
    v = np.c_[gx.ravel(), gy.ravel(), np.zeros(n * n)]
    i = np.arange(n - 1)[:, None] * n + np.arange(n - 1)[None, :]
    t = np.vstack([np.c_[i.ravel(), i.ravel() + n, i.ravel() + 1], np.c_[i.ravel() + 1, i.ravel() + n, i.ravel() + n + 1]])
    p = MLSParams()
    for sigma in (0.004, 0.05):
        ratio = -(v[:, 0] - 0.021) / (sigma * np.sqrt(2 * np.pi))
        s, blades = _margin_blur(v, t, ratio, _clip_fraction(ratio[t]), p)
        assert s == pytest.approx(min(sigma, 3 * p.kernel_m), rel=1e-6)
        assert blades == 1


def test_wavy_blade_keeps_its_waves() -> None:
    """A sheet waving 4 mm over 40 mm (a beet blade's margin): the centroid distance alone flattens
    the waves (-1.2 % of the interior area), the tangent planes alone exaggerate them (+1.0 %)."""
    amp, lam, length, width = 0.004, 0.04, 0.10, 0.06
    rng = np.random.default_rng(3)
    x = rng.random(40000) * length
    slope = np.sqrt(1 + (amp * 2 * np.pi / lam * np.cos(2 * np.pi * x / lam)) ** 2)
    x = x[rng.random(len(x)) < slope / slope.max()][:15000]  # uniform per unit of surface
    p = np.c_[x, rng.random(len(x)) * width, amp * np.sin(2 * np.pi * x / lam)]
    m = mls_mesh(p)
    c = m.vertices[m.triangles].mean(axis=1)
    inner = (c[:, 0] > 0.01) & (c[:, 0] < length - 0.01) & (c[:, 1] > 0.01) & (c[:, 1] < width - 0.01)
    xs = np.linspace(0.01, length - 0.01, 20001)
    arc = np.trapezoid(np.sqrt(1 + (amp * 2 * np.pi / lam * np.cos(2 * np.pi * xs / lam)) ** 2), xs)
    assert triangle_areas(m.vertices, m.triangles)[inner].sum() == pytest.approx(arc * (width - 0.02), rel=0.005)


def test_mls_is_one_sided_on_a_thickened_two_layer_sheet() -> None:
    """Two views registered 1.5 mm apart leave two parallel layers: still one blade's area, not two."""
    a = disc(10000, 0.0005, seed=2)
    b = disc(10000, 0.0005, seed=3)
    b[:, 2] += 0.0015
    area = mls_area(np.vstack([a, b]))
    assert area == pytest.approx(DISC_AREA, rel=0.03)


def test_mls_curved_strap_leaf() -> None:
    """A 40 x 4 cm blade bent on a 0.33 m radius (a maize leaf's arch), 1 mm noise."""
    rng = np.random.default_rng(4)
    n, length, width, rad = 20000, 0.4, 0.04, 1 / 3
    s, w = rng.random(n) * length, (rng.random(n) - 0.5) * width
    th = s / rad
    p = np.c_[rad * np.sin(th), w, rad * (1 - np.cos(th))] + rng.normal(0, 0.001, (n, 3))
    assert mls_area(p) == pytest.approx(length * width, rel=0.03)


def test_each_leaf_area_method_on_a_planar_disc() -> None:
    pts = disc(20000, 0.0007)
    mls = leaf_traits(pts, np.zeros(2), LeafParams(area="mls"))
    assert mls.area_m2 == pytest.approx(DISC_AREA, rel=0.03)
    assert mls.provenance["area_m2"]["method"] == "mls_marching_cubes"
    assert mls.provenance["area_m2"]["radius_m"] == MLSParams().radius_m
    # Poisson closes a watertight surface around the blade; after density trimming it is near, not at, one side
    poisson = leaf_traits(pts, np.zeros(2), LeafParams(area="poisson", poisson_depth=8))
    assert poisson.area_m2 == pytest.approx(DISC_AREA, rel=0.08)
    # the strip integral models a strap leaf along its midrib: on a disc it misses the lobes beside the midrib
    strip = leaf_traits(pts, np.zeros(2), LeafParams(area="strip"))
    assert 0.85 * DISC_AREA < strip.area_m2 < DISC_AREA


def test_auto_area_method_by_leaf_shape() -> None:
    assert area_method(LeafParams()) == "strip"
    assert area_method(LeafParams(petiole=True)) == "mls"
    assert area_method(LeafParams(area="poisson", petiole=True)) == "poisson"
    with pytest.raises(TraitError, match="unknown leaf area method"):
        leaf_traits(disc(5000, 0.0005), np.zeros(2), LeafParams(area="nope"))


def test_clip_fraction_is_exact_for_linear_values() -> None:
    r = np.array([[1.0, 1.0, 1.0], [-1.0, -1.0, -1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, 1.0], [3.0, -1.0, -1.0]])
    f = _clip_fraction(r)
    assert f[:4] == pytest.approx([1.0, 0.0, 0.25, 0.75])
    assert f[4] == pytest.approx(0.75 * 0.75)  # zero crossings 3/4 of the way along both edges


def test_orient_normals_makes_random_signs_consistent() -> None:
    rng = np.random.default_rng(5)
    n = 3000
    th, y = rng.random(n) * np.pi, rng.random(n) * 0.1
    p = np.c_[0.1 * np.cos(th), y, 0.1 * np.sin(th)]  # half a cylinder
    true_n = np.c_[np.cos(th), np.zeros(n), np.sin(th)]
    flipped = true_n * rng.choice([-1.0, 1.0], n)[:, None]
    out = orient_normals(p, flipped, 10)
    agree = np.sign(np.einsum("nd,nd->n", out, true_n))
    assert abs(agree.sum()) == n  # all one way (either global sign)


def test_mls_too_few_points_is_a_typed_error() -> None:
    with pytest.raises(TraitError, match="MLS needs"):
        mls_area(np.random.default_rng(0).random((4, 3)))


def test_stem_footprint_discs_are_noise_robust() -> None:
    """A 2 mm radius stem with 1.5 mm noise: its slab discs keep the radius near 2 mm; an occupancy
    mask of the same points would be ~3x the area."""
    rng = np.random.default_rng(6)
    n = 4000
    a, z = rng.random(n) * 2 * np.pi, rng.random(n) * 0.1
    stem = np.c_[0.002 * np.cos(a), 0.002 * np.sin(a), z] + np.c_[rng.normal(0, 0.0015, (n, 2)), np.zeros(n)]
    discs = slab_discs(stem, 0.005, 20)
    radii = np.array([d[2] for d in discs])
    assert np.median(radii) == pytest.approx(0.0025, abs=0.0008)
    # a 10 x 2 cm flat blade outline beside it: projected area = blade + stem disc
    s = np.linspace(0.005, 0.105, 21)
    left = np.c_[s, np.full_like(s, -0.01), np.full_like(s, 0.05)]
    right = np.c_[s, np.full_like(s, 0.01), np.full_like(s, 0.05)]
    outline = np.stack([left, right], axis=1)
    pa, prov = projected_area_outlines([outline], stem)
    assert pa == pytest.approx(0.1 * 0.02 + np.pi * 0.0025**2, rel=0.03)
    assert prov["other_organs"]["method"] == "slab_discs_median_radius"


def test_box_hull_volume() -> None:
    rng = np.random.default_rng(7)
    faces = []
    for axis in range(3):
        for side in (0.0, 1.0):
            p = rng.random((3000, 3)) * np.array([0.2, 0.1, 0.3])
            p[:, axis] = side * np.array([0.2, 0.1, 0.3])[axis]
            faces.append(p)
    vol, prov = convex_hull_volume(np.vstack(faces))
    assert vol == pytest.approx(0.2 * 0.1 * 0.3, rel=0.01)
    assert prov["method"] == "quickhull"


def test_margin_offset_insets_width_outline_and_area() -> None:
    """``margin_offset_m`` takes a known per-margin bias (stereo edge fattening) off every width."""
    rng = np.random.default_rng(8)
    n = 20000
    s, t = rng.uniform(0, 0.2, n), rng.uniform(-0.02, 0.02, n)
    pts = np.c_[0.01 + s, t, np.full(n, 0.05)] + rng.normal(0, 0.0005, (n, 3))
    base = leaf_traits(pts, np.zeros(2), LeafParams(area="strip"))
    inset = leaf_traits(pts, np.zeros(2), LeafParams(area="strip", margin_offset_m=0.001))
    assert base.max_width_m - inset.max_width_m == pytest.approx(0.002, abs=2e-4)
    assert base.area_m2 - inset.area_m2 == pytest.approx(0.002 * base.length_m, rel=0.1)
    ok = np.isfinite(inset.outline).all(axis=(1, 2))
    chord = np.linalg.norm(inset.outline[ok, 1] - inset.outline[ok, 0], axis=1)
    assert np.median(chord) == pytest.approx(0.038, abs=0.001)
    assert inset.provenance["max_width_m"]["margin_offset_m"] == 0.001
