"""``phenorig analyze CAMPAIGN_DIR_OR_STORE... --out DIR``: reconstruct, segment and measure sessions.

Every session store found under the inputs (local directories or fsspec URLs) is analysed by
:func:`phenorig.analysis.session.analyze_session` in parallel on dask.distributed
(:func:`phenorig.analysis.batch.run_campaign`): a LocalCluster by default, ``--scheduler`` for an
existing cluster. Outputs per session go to ``DIR/<campaign>/sessions/<name>/`` (``traits.csv``,
``leaves.csv``, ``traits.provenance.json``, ``organs.ply``, ``preview.png``; docs/traits.md) and
per campaign to ``DIR/<campaign>/`` (merged ``traits``/``leaves`` as CSV and Parquet,
``campaign.json``). Sessions whose outputs are newer than their store and were made with the same
parameters are skipped (resume).
Exit code 0 when every plant of every session is ``ok``, 3 when some failed (their rows and
``campaign.json`` say why), 1 for an input error.
"""

from __future__ import annotations

import argparse
import dataclasses

from phenorig.commands.reconstruct import add_crop_radius

NAME = "analyze"
HELP = "reconstruct + segment + measure session stores or campaigns, in parallel on Dask"
EXIT_SOME_FAILED = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("stores", nargs="+", metavar="CAMPAIGN_DIR_OR_STORE",
                        help="campaign directories, session stores (*.zarr) or fsspec URLs")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    parser.add_argument("--species", choices=("maize", "sugar_beet"), help="override the species (default: from the store, else maize)")
    add_crop_radius(parser)
    parser.add_argument("--no-preview", action="store_true", help="skip the PNG previews")
    parser.add_argument("--stray-leaves", action=argparse.BooleanOptionalAction, default=True,
                        help="maize rows under a top-down camera: a leaf whose top-view line misses its own stem and points at a "
                             "neighbour's, or the part of a leaf fused with a neighbour's blade, goes to the neighbour (default on; "
                             "--no-stray-leaves keeps the split's assignment; docs/traits.md)")
    parser.add_argument("--scheduler", metavar="tcp://HOST:8786", help="use an existing dask scheduler (default: a LocalCluster)")
    parser.add_argument("--workers", type=int, help="LocalCluster worker processes (default: one per core)")
    parser.add_argument("--memory-limit", help="per worker, e.g. 4GiB (default: 80%% of RAM shared out)")
    parser.add_argument("--no-resume", action="store_true", help="re-analyse sessions whose outputs are up to date")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")


def analyze_params(args: argparse.Namespace) -> object:
    """The ``AnalyzeParams`` the command line asks for."""
    from phenorig.analysis.reconstruct.pipeline import ReconstructParams
    from phenorig.analysis.segment.row import StrayLeafParams
    from phenorig.analysis.session import AnalyzeParams

    rec = dataclasses.replace(ReconstructParams(), crop_radius_m=args.crop_radius) if args.crop_radius is not None else None
    return AnalyzeParams(species=args.species, preview=not args.no_preview, reconstruct=rec,
                         stray_leaves=StrayLeafParams() if args.stray_leaves else None)


def run(args: argparse.Namespace) -> int:
    from phenorig.analysis.batch import run_campaign
    from phenorig.analysis.session import analyze_session

    params = analyze_params(args)
    res = run_campaign(args.stores, args.out, scheduler=args.scheduler, workers=args.workers, analyze=analyze_session,
                       params=params, resume=not args.no_resume, progress=not args.quiet, memory_limit=args.memory_limit)
    for s in res.sessions:
        extra = f" ({s.analysis_status})" if s.analysis_status not in (None, "ok") else ""
        print(f"{s.store}: {s.status}{extra}" + (f": {s.error}" if s.error else ""))
    for campaign, d in res.campaigns.items():
        print(f"{campaign}: {d / 'traits.csv'}, {d / 'leaves.csv'}, {d / 'campaign.json'}")
    return EXIT_SOME_FAILED if res.failed else 0
