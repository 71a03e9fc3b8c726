"""Stem diameter under fused-cloud noise (analysis.traits.stem): the noise-aware circle model."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.traits.stem import StemParams, fit_cylinder, noisy_circle, stem_diameter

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
    d, prov = stem_diameter(pts, [0.0, 0.005, 0.01, 0.05])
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
