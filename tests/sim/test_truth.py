"""Ground truth of simple shapes against closed form (issue 3 tests)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from phenorig.sim.plants import LABEL_STEM, LeafGeom, PlantModel, StemGeom, leaf_label
from phenorig.sim.plants._mesh import MeshParts, ribbon, tube
from phenorig.sim.truth import compute_truth


def _cylinder_and_leaf(r=0.01, h=0.3, L=0.2, W=0.04, z_leaf=0.1, n_around=256):
    parts = MeshParts()
    z = np.linspace(0, h, 30)
    sv, st = tube(np.stack([0 * z, 0 * z, z], -1), np.full(len(z), r), n_around, cap_top=True, cap_rise=0.0)
    sl = parts.add(sv, st, np.array([0.3, 0.6, 0.3]), LABEL_STEM)
    # a flat horizontal rectangle leaf along +y from the stem surface
    n = 40
    s = np.linspace(0, L, n + 1)
    mid = np.stack([0 * s, r + s, np.full_like(s, z_leaf)], -1)
    lat = np.tile([1.0, 0.0, 0.0], (n + 1, 1))
    nrm = np.tile([0.0, 0.0, 1.0], (n + 1, 1))
    lv, lt, left, right = ribbon(mid, lat, nrm, np.full(n + 1, W / 2), np.zeros((n + 1, 5)), 5)
    bl = parts.add(lv, lt, np.array([0.2, 0.7, 0.2]), leaf_label(1))
    v, t, c, lab = parts.arrays()
    leaf = LeafGeom(leaf_index=1, base=mid[0], midrib=mid, left=left, right=right, blade=bl)
    stem = StemGeom(node_z=np.array([z_leaf]), top_z=h, diameter_3rd_internode=2 * r, tris=sl)
    return PlantModel("T", "maize", v, t, c, lab, [leaf], stem)


def test_cylinder_and_rectangle_closed_form():
    r, h, L, W = 0.01, 0.3, 0.2, 0.04
    tr = compute_truth(_cylinder_and_leaf(r, h, L, W))
    assert tr["height_m"] == pytest.approx(h, abs=1e-12)
    assert tr["stem_height_m"] == pytest.approx(h, abs=1e-12)
    assert tr["stem_diameter_m"] == pytest.approx(2 * r)
    leaf = tr["leaves"][0]
    assert leaf["length_m"] == pytest.approx(L, rel=1e-12)
    assert leaf["max_width_m"] == pytest.approx(W, rel=1e-12)
    assert leaf["area_m2"] == pytest.approx(L * W, rel=1e-12)
    assert leaf["inclination_deg"] == pytest.approx(0.0, abs=1e-9)
    assert leaf["azimuth_deg"] == pytest.approx(90.0, abs=1e-9)
    assert tr["total_leaf_area_m2"] == pytest.approx(L * W, rel=1e-12)
    assert tr["leaf_count"] == 1
    # projection: disc of the cylinder plus the rectangle beside it (0.5 mm grid sampling)
    assert tr["projected_area_m2"] == pytest.approx(math.pi * r * r + L * W, rel=0.01)
    # breadth: from the far side of the cylinder to the leaf corners
    far = math.hypot(W / 2, r + L + r)
    assert tr["canopy_breadth_m"] == pytest.approx(far, rel=0.01)


def test_cylinder_alone_volume_and_breadth():
    r, h = 0.02, 0.25
    m = _cylinder_and_leaf(r, h, L=0.001, W=0.0005, z_leaf=0.1)
    tr = compute_truth(m)
    assert tr["convex_hull_volume_m3"] == pytest.approx(math.pi * r * r * h, rel=0.005)
    assert tr["canopy_breadth_m"] == pytest.approx(2 * r, rel=0.03)
    assert tr["max_canopy_area_m2"] == pytest.approx(4 * r * r, rel=0.05)


def test_vertical_leaf_inclination_is_90():
    parts = MeshParts()
    n = 10
    s = np.linspace(0, 0.1, n + 1)
    mid = np.stack([0 * s, 0 * s, 0.01 + s], -1)
    lv, lt, left, right = ribbon(mid, np.tile([1.0, 0, 0], (n + 1, 1)), np.tile([0, 1.0, 0], (n + 1, 1)),
                                 np.full(n + 1, 0.01), np.zeros((n + 1, 3)), 3)
    bl = parts.add(lv, lt, np.array([0.2, 0.7, 0.2]), leaf_label(1))
    v, t, c, lab = parts.arrays()
    m = PlantModel("V", "sugar_beet", v, t, c, lab, [LeafGeom(1, mid[0], mid, left, right, bl)], None)
    tr = compute_truth(m)
    assert tr["leaves"][0]["inclination_deg"] == pytest.approx(90.0, abs=1e-9)
    assert tr["stem_diameter_m"] is None and tr["stem_height_m"] is None
