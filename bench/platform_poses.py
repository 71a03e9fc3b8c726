"""Benchmark of the moving-platform poses (analysis/reconstruct/platform.py) on the accuracy
benchmark's simulated rows, against the simulator's true camera poses.

What blurs a fused row is how far apart two frames' poses put the same ground point: for every
frame k, the point on the ground under its camera is carried to frame k + ``--apart`` once by the
estimated and once by the true poses, and the distance between the two is the relative pose error.
Side by side, from the same run and the same streams:

- ours: ``PoseSmoothing()`` (the platform's reference point under the prism over 1.5 s, the heading
  over 1 s, roll / pitch over 0.3 s);
- the prism track smoothed over 0.45 s with every attitude angle over 0.3 s (our poses before the
  reference point and the heading got their own windows);
- the raw streams interpolated (``ReconstructParams(pose_smoothing=None)``): the physical floor is
  the total station's own noise (2 mm per sample in the simulator, SPS930 class).

Stores come from ``bench/accuracy.py --work W`` (``W/sim/<row case>/row/session.zarr``) and are
simulated into W when missing (6 min for the three on this machine).

    .venv/bin/python bench/platform_poses.py [--work W] [--apart 20] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import accuracy  # noqa: E402  (the benchmark's row cases and their simulator specs)

from phenorig.analysis.reconstruct import platform as plat  # noqa: E402
from phenorig.analysis.reconstruct.pipeline import ReconstructParams, _platform_poses  # noqa: E402
from phenorig.analysis.store_io import Session, open_session  # noqa: E402
from phenorig.sim.writers import write_session_store  # noqa: E402

#: the variants, ours first
VARIANTS: dict[str, plat.PoseSmoothing | None] = {
    "ours": plat.PoseSmoothing(),
    "prism 0.45 s (before)": plat.PoseSmoothing(yaw_window_s=0.0, reference_window_s=0.0),
    "raw streams": None,
}


def _store(case: dict[str, Any], work: Path) -> Path:
    sim_dir = work / "sim" / accuracy._tag(case)
    if not (sim_dir / "manifest.json").exists():
        print(f"  simulating {accuracy._tag(case)} into {sim_dir} ...", file=sys.stderr)
        write_session_store(accuracy._spec(case, 36, (640, 480), frame=True), sim_dir, workers=1)
    return next(sim_dir.glob("**/session.zarr"))


def _true_poses(sess: Session) -> np.ndarray:
    """The depth camera's true poses per frame (the simulator's ``sim_truth`` stream attributes)."""
    truth = sess.reader.stream(f"cameras/{sess.camera}").attrs.get("sim_truth") or {}
    if "cam2row" not in truth:
        msg = f"{sess.path}: no sim_truth.cam2row in the camera stream's attributes; this benchmark needs a simulator store"
        raise SystemExit(msg)
    return np.asarray(truth["cam2row"], dtype=np.float64).reshape(-1, 4, 4)


def relative_errors(est: dict[int, np.ndarray], true: np.ndarray, apart: int, depth_m: float) -> np.ndarray:
    """Per frame pair (k, k + apart): distance (m) between the ground point under camera k carried by
    the estimated and by the true relative pose (both depth-camera poses)."""
    p = np.array([0.0, 0.0, depth_m, 1.0])
    out = []
    for k in range(len(true) - apart):
        if k in est and k + apart in est:
            a = np.linalg.inv(est[k + apart]) @ est[k] @ p
            b = np.linalg.inv(true[k + apart]) @ true[k] @ p
            out.append(float(np.linalg.norm((a - b)[:3])))
    return np.asarray(out)


def measure(store: Path, apart: int) -> dict[str, Any]:
    sess = open_session(store)
    true = _true_poses(sess)
    # the ground (z = 0) along the optical axis: the camera's height over the axis' downward slope
    depth = float(np.median([t[2, 3] / max(-t[2, 2], 1e-6) for t in true]))
    out: dict[str, Any] = {"frames": len(true)}
    for name, smoothing in VARIANTS.items():
        # every frame: a selection step far below the 1 cm the platform travels per frame
        params = replace(ReconstructParams(), platform_step_m=1e-4, pose_smoothing=smoothing)
        ks, poses, _ = _platform_poses(sess, params, {})
        est = {int(k): p @ sess.model.depth_to_color for k, p in zip(ks, poses, strict=True)}
        e = relative_errors(est, true, apart, depth)
        out[name] = {"pairs": len(e), "median_mm": float(np.median(e) * 1e3), "p90_mm": float(np.percentile(e, 90) * 1e3)}
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=None, help="bench/accuracy.py's work directory (its simulated rows are reused)")
    ap.add_argument("--apart", type=int, default=20, help="frames between the two poses compared (1 cm of travel per frame)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    work = Path(a.work) if a.work else Path(tempfile.mkdtemp(prefix="phenorig-poses-"))
    results = {}
    for case in accuracy.cases(0, 0, 10, ("d435i", "kinect_v2"), 10, 10):
        results[accuracy._group_of({"case": case})] = measure(_store(case, work), a.apart)
    if a.json:
        print(json.dumps({"apart_frames": a.apart, "rows": results}, indent=1))
        return 0
    names = list(VARIANTS)
    print(f"relative pose error, frames {a.apart} apart (median mm, p90 in brackets); ratio = ours / the other")
    print(f"  {'row':28s}" + "".join(f"{n:>25s}" for n in names) + "   ours/before  ours/raw")
    for group, r in results.items():
        cells = "".join(f"{r[n]['median_mm']:>17.2f} ({r[n]['p90_mm']:5.2f})" for n in names)
        ratios = [r["ours"]["median_mm"] / r[n]["median_mm"] for n in names[1:]]
        print(f"  {group:28s}{cells}   {ratios[0]:11.2f}  {ratios[1]:8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
