"""Growth dynamics (AGR / RGR per plant and trait, plots) and the seed 002 biomass regression."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from phenorig.analysis.growth import GrowthError, biomass_regression, growth_rates, time_series, write_growth


def campaign(days=(0, 2, 5, 9)) -> pd.DataFrame:
    rows = []
    for i, plant in enumerate(("A1", "A2", "A3")):
        for d in days:
            rows.append({"plant_id": plant, "session_id": f"{plant}-{d}",
                         "timestamp_utc": (pd.Timestamp("2026-05-01T08:00:00Z") + pd.Timedelta(days=d, hours=i)).isoformat(),
                         "height_m": 0.10 + 0.02 * (i + 1) * d,                      # linear: AGR = 0.02 (i+1) m/day
                         "total_leaf_area_m2": 0.01 * np.exp(0.15 * d),               # exponential: RGR = 0.15 /day
                         "leaf_count": 4})
    return pd.DataFrame(rows)


def test_rates_recover_linear_and_exponential_growth() -> None:
    df = campaign().sample(frac=1.0, random_state=3)  # order must not matter
    rates = growth_rates(df).set_index(["plant_id", "trait"])
    for i, plant in enumerate(("A1", "A2", "A3")):
        h = rates.loc[(plant, "height_m")]
        assert h["n_sessions"] == 4 and h["span_days"] == pytest.approx(9)
        assert h["agr_per_day"] == pytest.approx(0.02 * (i + 1), rel=1e-9)
        assert h["first"] == pytest.approx(0.10) and h["last"] == pytest.approx(0.10 + 0.18 * (i + 1))
        assert rates.loc[(plant, "total_leaf_area_m2"), "rgr_per_day"] == pytest.approx(0.15, rel=1e-9)
        assert rates.loc[(plant, "leaf_count"), "agr_per_day"] == pytest.approx(0, abs=1e-12)
    ts = time_series(df)
    assert ts.groupby("plant_id")["days"].apply(lambda s: s.is_monotonic_increasing).all()


def test_single_session_has_no_rate_and_bad_tables_are_named(tmp_path: Path) -> None:
    rates = growth_rates(campaign(days=(0,)))
    assert (rates["n_sessions"] == 1).all() and rates["agr_per_day"].isna().all()
    with pytest.raises(GrowthError, match="no 'timestamp_utc' column"):
        growth_rates(campaign().drop(columns=["timestamp_utc"]))
    with pytest.raises(GrowthError, match="parsable timestamp_utc"):
        growth_rates(campaign().assign(timestamp_utc="soon"))


def test_write_growth_plots(tmp_path: Path) -> None:
    files = write_growth(campaign(), tmp_path / "g")
    assert {"growth", "trait_height_m", "trait_total_leaf_area_m2", "trait_leaf_count"} <= set(files)
    assert files["trait_height_m"].read_bytes()[:4] == b"\x89PNG" and files["trait_height_m"].stat().st_size > 10_000
    assert len(pd.read_csv(files["growth"])) == 9


def test_biomass_regression_seed002() -> None:
    rng = np.random.default_rng(7)
    n = 20
    area = rng.uniform(0.05, 0.4, n)
    hull = area * rng.uniform(0.08, 0.12, n)
    traits = pd.DataFrame({"plant_id": [f"S{i}" for i in range(n)], "total_leaf_area_m2": area, "convex_hull_volume_m3": hull})
    manual = pd.DataFrame({"plant_id": traits["plant_id"], "fresh_biomass_g": 2500 * area + 40 + rng.normal(0, 15, n)})
    bio, pairs = biomass_regression(traits, manual)
    b = bio.set_index("predictor")
    assert b.loc["total_leaf_area_m2", "n"] == n and b.loc["total_leaf_area_m2", "r2"] > 0.95
    assert b.loc["total_leaf_area_m2", "slope_g_per_unit"] == pytest.approx(2500, rel=0.05)
    assert b.loc["total_leaf_area_m2", "intercept_g"] == pytest.approx(40, abs=15)
    # hull volume is a noisier predictor, as in seed 002 (0.78-0.80 vs 0.82-0.88)
    assert 0.5 < b.loc["convex_hull_volume_m3", "r2"] < b.loc["total_leaf_area_m2", "r2"]
    assert len(pairs["total_leaf_area_m2"][0]) == n
    few, _ = biomass_regression(traits.head(2), manual.head(2))
    assert few["r2"].isna().all() and (few["n"] == 2).all()
