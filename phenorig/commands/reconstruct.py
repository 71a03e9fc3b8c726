"""``phenorig reconstruct STORE --out DIR``: fused, filtered, levelled plant cloud + JSON report."""

from __future__ import annotations

import argparse
import dataclasses

from phenorig.analysis.errors import CalibrationError
from phenorig.analysis.reconstruct.axis import CharucoBoard
from phenorig.analysis.reconstruct.continuous import ContinuousParams
from phenorig.analysis.reconstruct.pipeline import ReconstructParams, reconstruct_session, save_result
from phenorig.analysis.reconstruct.registration import RegistrationParams

NAME = "reconstruct"
HELP = "reconstruct a session store into a levelled plant point cloud (PLY) and a JSON report"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("store", help="session store directory (.zarr)")
    parser.add_argument("--out", required=True, help="output directory (created)")
    parser.add_argument("--camera", default=None, help="camera stream name (default: the first)")
    parser.add_argument("--calibration", default=None, metavar="STORE", help="ChArUco turntable calibration session")
    parser.add_argument("--charuco", default=None, metavar="NX,NY,SQUARE_M,MARKER_M,DICT",
                        help="plate board, e.g. 8,8,0.05,0.037,DICT_4X4_50 (default: from the calibration session's config)")
    parser.add_argument("--axis", choices=("auto", "data"), default="auto",
                        help="turntable axis: auto (calibration session, else the plate's board when known, else the data) or data")
    parser.add_argument("--stride", type=int, default=None, help="deproject every Nth pixel (default: from the depth focal length, 2 at 1280x720, 1 for Kinect v2 / 640x480)")
    add_crop_radius(parser)
    parser.add_argument("--voxel", type=float, default=None, help="output voxel size in m (default 0.001, seed 003)")
    parser.add_argument("--reg-voxel", type=float, default=None, help="registration voxel in m (default 0.004)")
    parser.add_argument("--views", type=_views, default=None,
                        help="continuous-rotation sessions: views per turn selected evenly by angle (default 36)")
    parser.add_argument("--no-refine", action="store_true", help="skip colored ICP: poses from angles / pose streams only")
    parser.add_argument("--color-filter", choices=("auto", "none", "table1", "g_minus_r", "exg_otsu"), default=None)
    parser.add_argument("--scene", action="store_true", help="also write the levelled scene (soil, pot) as scene_cloud.ply")


def add_crop_radius(parser: argparse.ArgumentParser) -> None:
    """``--crop-radius``, shared with ``analyze``."""
    parser.add_argument("--crop-radius", type=float, default=None, metavar="M",
                        help="turntable: crop the views to this radius about the axis, in m (default 0.6); "
                             "a plant reaching it is reported as cut off")


def _views(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        n = 0
    if n < 2:
        msg = f"{text!r}: give the number of views per turn, an integer >= 2 (default 36)"
        raise argparse.ArgumentTypeError(msg)
    return n


def _board(text: str | None) -> CharucoBoard | None:
    if text is None:
        return None
    parts = text.split(",")
    if len(parts) != 5:
        msg = f"--charuco {text!r}: give NX,NY,SQUARE_M,MARKER_M,DICT, e.g. 8,8,0.05,0.037,DICT_4X4_50"
        raise CalibrationError(msg)
    try:
        return CharucoBoard(int(parts[0]), int(parts[1]), float(parts[2]), float(parts[3]), parts[4])
    except ValueError:
        msg = f"--charuco {text!r}: NX, NY must be integers and SQUARE_M, MARKER_M numbers (m)"
        raise CalibrationError(msg) from None


def run(args: argparse.Namespace) -> int:
    base = ReconstructParams()
    reg = base.registration if args.reg_voxel is None else dataclasses.replace(RegistrationParams(), voxel_size=args.reg_voxel)
    changes = {
        "camera": args.camera,
        "calibration_store": args.calibration,
        "charuco": _board(args.charuco),
        "axis": args.axis,
        "stride": args.stride,
        "output_voxel_m": args.voxel,
        "crop_radius_m": args.crop_radius,
        "color_filter": args.color_filter,
    }
    if args.views is not None:
        changes["continuous"] = ContinuousParams(views=args.views)
    params = dataclasses.replace(base, registration=reg, refine=not args.no_refine, **{k: v for k, v in changes.items() if v is not None})
    result = reconstruct_session(args.store, params)
    paths = save_result(result, args.out, scene=args.scene)
    rep = result.report
    print(
        f"{rep['rig']} session {rep['session_id'] or args.store}: {len(rep['views_used'])} views used, "
        f"{len(rep['views_rejected'])} rejected, {rep['plant_points']} plant points in {rep['total_s']:.1f} s"
    )
    for role, p in paths.items():
        print(f"  {role}: {p}")
    return 0
