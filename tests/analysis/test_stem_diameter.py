"""Stem diameter under fused-cloud noise (analysis.traits.stem): the noise-aware circle model."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.errors import NotObservableError, TraitError
from phenorig.analysis.traits.stem import StemParams, blade_noise_sigma, fit_cylinder, noisy_circle, stem_diameter

RNG = np.random.default_rng(7)


def noisy_stem(r: float, sigma: float, n: int, z1: float = 0.06, clutter: float = 0.0) -> np.ndarray:
    """A vertical cylinder of radius ``r`` seen all around, with isotropic Gaussian noise of ``sigma``
    (the fused RGB-D case: depth noise along rays from every side) and uniform clutter on a 2r+8 mm disc."""
    a = RNG.uniform(0, 2 * np.pi, n)
    p = np.c_[r * np.cos(a) + 0.003, r * np.sin(a) - 0.002, RNG.uniform(0, z1, n)] + RNG.normal(0, sigma, (n, 3))
    m = int(clutter * n)
    if m:
        rho = (r + 0.008) * np.sqrt(RNG.uniform(0, 1, m))
        b = RNG.uniform(0, 2 * np.pi, m)
        p[:m, 0], p[:m, 1] = rho * np.cos(b) + 0.003, rho * np.sin(b) - 0.002
    return p


@pytest.mark.parametrize(("r", "sigma"), [(0.003, 0.0015), (0.005, 0.002), (0.008, 0.002)])
def test_known_cylinder_diameter_within_5_percent_where_lsq_is_biased(r: float, sigma: float) -> None:
    pts = noisy_stem(r, sigma, 3000)
    lsq = fit_cylinder(pts, StemParams(), np.array([0, 0, 1.0])).diameter_m
    assert stem_diameter(pts, [0.0, 0.005, 0.01, 0.05])[0] == pytest.approx(2 * r, rel=0.05)  # default: narrowest window
    # the radius model itself on the whole internode (the window only ever drops points)
    d, prov = stem_diameter(pts, [0.0, 0.005, 0.01, 0.05], StemParams(narrowest_fraction=0.0))
    assert d == pytest.approx(2 * r, rel=0.05)
    assert prov["radius"] == "noisy_circle_ml"
    assert prov["noise_sigma_m"] == pytest.approx(sigma, rel=0.25)
    # the plain least-squares cylinder is biased outward by ~sigma^2 / 2R (Chernov 2010)
    assert lsq > 2 * r * (1 + 0.5 * 0.5 * (sigma / r) ** 2)
    assert abs(d - 2 * r) < abs(lsq - 2 * r)


def test_clutter_is_absorbed_by_the_mixture() -> None:
    pts = noisy_stem(0.005, 0.0015, 3000, clutter=0.15)
    d, prov = stem_diameter(pts, [0.0, 0.005, 0.01, 0.05])
    assert d == pytest.approx(0.010, rel=0.06)
    assert 0.05 < prov["clutter_fraction"] < 0.35


def test_noisy_circle_recovers_centre_radius_sigma() -> None:
    a = RNG.uniform(0, 2 * np.pi, 2000)
    xy = np.c_[0.004 * np.cos(a) + 0.001, 0.004 * np.sin(a)] + RNG.normal(0, 0.001, (2000, 2))
    c, r, s, eps = noisy_circle(xy, np.zeros(2), 0.005)
    assert np.linalg.norm(c - [0.001, 0.0]) < 3e-4
    assert r == pytest.approx(0.004, rel=0.04)
    assert s == pytest.approx(0.001, rel=0.1)
    assert eps < 0.05


def test_lsq_radius_option_keeps_seed_000_fit() -> None:
    pts = noisy_stem(0.004, 0.0003, 2000)
    d, prov = stem_diameter(pts, [0.0, 0.005, 0.01, 0.05], StemParams(radius="lsq"))
    assert d == pytest.approx(0.008, rel=0.03)
    assert "radius" not in prov


def leaf_base_plate(r: float, sigma: float, node_z: float, z1: float, n: int, insertion_deg: float = 25.0) -> np.ndarray:
    """A leaf blade leaving the stem at ``node_z`` as the simulator builds it (sim/plants/maize.py): a
    plate tangent to the stem at the node, 10 mm wide, rising ``insertion_deg`` from vertical, so
    just above the node it lies within the depth noise of the stem surface. Only its part within the
    organ segmentation's stem shell (4 mm beyond the surface) is returned: that part is labelled stem,
    the rest is leaf (analysis/segment/organs.py surface tolerance)."""
    z = RNG.uniform(node_z, z1, n)
    x = r + (z - node_z) * np.tan(np.radians(insertion_deg))
    y = RNG.uniform(-0.005, 0.005, n)
    p = np.c_[x, y, z] + RNG.normal(0, sigma, (n, 3))
    p = p[np.hypot(p[:, 0], p[:, 1]) < r + 0.004]
    return p + [0.003, -0.002, 0.0]


def test_narrowest_window_avoids_a_leaf_base_fused_above_the_node() -> None:
    r, sigma = 0.003, 0.0012
    nodes = [0.0, 0.01, 0.02, 0.05]  # the 3rd internode is 20-50 mm, the fit window 26-44 mm
    stem = noisy_stem(r, sigma, 5000, z1=0.06)
    pts = np.vstack([stem, leaf_base_plate(r, sigma, 0.02, 0.05, 5000, insertion_deg=20.0)])
    whole, _ = stem_diameter(pts, nodes, StemParams(narrowest_fraction=0.0))
    d, prov = stem_diameter(pts, nodes)
    assert whole > 2 * r * 1.05  # the fused blade widens the whole internode's cross-section
    assert d == pytest.approx(2 * r, rel=0.05)
    assert abs(d - 2 * r) < 0.5 * abs(whole - 2 * r)
    win = prov["window"]
    assert win["method"] == "narrowest_sector_median"
    # the window moved up, away from the node where the blade hugs the stem
    assert win["z_range_m"][0] > prov["z_range_m"][0] + 0.004


def test_narrowest_window_keeps_a_clean_internode() -> None:
    # no contamination: the windows within one standard error of the narrowest are kept with it
    # (the one-standard-error rule), so the minimum's selection bias stays within the noise
    for seed in range(3):
        RNG_ = np.random.default_rng(100 + seed)
        a = RNG_.uniform(0, 2 * np.pi, 4000)
        pts = np.c_[0.005 * np.cos(a), 0.005 * np.sin(a), RNG_.uniform(0, 0.06, 4000)] + RNG_.normal(0, 0.0015, (4000, 3))
        d, prov = stem_diameter(pts, [0.0, 0.005, 0.01, 0.05])
        assert d == pytest.approx(0.010, rel=0.05)
        lo, hi = prov["z_range_m"]
        wlo, whi = prov["window"]["z_range_m"]
        assert lo <= wlo < whi <= hi + 1e-9 and whi - wlo >= 0.3 * (hi - lo) - 1e-9


def test_blade_noise_sigma_is_the_spread_across_a_vertical_sheet() -> None:
    # a vertical and a horizontal blade with isotropic noise of 1.2 mm: the vertical one is measured
    rng = np.random.default_rng(3)
    n = 6000
    vert = np.c_[rng.uniform(0, 0.08, n), np.zeros(n), rng.uniform(0.02, 0.1, n)] + rng.normal(0, 0.0012, (n, 3))
    horiz = np.c_[rng.uniform(0, 0.08, n), rng.uniform(0.05, 0.13, n), np.full(n, 0.15)] + rng.normal(0, 0.0012, (n, 3))
    s = blade_noise_sigma(np.vstack([vert, horiz]))
    assert s == pytest.approx(0.0012, rel=0.2)
    assert blade_noise_sigma(vert[:10]) is None


def test_blade_exclusion_drops_a_blade_base_fused_with_the_stem() -> None:
    r, sigma = 0.003, 0.0012
    nodes = [0.0, 0.01, 0.02, 0.05]
    stem = noisy_stem(r, sigma, 5000, z1=0.06)
    # the blade from the node: its fused base is labelled stem, the rest (beyond the shell) leaf
    z = RNG.uniform(0.02, 0.06, 12000)
    blade = np.c_[r + (z - 0.02) * np.tan(np.radians(20.0)), RNG.uniform(-0.005, 0.005, len(z)), z] + RNG.normal(0, sigma, (len(z), 3))
    fused = np.hypot(blade[:, 0], blade[:, 1]) < r + 0.004
    shift = np.array([0.003, -0.002, 0.0])
    pts = np.vstack([stem, blade[fused] + shift])
    leaves = blade[~fused] + shift
    without, _ = stem_diameter(pts, nodes)
    d, prov = stem_diameter(pts, nodes, leaf_points=leaves)
    assert d == pytest.approx(2 * r, rel=0.05)
    assert abs(d - 2 * r) <= abs(without - 2 * r) + 1e-4
    ex = prov["blade_exclusion"]
    assert ex["dropped"] > 0 and ex["noise_sigma_m"] == pytest.approx(sigma, rel=0.35)
    assert ex["sigmas"] == StemParams().blade_exclusion_sigmas


def test_the_youngest_internode_is_not_fitted_unless_asked() -> None:
    pts = noisy_stem(0.003, 0.0015, 3000)
    with pytest.raises(NotObservableError, match="internode 3 is the plant's youngest"):
        stem_diameter(pts, [0.0, 0.005, 0.01])
    d, _ = stem_diameter(pts, [0.0, 0.005, 0.01], StemParams(apex_internode="fit"))
    assert d == pytest.approx(0.006, rel=0.1)
    with pytest.raises(TraitError, match="apex_internode 'fitt' is unknown; use 'unobservable' or 'fit'"):
        stem_diameter(pts, [0.0, 0.005, 0.01], StemParams(apex_internode="fitt"))


def test_the_internode_below_the_youngest_node_is_fitted_unless_the_row_says_not() -> None:
    """A 4-leaf plant's 3rd internode: measured by default (a turntable sees it all round); reported
    as not observable with ``wrapped_internode="unobservable"``, as side-viewed row plants are."""
    pts = noisy_stem(0.003, 0.0015, 3000, z1=0.06)
    nodes = [0.0, 0.01, 0.02, 0.05]
    d, _ = stem_diameter(pts, nodes)
    assert d == pytest.approx(0.006, rel=0.1)
    with pytest.raises(NotObservableError, match="internode 3 ends at the youngest leaf's node .4 leaf insertions found.*wrapped_internode='fit'"):
        stem_diameter(pts, nodes, StemParams(wrapped_internode="unobservable"))
    d5, _ = stem_diameter(pts, [*nodes, 0.058], StemParams(wrapped_internode="unobservable"))  # a 5th node above: measured
    assert d5 == pytest.approx(0.006, rel=0.1)
    with pytest.raises(TraitError, match="wrapped_internode 'no' is unknown; use 'unobservable' or 'fit'"):
        stem_diameter(pts, nodes, StemParams(wrapped_internode="no"))
