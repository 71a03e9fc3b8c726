"""Maize leaf insertion heights (analysis.segment.organs._insertion_z): the lowest height at which
the blade leaves the stem zone, not the height of the leaf voxel nearest the axis."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.segment.organs import OrganParams, _insertion_z, segment_organs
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
