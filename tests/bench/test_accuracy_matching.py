"""The accuracy benchmark pairs found leaves with true ones the way a person comparing them would."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location("bench_accuracy", Path(__file__).resolve().parents[2] / "bench" / "accuracy.py")
accuracy = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(accuracy)


def _rosette(turn_deg: float) -> tuple[list[SimpleNamespace], list[dict]]:
    """Six beet leaves 137.5 deg apart, tips 15 cm out at one height; the found cloud is turned
    about z (its frame is the reconstruction's) and every length is measured 7 % long, enough for
    a matcher that compares (radius, height, length) to pair found leaves with longer true ones."""
    az = np.radians(np.arange(6) * 137.5)
    lengths = np.array([0.150, 0.160, 0.170, 0.180, 0.190, 0.200])
    truth = [{"leaf_index": i + 1, "tip_m": [0.15 * np.cos(a), 0.15 * np.sin(a), 0.10], "length_m": float(lengths[i])} for i, a in enumerate(az)]
    t = np.radians(turn_deg)
    found = [SimpleNamespace(tip=np.array([0.15 * np.cos(a + t), 0.15 * np.sin(a + t), 0.10]) + [0.5, 0.2, 0.0], length_m=float(1.07 * lengths[i]))
             for i, a in enumerate(az)]
    return found, truth


def _index(found: list[SimpleNamespace], leaf: SimpleNamespace) -> int:
    return next(k for k, f in enumerate(found) if f is leaf)


def test_found_leaves_pair_with_their_own_true_leaf_in_a_turned_frame() -> None:
    for turn in (0.0, 73.0, 211.0):
        found, truth = _rosette(turn)
        pairs = accuracy._match_leaves(found, truth, np.array([0.5, 0.2, 0.0]), invariant=True)
        assert [(_index(found, f), t["leaf_index"]) for f, t in pairs] == [(i, i + 1) for i in range(6)]


def test_a_leaf_too_far_from_every_true_tip_is_left_unmatched() -> None:
    found, truth = _rosette(30.0)
    pairs = accuracy._match_leaves(found, truth[:5], np.array([0.5, 0.2, 0.0]), invariant=True)
    assert sorted(t["leaf_index"] for _, t in pairs) == [1, 2, 3, 4, 5]
    assert 5 not in [_index(found, f) for f, _ in pairs]


def test_plots_show_each_group_against_the_truth(tmp_path: Path) -> None:
    """``--plots``: the three figures are written from the rows the tables summarise, with a trait
    that is NaN for some plants (a stem not observable) and a group without leaves."""
    rng = np.random.default_rng(0)
    rows = []
    for g, (rig, sensor) in enumerate((("turntable", "d435i"), ("row", "kinect_v2"))):
        for i in range(6):
            truth = {k: float(0.01 + 0.1 * rng.random()) for k in accuracy.PLANT_TRAITS}
            traits = {k: (v * (1 + 0.05 * rng.standard_normal()), v) for k, v in truth.items()}
            if i % 3 == 0:
                traits["stem_diameter_m"] = (float("nan"), truth["stem_diameter_m"])
            leaves = [{k: (0.1 * (1 + 0.03 * j), 0.1) for k in accuracy.LEAF_TRAITS} for j in range(3)] if g == 0 else []
            rows.append({"case": {"rig": rig, "sensor": sensor, "species": "maize", "seed": i}, "plant_id": f"P{g}{i}", "status": "ok",
                         "traits": traits, "leaf_count": (3 + (i == 5), 3), "leaves": leaves})
    results = [{"case": {}, "rows": rows}]
    files = accuracy.write_plots(results, accuracy.summarise(results), tmp_path / "plots")
    assert [f.name for f in files] == ["plant_traits.png", "leaf_traits.png", "leaf_count.png"]
    for f in files:
        assert f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and f.stat().st_size > 10_000


def test_clouds_mode_without_a_stores_run_names_the_missing_cases(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Clouds mode re-measures an earlier stores run's clouds; an empty --work is an error, not 0 plants."""
    with pytest.raises(SystemExit) as e:
        accuracy.main(["--mode", "clouds", "--work", str(tmp_path), "--maize", "1", "--beets", "0", "--row", "0",
                       "--row-overlap", "0", "--row-sides", "0", "--jobs", "1"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "turntable_d435i_maize_100" in err and "run --mode stores" in err


def test_row_groups_print_the_occlusion_and_sensor_ceilings(capsys: pytest.CaptureFixture[str]) -> None:
    """A row group whose plants carry ``sim.visibility`` figures gets both ceilings: the seen and the
    recorded share of the true leaf area and the MAPE of measuring exactly that; other groups none."""
    rows = []
    for i, (seen, rec) in enumerate(((1.0, 0.9), (0.8, 0.5), (1.0, 1.0))):
        traits = {k: (0.1, 0.1) for k in accuracy.PLANT_TRAITS}
        leaves = [{"leaf_index": 1, "area_m2": 0.001, "seen_fraction": seen, "recorded_fraction": rec, "recorded_frames": 2.0 + 10 * i},
                  {"leaf_index": 2, "area_m2": 0.003, "seen_fraction": 1.0, "recorded_fraction": 1.0, "recorded_frames": 30.0}]
        vis = {"plant_id": f"R{i}", "total_leaf_area_m2": 0.004, "seen_leaf_area_m2": 0.001 * seen + 0.003,
               "recorded_leaf_area_m2": 0.001 * rec + 0.003, "leaves": leaves, "frame_step": 3}
        rows.append({"case": {"rig": "row", "sensor": "d435i", "species": "maize", "seed": 1}, "plant_id": f"R{i}", "status": "ok",
                     "traits": traits, "leaf_count": (2, 2), "leaves": [], "visibility": vis})
    rows.append({"case": {"rig": "turntable", "sensor": "d435i", "species": "maize", "seed": 2}, "plant_id": "T", "status": "ok",
                 "traits": {k: (0.1, 0.1) for k in accuracy.PLANT_TRAITS}, "leaf_count": (2, 2), "leaves": []})
    summary = accuracy.summarise([{"case": {}, "rows": rows}])
    v = summary["row/d435i/maize"]["visibility"]
    assert v["seen"]["leaf_area_pct"] == pytest.approx(100.0) and v["seen"]["leaf_area_min_pct"] == pytest.approx(95.0)
    assert v["recorded"]["tla_mape_pct"] == pytest.approx(100 * (0.025 + 0.125 + 0.0) / 3)
    assert v["recorded"]["area_mape_pct"] == pytest.approx(100 * (0.1 + 0.5) / 6)
    assert v["recorded"]["leaves_under_half"] == 0 and v["recorded"]["leaves_under_3_frames"] == 1
    assert "visibility" not in summary["turntable/d435i/maize"] and "visibility" not in summary["all"]
    accuracy.print_report(summary, {"mode": "clouds", "plants": 4, "elapsed_s": 1.0})
    out = capsys.readouterr().out
    assert "occlusion ceiling: the pass saw 100.0 %" in out and "sensor ceiling: its valid depth covered 97.5 %" in out
    assert "median 26 frames (of every 3 looked at), 1 leaves in under 3" in out


def _row_plant(i: int, leaves: list[dict], vis_leaves: list[dict]) -> dict:
    vis = {"plant_id": f"R{i}", "total_leaf_area_m2": 0.004, "seen_leaf_area_m2": 0.004, "recorded_leaf_area_m2": 0.003,
           "leaves": vis_leaves, "frame_step": 3}
    return {"case": {"rig": "row", "sensor": "d435i", "species": "maize", "seed": 1}, "plant_id": f"R{i}", "status": "ok",
            "traits": {k: (0.1, 0.1) for k in accuracy.PLANT_TRAITS}, "leaf_count": (2, 2), "leaves": leaves, "visibility": vis}


def test_row_groups_count_the_plants_with_a_leaf_under_half_recorded(capsys: pytest.CaptureFixture[str]) -> None:
    """A plant with a leaf its pass recorded under half of cannot be counted for sure from what was
    seen: the sensor ceiling says on how many plants that happened."""
    vl = [{"leaf_index": 1, "area_m2": 0.001, "seen_fraction": 1.0, "recorded_fraction": 0.3, "recorded_frames": 1.0},
          {"leaf_index": 2, "area_m2": 0.003, "seen_fraction": 1.0, "recorded_fraction": 1.0, "recorded_frames": 30.0}]
    whole = [{**lf, "recorded_fraction": 1.0} for lf in vl]
    summary = accuracy.summarise([{"case": {}, "rows": [_row_plant(0, [], vl), _row_plant(1, [], whole)]}])
    v = summary["row/d435i/maize"]["visibility"]
    assert v["recorded"]["leaves_under_half"] == 1 and v["recorded"]["plants_with_leaf_under_half"] == 1
    assert v["seen"]["plants_with_leaf_under_half"] == 0
    accuracy.print_report(summary, {"mode": "clouds", "plants": 2, "elapsed_s": 1.0})
    out = capsys.readouterr().out
    assert "1 of 4 leaves under half (on 1 of 2 plants)" in out
    assert summary["all"]["leaf_count"]["recorded_under_half"] == {"plants": 1, "exact_of_the_others": 1, "others": 1}
    assert "1 plants have a leaf their pass recorded under half of (sim/visibility.py); exact on 1 of the other 1 (100.00 %)" in out


def test_row_groups_count_the_leaves_matched_by_the_depth_pixels_recorded(capsys: pytest.CaptureFixture[str]) -> None:
    """Per bin of the depth pixels a pass recorded of a true leaf, how many true leaves a found leaf
    matched (the detection floor), and the plants with a leaf under ``FEW_PIXELS`` counted apart."""
    def vl(px: int) -> list[dict]:
        return [{"leaf_index": 1, "area_m2": 0.001, "seen_fraction": 1.0, "recorded_fraction": 0.9, "recorded_frames": 5.0, "recorded_pixels": px},
                {"leaf_index": 2, "area_m2": 0.003, "seen_fraction": 1.0, "recorded_fraction": 1.0, "recorded_frames": 30.0, "recorded_pixels": 5000}]
    rows = [_row_plant(0, [], vl(30)), _row_plant(1, [], vl(600)), _row_plant(2, [], vl(150))]
    rows[0]["leaves_missed"], rows[0]["leaf_count"] = [1], (1, 2)  # its 30-pixel leaf 1 missed
    rows[1]["leaves_missed"] = []
    rows[2]["leaves_missed"] = []
    summary = accuracy.summarise([{"case": {}, "rows": rows}])
    lc = summary["row/d435i/maize"]["leaf_count"]
    assert lc["recorded_few_pixels"] == {"plants": 2, "exact_of_the_others": 1, "others": 1}
    assert lc["leaves_by_pixels"] == [{"from": 0, "to": 50, "leaves": 1, "matched": 0}, {"from": 50, "to": 200, "leaves": 1, "matched": 1},
                                      {"from": 500, "to": 1000, "leaves": 1, "matched": 1}, {"from": 2000, "to": None, "leaves": 3, "matched": 3}]
    assert "leaves_by_pixels" not in summary["all"]["leaf_count"]
    accuracy.print_report(summary, {"mode": "clouds", "plants": 3, "elapsed_s": 1.0})
    out = capsys.readouterr().out
    assert "2 plants have a leaf their pass recorded in fewer than 200 depth pixels over every 3rd frame (sim/visibility.py)" in out
    assert "over every 3rd frame: 0-50: 0 of 1, 50-200: 1 of 1, 500-1000: 1 of 1, 2000+: 3 of 3" in out


def test_leaves_reported_partial_are_counted_apart_from_the_leaf_figures(capsys: pytest.CaptureFixture[str]) -> None:
    """A matched leaf the analysis reported partial (its base hidden: NaN length, width, area) is out
    of the leaf rows' n and MAPE; the summary counts it and gives its seen part against the truth."""
    whole = {"length_m": (0.21, 0.20), "max_width_m": (0.02, 0.02), "area_m2": (0.003, 0.003), "inclination_deg": (40.0, 41.0), "azimuth_deg": (10.0, 12.0)}
    nan = float("nan")
    part = {"length_m": (nan, 0.30), "max_width_m": (nan, 0.03), "area_m2": (nan, 0.006), "inclination_deg": (50.0, 52.0), "azimuth_deg": (90.0, 91.0),
            "partial": {"length_m": (0.24, 0.30), "max_width_m": (0.021, 0.03), "area_m2": (0.003, 0.006)}}
    vl = [{"leaf_index": 1, "area_m2": 0.001, "seen_fraction": 1.0, "recorded_fraction": 1.0, "recorded_frames": 9.0}]
    summary = accuracy.summarise([{"case": {}, "rows": [_row_plant(0, [whole, part], vl)]}])
    s = summary["row/d435i/maize"]
    assert s["length_m"]["n"] == 1 and s["length_m"]["mape_pct"] == pytest.approx(5.0) and s["inclination_deg"]["n"] == 2
    assert s["partial_leaves"] == {"n": 1, "seen_length_m_median_ratio": pytest.approx(0.8), "seen_max_width_m_median_ratio": pytest.approx(0.7),
                                   "seen_area_m2_median_ratio": pytest.approx(0.5)}
    accuracy.print_report(summary, {"mode": "clouds", "plants": 1, "elapsed_s": 1.0})
    assert "0.80 / 0.70 / 0.50 of the true length / width / area" in capsys.readouterr().out


def test_a_seed_offset_moves_every_case_onto_other_plants(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """--seed-offset K keeps the plan (growth stages, rigs, the two-sided row on the nadir row's
    plants) and moves every simulator seed by K, so no two cases share a store."""
    base = accuracy.cases(3, 2, 10, ("d435i", "kinect_v2"), 10, 10)
    held = accuracy.cases(3, 2, 10, ("d435i", "kinect_v2"), 10, 10, seed_offset=20)
    assert [c["seed"] + 20 for c in base] == [c["seed"] for c in held]
    assert [c["leaves"] for c in base] == [c["leaves"] for c in held]
    tags = [accuracy._tag(c) for c in held]
    assert len(set(tags)) == len(tags) and not set(tags) & {accuracy._tag(c) for c in base}
    sides = [c for c in held if c.get("group") == "row-2sided"][0]
    nadir = [c for c in held if c["rig"] == "row" and "group" not in c][0]
    assert sides["seed"] == nadir["seed"] == 321
    # a clouds run on a --work without the held-out cases names them (seed 120, not 100)
    with pytest.raises(SystemExit):
        accuracy.main(["--mode", "clouds", "--work", str(tmp_path), "--maize", "1", "--beets", "0", "--row", "0",
                       "--row-overlap", "0", "--row-sides", "0", "--seed-offset", "20"])
    assert "turntable_d435i_maize_120" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        accuracy.main(["--seed-offset", "-1", "--maize", "0", "--beets", "0", "--row", "0", "--row-overlap", "0", "--row-sides", "0"])
    assert "--seed-offset must be >= 0" in capsys.readouterr().err
