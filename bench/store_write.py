"""Store write throughput for D435i-size RGB-D frames (issue 2, item 6).

Writes 1280x720 depth (uint16) + colour (RGB) with the store's default codecs (depth blosc
lz4+bitshuffle, colour JPEG q90, 4-frame chunks) at full speed for ``--seconds``, and in the same
run, on the same frames and the same disk, two references:

* ``numpy.save`` of each frame (colour and depth) to its own file: the raw-write limit;
* librealsense's own recorder (``pyrealsense2.recorder`` on a ``software_device``), which is what
  a RealSense user would otherwise record with.

Prints fps, MB/s (raw frame bytes ingested per second), compression ratio, and the ratios of ours
to each reference. Medians over ``--repeats`` runs because this machine is noisy.

    python bench/store_write.py [--seconds 10] [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from _frames import make_frames  # noqa: E402

from phenorig.drivers.camera import CameraCalibration, Extrinsics, Intrinsics  # noqa: E402
from phenorig.store import SessionWriter  # noqa: E402
from phenorig.store._fs import dir_bytes  # noqa: E402

W, H = 1280, 720
FRAME_BYTES = W * H * 3 + W * H * 2


def run_store(frames, root: Path, seconds: float) -> dict:
    path = root / "bench.zarr"
    n = 0
    t0 = time.perf_counter()
    with SessionWriter(path, kind="continuous") as w:
        cam = w.add_camera("d435i", color_shape=(H, W, 3), depth_shape=(H, W))
        while time.perf_counter() - t0 < seconds:
            color, depth = frames[n % len(frames)]
            cam.append(t_host_ns=time.monotonic_ns(), t_device_ns=n * 33_333_333, frame_number=n, color=color, depth=depth)
            n += 1
    elapsed = time.perf_counter() - t0  # includes the final flush and fsync
    disk = dir_bytes(path)
    shutil.rmtree(path)
    return {"frames": n, "seconds": elapsed, "fps": n / elapsed, "MB_s": n * FRAME_BYTES / elapsed / 1e6,
            "compression_ratio": n * FRAME_BYTES / disk}


def run_numpy_save(frames, root: Path, seconds: float) -> dict:
    out = root / "npy"
    out.mkdir()
    n = 0
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        color, depth = frames[n % len(frames)]
        np.save(out / f"c{n:06d}.npy", color)
        np.save(out / f"d{n:06d}.npy", depth)
        n += 1
    elapsed = time.perf_counter() - t0
    shutil.rmtree(out)
    return {"frames": n, "seconds": elapsed, "fps": n / elapsed, "MB_s": n * FRAME_BYTES / elapsed / 1e6, "compression_ratio": 1.0}


def run_librealsense(frames, root: Path, count: int) -> dict:
    from phenorig.drivers.realsense_record import write_recording

    intr_c = Intrinsics(W, H, 910.0, 910.0, 640.0, 360.0, "inverse_brown_conrady", (0, 0, 0, 0, 0))
    intr_d = Intrinsics(W, H, 640.0, 640.0, 640.0, 360.0, "brown_conrady", (0, 0, 0, 0, 0))
    calib = CameraCalibration(color=intr_c, depth=intr_d, depth_to_color=Extrinsics(translation=(0.015, 0.0, 0.0)),
                              depth_scale=0.001)
    path = root / "bench.db3"
    feed = ((i * 33_333_333, *frames[i % len(frames)]) for i in range(count))
    t0 = time.perf_counter()
    write_recording(path, calibration=calib, frames=feed)
    elapsed = time.perf_counter() - t0
    disk = path.stat().st_size
    path.unlink()
    return {"frames": count, "seconds": elapsed, "fps": count / elapsed, "MB_s": count * FRAME_BYTES / elapsed / 1e6,
            "compression_ratio": count * FRAME_BYTES / disk}


def median_of(runs: list[dict]) -> dict:
    keys = runs[0].keys()
    return {k: statistics.median(r[k] for r in runs) for k in keys}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="duration of each store / numpy run (>= 10 for the goal)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rs-frames", type=int, default=150, help="frames fed to the librealsense recorder per run")
    ap.add_argument("--dir", default=None, help="directory on the disk to measure (default: a temp dir)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    frames = make_frames(16, W, H)
    ours, npy, rs_runs = [], [], []
    with tempfile.TemporaryDirectory(dir=args.dir) as tmp:
        root = Path(tmp)
        for i in range(args.repeats):
            ours.append(run_store(frames, root, args.seconds))
            npy.append(run_numpy_save(frames, root, args.seconds))
            rs_runs.append(run_librealsense(frames, root, args.rs_frames))
            if not args.json:
                print(f"run {i + 1}: phenorig {ours[-1]['fps']:.1f} fps, numpy.save {npy[-1]['fps']:.1f} fps, "
                      f"librealsense recorder {rs_runs[-1]['fps']:.1f} fps", file=sys.stderr)
    result = {
        "resolution": f"{W}x{H}", "repeats": args.repeats,
        "phenorig_store": median_of(ours), "numpy_save": median_of(npy), "librealsense_recorder": median_of(rs_runs),
    }
    result["ratio_vs_librealsense"] = result["phenorig_store"]["fps"] / result["librealsense_recorder"]["fps"]
    result["ratio_vs_numpy_save"] = result["phenorig_store"]["fps"] / result["numpy_save"]["fps"]
    result["goal_fps"] = 90.0
    result["goal_met"] = result["phenorig_store"]["fps"] >= 90.0 and result["ratio_vs_librealsense"] >= 6.0
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{'writer':<24}{'fps':>8}{'MB/s':>9}{'ratio':>8}   (medians of {args.repeats} runs, {W}x{H} RGB-D)")
    for label, key in (("phenorig store", "phenorig_store"), ("numpy.save (raw limit)", "numpy_save"),
                       ("librealsense recorder", "librealsense_recorder")):
        r = result[key]
        print(f"{label:<24}{r['fps']:>8.1f}{r['MB_s']:>9.0f}{r['compression_ratio']:>8.1f}")
    print(f"phenorig / librealsense recorder: {result['ratio_vs_librealsense']:.1f}x (goal >= 6x); "
          f"phenorig / numpy.save: {result['ratio_vs_numpy_save']:.2f}x; goal >= 90 fps: "
          f"{'met' if result['goal_met'] else 'NOT met'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
