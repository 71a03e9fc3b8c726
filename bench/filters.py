"""Benchmark of seed 000's pre-processing tables on simulated maize (ISSUE 7 deliverable 7).

Table 1 (simplification): six maize plants of 3 to 8 leaves (the paper's stages), sampled on the
noise-free mesh at the paper's raw point counts (10,256 ... 43,957), simplified with
``curvature_adaptive_simplify`` (seed 000 §2.4.1). Reported: rate = (P - P_i) / P (the paper's
~25 %) and the shape kept: the distance from every raw point to the nearest kept point (mean and
95th percentile, mm) against uniform random decimation to the same count (the reference, same run).

Table 2 (denoising): the same plants with Gaussian noise along the surface normals (sigma 1 mm,
FastSCAN-class), denoised with ``bilateral_denoise`` (seed 000 §2.4.2) and with the paper's
baseline ``laplacian_smooth``. Error = distance of every point from where it belongs on the
noise-free surface, max and mean (mm), as in Table 2 (15.57 / 1.57 mm vs 19.74 / 2.54 mm).

    .venv/bin/python bench/filters.py [--json] [--sigma-mm 1.0]
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from phenorig.analysis.filters import bilateral_denoise, curvature_adaptive_simplify, laplacian_smooth

RAW_COUNTS = (10256, 19587, 26120, 30015, 39542, 43957)  # seed 000 Table 1, 3 to 8 leaves
PAPER_RATES = (27.8, 25.9, 24.0, 23.3, 25.3, 27.1)


def plant_points(leaves: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """n points uniformly on a simulated maize plant's mesh, and their normals."""
    from phenorig.sim.plants import build_plant, plant_rng
    from phenorig.sim.spec import PlantSpec

    model = build_plant(PlantSpec(id=f"m{leaves}", species="maize", leaves=leaves), plant_rng(seed, leaves))
    mesh = model.mesh()
    o3d.utility.random.seed(seed)
    pc = mesh.sample_points_uniformly(number_of_points=n, use_triangle_normal=True)
    return np.asarray(pc.points), np.asarray(pc.normals)


def cloud(p: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))


def coverage_mm(raw: np.ndarray, kept: np.ndarray) -> tuple[float, float]:
    d, _ = cKDTree(kept).query(raw, workers=-1)
    return float(d.mean() * 1e3), float(np.quantile(d, 0.95) * 1e3)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--sigma-mm", type=float, default=1.0)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    t1, t2 = [], []
    for (leaves, n), paper in zip(zip(range(3, 9), RAW_COUNTS, strict=True), PAPER_RATES, strict=True):
        pts, nrm = plant_points(leaves, n, args.seed)
        t0 = time.perf_counter()
        kept = np.asarray(curvature_adaptive_simplify(cloud(pts)).points)
        secs = time.perf_counter() - t0
        rate = 100.0 * (n - len(kept)) / n
        rand = pts[rng.choice(n, len(kept), replace=False)]
        ours_cov, ref_cov = coverage_mm(pts, kept), coverage_mm(pts, rand)
        t1.append({"leaves": leaves, "raw": n, "kept": len(kept), "rate_pct": rate, "paper_rate_pct": paper,
                   "coverage_mean_mm": ours_cov[0], "coverage_p95_mm": ours_cov[1],
                   "random_coverage_mean_mm": ref_cov[0], "random_coverage_p95_mm": ref_cov[1], "seconds": secs})
        noisy = pts + nrm * rng.normal(0, args.sigma_mm * 1e-3, (n, 1))
        errs = {}
        for name, fn in (("noisy", None), ("bilateral", bilateral_denoise), ("laplace", laplacian_smooth)):
            out = noisy if fn is None else np.asarray(fn(cloud(noisy)).points)
            e = np.linalg.norm(out - pts, axis=1) * 1e3
            errs[name] = (float(e.max()), float(e.mean()))
        t2.append({"leaves": leaves, "points": n, **{f"{k}_max_mm": v[0] for k, v in errs.items()},
                   **{f"{k}_mean_mm": v[1] for k, v in errs.items()}})
    med = {k: float(np.median([r[k] for r in t1])) for k in ("rate_pct", "coverage_mean_mm", "random_coverage_mean_mm", "coverage_p95_mm", "random_coverage_p95_mm")}
    med2 = {k: float(np.median([r[k] for r in t2])) for k in t2[0] if k.endswith("_mm")}
    print("seed 000 Table 1 (simplification), per plant: leaves raw -> kept, rate % (paper %)")
    for r in t1:
        print(f"  {r['leaves']} leaves: {r['raw']} -> {r['kept']}, {r['rate_pct']:.1f} % ({r['paper_rate_pct']} %), "
              f"coverage mean/p95 {r['coverage_mean_mm']:.2f}/{r['coverage_p95_mm']:.2f} mm vs random {r['random_coverage_mean_mm']:.2f}/{r['random_coverage_p95_mm']:.2f} mm")
    print(f"median: rate {med['rate_pct']:.1f} % (paper ~25 %); shape error p95 {med['coverage_p95_mm']:.2f} mm vs random decimation "
          f"{med['random_coverage_p95_mm']:.2f} mm, ratio {med['coverage_p95_mm'] / med['random_coverage_p95_mm']:.2f}")
    print(f"seed 000 Table 2 (denoising, sigma {args.sigma_mm} mm), medians over plants, max / mean error mm:")
    print(f"  noisy input {med2['noisy_max_mm']:.2f} / {med2['noisy_mean_mm']:.2f}")
    print(f"  bilateral   {med2['bilateral_max_mm']:.2f} / {med2['bilateral_mean_mm']:.2f}   (paper 15.57 / 1.57)")
    print(f"  laplace     {med2['laplace_max_mm']:.2f} / {med2['laplace_mean_mm']:.2f}   (paper 19.74 / 2.54)")
    print(f"  ratio bilateral / laplace: max {med2['bilateral_max_mm'] / med2['laplace_max_mm']:.2f}, "
          f"mean {med2['bilateral_mean_mm'] / med2['laplace_mean_mm']:.2f} (paper 0.79 / 0.62)")
    if args.json:
        print(json.dumps({"table1": t1, "table1_median": med, "table2": t2, "table2_median": med2}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
