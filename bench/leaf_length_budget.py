"""Where a row's leaf length error comes from: base, tip and path, per leaf against the true midrib.

``bench/accuracy.py`` reports leaf length MAPE; this splits each matched leaf's error into the three
things a midrib length can get wrong, measured along the simulator's own midrib:

* **base miss**: the true midrib's arc length before the station nearest our midrib's base (the
  first millimetres of the blade that hug the stem are labelled stem; segment.organs._insertion_z),
* **tip miss**: the true arc length past the station nearest our tip (the tapered tip's sparse
  points the outlier filters and the 2 mm voxel grid leave out),
* **path excess**: our polyline's arc length less the true arc between those two stations (the
  geodesic bins' centroids zig-zag with the noise; the stem extension's straight segments).

Our length less the true length = path excess - base miss - tip miss. Leaves are grouped as small
(under ``--small-mm``), older and the plant's youngest (extended down its sheath:
traits.leaf.extend_down_stem); medians and MAPE per group. Leaves are paired with the true leaf
whose tip is nearest theirs, each true leaf once, in our bottom-up order (accuracy.py's Hungarian
pairing can pair a few leaves differently, so its MAPE differs a little).

A fused row cloud is in the total station's frame, so one rigid ICP of all the true meshes onto it
(from the row split's per-plant offsets) puts every true midrib within a millimetre or two of its
leaf. A turntable plant's cloud stands on the same soil and axis as its truth up to a turn about
the axis, found by ICP from every 15 deg (maize only: a beet blade's length starts at its petiole).
The models are rebuilt by the simulator from the store's manifest (``sim.writers.simulate_row``,
``simulate_turntable``), so the cached simulations of an earlier ``accuracy.py --mode stores`` run
serve as they are.

    .venv/bin/python bench/leaf_length_budget.py --work W [--group row-2sided|row|row-overlap|turntable-d435i|turntable-kinect_v2] [--seed-offset K] [--per-leaf]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))
import accuracy  # noqa: E402  (the benchmark's case plan, tags and readers)

GROUPS = ("row", "row-overlap", "row-2sided", "turntable-d435i", "turntable-kinect_v2")


def _truth_samples(models: list[Any], plant2row: list[np.ndarray], n: int = 20_000) -> np.ndarray:
    """The true leaf and stem surfaces of every plant, each moved by its transform (for the ICP)."""
    from phenorig.sim.plants.model import sample_triangles

    out = []
    for i, (m, T) in enumerate(zip(models, plant2row, strict=True)):
        keep = m.labels >= 1
        s, _ = sample_triangles(m.vertices, m.triangles[keep], n, np.random.default_rng(i))
        out.append(s @ T[:3, :3].T + T[:3, 3])
    return np.vstack(out)


def align_row(cloud: np.ndarray, split: Any, truth: np.ndarray, per_plant: list[np.ndarray]) -> np.ndarray:
    """4x4 taking the row frame of the truth onto the fused cloud: the median of the row split's
    per-plant offsets, then point-to-point ICP at 20, 8 and 4 mm (a start off by one plant locks
    the ICP onto the neighbour; the split's offsets are within a few mm)."""
    import open3d as o3d

    T = np.eye(4)
    T[:2, 3] = np.median([np.median(cloud[r.mask][:, :2], 0) - np.median(t[:, :2], 0) for r, t in zip(split.plants, per_plant, strict=True)], 0)
    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(truth))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud))
    for d in (0.02, 0.008, 0.004):
        T = o3d.pipelines.registration.registration_icp(src, dst, d, T).transformation
    return np.asarray(T)


def budget(ours: np.ndarray, ours_length: float, true_midrib: np.ndarray, step_m: float = 2e-4) -> dict[str, float]:
    """Base miss, tip miss and path excess (metres) of our midrib polyline against the true one
    (module doc). The true midrib is resampled every ``step_m`` so a station's arc length is known
    to that; ``ours_length`` is the reported length (the polyline's arc, petiole rules aside)."""
    seg = np.linalg.norm(np.diff(true_midrib, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    q = np.arange(0.0, s[-1], step_m)
    dense = np.stack([np.interp(q, s, true_midrib[:, k]) for k in range(3)], -1)
    d, j = cKDTree(dense).query(ours[[0, -1]])
    s0, s1 = float(q[j[0]]), float(q[j[1]])
    return {"true_m": float(s[-1]), "ours_m": float(ours_length), "base_miss_m": s0, "tip_miss_m": float(s[-1] - s1),
            "path_excess_m": float(ours_length - (s1 - s0)), "base_off_m": float(d[0]), "tip_off_m": float(d[1])}


def _case_inputs(case: dict[str, Any], work: Path) -> tuple[Path, Path, Any]:
    """A case's simulation folder, its fused ``organs.ply`` and its spec (from the manifest), or an
    error naming the run that makes them."""
    from phenorig.sim.spec import parse_spec

    tag = accuracy._tag(case)
    sim_dir = work / "sim" / tag
    ply = next((work / "out" / tag).glob("*/organs.ply"), None)
    if ply is None or not (sim_dir / "manifest.json").exists():
        msg = f"{work}: no fused cloud or manifest for {tag}; run bench/accuracy.py --mode stores --work {work} with this plan first"
        raise SystemExit(msg)
    raw = json.loads((sim_dir / "manifest.json").read_text())["spec"]
    if raw["rig"].get("sensor") == "kinect_v2":  # manifests written before SimSpec.to_dict dropped the Kinect's fixed resolution
        raw["rig"].pop("resolution", None)
    return sim_dir, ply, parse_spec(raw)


def row_budgets(case: dict[str, Any], work: Path) -> list[dict[str, Any]]:
    """Every matched leaf of one row case (clouds mode on the case's fused ``organs.ply``)."""
    from phenorig.analysis.segment.row import split_row
    from phenorig.analysis.session import AnalyzeParams, measure_row
    from phenorig.analysis.traits.plant import PlantParams
    from phenorig.sim.writers import simulate_row

    sim_dir, ply, spec = _case_inputs(case, work)
    models = simulate_row(spec).models
    ids = [p.id for p in spec.plants]
    plant2row = [np.asarray(json.loads((sim_dir / pid / "truth.json").read_text())["transforms"]["plant2row"], float) for pid in ids]
    cloud = accuracy._read_ply_xyz(ply)
    prov = json.loads((ply.parent / "traits.provenance.json").read_text())
    poses = np.asarray(prov.get("reconstruction", {}).get("view_poses_cam2plant") or [], float)
    split, plants = measure_row(cloud, split_row(cloud, ids, view_poses=poses), poses, AnalyzeParams(plant=PlantParams(species=case["species"])))
    n = 20_000
    truth = _truth_samples(models, plant2row, n)
    T = align_row(cloud, split, truth, [truth[i * n:(i + 1) * n] for i in range(len(ids))])
    out = []
    for rp, p in zip(split.plants, plants, strict=True):
        i = ids.index(rp.plant_id)
        out.extend(_leaf_budgets(rp.plant_id, p.leaves, models[i], T @ plant2row[i]))
    return out


def _leaf_budgets(plant_id: str, leaves: list[Any], model: Any, plant2cloud: np.ndarray) -> list[dict[str, Any]]:
    """Our leaves paired with the true leaf whose tip is nearest theirs (each true leaf once, in
    our bottom-up order), and each pair's budget; ``plant2cloud`` takes the model into the cloud's frame."""
    M, t = plant2cloud[:3, :3], plant2cloud[:3, 3]
    true_leaves = [(g.leaf_index, g.midrib @ M.T + t) for g in model.leaves]
    youngest = max(k for k, _ in true_leaves)
    taken: set[int] = set()
    out = []
    for lf in leaves:
        cand = [(np.linalg.norm(lf.tip - mid[-1]), k, mid) for k, mid in true_leaves if k not in taken]
        if not cand:
            break
        _, k, mid = min(cand, key=lambda c: c[0])
        taken.add(k)
        out.append({"plant_id": plant_id, "leaf": k, "youngest": k == youngest, **budget(lf.midrib, lf.length_m, mid)})
    return out


def align_turntable(cloud: np.ndarray, truth: np.ndarray, step_deg: float = 15.0) -> np.ndarray:
    """4x4 taking the plant frame of the truth onto a turntable plant's fused cloud. Both stand on
    z = 0 with the stem on the z axis, up to a turn about it (the reconstruction's first view sets
    the azimuth): ICP at 15 mm from every ``step_deg`` turn, the best fit refined at 6 and 3 mm."""
    import open3d as o3d

    src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(truth))
    dst = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud))
    best = None
    for a in np.radians(np.arange(0.0, 360.0, step_deg)):
        T = np.eye(4)
        T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        r = o3d.pipelines.registration.registration_icp(src, dst, 0.015, T)
        if best is None or (r.fitness, -r.inlier_rmse) > (best.fitness, -best.inlier_rmse):
            best = r
    T = best.transformation
    for d in (0.006, 0.003):
        T = o3d.pipelines.registration.registration_icp(src, dst, d, T).transformation
    return np.asarray(T)


def turntable_budgets(case: dict[str, Any], work: Path) -> list[dict[str, Any]]:
    """Every matched leaf of one turntable case (clouds mode on its fused ``organs.ply``)."""
    from phenorig.analysis.traits.plant import PlantParams, measure_plant
    from phenorig.sim.writers import simulate_turntable

    _, ply, spec = _case_inputs(case, work)
    model = simulate_turntable(spec, 0).model
    cloud = accuracy._read_ply_xyz(ply)
    p = measure_plant(cloud, PlantParams(species=case["species"]), plant_id=ply.parent.name)
    truth = _truth_samples([model], [np.eye(4)])
    return _leaf_budgets(ply.parent.name, p.leaves, model, align_turntable(cloud, truth))


def summarise(rows: list[dict[str, Any]], small_m: float) -> list[dict[str, Any]]:
    classes = [("small", lambda r: r["true_m"] < small_m), ("older", lambda r: r["true_m"] >= small_m and not r["youngest"]),
               ("youngest", lambda r: r["true_m"] >= small_m and r["youngest"])]
    out = []
    for name, f in classes:
        sel = [r for r in rows if f(r)]
        if not sel:
            continue
        err = np.array([r["ours_m"] / r["true_m"] - 1 for r in sel]) * 100
        med = {k: float(np.median([r[k] for r in sel]) * 1e3) for k in ("base_miss_m", "tip_miss_m", "path_excess_m")}
        out.append({"class": name, "n": len(sel), **{k[:-2] + "_mm": v for k, v in med.items()},
                    "bias_pct": float(np.median(err)), "mape_pct": float(np.mean(np.abs(err)))})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", required=True, type=Path, help="the --work of an earlier accuracy.py --mode stores run")
    ap.add_argument("--group", default="row-2sided", choices=GROUPS)
    ap.add_argument("--seed-offset", type=int, default=0, help="as given to accuracy.py")
    ap.add_argument("--row-plants", type=int, default=10)
    ap.add_argument("--maize", type=int, default=20, help="turntable groups: the maize plants of the accuracy.py plan")
    ap.add_argument("--small-mm", type=float, default=90.0, help="leaves shorter than this are 'small' (the lowest leaves)")
    ap.add_argument("--per-leaf", action="store_true")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    n = a.row_plants
    if a.group.startswith("turntable-"):
        plan = accuracy.cases(a.maize, 0, 0, (a.group.split("-", 1)[1],), 0, 0, a.seed_offset)
        rows = [r for case in plan for r in turntable_budgets(case, a.work)]
    else:
        plan = accuracy.cases(0, 0, n if a.group == "row" else 0, ("d435i", "kinect_v2"), n if a.group == "row-overlap" else 0,
                              n if a.group == "row-2sided" else 0, a.seed_offset)
        rows = [r for case in plan for r in row_budgets(case, a.work)]
    summary = summarise(rows, a.small_mm / 1000.0)
    if a.json:
        print(json.dumps({"group": a.group, "seed_offset": a.seed_offset, "summary": summary, **({"leaves": rows} if a.per_leaf else {})}, indent=1))
        return 0
    if a.per_leaf:
        for r in rows:
            print(f"  {r['plant_id']:9s} leaf {r['leaf']}  true {r['true_m'] * 1e3:5.1f} mm  ours {r['ours_m'] * 1e3:5.1f} mm ({(r['ours_m'] / r['true_m'] - 1) * 100:+5.1f} %)"
                  f"  base miss {r['base_miss_m'] * 1e3:5.1f}  tip miss {r['tip_miss_m'] * 1e3:5.1f}  path excess {r['path_excess_m'] * 1e3:+5.1f} mm"
                  f"  (ends {r['base_off_m'] * 1e3:.1f} / {r['tip_off_m'] * 1e3:.1f} mm off the true midrib)")
    print(f"[{a.group}, seed offset {a.seed_offset}] leaf length error = path excess - base miss - tip miss (medians, mm)")
    print(f"  {'class':9s} {'n':>3s} {'base miss':>10s} {'tip miss':>9s} {'path excess':>12s} {'median err':>11s} {'MAPE':>7s}")
    for s in summary:
        print(f"  {s['class']:9s} {s['n']:3d} {s['base_miss_mm']:10.1f} {s['tip_miss_mm']:9.1f} {s['path_excess_mm']:+12.1f} {s['bias_pct']:+10.1f}% {s['mape_pct']:6.2f}%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
