"""``phenorig report DIR``: one self-contained HTML report per campaign of an ``analyze --out`` directory.

With ``--manual MANUAL.csv`` the campaign's traits are validated first (into
``<campaign>/validation/``, as ``phenorig validate`` does) so the report carries the validation and,
with a fresh_biomass_g column, the biomass regression. See docs/report.md.
"""

from __future__ import annotations

import argparse

NAME = "report"
HELP = "write one self-contained HTML report per campaign (traits, growth, validation, previews, health)"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", metavar="DIR", help="the --out directory of `phenorig analyze`, or one campaign in it")
    parser.add_argument("--manual", metavar="MANUAL.csv",
                        help="hand measurements to validate each campaign's traits against first (docs/validation.md)")
    parser.add_argument("--allow-unmatched", action="store_true", help="with --manual: tolerate manual rows matching no estimate")


def run(args: argparse.Namespace) -> int:
    from phenorig.analysis.campaign_tables import find_campaigns
    from phenorig.analysis.report import build_campaign_report, build_reports
    from phenorig.analysis.validate import ValidationParams, validate

    campaigns = find_campaigns(args.dir)
    if not campaigns:
        build_reports(args.dir)  # raises ReportError naming the directory and the fix
    for camp in campaigns if args.manual else ():
        validate(camp / "traits.csv", args.manual, camp / "validation",
                 params=ValidationParams(allow_unmatched=args.allow_unmatched))
    paths = [build_campaign_report(c) for c in campaigns]
    for p in paths:
        print(p)
    return 0
