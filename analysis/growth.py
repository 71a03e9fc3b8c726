"""Growth dynamics over a campaign, and biomass from traits (issue 9, deliverable 3).

The same ``plant_id`` recorded in several sessions is one plant's time series (seed 001 §3
"growth dynamics": height, stem height, leaf length and relative leaf area of tracked seedlings over
a week; seed 002 §3.3: height, canopy area and hull volume at three stages). Per plant and trait we
report the absolute growth rate (AGR, least-squares slope of value against time, per day) and the
relative growth rate (RGR, slope of ln(value), per day; the classical growth-analysis quantity,
comparable between small and large plants).

Biomass: seed 002 §2.3 / Fig. 13 regress fresh above-ground biomass on total leaf area and on
convex hull volume, one univariate linear regression each (R^2 0.78-0.88 in the paper). We fit the
same two models when the manual file has ``fresh_biomass_g``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from phenorig.analysis.errors import AnalysisError
from phenorig.analysis.export import TRAIT_COLUMNS
from phenorig.analysis.figures import new_figure, save_figure

if TYPE_CHECKING:
    from phenorig.analysis.validate import ValidationParams

log = logging.getLogger(__name__)

#: traits that make sense as a time series (ids excluded)
GROWTH_TRAITS = tuple(c for c in TRAIT_COLUMNS if c not in ("plant_id", "session_id"))
#: the two predictors of seed 002 Fig. 13
BIOMASS_PREDICTORS = ("total_leaf_area_m2", "convex_hull_volume_m3")


class GrowthError(AnalysisError, ValueError):
    """A traits table cannot be turned into time series (no timestamps, no plant ids)."""


def time_series(traits: pd.DataFrame) -> pd.DataFrame:
    """Traits sorted per plant by time, with ``t`` (UTC datetime) and ``days`` since the campaign start."""
    for col in ("plant_id", "timestamp_utc"):
        if col not in traits.columns:
            msg = (f"traits table has no {col!r} column; growth needs the campaign traits.csv that "
                   "`phenorig analyze` merges (one row per plant and session, with timestamp_utc)")
            raise GrowthError(msg)
    df = traits.copy()
    df["plant_id"] = df["plant_id"].astype(str)
    df["t"] = pd.to_datetime(df["timestamp_utc"], utc=True, errors="coerce", format="mixed")
    bad = df.index[df["t"].isna()]
    if len(bad) == len(df):
        msg = "no row of the traits table has a parsable timestamp_utc; re-run `phenorig analyze` on the stores"
        raise GrowthError(msg)
    if len(bad):
        log.warning("growth: %d row(s) without a parsable timestamp_utc skipped (rows %s)", len(bad), list(bad[:10]))
    df = df.dropna(subset=["t"])
    t0 = df["t"].min()
    df["days"] = (df["t"] - t0).dt.total_seconds() / 86400.0
    return df.sort_values(["plant_id", "t"], kind="stable").reset_index(drop=True)


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    ok = np.isfinite(x) & np.isfinite(y)
    if ok.sum() < 2 or np.ptp(x[ok]) == 0:
        return float("nan")
    return float(np.polyfit(x[ok], y[ok], 1)[0])


def growth_rates(traits: pd.DataFrame, trait_names: Sequence[str] | None = None) -> pd.DataFrame:
    """One row per plant and trait: sessions, span, first/last value, AGR and RGR per day."""
    ts = time_series(traits)
    names = [t for t in (trait_names or GROWTH_TRAITS) if t in ts.columns and pd.api.types.is_numeric_dtype(ts[t])]
    rows = []
    for plant, g in ts.groupby("plant_id", sort=True):
        for t in names:
            v = g[t].to_numpy(dtype=float)
            d = g["days"].to_numpy(dtype=float)
            ok = np.isfinite(v)
            if not ok.any():
                continue
            pos = ok & (v > 0)
            rows.append({
                "plant_id": plant, "trait": t, "n_sessions": int(ok.sum()),
                "first_utc": g["t"][ok].min().isoformat().replace("+00:00", "Z"),
                "last_utc": g["t"][ok].max().isoformat().replace("+00:00", "Z"),
                "span_days": float(d[ok].max() - d[ok].min()),
                "first": float(v[ok][0]), "last": float(v[ok][-1]),
                "agr_per_day": _slope(d[ok], v[ok]),
                "rgr_per_day": _slope(d[pos], np.log(v[pos])) if pos.sum() == ok.sum() else float("nan"),
            })
    return pd.DataFrame(rows, columns=["plant_id", "trait", "n_sessions", "first_utc", "last_utc", "span_days",
                                       "first", "last", "agr_per_day", "rgr_per_day"])


def trait_over_time_plot(traits: pd.DataFrame, trait: str, path: str | os.PathLike[str]) -> Path:
    """One line per plant: ``trait`` against days since the campaign start (seed 001 Fig. 9 style)."""
    from phenorig.analysis.validate import display_unit

    ts = time_series(traits)
    unit, k = display_unit(trait)
    fig, ax = new_figure((5.6, 3.6))
    for plant, g in ts.groupby("plant_id", sort=True):
        ok = g[trait].notna()
        ax.plot(g["days"][ok], g[trait][ok] * k, "o-", ms=4, lw=1.2, label=str(plant))
    ax.set_xlabel("days since campaign start")
    ax.set_ylabel(f"{trait} ({unit})" if unit else trait)
    if ts["plant_id"].nunique() <= 12:
        ax.legend(fontsize=7, frameon=False, ncol=2)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


def write_growth(traits: pd.DataFrame, out_dir: str | os.PathLike[str]) -> dict[str, Path]:
    """growth.csv and one ``trait_<name>.png`` per trait with data; returns the written files."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rates = growth_rates(traits)
    rates.to_csv(out / "growth.csv", index=False)
    files = {"growth": out / "growth.csv"}
    ts = time_series(traits)
    for t in GROWTH_TRAITS:
        if t in ts.columns and pd.api.types.is_numeric_dtype(ts[t]) and ts[t].notna().any():
            files[f"trait_{t}"] = trait_over_time_plot(traits, t, out / f"trait_{t}.png")
    return files


def biomass_regression(traits: pd.DataFrame, manual: pd.DataFrame,
                       params: ValidationParams | None = None) -> tuple[pd.DataFrame, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """Fresh biomass ~ total leaf area, and ~ convex hull volume (seed 002 §2.3, Fig. 13).

    ``traits`` are estimates (one row per plant, or per plant and session), ``manual`` has
    ``plant_id`` and ``fresh_biomass_g`` (and optionally session_id or date, matched like the
    validation). Returns the fit table (predictor, n, slope_g_per_unit, intercept_g, r, r2,
    rmse_g) and the (predictor, biomass) pairs for plotting.
    """
    from phenorig.analysis.validate import ValidationParams, join

    params = params or ValidationParams()
    m = manual[manual["fresh_biomass_g"].notna()]
    joined, _unmatched = join(m, traits, ["plant_id"], params)
    rows, pairs = [], {}
    for p in BIOMASS_PREDICTORS:
        col = f"{p}__est"
        if col not in joined:
            continue
        sub = joined[[col, "fresh_biomass_g"]].dropna()
        x, y = sub[col].to_numpy(float), sub["fresh_biomass_g"].to_numpy(float)
        row = {"predictor": p, "n": int(x.size), "slope_g_per_unit": np.nan, "intercept_g": np.nan,
               "r": np.nan, "r2": np.nan, "rmse_g": np.nan}
        if x.size >= 3 and np.ptp(x) > 0:
            slope, intercept = np.polyfit(x, y, 1)
            fit = slope * x + intercept
            r = float(np.corrcoef(x, y)[0, 1])
            row.update(slope_g_per_unit=float(slope), intercept_g=float(intercept), r=r, r2=r * r,
                       rmse_g=float(np.sqrt(np.mean((y - fit) ** 2))))
        rows.append(row)
        pairs[p] = (x, y)
    return pd.DataFrame(rows), pairs


def biomass_plot(x: np.ndarray, y: np.ndarray, predictor: str, path: str | os.PathLike[str]) -> Path:
    """Fresh biomass against one predictor with the fitted line, R^2 and RMSE in the legend."""
    from phenorig.analysis.validate import display_unit

    unit, k = display_unit(predictor)
    fig, ax = new_figure((4.8, 3.8))
    ax.scatter(x * k, y, s=22, color="#2b7a3d", edgecolor="white", linewidth=0.5, label=f"plants (n = {len(x)})")
    if len(x) >= 3 and np.ptp(x) > 0:
        slope, intercept = np.polyfit(x, y, 1)
        r2 = float(np.corrcoef(x, y)[0, 1] ** 2)
        rmse = float(np.sqrt(np.mean((y - (slope * x + intercept)) ** 2)))
        xs = np.linspace(x.min(), x.max(), 2)
        ax.plot(xs * k, slope * xs + intercept, "-", color="#c0392b", label=f"R² = {r2:.3f}, RMSE = {rmse:.3g} g")
    ax.set_xlabel(f"estimated {predictor} ({unit})")
    ax.set_ylabel("fresh biomass (g)")
    ax.legend(fontsize=8, frameon=False)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)
