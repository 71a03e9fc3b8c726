"""Benchmark of ISSUE 7 analysis I: turntable reconstruction accuracy and speed on simulator sessions.

For each sensor (D435i, Kinect v2) a 36-view turntable session of a maize plant is simulated (or
reused with --sessions; ``--kind turntable-continuous``: the plate turns at 30 deg/s while the
camera records at 30 fps, 360 frames per turn, and 36 views are selected evenly by angle), reconstructed with ``reconstruct_session`` (ours), and, in the same run, with
the reference: Open3D's plain pairwise point-to-plane ICP chain over the same views (same
deprojection, same initial poses from the recorded angles, same merge / levelling / filters).

Accuracy: median point-to-surface distance (mm) from every plant point to the simulator's
noise-free plant mesh (``truth.ply``, stem and leaf faces), in the truth frame, with no fitting:
our plant frame is mapped to the simulator's through the first used view's true camera pose
(``sim_truth`` attrs, used only for scoring). Speed: wall time of the whole reconstruction and the
process's peak RSS. Targets (ISSUE 7): D435i <= 2 mm, Kinect v2 <= 3 mm, <= 20 s, <= 4 GB.

    .venv/bin/python bench/reconstruct.py [--kind turntable|turntable-continuous] [--sessions DIR]
        [--sensors d435i kinect_v2] [--json]

--sessions DIR holds ``<sensor>/P1/session.zarr`` (step-and-shoot) or ``<sensor>-continuous/P1/session.zarr``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import open3d as o3d

from phenorig.analysis.errors import CalibrationError
from phenorig.analysis.reconstruct.axis import estimate_axis_from_data
from phenorig.analysis.reconstruct.continuous import ContinuousParams
from phenorig.analysis.reconstruct.pipeline import (
    ReconstructParams,
    _finish,
    _read_views,
    _Timer,
    _transformed,
    reconstruct_session,
)
from phenorig.analysis.reconstruct.registration import icp_chain_reference, prepare
from phenorig.analysis.reconstruct.turntable import crop_cylinder, initial_poses, merge
from phenorig.analysis.filters._util import select
from phenorig.analysis.store_io import open_session
from phenorig.sim.scoring import analysis_to_sim, score, truth_scene


def session_dir(sensor: str, kind: str) -> str:
    return sensor if kind == "turntable" else f"{sensor}-continuous"


def simulate(out: Path, sensor: str, views: int, kind: str = "turntable") -> Path:
    from phenorig.sim.spec import parse_spec
    from phenorig.sim.writers import write_session_store

    spec = parse_spec({"rig": {"kind": kind, "sensor": sensor, "views": views},
                       "plants": [{"id": "P1", "species": "maize", "leaves": 6}]})
    return write_session_store(spec, out / session_dir(sensor, kind))[0]


def reference(store: Path, params: ReconstructParams) -> tuple[o3d.geometry.PointCloud, np.ndarray, int, float]:
    """Plain pairwise point-to-plane ICP chain on the same views; returns cloud, pose0, frame, seconds."""
    t0 = time.perf_counter()
    timer = _Timer()
    sess = open_session(store, turntable_step_deg=params.turntable_step_deg)
    angles = np.asarray(sess.angles_deg, float)
    clouds, infos, _ = _read_views(sess, list(range(len(sess))), params, timer)
    axis = estimate_axis_from_data(clouds, list(angles))
    poses0 = initial_poses(axis, angles)
    cropped = [select(c, crop_cylinder(_transformed(c, T), params.crop_radius_m, params.crop_z_m)) for c, T in zip(clouds, poses0, strict=True)]
    v = params.registration.voxel_size
    poses = icp_chain_reference([prepare(c, v) for c in cropped], poses0, v)
    merged = merge(cropped, poses, params.output_voxel_m)
    plant, _, _, w2p = _finish(merged, params, {}, timer, {}, np.zeros(3), turntable=True)
    return plant, w2p @ poses[0], int(infos[0]["frame_index"]), time.perf_counter() - t0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sessions", type=Path, default=None, help="dir with <sensor>/P1/session.zarr (else simulated)")
    ap.add_argument("--sensors", nargs="+", default=["d435i", "kinect_v2"])
    ap.add_argument("--views", type=int, default=36, help="stops (step-and-shoot) / views selected per turn (continuous)")
    ap.add_argument("--kind", choices=("turntable", "turntable-continuous"), default="turntable")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    tmp = None
    root = args.sessions
    if root is None:
        tmp = tempfile.TemporaryDirectory(prefix="phenorig-bench-")
        root = Path(tmp.name)
    out = {}
    params = ReconstructParams(turntable_step_deg=360.0 / args.views)
    for sensor in args.sensors:
        store = root / session_dir(sensor, args.kind) / "P1" / "session.zarr"
        if not store.exists():
            store = simulate(root, sensor, args.views, args.kind)
        scene = truth_scene(store.parent)
        t0, c0 = time.perf_counter(), time.process_time()
        res = reconstruct_session(store, params)
        ours_s, ours_cpu = time.perf_counter() - t0, time.process_time() - c0
        rep = res.report
        fi = rep["views"][rep["views_used"][0]]["frame_index"]
        ours = score(np.asarray(res.cloud.points), analysis_to_sim(store, fi, res.view_poses[0]), scene)
        # the same session with the axis from the data alone (ReconstructParams.axis = "data"): a rig
        # without a board on its plate; "ours" uses the board the store's config states
        t1 = time.perf_counter()
        try:
            res_d = reconstruct_session(store, dataclasses.replace(params, axis="data"))
            fi_d = res_d.report["views"][res_d.report["views_used"][0]]["frame_index"]
            data_axis = {**score(np.asarray(res_d.cloud.points), analysis_to_sim(store, fi_d, res_d.view_poses[0]), scene),
                         "seconds": round(time.perf_counter() - t1, 2), "axis_source": res_d.report["axis"].get("source")}
        except CalibrationError as exc:
            data_axis = {"error": str(exc)}
        stream_variant = None
        if "continuous" in rep:
            # the daemon's layout: angles only from the 10 Hz turntable stream, interpolated per frame
            t2, c2 = time.perf_counter(), time.process_time()
            cp = ContinuousParams(views=args.views, angle_source="turntable")
            res_t = reconstruct_session(store, dataclasses.replace(params, continuous=cp))
            fi_t = res_t.report["views"][res_t.report["views_used"][0]]["frame_index"]
            stream_variant = {**score(np.asarray(res_t.cloud.points), analysis_to_sim(store, fi_t, res_t.view_poses[0]), scene),
                              "seconds": round(time.perf_counter() - t2, 2), "cpu_seconds": round(time.process_time() - c2, 2)}
        ref_cloud, ref_pose0, ref_fi, ref_s = reference(store, params)
        ref = score(np.asarray(ref_cloud.points), analysis_to_sim(store, ref_fi, ref_pose0), scene)
        fit = [v.get("fitness") for v in rep["views"]]
        rmse = [v.get("inlier_rmse_m") for v in rep["views"]]
        out[sensor] = {
            "kind": args.kind,
            "frames": rep["frames"],
            "continuous_selection": rep.get("continuous"),
            "ours": {**ours, "seconds": round(ours_s, 2), "cpu_seconds": round(ours_cpu, 2), "views_used": len(rep["views_used"]),
                     "views_rejected": rep["views_rejected"], "median_view_fitness": float(np.median([f for f in fit if f is not None])),
                     "median_view_inlier_rmse_mm": float(np.median([r for r in rmse if r is not None]) * 1e3),
                     "timings_s": rep["timings_s"]},
            "ours_axis": rep["axis"].get("source"),
            "ours_data_axis": data_axis,
            "ours_angles_from_turntable_stream": stream_variant,
            "reference_icp_chain": {**ref, "seconds": round(ref_s, 2)},
            "ratio_median_distance": ours["median_mm"] / ref["median_mm"],
            "ratio_seconds": ours_s / ref_s,
        }
        o, r = out[sensor]["ours"], out[sensor]["reference_icp_chain"]
        if "continuous" in rep:
            c = rep["continuous"]
            print(f"{sensor} continuous: {len(rep['views'])} views selected from {c['frames']} frames "
                  f"(angles from {c['angle_source']}, times from {c['time_source']}), "
                  f"at most {c['max_angle_from_target_deg']:.2f} deg from their targets")
        print(f"{sensor}: ours median {o['median_mm']:.2f} mm (p90 {o['p90_mm']:.2f}) in {o['seconds']:.1f} s "
              f"({o['cpu_seconds']:.1f} s CPU, load {os.getloadavg()[0]:.1f}), "
              f"{o['views_used']} views, fitness {o['median_view_fitness']:.3f}, RMSE {o['median_view_inlier_rmse_mm']:.2f} mm | "
              f"reference ICP chain {r['median_mm']:.2f} mm in {r['seconds']:.1f} s | ratio distance "
              f"{out[sensor]['ratio_median_distance']:.2f}, time {out[sensor]['ratio_seconds']:.2f}")
        if stream_variant is not None:
            sv = stream_variant
            print(f"  {sensor} with angles from the turntable stream (daemon layout): median {sv['median_mm']:.2f} mm "
                  f"(p90 {sv['p90_mm']:.2f}) in {sv['seconds']:.1f} s ({sv['cpu_seconds']:.1f} s CPU)")
        if "median_mm" in data_axis:
            print(f"  {sensor} ours with the axis from the data (no board; ours above: {out[sensor]['ours_axis']}): median "
                  f"{data_axis['median_mm']:.2f} mm (p90 {data_axis['p90_mm']:.2f}), {data_axis['seconds']:.1f} s")
        else:
            print(f"  {sensor} ours with the axis from the data: {data_axis['error']}")
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2
    out["peak_rss_gb"] = round(peak_gb, 3)
    print(f"peak RSS {peak_gb:.2f} GB (whole benchmark process)")
    if args.json:
        print(json.dumps(out, indent=1))
    if tmp is not None:
        tmp.cleanup()
    return 0


if __name__ == "__main__":
    sys.exit(main())
