"""``phenorig validate TRAITS.csv MANUAL.csv --out DIR``: estimated traits against hand measurements.

Writes stats.csv (n, R^2, RMSE, MAE, MAPE, bias, slope, intercept per trait), errors.csv and
errors_table.csv (per-sample absolute and relative errors, seed 001 Tables 2-3), plots/*.png
(estimate vs manual with the 1:1 and fitted lines) and, with a fresh_biomass_g column, the seed 002
biomass regression (biomass.csv). The manual CSV format is in docs/validation.md.
"""

from __future__ import annotations

import argparse
import sys

NAME = "validate"
HELP = "compare estimated traits (traits.csv / leaves.csv) with manual measurements: stats, error tables, plots"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("traits", metavar="TRAITS.csv", help="traits.csv or leaves.csv written by `phenorig analyze`")
    parser.add_argument("manual", metavar="MANUAL.csv", help="hand measurements, columns named like traits.csv (docs/validation.md)")
    parser.add_argument("--out", required=True, metavar="DIR", help="directory for stats.csv, errors*.csv and plots/")
    parser.add_argument("--leaves", metavar="LEAVES.csv", help="leaves.csv for the manual leaf rows (default: next to TRAITS.csv)")
    parser.add_argument("--allow-unmatched", action="store_true",
                        help="validate the rows that match and list the others in unmatched.csv instead of failing")
    parser.add_argument("--max-time-gap-days", type=float, default=1.5,
                        help="match a manual row's date to the plant's nearest session at most this far off (default 1.5)")


def run(args: argparse.Namespace) -> int:
    from phenorig.analysis.validate import ValidationParams, validate

    params = ValidationParams(allow_unmatched=args.allow_unmatched, max_time_gap_days=args.max_time_gap_days)
    res = validate(args.traits, args.manual, args.out, leaves_csv=args.leaves, params=params)
    if res.stats.empty:
        print("no trait had both a manual value and an estimate", file=sys.stderr)
        return 1
    cols = ["trait", "level", "n", "r2", "rmse", "mae", "mape_pct", "bias", "slope", "intercept"]
    print(res.stats[cols].to_string(index=False, float_format=lambda v: f"{v:.4g}"))
    if len(res.unmatched):
        print(f"{len(res.unmatched)} manual row(s) matched no estimate: see {res.files['unmatched']}", file=sys.stderr)
    print(f"wrote {args.out}/stats.csv, errors.csv, errors_table.csv and {sum(k.startswith('plot_') for k in res.files)} plot(s)")
    return 0
