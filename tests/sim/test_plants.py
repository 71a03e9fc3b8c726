"""Plant models honour the spec, label their organs, and are deterministic."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.sim.errors import SpecError
from phenorig.sim.plants import build_plant, leaf_label, plant_rng
from phenorig.sim.plants.maize import MaizeParams, dornbusch_profile
from phenorig.sim.spec import PlantSpec
from phenorig.sim.truth import compute_truth

LENGTHS = (0.12, 0.2, 0.28, 0.3, 0.25, 0.15)
WIDTHS = (0.015, 0.02, 0.03, 0.035, 0.03, 0.02)


def test_maize_honours_given_dimensions():
    spec = PlantSpec(id="A1", leaves=6, height_m=0.45, stem_diameter_m=0.012, leaf_length_m=LENGTHS, leaf_width_m=WIDTHS)
    m = build_plant(spec, plant_rng(7, 0))
    tr = compute_truth(m)
    assert tr["height_m"] == pytest.approx(0.45, abs=1e-5)
    assert tr["stem_diameter_m"] == pytest.approx(0.012, rel=1e-9)
    assert [lf["length_m"] for lf in tr["leaves"]] == pytest.approx(list(LENGTHS), rel=1e-9)
    # the V-fold makes the straight margin-to-margin width a little less than the nominal width
    assert [lf["max_width_m"] for lf in tr["leaves"]] == pytest.approx(list(WIDTHS), rel=0.01)
    assert tr["leaf_count"] == 6
    assert 0 < tr["stem_height_m"] < tr["height_m"]
    # stem vertices at mid 3rd internode lie on the circle of the given diameter
    z3 = 0.5 * (m.stem.node_z[2] + m.stem.node_z[3])
    sv = m.vertices[np.unique(m.triangles[m.labels == 1])]
    ring = sv[np.abs(sv[:, 2] - z3) < 1e-3]
    assert ring.size
    assert 2 * np.hypot(ring[:, 0], ring[:, 1]) == pytest.approx(np.full(len(ring), 0.012), rel=0.01)


def test_labels_and_phyllotaxy():
    m = build_plant(PlantSpec(id="A", leaves=8), plant_rng(1, 0))
    assert set(np.unique(m.labels)) == {1} | {leaf_label(i) for i in range(1, 9)}
    az = np.radians([lf["azimuth_deg"] for lf in compute_truth(m)["leaves"]])
    d = np.degrees(np.angle(np.exp(1j * np.diff(az))))
    assert np.all(np.abs(np.abs(d) - 180) < 25)  # alternate leaves (small twist/bending on top of +-15 deg)
    mesh = m.mesh()
    assert len(mesh.triangles) == len(m.labels)
    assert np.asarray(mesh.triangle_material_ids).tolist() == m.labels.tolist()


def test_deterministic_and_growth_stages():
    a = build_plant(PlantSpec(id="A", leaves=5), plant_rng(3, 0))
    b = build_plant(PlantSpec(id="A", leaves=5), plant_rng(3, 0))
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.colors, b.colors)
    heights = [compute_truth(build_plant(PlantSpec(id="A", leaves=n), plant_rng(3, 0)))["height_m"] for n in (3, 6, 10)]
    assert heights[0] < heights[1] < heights[2]
    assert 0.05 < heights[0] < 0.25  # trefoil seedlings (seed 001 Table 2: 40-200 mm)


def test_dornbusch_profile_shape():
    p = MaizeParams()
    u = np.linspace(0, 1, 1001)
    r = dornbusch_profile(u, p.klig, p.swmax, p.f1, p.f2)
    assert u[np.argmax(r)] == pytest.approx(0.55, abs=0.002)
    assert r[0] == pytest.approx(p.klig) and r[-1] == pytest.approx(0.0)
    assert np.trapezoid(r[u >= 0.55], u[u >= 0.55]) / 0.45 == pytest.approx(p.f1, abs=0.01)
    assert np.trapezoid(r[u <= 0.55], u[u <= 0.55]) / 0.55 == pytest.approx(p.f2, abs=0.01)


def test_sugar_beet_rosette():
    m = build_plant(PlantSpec(id="B", species="sugar_beet", leaves=10), plant_rng(2, 0))
    tr = compute_truth(m)
    assert tr["leaf_count"] == 10 and tr["stem_diameter_m"] is None
    assert all(lf["area_m2"] > 0 for lf in tr["leaves"])
    assert tr["canopy_breadth_m"] > tr["height_m"]  # a rosette is wider than tall
    with pytest.raises(SpecError, match="maize only"):
        build_plant(PlantSpec(id="B", species="sugar_beet", leaves=10, stem_diameter_m=0.01), plant_rng(2, 0))


def test_unreachable_height_is_an_error():
    with pytest.raises(SpecError, match="height_m = 2.0 of plant 'A'"):
        build_plant(PlantSpec(id="A", leaves=3, height_m=2.0), plant_rng(1, 0))


def test_a_leaf_inserted_below_the_soil_clearance_keeps_its_bend():
    """A first node 2 mm up (below the 4 mm clearance): the blade clears the soil and keeps its shape
    instead of being straightened up the stem (the base alone cannot clear it)."""
    import numpy as np

    from phenorig.sim.plants.maize import _midrib

    pts, tang = _midrib(np.array([0.0, 0.0, 0.002]), 0.0, 0.5, 0.6, 0.3, 30, 0.004)
    assert pts[1:, 2].min() >= 0.002
    tip_angle = np.degrees(np.arccos(np.clip(tang[-1, 2], -1, 1)))
    assert tip_angle > 50.0  # insertion 29 deg + bend 34 deg, not reduced 30 times towards upright
