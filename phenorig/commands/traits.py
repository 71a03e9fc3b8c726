"""``phenorig traits FILE --out DIR``: organs and traits of a point cloud or mesh from any scanner.

The file is read by :func:`phenorig.analysis.io.read_cloud` (PLY / PCD / OBJ / XYZ / TXT / CSV; extra
columns such as labels are ignored; ``--units`` and ``--up`` override the inference), levelled with the
ground (or lowest point) at z = 0, and measured as one plant. Writes ``traits.csv``, ``leaves.csv``,
``traits.provenance.json``, ``organs.ply`` and ``preview.png`` into DIR. Exit code 0 when the plant is
``ok``, 3 when some traits failed (``status`` says why).
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

NAME = "traits"
HELP = "segment and measure one plant cloud or mesh file (traits.csv, leaves.csv, organs.ply, preview.png)"
EXIT_SOME_FAILED = 3


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("file", metavar="FILE", help="point cloud or mesh (PLY, PCD, OBJ, XYZ, TXT, CSV)")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (created)")
    parser.add_argument("--units", choices=("mm", "cm", "m"), help="units of the file (default: inferred)")
    parser.add_argument("--up", default="auto", help="up axis: auto, x, y, z, -x, -y, -z (default auto)")
    parser.add_argument("--species", choices=("maize", "sugar_beet"), default="maize")
    parser.add_argument("--plant-id", default=None, help="plant id for the tables (default: the file name)")
    parser.add_argument("--no-preview", action="store_true", help="skip the PNG preview")
    parser.add_argument(
        "--lateral-noise-ratio", type=float, default=1.0, metavar="R",
        help="across-blade noise variance / blade-normal noise variance (default 1: a cloud fused from all sides); "
        "a cloud from a top-down camera has less, about 0.1 for a D435i at 1.1 m (docs/traits.md, max_width_m)",
    )
    parser.add_argument(
        "--stray-trim-sigmas", type=float, default=0.0, metavar="K",
        help="drop each leaf cross-section's points beyond half its width plus K of its normal scatter before its width "
        "(default 0: keep all); 1.5 with --lateral-noise-ratio 0 is what row plants seen from the side get (docs/traits.md, max_width_m)",
    )


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from phenorig.analysis.io import read_cloud
    from phenorig.analysis.session import write_outputs
    from phenorig.analysis.traits.plant import PlantParams, measure_plant

    params = replace(PlantParams(), species=args.species)
    for flag, name, value in (("--lateral-noise-ratio", "lateral_noise_ratio", args.lateral_noise_ratio),
                              ("--stray-trim-sigmas", "stray_trim_sigmas", args.stray_trim_sigmas)):
        try:
            params = replace(params, leaf=replace(params.leaf, **{name: value}))
        except ValueError as e:
            print(f"error: {flag}: {e}", file=sys.stderr)
            return 2
    path = Path(args.file)
    loaded = read_cloud(path, units=args.units, up_axis=None if args.up == "auto" else args.up)
    points = np.asarray(loaded.cloud.points, dtype=np.float64)
    pid = args.plant_id or path.stem
    pt = measure_plant(points, params, plant_id=pid)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    files = write_outputs(
        out, points, [pt], [np.ones(len(points), dtype=bool)], f"{pid}: {pt.leaf_count} leaves",
        {"file": str(path), "read": loaded.report.to_dict()}, not args.no_preview,
    )
    print(f"{path}: {pt.status} — {pt.leaf_count} leaves, height {pt.height_m:.4f} m")
    for f in files.values():
        print(f"  {f}")
    return 0 if pt.status == "ok" else EXIT_SOME_FAILED
