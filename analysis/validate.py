"""Validation of estimated traits against manual measurements (issue 9, deliverable 2).

The statistics are the ones the methods papers report, so our figures compare with theirs:

- R^2 of the least-squares line estimate = slope * manual + intercept (the papers' regression
  figures: seed 001 Fig. 8, seed 002 §2.3 / Fig. 9, seed 003 Fig. 10), plus ``r2_identity``,
  the coefficient of determination about the 1:1 line, which unlike R^2 also punishes a bias;
- RMSE = sqrt(mean((y - x)^2)) with y the estimate and x the manual value (seed 002 eq. 10);
- MAE and bias = mean(y - x) (positive: the estimate is too large);
- MAPE = mean(|y - x| / |x|) * 100 (seed 004 §3, seed 001 Table 3 "average relative error");
- per-sample absolute error |y - x| and relative error |y - x| / x * 100 (seed 001 Tables 2-3).

The manual file is what technicians type into a spreadsheet, so it is checked hard before anything
is joined (docs/validation.md): an unknown column, a non-number, an id that matches no estimate or
a column in the wrong unit scale (mm typed into a ``_m`` column, values ~1000x the estimates) is a
:class:`ManualDataError` naming the column and the CSV line numbers. ``validate`` never silently
joins nothing.
"""

from __future__ import annotations

import difflib
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from phenorig.analysis.errors import AnalysisError
from phenorig.analysis.export import LEAF_COLUMNS, TRAIT_COLUMNS
from phenorig.analysis.figures import new_figure, save_figure

ID_COLUMNS = ("plant_id", "leaf_index", "session_id")
#: free-text or bookkeeping columns a manual file may carry; never validated
INFO_COLUMNS = ("date", "timestamp_utc", "notes", "genotype", "operator", "campaign", "stage")
PLANT_TRAITS = tuple(c for c in TRAIT_COLUMNS if c not in ID_COLUMNS)
LEAF_TRAITS = tuple(c for c in LEAF_COLUMNS if c not in ID_COLUMNS)
#: manual-only measurements: used by the biomass regression (seed 002 §2.3, Fig. 13)
MANUAL_ONLY = ("fresh_biomass_g", "dry_biomass_g")
KNOWN_COLUMNS = ID_COLUMNS + INFO_COLUMNS + PLANT_TRAITS + LEAF_TRAITS + MANUAL_ONLY

#: factor by which a value typed in a common wrong unit exceeds the SI value, per column suffix
WRONG_SCALES: dict[str, tuple[tuple[float, str], ...]] = {
    "_m": ((1e3, "mm"), (1e2, "cm")),
    "_m2": ((1e6, "mm^2"), (1e4, "cm^2")),
    "_m3": ((1e9, "mm^3"), (1e6, "cm^3"), (1e3, "L")),
    "_g": ((1e-3, "kg"),),
}
#: largest plausible SI value per suffix for one plant on our rigs (a 5 m maize plant is already odd)
PLAUSIBLE_MAX = {"_m": 5.0, "_m2": 25.0, "_m3": 125.0}
#: SI unit -> (display unit, factor) for tables and plots, the papers' units (mm, cm^2, L)
DISPLAY_UNITS = {"_m": ("mm", 1e3), "_m2": ("cm²", 1e4), "_m3": ("L", 1e3), "_deg": ("deg", 1.0), "_g": ("g", 1.0)}


class ManualDataError(AnalysisError, ValueError):
    """The manual measurement file has problems; ``problems`` lists each (column, rows, fix)."""

    def __init__(self, path: str | os.PathLike[str], problems: Sequence[str]) -> None:
        self.path = str(path)
        self.problems = list(problems)
        lines = "\n  - ".join(self.problems)
        super().__init__(f"manual file {path}: {len(self.problems)} problem(s)\n  - {lines}\n"
                         f"  (format: docs/validation.md; line numbers count the header as line 1)")


@dataclass(frozen=True)
class ValidationParams:
    """How strict the join is. Defaults refuse anything ambiguous."""

    #: accept manual rows whose ids match no estimate (they are listed in unmatched.csv)
    allow_unmatched: bool = False
    #: a manual row without session_id matches the session of the same plant nearest in time,
    #: if the manual file has a ``date``/``timestamp_utc`` and it is at most this far off
    max_time_gap_days: float = 1.5
    #: a median manual/estimate ratio within this many decades of a wrong-unit factor flags the column
    scale_tolerance_decades: float = 0.35


@dataclass(frozen=True)
class ValidationResult:
    stats: pd.DataFrame
    errors: pd.DataFrame
    unmatched: pd.DataFrame
    files: dict[str, Path] = field(default_factory=dict)


def suffix(column: str) -> str:
    for s in ("_m3", "_m2", "_m", "_deg", "_g"):
        if column.endswith(s):
            return s
    return ""


def display_unit(column: str) -> tuple[str, float]:
    return DISPLAY_UNITS.get(suffix(column), ("", 1.0))


def _rows(idx: Sequence[int] | pd.Index, limit: int = 12) -> str:
    """CSV line numbers (header = line 1) of 0-based data rows."""
    lines = [str(int(i) + 2) for i in idx]
    more = f" and {len(lines) - limit} more" if len(lines) > limit else ""
    return ", ".join(lines[:limit]) + more


# ------------------------------------------------------------------------------------ loading


def estimate_traits(est: pd.DataFrame | None, contract: Sequence[str]) -> tuple[str, ...]:
    """The contract traits plus every other numeric column of an estimates file (analysis extras
    such as ``height_sphere_m`` can be validated by naming them in the manual file)."""
    extra = () if est is None else tuple(
        c for c in est.columns
        if c not in ID_COLUMNS + INFO_COLUMNS + ("status", "n_points", "position_m") and c not in contract
        and pd.api.types.is_numeric_dtype(est[c]))
    return tuple(contract) + extra


def load_manual(path: str | os.PathLike[str], plant_traits: Sequence[str] = PLANT_TRAITS,
                leaf_traits: Sequence[str] = LEAF_TRAITS) -> pd.DataFrame:
    """Read and check a manual measurement CSV; raises :class:`ManualDataError` listing every problem.

    ``plant_traits`` / ``leaf_traits``: the column names allowed on plant / leaf rows (default: the
    ARCHITECTURE.md contract; :func:`validate` adds the estimates' extra columns).
    """
    PLANT_TRAITS, LEAF_TRAITS = tuple(plant_traits), tuple(leaf_traits)  # noqa: N806 - shadow the defaults
    KNOWN_COLUMNS = ID_COLUMNS + INFO_COLUMNS + PLANT_TRAITS + LEAF_TRAITS + MANUAL_ONLY  # noqa: N806
    path = Path(path)
    try:
        df = pd.read_csv(path, dtype={"plant_id": str, "session_id": str}, skipinitialspace=True)
    except FileNotFoundError as exc:
        msg = f"manual file {path} not found; pass the CSV of hand measurements (docs/validation.md)"
        raise AnalysisError(msg) from exc
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise ManualDataError(path, [f"not a readable CSV ({exc}); save it as comma-separated UTF-8"]) from exc
    df.columns = [str(c).strip() for c in df.columns]
    problems: list[str] = []
    if "plant_id" not in df.columns:
        problems.append(f"no plant_id column (columns: {', '.join(df.columns)}); the first column must be plant_id")
    for col in df.columns:
        if col in KNOWN_COLUMNS:
            continue
        near = difflib.get_close_matches(col, KNOWN_COLUMNS, n=1, cutoff=0.6)
        hint = f"; did you mean {near[0]!r} (SI units: metres, m^2, m^3)?" if near else \
            f"; use a trait name of traits.csv/leaves.csv ({', '.join(PLANT_TRAITS[:3])}, ...) or one of {', '.join(INFO_COLUMNS)}"
        problems.append(f"unknown column {col!r}{hint}")
    if "plant_id" in df.columns:
        missing = df.index[df["plant_id"].isna() | (df["plant_id"].astype(str).str.strip() == "")]
        if len(missing):
            problems.append(f"column 'plant_id' is empty on line(s) {_rows(missing)}; every row needs the plant's id")
        df["plant_id"] = df["plant_id"].astype(str).str.strip()
    numeric = [c for c in df.columns if c in PLANT_TRAITS + LEAF_TRAITS + MANUAL_ONLY + ("leaf_index",)]
    for col in numeric:
        values = pd.to_numeric(df[col], errors="coerce")
        bad = df.index[values.isna() & df[col].notna() & (df[col].astype(str).str.strip() != "")]
        if len(bad):
            sample = ", ".join(repr(str(v)) for v in df.loc[bad[:3], col])
            problems.append(f"column {col!r} has non-numbers on line(s) {_rows(bad)} ({sample}); "
                            "write plain numbers in SI units, no unit text, '.' as decimal mark")
        df[col] = values
    if "leaf_index" in df.columns:
        li = df["leaf_index"]
        frac = df.index[li.notna() & (li != li.round())]
        if len(frac):
            problems.append(f"column 'leaf_index' is not an integer on line(s) {_rows(frac)}; leaves count 1, 2, 3 bottom-up as in leaves.csv")
        df["leaf_index"] = li.round().astype("Int64")
        leaf_rows = li.notna()
        for col in (c for c in PLANT_TRAITS if c in df.columns):
            wrong = df.index[leaf_rows & df[col].notna()]
            if len(wrong):
                problems.append(f"plant trait {col!r} is given on leaf row(s) (leaf_index set) at line(s) {_rows(wrong)}; "
                                "put plant traits on a row with an empty leaf_index")
        for col in (c for c in LEAF_TRAITS if c in df.columns):
            wrong = df.index[~leaf_rows & df[col].notna()]
            if len(wrong):
                problems.append(f"leaf trait {col!r} is given without a leaf_index at line(s) {_rows(wrong)}; "
                                "say which leaf (1 = the lowest, as in leaves.csv)")
    elif any(c in df.columns for c in LEAF_TRAITS):
        problems.append(f"leaf traits ({', '.join(c for c in LEAF_TRAITS if c in df.columns)}) need a leaf_index column")
    for col in df.columns:
        limit = PLAUSIBLE_MAX.get(suffix(col))
        if limit is None or not pd.api.types.is_numeric_dtype(df[col]):
            continue
        big = df.index[df[col].abs() > limit]
        if len(big):
            unit = WRONG_SCALES[suffix(col)][0][1]
            problems.append(f"column {col!r} has implausibly large values on line(s) {_rows(big)} "
                            f"(max {df[col].abs().max():g} > {limit:g}); values look like {unit}, the column is SI — "
                            f"divide by {WRONG_SCALES[suffix(col)][0][0]:g}")
    if problems:
        raise ManualDataError(path, problems)
    return df


def load_estimates(path: str | os.PathLike[str]) -> pd.DataFrame:
    path = Path(path)
    try:
        df = pd.read_csv(path, dtype={"plant_id": str, "session_id": str})
    except FileNotFoundError as exc:
        msg = f"estimate file {path} not found; pass the traits.csv (or leaves.csv) that `phenorig analyze` wrote"
        raise AnalysisError(msg) from exc
    if "plant_id" not in df.columns:
        msg = f"{path} has no plant_id column; pass a traits.csv or leaves.csv written by `phenorig analyze`"
        raise AnalysisError(msg)
    df["plant_id"] = df["plant_id"].astype(str).str.strip()
    if "leaf_index" in df.columns:
        df["leaf_index"] = pd.to_numeric(df["leaf_index"], errors="coerce").round().astype("Int64")
    return df


# ------------------------------------------------------------------------------------ joining


def _when(df: pd.DataFrame) -> pd.Series | None:
    for col in ("timestamp_utc", "date"):
        if col in df.columns:
            t = pd.to_datetime(df[col], utc=True, errors="coerce", format="mixed")
            if t.notna().any():
                return t
    return None


def join(manual: pd.DataFrame, estimates: pd.DataFrame, keys: Sequence[str],
         params: ValidationParams = ValidationParams(), source: str | os.PathLike[str] = "(manual)") -> tuple[pd.DataFrame, pd.Index]:
    """Pair each manual row with one estimate row; returns (joined, manual rows that matched nothing).

    The joined frame keeps the manual index (for line numbers) and has ``<trait>`` (manual) and
    ``<trait>__est`` columns. Keys: plant_id (+ leaf_index), + session_id when both files have it;
    otherwise, when a plant has several sessions, the one nearest in time to the manual row's
    date; otherwise a plant with several sessions is an ambiguity error.
    """
    keys = list(keys)
    use_session = "session_id" in manual.columns and "session_id" in estimates.columns and manual["session_id"].notna().any()
    if use_session:
        keys.append("session_id")
    est = estimates.copy()
    est["__row"] = np.arange(len(est))
    m = manual.copy()
    m["__mrow"] = m.index
    cand = m[keys + ["__mrow"]].merge(est[keys + ["__row"]], on=keys, how="left")
    multi = cand.dropna(subset=["__row"]).groupby("__mrow").size()
    if (multi > 1).any():
        tm, te = _when(m), _when(est)
        if tm is None or te is None:
            rows = multi.index[multi > 1]
            plants = sorted(set(m.loc[rows, "plant_id"]))
            msg = (f"plant(s) {', '.join(plants[:8])} have several sessions in the estimates but the manual rows "
                   f"(line(s) {_rows(rows)}) say neither session_id nor date; add a session_id or a date column")
            raise ManualDataError(source, [msg])
        cand = cand.dropna(subset=["__row"]).copy()
        cand["__dt"] = (te.iloc[cand["__row"].astype(int)].to_numpy() - tm.loc[cand["__mrow"]].to_numpy())
        cand["__dt"] = np.abs(cand["__dt"].dt.total_seconds() / 86400.0)
        cand = cand[cand["__dt"] <= params.max_time_gap_days].sort_values("__dt").drop_duplicates("__mrow")
    cand = cand.dropna(subset=["__row"]).drop_duplicates("__mrow")
    matched = m.loc[cand["__mrow"].to_numpy()]
    est_part = est.iloc[cand["__row"].astype(int).to_numpy()].drop(columns=["__row"])
    est_part.index = matched.index
    joined = matched.drop(columns=["__mrow"]).join(est_part.add_suffix("__est"))
    unmatched = m.index.difference(matched.index)
    return joined, unmatched


def check_scales(joined: pd.DataFrame, traits: Sequence[str], params: ValidationParams = ValidationParams()) -> list[str]:
    """Columns whose manual values sit a wrong-unit factor (1000 for mm vs m, ...) off the estimates."""
    problems = []
    for t in traits:
        sfx = suffix(t)
        if sfx not in WRONG_SCALES or f"{t}__est" not in joined:
            continue
        x, y = joined[t].astype(float), joined[f"{t}__est"].astype(float)
        ok = x.notna() & y.notna() & (x != 0) & (y != 0)
        if ok.sum() == 0:
            continue
        ratio = (x[ok] / y[ok]).abs()
        med = float(np.median(ratio))
        for factor, unit in WRONG_SCALES[sfx]:
            if abs(math.log10(med) - math.log10(factor)) < params.scale_tolerance_decades:
                off = ratio.index[np.abs(np.log10(ratio) - math.log10(factor)) < 2 * params.scale_tolerance_decades]
                problems.append(
                    f"column {t!r} looks like it is in {unit}, not SI: manual/estimate ratio median {med:.4g} "
                    f"(~{factor:g}) on line(s) {_rows(off)}; divide the column by {factor:g}")
                break
    return problems


# ------------------------------------------------------------------------------------ statistics


def trait_stats(manual: np.ndarray, estimate: np.ndarray) -> dict[str, float]:
    """n, R^2, RMSE, MAE, MAPE, bias, slope, intercept (see the module docstring for the sources)."""
    x = np.asarray(manual, dtype=float)
    y = np.asarray(estimate, dtype=float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    n = int(x.size)
    nan = float("nan")
    out = {"n": n, "r2": nan, "r2_identity": nan, "rmse": nan, "mae": nan, "mape_pct": nan, "bias": nan,
           "slope": nan, "intercept": nan}
    if n == 0:
        return out
    e = y - x
    out["rmse"] = float(np.sqrt(np.mean(e**2)))  # seed 002 eq. 10
    out["mae"] = float(np.mean(np.abs(e)))
    out["bias"] = float(np.mean(e))
    nz = x != 0
    if nz.any():
        out["mape_pct"] = float(np.mean(np.abs(e[nz]) / np.abs(x[nz])) * 100.0)
    if n >= 2 and np.ptp(x) > 0:
        slope, intercept = np.polyfit(x, y, 1)
        out["slope"], out["intercept"] = float(slope), float(intercept)
        ss_tot = float(np.sum((y - y.mean()) ** 2))
        ss_fit = float(np.sum((y - (slope * x + intercept)) ** 2))
        out["r2"] = 1.0 - ss_fit / ss_tot if ss_tot > 0 else 1.0
        ss_tot_x = float(np.sum((x - x.mean()) ** 2))
        out["r2_identity"] = 1.0 - float(np.sum(e**2)) / ss_tot_x if ss_tot_x > 0 else nan
    return out


def error_table(joined: pd.DataFrame, traits: Sequence[str], level: str, keys: Sequence[str]) -> pd.DataFrame:
    """Per-sample absolute and relative errors, long form (one row per sample and trait)."""
    rows = []
    for t in traits:
        if f"{t}__est" not in joined:
            continue
        sub = joined[joined[t].notna() & joined[f"{t}__est"].notna()]
        for idx, r in sub.iterrows():
            x, y = float(r[t]), float(r[f"{t}__est"])
            rows.append({"level": level, **{k: r[k] for k in keys if k in r},
                         "session_id": r.get("session_id__est", r.get("session_id")),
                         "trait": t, "manual": x, "estimate": y, "abs_error": abs(y - x),
                         "rel_error_pct": abs(y - x) / abs(x) * 100.0 if x != 0 else float("nan"),
                         "manual_line": int(idx) + 2})
    return pd.DataFrame(rows)


def wide_error_table(errors: pd.DataFrame) -> pd.DataFrame:
    """Seed 001 Tables 2-3 layout: one row per sample, manual/estimate/abs/rel per trait, an average row."""
    if errors.empty:
        return errors
    keys = [k for k in ("level", "plant_id", "leaf_index", "session_id") if k in errors.columns]
    e = errors.copy()
    if "leaf_index" in e.columns:
        e["leaf_index"] = pd.to_numeric(e["leaf_index"], errors="coerce").astype("Int64")
    e[keys] = e[keys].astype("string").fillna("")
    wide = e.pivot_table(index=keys, columns="trait", values=["manual", "estimate", "abs_error", "rel_error_pct"],
                         aggfunc="first")
    wide.columns = [f"{trait}_{what}" for what, trait in wide.columns]
    order = [f"{t}_{w}" for t in dict.fromkeys(errors["trait"]) for w in ("manual", "estimate", "abs_error", "rel_error_pct")]
    wide = wide[[c for c in order if c in wide.columns]].reset_index()
    avg = {k: "" for k in keys}
    avg[keys[0]] = "average"
    for c in wide.columns:
        if c.endswith(("_abs_error", "_rel_error_pct")):
            avg[c] = wide[c].mean()
    return pd.concat([wide, pd.DataFrame([avg])], ignore_index=True)


# ------------------------------------------------------------------------------------ plots


def regression_plot(manual: np.ndarray, estimate: np.ndarray, trait: str, path: str | os.PathLike[str],
                    stats: dict[str, float] | None = None) -> Path:
    """Estimate vs manual, 1:1 line, fitted line, R^2 and RMSE in the legend (the papers' figures)."""
    unit, k = display_unit(trait)
    x = np.asarray(manual, float) * k
    y = np.asarray(estimate, float) * k
    s = stats or trait_stats(manual, estimate)
    fig, ax = new_figure((4.8, 4.4))
    ax.scatter(x, y, s=22, color="#2b7a3d", edgecolor="white", linewidth=0.5, label=f"samples (n = {s['n']})", zorder=3)
    finite = np.concatenate([x[np.isfinite(x)], y[np.isfinite(y)]])
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    pad = 0.05 * (hi - lo or 1.0)
    lim = np.array([lo - pad, hi + pad])
    ax.plot(lim, lim, "--", color="0.4", lw=1, label="1:1")
    if np.isfinite(s["slope"]):
        ax.plot(lim, s["slope"] * lim + s["intercept"] * k, "-", color="#c0392b", lw=1.4,
                label=f"y = {s['slope']:.3f}x {'+' if s['intercept'] >= 0 else '-'} {abs(s['intercept'] * k):.3g}\n"
                      f"R² = {s['r2']:.3f}, RMSE = {s['rmse'] * k:.3g} {unit}")
    else:
        ax.plot([], [], " ", label=f"RMSE = {s['rmse'] * k:.3g} {unit} (too few samples for a fit)")
    ax.set_xlim(lim)
    ax.set_ylim(lim)
    ax.set_aspect("equal")
    ax.set_xlabel(f"manual {trait} ({unit})" if unit else f"manual {trait}")
    ax.set_ylabel(f"estimated {trait} ({unit})" if unit else f"estimated {trait}")
    ax.legend(loc="upper left", fontsize=8, frameon=False)
    ax.grid(alpha=0.3)
    return save_figure(fig, path)


# ------------------------------------------------------------------------------------ the run


def validate(traits_csv: str | os.PathLike[str], manual_csv: str | os.PathLike[str], out_dir: str | os.PathLike[str],
             *, leaves_csv: str | os.PathLike[str] | None = None,
             params: ValidationParams = ValidationParams()) -> ValidationResult:
    """Join estimates and manual values, write stats.csv, errors.csv, errors_table.csv, plots/*.png.

    ``traits_csv`` is a traits.csv (plant rows) or a leaves.csv (leaf rows); a leaves.csv next to a
    traits.csv is picked up for the manual file's leaf rows unless ``leaves_csv`` names another.
    With a ``fresh_biomass_g`` column, the seed 002 biomass regression is written too (biomass.csv).
    """
    from phenorig.analysis.growth import biomass_regression, biomass_plot

    manual_csv = Path(manual_csv)
    est_main = load_estimates(traits_csv)
    plant_est = leaf_est = None
    if "leaf_index" in est_main.columns:
        leaf_est = est_main
    else:
        plant_est = est_main
        sibling = Path(leaves_csv) if leaves_csv else Path(traits_csv).with_name("leaves.csv")
        if sibling.is_file():
            leaf_est = load_estimates(sibling)
    plant_traits = estimate_traits(plant_est, PLANT_TRAITS)
    leaf_traits = estimate_traits(leaf_est, LEAF_TRAITS)
    manual = load_manual(manual_csv, plant_traits, leaf_traits)
    leaf_rows = manual["leaf_index"].notna() if "leaf_index" in manual.columns else pd.Series(False, index=manual.index)
    problems: list[str] = []
    joined_parts: list[tuple[str, pd.DataFrame, list[str], list[str]]] = []
    unmatched_idx: list[pd.Index] = []
    for level, est, rows, traits, keys in (
        ("plant", plant_est, ~leaf_rows, [t for t in plant_traits if t in manual.columns], ["plant_id"]),
        ("leaf", leaf_est, leaf_rows, [t for t in leaf_traits if t in manual.columns], ["plant_id", "leaf_index"]),
    ):
        sub = manual[rows]
        if sub.empty:
            continue
        if est is None:
            what = "traits.csv" if level == "plant" else "leaves.csv"
            problems.append(f"line(s) {_rows(sub.index)} are {level} rows but no {what} was given; pass it (or --leaves)")
            continue
        missing = [t for t in traits if t not in est.columns]
        if missing:
            problems.append(f"column(s) {', '.join(missing)} are not in the estimates file; "
                            f"it has {', '.join(c for c in est.columns if c not in ID_COLUMNS)}")
        joined, unmatched = join(sub, est, keys, params, manual_csv)
        if joined.empty:
            ids = sorted(set(sub["plant_id"]))
            have = sorted(set(est["plant_id"]))
            problems.append(f"none of the {len(sub)} manual {level} rows matched an estimate on {' + '.join(keys)}: "
                            f"manual plant_id {', '.join(ids[:8])}; estimates have {', '.join(have[:8]) or 'none'}. "
                            "Check the id spelling (ids are compared as text)")
            continue
        if len(unmatched) and not params.allow_unmatched:
            ids = sorted(set(sub.loc[unmatched, "plant_id"]))
            problems.append(f"column 'plant_id': {len(unmatched)} manual {level} row(s) match no estimate "
                            f"(line(s) {_rows(unmatched)}; plant_id {', '.join(ids[:8])}); fix the ids or pass --allow-unmatched")
        unmatched_idx.append(unmatched)
        problems.extend(check_scales(joined, [t for t in traits if t in est.columns], params))
        joined_parts.append((level, joined, [t for t in traits if t in est.columns], keys))
    if problems:
        raise ManualDataError(manual_csv, problems)
    out = Path(out_dir)
    (out / "plots").mkdir(parents=True, exist_ok=True)
    stat_rows, error_frames, files = [], [], {}
    for level, joined, traits, keys in joined_parts:
        for t in traits:
            pair = joined[[t, f"{t}__est"]].dropna()
            if pair.empty:
                continue
            s = trait_stats(pair[t].to_numpy(), pair[f"{t}__est"].to_numpy())
            unit, _k = display_unit(t)
            stat_rows.append({"trait": t, "level": level, **s, "unit": t.rsplit("_", 1)[-1] if suffix(t) else ""})
            files[f"plot_{t}"] = regression_plot(pair[t].to_numpy(), pair[f"{t}__est"].to_numpy(), t,
                                                 out / "plots" / f"regression_{t}.png", s)
        error_frames.append(error_table(joined, traits, level, keys))
    stats = pd.DataFrame(stat_rows)
    errors = pd.concat(error_frames, ignore_index=True) if error_frames else pd.DataFrame()
    stats.to_csv(out / "stats.csv", index=False)
    errors.to_csv(out / "errors.csv", index=False)
    wide_error_table(errors).to_csv(out / "errors_table.csv", index=False)
    files.update(stats=out / "stats.csv", errors=out / "errors.csv", errors_table=out / "errors_table.csv")
    unmatched = manual.loc[pd.Index([]).append(unmatched_idx)] if unmatched_idx else manual.iloc[0:0]
    if len(unmatched):
        unmatched.assign(manual_line=unmatched.index + 2).to_csv(out / "unmatched.csv", index=False)
        files["unmatched"] = out / "unmatched.csv"
    if "fresh_biomass_g" in manual.columns and plant_est is not None:
        bio, pairs = biomass_regression(plant_est, manual[~leaf_rows], params)
        bio.to_csv(out / "biomass.csv", index=False)
        files["biomass"] = out / "biomass.csv"
        for predictor, (xv, yv) in pairs.items():
            files[f"biomass_{predictor}"] = biomass_plot(xv, yv, predictor, out / "plots" / f"biomass_{predictor}.png")
    return ValidationResult(stats=stats, errors=errors, unmatched=unmatched, files=files)
