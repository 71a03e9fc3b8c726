"""Validation against manual measurements: seed 001 Tables 2-3 reproduced, and bad manual files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phenorig.analysis.validate import ManualDataError, ValidationParams, load_manual, trait_stats, validate
from phenorig.cli import main

# seed 001 Table 2: corn number, L0, L, W0, W, S0, S, H0, H (mm, mm^2); manual = *_0
TABLE2 = np.array([
    [1, 64.00, 69.17, 13.97, 14.29, 1113.60, 1308.14, 74.20, 66.15],
    [2, 69.20, 66.06, 13.88, 14.07, 1141.80, 1155.54, 44.80, 50.55],
    [3, 45.20, 45.14, 16.12, 16.36, 863.32, 935.93, 42.40, 40.52],
    [4, 70.70, 71.63, 14.97, 15.38, 855.47, 1230.96, 64.40, 59.10],
    [5, 70.10, 77.67, 13.11, 13.88, 1184.69, 1371.95, 60.00, 60.86],
    [6, 104.40, 108.94, 16.78, 16.54, 1545.12, 1551.94, 135.70, 128.24],
    [7, 104.90, 102.05, 10.75, 11.09, 1521.05, 1441.25, 126.30, 119.19],
    [8, 71.20, 64.87, 12.54, 12.11, 1132.08, 1147.46, 108.20, 107.02],
    [9, 132.40, 131.95, 12.66, 13.48, 1986.00, 1881.59, 134.50, 130.37],
    [10, 110.70, 115.75, 13.99, 14.16, 1726.92, 1994.75, 130.40, 124.37],
    [11, 180.10, 170.69, 12.59, 13.48, 2773.54, 2084.64, 174.50, 182.54],
    [12, 180.70, 172.21, 13.79, 14.80, 3035.76, 2887.03, 156.70, 147.38],
    [13, 143.30, 141.21, 10.13, 10.56, 2292.80, 2278.85, 142.70, 143.12],
    [14, 197.30, 186.36, 9.59, 10.20, 3255.45, 2890.01, 201.90, 194.59],
    [15, 181.20, 177.19, 9.88, 10.52, 2989.80, 3033.35, 191.20, 187.77],
])
# seed 001 Table 3 "Average error": abs (mm, mm, mm^2, mm) and relative (%) for L, W, S, H
TABLE3_AVG = {"length_m": (4.74, 4.32), "max_width_m": (0.50, 4.06), "area_m2": (171.90, 10.51), "height_m": (5.08, 4.93)}
# seed 001 Table 3 per-plant rows for plant 4 (the area outlier): abs/rel errors of L, W, S, H
TABLE3_PLANT4 = {"length_m": (0.93, 1.32), "max_width_m": (0.41, 2.74), "area_m2": (375.49, 43.89), "height_m": (5.3, 8.23)}


def seed001_files(tmp: Path) -> tuple[Path, Path, Path]:
    ids = [f"C{int(n):02d}" for n in TABLE2[:, 0]]
    pd.DataFrame({"plant_id": ids, "session_id": [f"s{i}" for i in range(15)], "height_m": TABLE2[:, 8] / 1e3,
                  "leaf_count": 3}).to_csv(tmp / "traits.csv", index=False)
    pd.DataFrame({"plant_id": ids, "leaf_index": 0, "length_m": TABLE2[:, 2] / 1e3, "max_width_m": TABLE2[:, 4] / 1e3,
                  "area_m2": TABLE2[:, 6] / 1e6}).to_csv(tmp / "leaves.csv", index=False)
    plant = pd.DataFrame({"plant_id": ids, "leaf_index": pd.NA, "height_m": TABLE2[:, 7] / 1e3})
    leaf = pd.DataFrame({"plant_id": ids, "leaf_index": 0, "length_m": TABLE2[:, 1] / 1e3,
                         "max_width_m": TABLE2[:, 3] / 1e3, "area_m2": TABLE2[:, 5] / 1e6})
    pd.concat([plant, leaf]).to_csv(tmp / "manual.csv", index=False)
    return tmp / "traits.csv", tmp / "leaves.csv", tmp / "manual.csv"


def test_reproduces_seed001_table3(tmp_path: Path) -> None:
    traits, _leaves, manual = seed001_files(tmp_path)
    res = validate(traits, manual, tmp_path / "out")
    stats = res.stats.set_index("trait")
    assert set(stats.index) == set(TABLE3_AVG) and (stats["n"] == 15).all()
    assert stats.loc["height_m", "level"] == "plant" and stats.loc["length_m", "level"] == "leaf"
    scale = {"length_m": 1e3, "max_width_m": 1e3, "area_m2": 1e6, "height_m": 1e3}
    for trait, (abs_mm, rel) in TABLE3_AVG.items():
        assert stats.loc[trait, "mae"] * scale[trait] == pytest.approx(abs_mm, abs=0.011), trait
        assert stats.loc[trait, "mape_pct"] == pytest.approx(rel, abs=0.011), trait
    e = res.errors[res.errors["plant_id"] == "C04"].set_index("trait")
    for trait, (abs_mm, rel) in TABLE3_PLANT4.items():
        assert e.loc[trait, "abs_error"] * scale[trait] == pytest.approx(abs_mm, abs=0.006)
        assert e.loc[trait, "rel_error_pct"] == pytest.approx(rel, abs=0.006)
    # seed 001 Fig. 8 quality: tight regressions for length/height, poorer for relative area
    assert stats.loc["length_m", "r2"] > 0.98 and stats.loc["height_m", "r2"] > 0.98
    assert 0.8 < stats.loc["area_m2", "r2"] < stats.loc["length_m", "r2"]
    wide = pd.read_csv(tmp_path / "out" / "errors_table.csv", dtype={"plant_id": str})
    avg = wide[wide["level"] == "average"]
    assert len(avg) == 1 and float(avg["length_m_rel_error_pct"].iloc[0]) == pytest.approx(4.32, abs=0.011)
    on_disk = pd.read_csv(tmp_path / "out" / "stats.csv")
    assert {"n", "r2", "rmse", "mae", "mape_pct", "bias", "slope", "intercept"} <= set(on_disk.columns)
    for t in TABLE3_AVG:
        png = tmp_path / "out" / "plots" / f"regression_{t}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_trait_stats_definitions() -> None:
    x = np.array([1.0, 2.0, 3.0, 4.0])
    s = trait_stats(x, 2 * x + 1)
    assert s["slope"] == pytest.approx(2) and s["intercept"] == pytest.approx(1) and s["r2"] == pytest.approx(1)
    assert s["bias"] == pytest.approx(np.mean(x + 1)) and s["rmse"] == pytest.approx(np.sqrt(np.mean((x + 1) ** 2)))
    assert s["mape_pct"] == pytest.approx(np.mean((x + 1) / x) * 100)
    assert trait_stats(np.array([1.0]), np.array([1.1]))["n"] == 1


def _manual(tmp: Path, text: str) -> Path:
    p = tmp / "m.csv"
    p.write_text(text)
    return p


def test_unknown_column_named_with_suggestion(tmp_path: Path) -> None:
    p = _manual(tmp_path, "plant_id,height_mm,colour\nA1,120,green\n")
    with pytest.raises(ManualDataError) as e:
        load_manual(p)
    msg = str(e.value)
    assert "unknown column 'height_mm'" in msg and "did you mean 'height_m'" in msg and "'colour'" in msg


def test_non_numbers_and_wrong_rows_named(tmp_path: Path) -> None:
    p = _manual(tmp_path, "plant_id,leaf_index,height_m,length_m\nA1,,0.5,\nA2,,\"0,6\",\nA2,0,0.4,0.2\n,1,,0.1\n")
    with pytest.raises(ManualDataError) as e:
        load_manual(p)
    msg = str(e.value)
    assert "column 'height_m' has non-numbers on line(s) 3 ('0,6')" in msg
    assert "plant trait 'height_m' is given on leaf row(s)" in msg and "line(s) 4" in msg
    assert "'plant_id' is empty on line(s) 5" in msg


def test_mm_in_metre_column_flagged_by_plausibility_and_by_ratio(tmp_path: Path) -> None:
    traits, _leaves, manual = seed001_files(tmp_path)
    m = pd.read_csv(manual)
    m["height_m"] *= 1000  # typed in mm
    m.to_csv(manual, index=False)
    with pytest.raises(ManualDataError, match=r"column 'height_m' has implausibly large values on line\(s\) 2, 3, 4"):
        validate(traits, manual, tmp_path / "out")
    m["height_m"] /= 1000
    m["max_width_m"] *= 100  # widths typed in cm: 0.96..1.68, plausible on their own
    m.to_csv(manual, index=False)
    with pytest.raises(ManualDataError) as e:
        validate(traits, manual, tmp_path / "out")
    msg = str(e.value)
    assert "column 'max_width_m' looks like it is in cm" in msg and "line(s) 17, 18" in msg and "divide the column by 100" in msg


def test_ids_that_match_nothing_never_join_silently(tmp_path: Path) -> None:
    traits, _leaves, manual = seed001_files(tmp_path)
    m = pd.read_csv(manual)
    m["plant_id"] = m["plant_id"].str.replace("C", "P")
    m.to_csv(manual, index=False)
    with pytest.raises(ManualDataError, match="none of the 15 manual plant rows matched an estimate on plant_id"):
        validate(traits, manual, tmp_path / "out")
    m = pd.read_csv(manual)
    m["plant_id"] = pd.read_csv(tmp_path / "leaves.csv")["plant_id"].tolist() * 2
    m.loc[[0, 20], "plant_id"] = "ZZ9"
    m.to_csv(manual, index=False)
    with pytest.raises(ManualDataError) as e:
        validate(traits, manual, tmp_path / "out")
    assert "1 manual plant row(s) match no estimate (line(s) 2; plant_id ZZ9)" in str(e.value)
    assert "1 manual leaf row(s) match no estimate (line(s) 22; plant_id ZZ9)" in str(e.value)
    res = validate(traits, manual, tmp_path / "out", params=ValidationParams(allow_unmatched=True))
    assert len(res.unmatched) == 2 and (res.stats["n"] == 14).all()
    assert pd.read_csv(tmp_path / "out" / "unmatched.csv")["manual_line"].tolist() == [2, 22]


def test_campaign_rows_matched_by_date_and_biomass_regression(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    rows, man = [], []
    for i in range(12):
        for day, scale in ((1, 1.0), (8, 1.8)):
            area = 0.02 * (1 + i / 6) * scale
            rows.append({"plant_id": f"B{i}", "session_id": f"B{i}-d{day}", "height_m": 0.2 * scale + 0.01 * i,
                         "total_leaf_area_m2": area, "convex_hull_volume_m3": 0.004 * scale * (1 + i / 5),
                         "timestamp_utc": f"2026-05-{day:02d}T10:00:00Z"})
        man.append({"plant_id": f"B{i}", "date": "2026-05-08", "height_m": (0.36 + 0.01 * i) * rng.normal(1, 0.02),
                    "fresh_biomass_g": 9000 * 0.036 * (1 + i / 6) + rng.normal(0, 5)})
    pd.DataFrame(rows).to_csv(tmp_path / "traits.csv", index=False)
    pd.DataFrame(man).to_csv(tmp_path / "manual.csv", index=False)
    res = validate(tmp_path / "traits.csv", tmp_path / "manual.csv", tmp_path / "out")
    st = res.stats.set_index("trait")
    assert st.loc["height_m", "n"] == 12 and st.loc["height_m", "r2"] > 0.8 and abs(st.loc["height_m", "bias"]) < 0.01
    assert set(res.errors["session_id"]) == {f"B{i}-d8" for i in range(12)}  # the day-8 session, not day 1
    bio = pd.read_csv(tmp_path / "out" / "biomass.csv").set_index("predictor")
    assert bio.loc["total_leaf_area_m2", "n"] == 12 and bio.loc["total_leaf_area_m2", "r2"] > 0.95
    assert bio.loc["total_leaf_area_m2", "slope_g_per_unit"] == pytest.approx(9000, rel=0.05)
    assert (tmp_path / "out" / "plots" / "biomass_convex_hull_volume_m3.png").stat().st_size > 5000
    # without a date the two sessions per plant are ambiguous
    pd.DataFrame(man).drop(columns=["date"]).to_csv(tmp_path / "manual.csv", index=False)
    with pytest.raises(ManualDataError, match="several sessions .* add a session_id or a date column"):
        validate(tmp_path / "traits.csv", tmp_path / "manual.csv", tmp_path / "out")


def test_cli(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    traits, _leaves, manual = seed001_files(tmp_path)
    assert main(["validate", str(traits), str(manual), "--out", str(tmp_path / "o")]) == 0
    out = capsys.readouterr().out
    assert "height_m" in out and "length_m" in out and (tmp_path / "o" / "stats.csv").exists()
    bad = _manual(tmp_path, "plant_id,height_cm\nC01,7\n")
    assert main(["validate", str(traits), str(bad), "--out", str(tmp_path / "o2")]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: manual file") and "unknown column 'height_cm'" in err


def test_extra_estimate_columns_can_be_validated(tmp_path: Path) -> None:
    traits, _leaves, manual = seed001_files(tmp_path)
    t = pd.read_csv(traits)
    t["height_sphere_m"] = t["height_m"] * 1.01  # an analysis extra (seed 000's sphere-fit height)
    t.to_csv(traits, index=False)
    m = pd.read_csv(manual)
    m["height_sphere_m"] = m["height_m"]
    m.to_csv(manual, index=False)
    res = validate(traits, manual, tmp_path / "out")
    assert res.stats.set_index("trait").loc["height_sphere_m", "n"] == 15
    m.rename(columns={"height_sphere_m": "height_sphere"}).to_csv(manual, index=False)
    with pytest.raises(ManualDataError, match="unknown column 'height_sphere'; did you mean 'height_sphere_m'"):
        validate(traits, manual, tmp_path / "out")


def test_documented_example_is_valid(tmp_path: Path) -> None:
    doc = (Path(__file__).parents[2] / "docs" / "validation.md").read_text()
    example = doc.split("```csv\n", 1)[1].split("```", 1)[0]
    m = load_manual(_manual(tmp_path, example))
    assert len(m) == 5 and m["leaf_index"].notna().sum() == 3 and m.loc[0, "fresh_biomass_g"] == 300.5
