"""measure_plant against the simulator's truth, bad input statuses, the tables and the CLI verbs."""

from __future__ import annotations

import csv
import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_segment_organs import plant, sample

from phenorig.analysis.session import AnalyzeParams, analyze_session, write_labelled_ply
from phenorig.analysis.traits.plant import PlantParams, measure_plant
from phenorig.analysis.traits.table import LEAF_COLUMNS, TRAIT_COLUMNS, write_tables
from phenorig.cli import main
from phenorig.sim.truth import compute_truth


@pytest.fixture(scope="module")
def maize5() -> tuple[np.ndarray, dict]:
    m = plant("maize", 5, 3)
    pts, _ = sample(m, 90_000, 0.001, 3)
    return pts, compute_truth(m)


@pytest.fixture(scope="module")
def measured(maize5: tuple[np.ndarray, dict]):
    return measure_plant(maize5[0], PlantParams(), plant_id="M5", session_id="s1")


def test_maize_traits_close_to_truth(maize5: tuple[np.ndarray, dict], measured) -> None:
    _, truth = maize5
    pt = measured
    assert pt.status == "ok", pt.status
    assert pt.leaf_count == truth["leaf_count"]
    assert pt.height_m == pytest.approx(truth["height_m"], rel=0.02)
    assert pt.stem_diameter_m == pytest.approx(truth["stem_diameter_m"], rel=0.15)
    assert pt.stem_height_m == pytest.approx(truth["stem_height_m"], rel=0.1)
    assert pt.canopy_breadth_m == pytest.approx(truth["canopy_breadth_m"], rel=0.03)
    assert pt.total_leaf_area_m2 == pytest.approx(truth["total_leaf_area_m2"], rel=0.06)
    assert pt.projected_area_m2 == pytest.approx(truth["projected_area_m2"], rel=0.08)
    assert pt.convex_hull_volume_m3 == pytest.approx(truth["convex_hull_volume_m3"], rel=0.08)
    assert pt.mean_leaf_inclination_deg == pytest.approx(truth["mean_leaf_inclination_deg"], abs=5)
    for lt, tl in zip(pt.leaves, truth["leaves"], strict=True):  # bottom-up order = the simulator's
        assert lt.length_m == pytest.approx(tl["length_m"], rel=0.08)
        assert lt.max_width_m == pytest.approx(tl["max_width_m"], rel=0.08)
        assert abs((lt.azimuth_deg - tl["azimuth_deg"] + 180) % 360 - 180) < 10
    assert pt.provenance["stem_diameter_m"]["method"] == "cylinder_ransac_lsq"
    assert pt.provenance["height_m"]["source"] == "seed 003"


def test_breadth_spans_the_leaf_tips_not_the_outlines(maize5: tuple[np.ndarray, dict], measured) -> None:
    from phenorig.analysis.traits.canopy import CanopyParams

    pts, truth = maize5
    prov = measured.provenance["canopy_breadth_m"]
    assert prov["method"] == "max_horizontal_extent" and "outlines" in prov["alternatives"]
    outl = prov["alternatives"]["outlines"]["value"]
    # the outlines end at the last cross-section's chord, short of each tip: the points' span is longer
    assert measured.canopy_breadth_m > outl
    assert abs(measured.canopy_breadth_m / truth["canopy_breadth_m"] - 1) < abs(outl / truth["canopy_breadth_m"] - 1)
    old = measure_plant(pts, PlantParams(canopy=CanopyParams(breadth="outlines")), plant_id="M5")
    assert old.canopy_breadth_m == pytest.approx(outl)
    assert old.provenance["canopy_breadth_m"]["points"].startswith("leaf outlines")
    with pytest.raises(ValueError, match="breadth"):
        CanopyParams(breadth="hull")


def test_bad_inputs_give_a_status_not_an_exception() -> None:
    assert measure_plant(np.empty((0, 3))).status.startswith("failed: cloud has 0")
    flat = np.c_[np.random.default_rng(0).random((5000, 2)) * 0.1, np.zeros(5000)]
    assert "no points above the soil" in measure_plant(flat).status
    rng = np.random.default_rng(1)
    a = rng.uniform(0, 2 * np.pi, 20000)
    stem_only = np.c_[0.004 * np.cos(a), 0.004 * np.sin(a), rng.uniform(0.0, 0.1, 20000)]
    pt = measure_plant(stem_only)
    assert pt.status.startswith("partial:") and "no leaves found" in pt.status
    assert pt.leaf_count == 0 and np.isfinite(pt.height_m)


def test_tables_columns_and_provenance(tmp_path: Path, measured) -> None:
    good = measured
    bad = measure_plant(np.empty((0, 3)), plant_id="X", session_id="s1")
    paths = write_tables(tmp_path, [good, bad])
    with paths["traits"].open() as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0])[: len(TRAIT_COLUMNS)] == list(TRAIT_COLUMNS)
    assert rows[0]["status"] == "ok" and rows[1]["status"].startswith("failed")
    assert rows[1]["height_m"] == ""
    with paths["leaves"].open() as f:
        leaves = list(csv.DictReader(f))
    assert list(leaves[0])[: len(LEAF_COLUMNS)] == list(LEAF_COLUMNS)
    assert [r["leaf_index"] for r in leaves] == [str(i) for i in range(1, good.leaf_count + 1)]
    prov = json.loads(paths["provenance"].read_text())
    assert prov["plants"][0]["traits"]["convex_hull_volume_m3"]["method"] == "quickhull"


def test_labelled_ply_round_trip(tmp_path: Path) -> None:
    import open3d as o3d

    pts = np.random.default_rng(0).random((100, 3))
    lab = np.arange(100) % 4
    p = write_labelled_ply(tmp_path / "o.ply", pts, lab)
    pc = o3d.io.read_point_cloud(str(p))
    assert np.allclose(np.asarray(pc.points), pts, atol=1e-6)
    raw = p.read_bytes()
    assert b"property int label" in raw


def test_traits_cli_on_a_text_file_in_mm(tmp_path: Path, maize5: tuple[np.ndarray, dict]) -> None:
    pts, truth = maize5
    f = tmp_path / "plant.xyz"
    sub = pts[::2]
    np.savetxt(f, np.c_[sub * 1000.0, np.arange(len(sub)) % 7], fmt="%.3f", header="x y z label", comments="")
    out = tmp_path / "out"
    rc = main(["traits", str(f), "--out", str(out), "--units", "mm", "--up", "z"])
    assert rc == 0
    for name in ("traits.csv", "leaves.csv", "traits.provenance.json", "organs.ply", "preview.png"):
        assert (out / name).is_file(), name
    with (out / "traits.csv").open() as fh:
        row = next(csv.DictReader(fh))
    assert int(row["leaf_count"]) == truth["leaf_count"]
    assert float(row["height_m"]) == pytest.approx(truth["height_m"], rel=0.03)
    prov = json.loads((out / "traits.provenance.json").read_text())
    assert prov["plants"][0]["traits"]["leaves"]["max_width_m"]["lateral_noise_ratio"] == 1.0


def test_traits_cli_lateral_noise_ratio(tmp_path: Path, maize5: tuple[np.ndarray, dict], capsys: pytest.CaptureFixture[str]) -> None:
    """A top-down scanner's cloud: a smaller across-blade noise is passed through to the widths (and
    recorded); a negative ratio is refused before the file is read."""
    pts, _ = maize5
    f = tmp_path / "plant.xyz"
    np.savetxt(f, pts[::2], fmt="%.6f")
    rc = main(["traits", str(f), "--out", str(tmp_path / "a"), "--up", "z", "--lateral-noise-ratio", "0.2", "--no-preview"])
    assert rc in (0, 3)
    prov = json.loads((tmp_path / "a" / "traits.provenance.json").read_text())
    assert prov["plants"][0]["traits"]["leaves"]["max_width_m"]["lateral_noise_ratio"] == 0.2
    assert main(["traits", str(tmp_path / "missing.xyz"), "--out", str(tmp_path / "b"), "--lateral-noise-ratio", "-1"]) == 2
    assert "error: --lateral-noise-ratio: lateral_noise_ratio must be a finite number >= 0" in capsys.readouterr().err


def test_traits_cli_stray_trim(tmp_path: Path, maize5: tuple[np.ndarray, dict], capsys: pytest.CaptureFixture[str]) -> None:
    """A row plant's cloud from a side-looking scanner: the stray trim is passed through to the
    widths and areas (and recorded); a negative K is refused before the file is read."""
    pts, _ = maize5
    f = tmp_path / "plant.xyz"
    np.savetxt(f, pts[::2], fmt="%.6f")
    rc = main(["traits", str(f), "--out", str(tmp_path / "a"), "--up", "z", "--lateral-noise-ratio", "0", "--stray-trim-sigmas", "1.5", "--no-preview"])
    assert rc in (0, 3)
    leaves = json.loads((tmp_path / "a" / "traits.provenance.json").read_text())["plants"][0]["traits"]["leaves"]
    assert leaves["max_width_m"]["stray_trim_sigmas"] == leaves["area_m2"]["stray_trim_sigmas"] == 1.5
    assert main(["traits", str(tmp_path / "missing.xyz"), "--out", str(tmp_path / "b"), "--stray-trim-sigmas", "-1"]) == 2
    assert "error: --stray-trim-sigmas: stray_trim_sigmas must be a finite number >= 0" in capsys.readouterr().err


def test_analyze_a_missing_store_fails_cleanly(tmp_path: Path) -> None:
    res = analyze_session(tmp_path / "nope.zarr", tmp_path / "out", AnalyzeParams())
    assert res.status.startswith("failed")
    assert (tmp_path / "out" / "traits.csv").is_file()
    rc = main(["analyze", str(tmp_path / "nope.zarr"), "--out", str(tmp_path / "cli")])
    assert rc == 1  # an input that does not exist is an input error, named on stderr


def test_sugar_beet_blade_only() -> None:
    m = plant("sugar_beet", 6, 1)
    pts, _ = sample(m, 80_000, 0.001, 1)
    truth = compute_truth(m)
    pt = measure_plant(pts, replace(PlantParams(), species="sugar_beet"))
    assert pt.leaf_count == 6
    assert np.isnan(pt.stem_diameter_m)
    assert pt.total_leaf_area_m2 == pytest.approx(truth["total_leaf_area_m2"], rel=0.08)


def test_stem_rings_take_the_fitted_stem_radius() -> None:
    """The canopy's stem rings keep the tracker's axis and taper but the cylinder fit's radius: the
    tracker's rings sit mm outside a thin stem (5-6 mm on a 2.2 mm stem) and inflate the hull."""
    from phenorig.analysis.traits.plant import stem_rings

    z = np.linspace(0.005, 0.1, 20)
    slabs = np.c_[z, np.full(20, 0.001), np.full(20, -0.002), np.linspace(0.006, 0.004, 20)]
    sl = stem_rings(slabs, 0.0044)
    assert np.median(sl[:, 3]) == pytest.approx(0.0022, rel=1e-9)
    assert np.allclose(sl[:, :3], slabs[:, :3])  # axis and heights untouched
    assert sl[-1, 3] / sl[0, 3] == pytest.approx(slabs[-1, 3] / slabs[0, 3])  # taper kept
    assert np.allclose(stem_rings(slabs, float("nan")), slabs)  # no diameter: the tracker's rings
    assert slabs[0, 3] == 0.006  # input not modified


def test_youngest_internode_diameter_is_not_observable_on_a_three_leaf_seedling() -> None:
    # three leaves: the 3rd internode has no node above it, it is the apex inside the youngest
    # leaf's sheath (stem.py module doc); the plant says so instead of fitting the sheath
    m = plant("maize", 3, 4)
    pts, _ = sample(m, 60_000, 0.0015, 4)
    pt = measure_plant(pts, PlantParams())
    assert pt.leaf_count == 3
    assert np.isnan(pt.stem_diameter_m)
    assert pt.provenance["stem_diameter_m"]["status"] == "not_observable"
    assert pt.status.startswith("partial: ") and "stem_diameter_m: not observable: internode 3 is the plant's youngest" in pt.status
    assert np.isfinite(pt.height_m) and np.isfinite(pt.stem_height_m) and np.isfinite(pt.total_leaf_area_m2)
    fitted = measure_plant(pts, replace(PlantParams(), stem=replace(PlantParams().stem, apex_internode="fit")))
    assert np.isfinite(fitted.stem_diameter_m) and fitted.status == "ok"
    # the canopy hull still takes the fitted width for its stem rings, not the tracker's raw rings
    # (about twice the stem's width); the trait itself stays NaN
    stem_model = pt.provenance["convex_hull_volume_m3"]["stem"]
    assert stem_model["ring_diameter"] == "apex internode fit (hull only)"
    assert stem_model["ring_diameter_m"] == pytest.approx(fitted.stem_diameter_m, abs=1e-5)
    assert pt.convex_hull_volume_m3 == pytest.approx(fitted.convex_hull_volume_m3, rel=1e-9)
    assert fitted.provenance["convex_hull_volume_m3"]["stem"]["ring_diameter"] == "stem_diameter_m"
    # with the tracker's rings this hull read +2.9 %
    assert pt.convex_hull_volume_m3 == pytest.approx(compute_truth(m)["convex_hull_volume_m3"], rel=0.015)
