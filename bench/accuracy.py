"""Accuracy benchmark of segmentation + traits against the simulator's ground truth (issue 8, 5).

Two modes:

* ``--mode stores`` (the issue's end-to-end run): every case is simulated into a session store
  (``phenorig.sim.writers.write_session_store``: rendering through the D435i / Kinect v2 models),
  analysed by ``phenorig.analysis.session.analyze_session`` (reconstruction + segmentation + traits)
  and compared with the ``truth.json`` written next to the store. Slow: ~2-3 min per session here.
* ``--mode clouds``: re-measures the fused clouds (``organs.ply``) that an earlier ``--mode stores``
  run left in ``--work``, against the same truth (rows are split into plants again first, and
  each row plant gets ``segment.row.row_plant_params`` from the views the stores run recorded in
  ``traits.provenance.json``, as ``phenorig analyze`` does): segmentation + traits only, for fast
  iteration on
  the trait estimators (``--leaf-area strip|poisson|mls`` picks the leaf area method).
* ``--mode mesh``: the same plants, but the cloud is sampled directly from the plant mesh with
  Gaussian noise of the fused cloud's size (``--noise-mm``); isolates segmentation + traits from
  rendering and reconstruction. ~5 s per plant.

Cases (defaults = the issue's minimum): ``--maize 20`` plants of 3-10 leaves and ``--beets 5`` sugar
beets, each on the turntable with the D435i and with the Kinect v2, and a row of ``--row 10`` maize
seedlings of 3-5 leaves at 0.13 m (D435i 1.1 m above the ground looking down, 0.3 m/s: seed 003's
platform over the seedling rows both row papers measured — seed 003 drove over potted seedlings
and says its top-down method "is mainly applicable to crop seedlings" (§4), seed 004 §2.2 over V1-V4
maize at 0.13 m). ``--row-overlap 10`` adds the older, harder row of 3-8 leaf maize at the same
0.13 m (canopies up to 0.56 m wide, neighbours' leaves crossing over each other), reported
separately as ``row-overlap/...``: a stress case beyond both papers' conditions. ``--row-sides 10``
adds the seedling row's own plants (same seed) scanned as seed 004 did: a Kinect v2 0.94 m up, 45
deg down, on the side of a platform that drives the row there and back so the camera sees it from
both sides, the two passes merged in the total station's frame (``row-2sided/...``): what a
top-down pass cannot see under the neighbours' leaves. noise_scale 1. ``--seed-offset K`` runs the
same plan on other plants (every simulator seed + K): a held-out check that a change tuned on the
default seeds holds elsewhere.
Turntable cameras are raised for plants taller than the default mount frames (``_framing_height``),
as an operator would; the analysis reports a cut-off plant as ``partial`` (reconstruct/framing.py).

Per trait: n, R^2, RMSE, MAPE, our MAPE beside the best seed figure and the issue's goal; leaf
count: exact-match rate. Leaves are matched to the truth leaves by tip position (Hungarian, in 3D
after turning a reconstructed cloud's tips about the stem axis by the best angle), so a missed or
split leaf does not shift every other leaf, and a leaf's own measurement never decides its pair. ``--json`` prints one JSON document instead.
``--plots DIR`` writes the estimates against the truth as figures (:func:`write_plots`).
Under each row group two ceilings from the simulator (``phenorig.sim.visibility``, cached in the
case's ``visibility.json``): the share of the true leaf area the pass could see at all (occlusion)
and the share its depth frames recorded (the sensor's invalid pixels too), each with the total leaf
area and area-per-leaf MAPE of an estimate that measured exactly that: the physical limit beside
our figure. The leaf count there adds the plants with a leaf recorded under half, or in fewer than
``FEW_PIXELS`` depth pixels, with the exact share on the others, and the true leaves matched per
bin of the depth pixels their pass recorded (the analysis' detection floor).

    .venv/bin/python bench/accuracy.py --mode mesh
    .venv/bin/python bench/accuracy.py --mode stores --work /tmp/phenorig-acc --jobs 2 --plots /tmp/phenorig-acc/plots
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

PLANT_TRAITS = ("height_m", "stem_diameter_m", "stem_height_m", "canopy_breadth_m", "max_canopy_area_m2",
                "convex_hull_volume_m3", "projected_area_m2", "total_leaf_area_m2", "mean_leaf_inclination_deg")
LEAF_TRAITS = ("length_m", "max_width_m", "area_m2", "inclination_deg", "azimuth_deg")
# (goal MAPE %, goal R^2, best seed figure as printed in the issue)
GOALS: dict[str, tuple[float | None, float | None, str]] = {
    "height_m": (2.0, 0.99, "RMSE 8.61 mm, R^2 0.991, 4.93 % rel. error (001)"),
    "stem_diameter_m": (8.0, None, "R^2 0.8907 (000)"),
    "leaf_count": (None, None, "'similar to the real plants' (001)"),
    "length_m": (4.0, None, "4.32 % mean relative error (001)"),
    "max_width_m": (6.0, None, "4.06 % (001)"),
    "area_m2": (6.0, None, "10.51 % (001, L x W proxy)"),
    "total_leaf_area_m2": (5.0, None, "7.8 % MAPE (004)"),
    "projected_area_m2": (3.0, None, "R^2 0.96-0.99 (003)"),
    "convex_hull_volume_m3": (3.0, None, "R^2 0.96-0.99 (003)"),
    "canopy_breadth_m": (3.0, None, "R^2 0.9562 (000)"),
}
SEED_MAPE = {"height_m": 4.93, "length_m": 4.32, "max_width_m": 4.06, "area_m2": 10.51, "total_leaf_area_m2": 7.8}


#: seed 004 §2.1-2.2: a Kinect v2 at 0.94 m, 45 deg down, on the side of a platform that scans the
#: row from both sides (there and back, merged in the total station's frame)
TWO_SIDED_RIG = {"height_m": 0.94, "tilt_deg": 45.0, "distance_m": 0.6, "passes": 2}


def cases(n_maize: int, n_beets: int, n_row: int, sensors: tuple[str, ...], n_row_overlap: int = 0,
          n_row_sides: int = 0, seed_offset: int = 0) -> list[dict[str, Any]]:
    """The benchmark plan: turntable plants across growth stages per sensor, plus the rows (module doc).

    ``seed_offset`` moves every simulator seed by that much: the same growth stages and rigs on
    plants no setting was tuned on (``--seed-offset 20``: turntable maize from seed 120, the rows at
    320/321), to check that a change's gain is not the benchmark plants' own."""
    out = []
    k = int(seed_offset)
    for sensor in sensors:
        for i in range(n_maize):
            out.append({"rig": "turntable", "sensor": sensor, "species": "maize", "leaves": 3 + i % 8, "seed": 100 + i + k})
        for i in range(n_beets):
            out.append({"rig": "turntable", "sensor": sensor, "species": "sugar_beet", "leaves": 6 + 2 * i, "seed": 200 + i + k})
    if n_row:  # seedlings (seed 003 §4, seed 004 §2.2 V1-V4): 3-5 leaves
        out.append({"rig": "row", "sensor": "d435i", "species": "maize", "leaves": [3 + i % 3 for i in range(n_row)], "seed": 301 + k})
    if n_row_overlap:  # 3-8 leaves at the same spacing: interpenetrating canopies
        out.append({"rig": "row", "sensor": "d435i", "species": "maize", "leaves": [3 + i % 6 for i in range(n_row_overlap)], "seed": 300 + k,
                    "group": "row-overlap"})
    if n_row_sides:  # the seedling row's plants (same seed: same plants, same placement) seen from both sides
        out.append({"rig": "row", "sensor": "kinect_v2", "species": "maize", "leaves": [3 + i % 3 for i in range(n_row_sides)], "seed": 301 + k,
                    "group": "row-2sided", "rig_extra": TWO_SIDED_RIG})
    return out


def _spec(case: dict[str, Any], views: int, resolution: tuple[int, int] | None = None, frame: bool = False) -> Any:
    from phenorig.sim.spec import parse_spec

    leaves = case["leaves"] if isinstance(case["leaves"], list) else [case["leaves"]]
    prefix = "R" if case["rig"] == "row" else ("M" if case["species"] == "maize" else "B")
    plants = [{"id": f"{prefix}{case['seed']}_{k}", "species": case["species"], "leaves": n} for k, n in enumerate(leaves)]
    rig: dict[str, Any] = {"kind": case["rig"], "sensor": case["sensor"], "seed": case["seed"], "noise_scale": 1.0}
    if case["rig"] != "row":
        rig["views"] = views
    rig.update(case.get("rig_extra", {}))
    if resolution and case["sensor"] == "d435i":
        rig["resolution"] = list(resolution)
    spec = parse_spec({"rig": rig, "plants": plants, "session": {"campaign": "accuracy"}})
    if frame and case["rig"] != "row":  # frame the plant as its operator would: the whole plant in view
        height = _framing_height(spec)
        if height > spec.rig.height_m:
            rig["height_m"] = round(height, 3)
            spec = parse_spec({"rig": rig, "plants": plants, "session": {"campaign": "accuracy"}})
    return spec


def _framing_height(spec: Any, margin_m: float = 0.03, reach_m: float = 0.15) -> float:
    """Camera height above the soil that keeps the plant's top inside the colour image at the rig's
    distance and tilt: the top image row looks ``atan(ppy / fy) - tilt`` above the horizontal, and
    the top may stand ``reach_m`` beyond the axis. The sim's default mount (0.5 m, 25 deg down) cuts
    the D435i's narrow colour view (42 deg) at ~0.45 m, which the analysis reports as a framing
    problem (analysis/reconstruct/framing.py); the benchmark measures the analysis, so it frames
    taller plants the way an operator would."""
    from phenorig.sim.sensors import make_sensor
    from phenorig.sim.truth import compute_truth
    from phenorig.sim.writers import simulate_turntable

    rig = spec.rig
    top = compute_truth(simulate_turntable(spec, 0).model)["height_m"]
    c = make_sensor(rig).calibration.color
    up = np.arctan2(c.ppy, c.fy) - np.radians(rig.tilt_deg)  # elevation of the top image row
    return float(top + margin_m - (rig.distance_m + reach_m) * np.tan(up))


def _tag(case: dict[str, Any]) -> str:
    """A case's directory name under ``WORK/sim`` and ``WORK/out``."""
    return f"{case['rig']}_{case['sensor']}_{case['species']}_{case['seed']}"


def _analyze_params(stray_leaves: bool, **kw: Any) -> Any:
    """``AnalyzeParams`` with ``stray_leaves`` on (the default) or off (``--no-stray-leaves``)."""
    from phenorig.analysis.segment.row import StrayLeafParams
    from phenorig.analysis.session import AnalyzeParams

    return AnalyzeParams(stray_leaves=StrayLeafParams() if stray_leaves else None, **kw)


def _run_case_stores(case: dict[str, Any], work: str, views: int, resolution: tuple[int, int] | None = None,
                     stray_leaves: bool = True) -> dict[str, Any]:
    from phenorig.analysis.session import analyze_session
    from phenorig.sim.writers import write_session_store

    spec = _spec(case, views, resolution, frame=True)
    tag = _tag(case)
    sim_dir = Path(work) / "sim" / tag
    t0 = time.perf_counter()
    if not (sim_dir / "manifest.json").exists():
        if sim_dir.exists():  # an interrupted earlier run: the simulator never overwrites
            import shutil

            shutil.rmtree(sim_dir)
        write_session_store(spec, sim_dir, workers=1)
    t_sim = time.perf_counter() - t0
    stores = sorted(sim_dir.glob("**/session.zarr"))
    vis = _row_visibility(sim_dir) if case["rig"] == "row" else {}
    rows = []
    t1 = time.perf_counter()
    for store in stores:
        res = analyze_session(store, Path(work) / "out" / tag / store.parent.name, _analyze_params(stray_leaves, species=case["species"]))
        for p in res.plants:
            tf = sim_dir / p.plant_id / "truth.json"
            truth = json.loads(tf.read_text()) if tf.exists() else None
            axis = np.array([*p.segmentation.stem.centre_xy, 0.0]) if p.segmentation is not None else np.zeros(3)
            rows.append(_compare(case, p, truth, axis, invariant=True, visibility=vis.get(p.plant_id)))
        if not res.plants:
            rows.append({"case": case, "status": res.status, "truth": None})
    return {"case": case, "rows": rows, "t_sim_s": t_sim, "t_analyze_s": time.perf_counter() - t1}


def _row_visibility(sim_dir: Path) -> dict[str, dict[str, Any]]:
    """Per plant of a simulated row, the share of its blades the pass could see at all and the share
    its depth frames recorded (``phenorig.sim.visibility.row_visibility`` on the spec and store the
    simulator wrote), cached in ``visibility.json`` beside the store; {} when the manifest is missing."""
    from dataclasses import asdict

    from phenorig.sim.spec import parse_spec
    from phenorig.sim.visibility import VisibilityParams, row_visibility

    params = VisibilityParams()
    cache = sim_dir / "visibility.json"
    if cache.exists():
        doc = json.loads(cache.read_text())
        fresh = all("recorded_pixels" in lf for v in doc.get("plants", {}).values() for lf in v["leaves"])
        if doc.get("params") == asdict(params) and fresh:  # else written with other settings, or before the pixel counts: recompute
            return {pid: {**v, "frame_step": params.frame_step} for pid, v in doc["plants"].items()}
    manifest = sim_dir / "manifest.json"
    if not manifest.exists():
        return {}
    d = json.loads(manifest.read_text())["spec"]
    if d["rig"].get("sensor") == "kinect_v2":  # manifests written before SimSpec.to_dict dropped its fixed mode
        d["rig"].pop("resolution", None)
    stores = sorted(sim_dir.glob("**/session.zarr"))
    vis = {v.plant_id: v.to_dict() for v in row_visibility(parse_spec(d), params, store=stores[0] if len(stores) == 1 else None)}
    cache.write_text(json.dumps({"params": asdict(params), "plants": vis}, indent=1))
    return {pid: {**v, "frame_step": params.frame_step} for pid, v in vis.items()}


def _read_ply_xyz(path: Path) -> np.ndarray:
    """x, y, z of the binary PLY that ``analyze_session`` writes (organs.ply)."""
    raw = path.read_bytes()
    end = raw.index(b"end_header\n") + len(b"end_header\n")
    header = raw[:end].decode("ascii").splitlines()
    n = int(next(h for h in header if h.startswith("element vertex")).split()[-1])
    types = {"float": "<f4", "uchar": "u1", "int": "<i4", "double": "<f8"}
    dt = [(h.split()[2], types[h.split()[1]]) for h in header if h.startswith("property")]
    rec = np.frombuffer(raw[end:], dtype=dt, count=n)
    return np.column_stack([rec["x"], rec["y"], rec["z"]]).astype(np.float64)


def _run_case_clouds(case: dict[str, Any], work: str, leaf_area: str | None, margin_mm: dict[str, float] | None = None,
                     stray_leaves: bool = True) -> dict[str, Any]:
    from phenorig.analysis.traits.plant import PlantParams, measure_plant

    tag = _tag(case)
    sim_dir = Path(work) / "sim" / tag
    params = replace(PlantParams(), species=case["species"])
    if leaf_area:
        params = replace(params, leaf=replace(params.leaf, area=leaf_area))
    if margin_mm and case["sensor"] in margin_mm:
        params = replace(params, leaf=replace(params.leaf, margin_offset_m=margin_mm[case["sensor"]] / 1000.0))
    rows = []
    t0 = time.perf_counter()
    for ply in sorted((Path(work) / "out" / tag).glob("*/organs.ply")):
        if case["rig"] == "row":
            rows.extend(_row_from_cloud(case, ply, sim_dir, params, stray_leaves))
            continue
        pid = ply.parent.name
        tf = sim_dir / pid / "truth.json"
        truth = json.loads(tf.read_text()) if tf.exists() else None
        p = measure_plant(_read_ply_xyz(ply), params, plant_id=pid)
        axis = np.array([*p.segmentation.stem.centre_xy, 0.0]) if p.segmentation is not None else np.zeros(3)
        rows.append(_compare(case, p, truth, axis, invariant=True))
    return {"case": case, "rows": rows, "t_analyze_s": time.perf_counter() - t0}


def _row_from_cloud(case: dict[str, Any], ply: Path, sim_dir: Path, params: Any, stray_leaves: bool = True) -> list[dict[str, Any]]:
    """Clouds mode on a row: the fused row cloud of an earlier stores run, split again into plants
    (ids in the spec's order, as the session metadata lists them) and measured."""
    from phenorig.analysis.segment.row import split_row
    from phenorig.analysis.session import measure_row

    ids = [p["id"] for p in json.loads((sim_dir / "manifest.json").read_text())["spec"]["plants"]]
    pts = _read_ply_xyz(ply)
    prov = ply.parent / "traits.provenance.json"
    poses = json.loads(prov.read_text()).get("reconstruction", {}).get("view_poses_cam2plant") if prov.exists() else None
    poses = np.asarray(poses or [], float)
    split, plants = measure_row(pts, split_row(pts, ids, view_poses=poses), poses, _analyze_params(stray_leaves, plant=params))
    vis = _row_visibility(sim_dir)
    out = []
    for rp, p in zip(split.plants, plants, strict=True):
        tf = sim_dir / rp.plant_id / "truth.json"
        truth = json.loads(tf.read_text()) if tf.exists() else None
        axis = np.array([*p.segmentation.stem.centre_xy, 0.0]) if p.segmentation is not None else np.array([*rp.foot_xy, 0.0])
        out.append(_compare(case, p, truth, axis, invariant=True, visibility=vis.get(rp.plant_id)))
    return out


def _sample(model: Any, n: int, noise_m: float, rng: np.random.Generator) -> np.ndarray:
    return model.sample_surface(n, noise_m, rng)[0]


def _run_case_mesh(case: dict[str, Any], n_points: int, noise_mm: dict[str, float], leaf_area: str | None = None) -> dict[str, Any]:
    from phenorig.analysis.segment.row import split_row
    from phenorig.analysis.traits.plant import PlantParams, measure_plant
    from phenorig.sim.plants import build_plant, plant_rng
    from phenorig.sim.truth import compute_truth

    spec = _spec(case, 1)
    rng = np.random.default_rng(case["seed"])
    noise = noise_mm[case["sensor"]] / 1000.0
    models = [build_plant(p, plant_rng(spec.rig.seed, i)) for i, p in enumerate(spec.plants)]
    params = replace(PlantParams(), species=case["species"])
    if leaf_area:
        params = replace(params, leaf=replace(params.leaf, area=leaf_area))
    rows = []
    t0 = time.perf_counter()
    if case["rig"] == "row":
        clouds, offsets = [], {}
        for i, m in enumerate(models):
            pts = _sample(m, n_points // 2, noise, rng)
            offsets[m.plant_id] = 0.13 * i + float(rng.normal(0, 0.005))  # seed 004 §2.2 spacing
            pts[:, 0] += offsets[m.plant_id]
            clouds.append(pts)
        row_pts = np.vstack(clouds)
        split = split_row(row_pts, [p.id for p in spec.plants])
        for rp in split.plants:
            pt = measure_plant(row_pts[rp.mask], params, plant_id=rp.plant_id)
            k = [p.id for p in spec.plants].index(rp.plant_id)
            truth = compute_truth(models[k])
            rows.append(_compare(case, pt, truth, offset=offsets[rp.plant_id]))
    else:
        for m in models:
            pt = measure_plant(_sample(m, n_points, noise, rng), params, plant_id=m.plant_id)
            rows.append(_compare(case, pt, compute_truth(m)))
    return {"case": case, "rows": rows, "t_analyze_s": time.perf_counter() - t0}


def _match_leaves(found: list[Any], truth: list[dict[str, Any]], offset: np.ndarray | float = 0.0,
                  invariant: bool = False, gate_m: float = 0.08) -> list[tuple[Any, dict[str, Any]]]:
    """Pair found and true leaves by tip position (Hungarian on tip distances; ``gate_m`` gate).
    ``offset`` is the plant frame's origin in the analysed cloud's frame (row position, stem axis).
    With ``invariant`` (reconstructed clouds, whose frame is rotated about z against the plant frame)
    the found tips are first turned about the stem axis by the angle (2 deg steps) that pairs them
    best, then compared in 3D: comparing only the rotation-invariant (radius, height, length) of
    each tip paired leaves of a rosette that sit at the same radius and height on opposite sides
    (D435i B204: found leaf 2 was left unmatched and two leaves paired with longer ones)."""
    if not found or not truth:
        return []
    off = np.array([offset, 0.0, 0.0]) if np.isscalar(offset) else np.asarray(offset, float)
    a = np.array([np.asarray(lt.tip) - off for lt in found])
    b = np.array([np.asarray(t["tip_m"]) for t in truth])

    def assign(tips: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        cost = np.linalg.norm(tips[:, None] - b[None], axis=2)
        r, c = linear_sum_assignment(np.minimum(cost, gate_m))
        return float(np.minimum(cost[r, c], gate_m).sum()), r, c, cost

    if invariant:
        turns = np.radians(np.arange(0.0, 360.0, 2.0))
        rot = [np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]]) for t in turns]
        _, r, c, cost = min((assign(a @ R.T) for R in rot), key=lambda x: x[0])
    else:
        _, r, c, cost = assign(a)
    return [(found[i], truth[j]) for i, j in zip(r, c, strict=True) if cost[i, j] < gate_m]


def _compare(case: dict[str, Any], p: Any, truth: dict[str, Any] | None, offset: np.ndarray | float = 0.0,
             invariant: bool = False, visibility: dict[str, Any] | None = None) -> dict[str, Any]:
    row: dict[str, Any] = {"case": {k: v for k, v in case.items() if k != "leaves"}, "plant_id": p.plant_id, "status": p.status}
    if visibility is not None:
        row["visibility"] = visibility
    if truth is None:
        row["truth"] = None
        return row
    row["traits"] = {k: (getattr(p, k), truth.get(k)) for k in PLANT_TRAITS}
    row["leaf_count"] = (p.leaf_count, truth["leaf_count"])
    pairs = _match_leaves(p.leaves, truth["leaves"], offset, invariant)
    row["leaves"] = [{k: (getattr(lt, k), t[k]) for k in LEAF_TRAITS} for lt, t in pairs]
    for lf, (lt, t) in zip(row["leaves"], pairs, strict=True):
        if lt.status != "ok":  # reported partial (its base hidden): the seen part's values, against the truth
            seen = lt.provenance.get("partial", {}).get("seen", {})
            lf["partial"] = {k: (seen.get(k), t[k]) for k in ("length_m", "max_width_m", "area_m2")}
    if invariant and pairs:  # azimuths up to the frame's rotation about z: remove the circular median offset
        d = np.array([(lf["azimuth_deg"][0] - lf["azimuth_deg"][1] + 180) % 360 - 180 for lf in row["leaves"]])
        rot = float(np.degrees(np.angle(np.mean(np.exp(1j * np.radians(d))))))
        for lf in row["leaves"]:
            lf["azimuth_deg"] = ((lf["azimuth_deg"][0] - rot) % 360.0, lf["azimuth_deg"][1])
    row["leaves_matched"] = len(pairs)
    matched = {t["leaf_index"] for _, t in pairs}
    row["leaves_missed"] = [t["leaf_index"] for t in truth["leaves"] if t["leaf_index"] not in matched]
    row["leaves_unmatched_found"] = len(p.leaves) - len(pairs)
    return row


def _stats(pairs: list[tuple[float, float]]) -> dict[str, float]:
    arr = np.array([(a, b) for a, b in pairs if a is not None and b is not None and np.isfinite(a) and np.isfinite(b)], float)
    if len(arr) == 0:
        return {"n": 0}
    est, tru = arr[:, 0], arr[:, 1]
    ss = float(np.sum((tru - tru.mean()) ** 2))
    r2 = 1.0 - float(np.sum((est - tru) ** 2)) / ss if ss > 0 else float("nan")
    nz = tru != 0
    return {"n": len(arr), "r2": r2, "rmse": float(np.sqrt(np.mean((est - tru) ** 2))),
            "mape_pct": float(100 * np.mean(np.abs(est[nz] - tru[nz]) / np.abs(tru[nz]))) if nz.any() else float("nan"),
            "bias_pct": float(100 * np.median((est[nz] - tru[nz]) / np.abs(tru[nz]))) if nz.any() else float("nan")}


def _visibility_stats(vis: list[dict[str, Any]]) -> dict[str, Any]:
    """The ceilings of a group (``sim/visibility.py``): the share of the true leaf area the pass could
    see (``seen``: occlusion) and the share its depth frames recorded (``recorded``: the sensor's
    invalid pixels too), each with the total-leaf-area and area-per-leaf MAPE of an estimate that
    measured exactly that part of every blade (over all true leaves, matched or not)."""
    out: dict[str, Any] = {"plants": len(vis)}
    for what in ("seen", "recorded"):
        if any(v.get(f"{what}_leaf_area_m2") is None for v in vis):
            continue
        share = np.array([v[f"{what}_leaf_area_m2"] / v["total_leaf_area_m2"] for v in vis if v["total_leaf_area_m2"] > 0])
        frac = np.array([lf[f"{what}_fraction"] for v in vis for lf in v["leaves"]])
        out[what] = {"leaf_area_pct": float(100 * np.median(share)), "leaf_area_min_pct": float(100 * share.min()),
                     "tla_mape_pct": float(100 * np.mean(1 - share)), "area_mape_pct": float(100 * np.mean(1 - frac)),
                     "leaves": int(len(frac)), "leaves_under_half": int(np.sum(frac < 0.5)),
                     "plants_with_leaf_under_half": int(sum(_leaf_under_half(v, what) for v in vis))}
    if "recorded" in out:  # how often: a blade recorded in one or two frames fuses into a sparse, noisy sheet
        frames = np.array([lf["recorded_frames"] for v in vis for lf in v["leaves"]])
        out["recorded"] |= {"frames_median": float(np.median(frames)), "leaves_under_3_frames": int(np.sum(frames < 3)),
                            "frame_step": int(vis[0].get("frame_step", 1))}
    return out


def _leaf_under_half(vis: dict[str, Any] | None, what: str = "recorded") -> bool:
    """The plant (its ``sim/visibility.py`` figures; rows only) has a leaf its pass saw / recorded
    (``what``) under half of: a count from what was seen cannot be sure of such a leaf."""
    return any(lf.get(f"{what}_fraction") is not None and lf[f"{what}_fraction"] < 0.5 for lf in (vis or {}).get("leaves", []))


#: fewer valid depth pixels than this carried a leaf's label over the frames ``sim/visibility.py``
#: looks at (every 3rd): below it the analysis' leaves matched 3 of the 26 true leaves of the eight
#: top-down rows of seed offsets 0 / 20 / 40 / 60 (clouds mode; those with 7, 16 and 30 pixels), and
#: none of the 22 plants with such a leaf was counted right; 200-500 pixels: 10 of 19 (docs/traits.md)
FEW_PIXELS = 200
#: bins of the recorded pixels for the matched share of the true leaves (``leaves_by_pixels``)
PIXEL_BINS = (0, 50, 200, 500, 1000, 2000)


def _leaf_few_pixels(vis: dict[str, Any] | None) -> bool:
    """The plant has a leaf its pass recorded in fewer than :data:`FEW_PIXELS` depth pixels."""
    return any(lf.get("recorded_pixels") is not None and lf["recorded_pixels"] < FEW_PIXELS for lf in (vis or {}).get("leaves", []))


def _leaves_by_pixels(rows: list[dict[str, Any]]) -> list[dict[str, int]]:
    """Per :data:`PIXEL_BINS` bin of the depth pixels a pass recorded of a true leaf, how many true
    leaves fall there and how many of them a found leaf matched: the analysis' detection floor."""
    px, hit = [], []
    for r in rows:
        for lf in (r.get("visibility") or {}).get("leaves", []):
            if lf.get("recorded_pixels") is not None:
                px.append(lf["recorded_pixels"])
                hit.append(lf["leaf_index"] not in r.get("leaves_missed", []))
    if not px:
        return []
    a, h = np.asarray(px), np.asarray(hit)
    edges = (*PIXEL_BINS, np.inf)
    return [{"from": int(lo), "to": None if not np.isfinite(hi) else int(hi), "leaves": int(m.sum()), "matched": int(h[m].sum())}
            for lo, hi in zip(edges[:-1], edges[1:], strict=True) if (m := (a >= lo) & (a < hi)).any()]


def _angle_stats(pairs: list[tuple[float, float]]) -> dict[str, float]:
    arr = np.array([(a, b) for a, b in pairs if np.isfinite(a)], float)
    if len(arr) == 0:
        return {"n": 0}
    d = (arr[:, 0] - arr[:, 1] + 180.0) % 360.0 - 180.0
    return {"n": len(arr), "rmse": float(np.sqrt(np.mean(d**2))), "median_abs_deg": float(np.median(np.abs(d)))}


def _group_of(row: dict[str, Any]) -> str:
    """A row's benchmark group: ``rig-or-group/sensor/species``."""
    c = row["case"]
    return f"{c.get('group', c['rig'])}/{c['sensor']}/{c['species']}"


def summarise(results: list[dict[str, Any]]) -> dict[str, Any]:
    rows = [r for res in results for r in res["rows"] if r.get("truth", True) is not None and "traits" in r]
    groups: dict[str, list[dict[str, Any]]] = {"all": rows}
    for r in rows:
        groups.setdefault(_group_of(r), []).append(r)
    out: dict[str, Any] = {}
    for g, rs in groups.items():
        s: dict[str, Any] = {"plants": len(rs)}
        for k in PLANT_TRAITS:
            s[k] = _stats([r["traits"][k] for r in rs])
        lc = [r["leaf_count"] for r in rs]
        s["leaf_count"] = {"n": len(lc), "exact_pct": float(100 * np.mean([a == b for a, b in lc])) if lc else float("nan"),
                           "found": int(sum(a for a, _ in lc)), "true": int(sum(b for _, b in lc))}
        for key, test in (("recorded_under_half", _leaf_under_half), ("recorded_few_pixels", _leaf_few_pixels)):
            short = [test(r.get("visibility")) for r in rs]
            if any(short):
                rest = [r["leaf_count"] for r, u in zip(rs, short, strict=True) if not u]
                s["leaf_count"][key] = {"plants": int(sum(short)), "exact_of_the_others": int(sum(a == b for a, b in rest)), "others": len(rest)}
        if g != "all" and (by_px := _leaves_by_pixels(rs)):
            s["leaf_count"]["leaves_by_pixels"] = by_px
        leaves = [lf for r in rs for lf in r["leaves"]]
        s["leaves_matched"] = len(leaves)
        for k in ("length_m", "max_width_m", "area_m2"):
            s[k] = _stats([lf[k] for lf in leaves])
        part = [lf["partial"] for lf in leaves if "partial" in lf]
        if part:  # matched leaves reported partial: out of the length / width / area figures, their seen parts' ratios
            s["partial_leaves"] = {"n": len(part), **{f"seen_{k}_median_ratio": float(np.median([a / b for a, b in (p[k] for p in part) if a is not None and b]))
                                                      for k in ("length_m", "max_width_m", "area_m2")}}
        s["inclination_deg"] = _angle_stats([lf["inclination_deg"] for lf in leaves])
        s["azimuth_deg"] = _angle_stats([lf["azimuth_deg"] for lf in leaves])
        if g != "all" and rs and all("visibility" in r for r in rs):
            s["visibility"] = _visibility_stats([r["visibility"] for r in rs])
        out[g] = s
    out["failed"] = [{"plant_id": r.get("plant_id"), "status": r.get("status")} for res in results for r in res["rows"] if r.get("status") != "ok"]
    return out


PLOT_PLANT_TRAITS = ("height_m", "stem_diameter_m", "canopy_breadth_m", "convex_hull_volume_m3", "projected_area_m2", "total_leaf_area_m2")
PLOT_LEAF_TRAITS = ("length_m", "max_width_m", "area_m2")


def write_plots(results: list[dict[str, Any]], summary: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """Estimate against truth per trait, one colour per group, the 1:1 line and each group's MAPE in
    the legend (``--plots DIR``): ``plant_traits.png``, ``leaf_traits.png``, ``leaf_count.png`` (found
    minus true leaves per plant). A group's outliers show where a table's MAPE only says how much."""
    from phenorig.analysis.figures import new_figure, save_figure
    from phenorig.analysis.validate import display_unit

    rows = [r for res in results for r in res["rows"] if "traits" in r]
    groups = sorted({_group_of(r) for r in rows})
    colours = dict(zip(groups, ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"), strict=False))
    out = Path(out_dir)

    def panel(ax: Any, trait: str, pairs_by_group: dict[str, list[tuple[float, float]]]) -> None:
        unit, k = display_unit(trait)
        lo, hi = np.inf, -np.inf
        for g in groups:
            arr = np.array([(a, b) for a, b in pairs_by_group.get(g, []) if a is not None and b is not None and np.isfinite(a) and np.isfinite(b)], float)
            if not len(arr):
                continue
            st = summary[g][trait]  # the tables' figures for this group, so the legend and the table agree
            ax.scatter(arr[:, 1] * k, arr[:, 0] * k, s=12, color=colours.get(g, "0.3"), edgecolor="white", linewidth=0.3,
                       label=f"{g} (n {st['n']}, {st['mape_pct']:.1f} %)", zorder=3)
            lo, hi = min(lo, float(arr.min()) * k), max(hi, float(arr.max()) * k)
        if np.isfinite(lo) and lo > 0 and hi / lo > 20:  # volumes and areas span decades: log axes
            from matplotlib.ticker import NullFormatter, ScalarFormatter

            lim = (lo / 1.3, hi * 1.3)
            ax.set_xscale("log")
            ax.set_yscale("log")
            for axis in (ax.xaxis, ax.yaxis):  # plain numbers, not 2x10^1 on every minor tick
                axis.set_major_formatter(ScalarFormatter())
                axis.set_minor_formatter(NullFormatter())
        elif np.isfinite(lo):
            pad = 0.05 * (hi - lo or 1.0)
            lim = (lo - pad, hi + pad)
        if np.isfinite(lo):
            ax.plot(lim, lim, "--", color="0.4", lw=1, zorder=2)
            ax.set_xlim(*lim)
            ax.set_ylim(*lim)
        goal = GOALS.get(trait)
        ax.set_title(f"{trait}" + (f"  (goal MAPE <= {goal[0]:g} %)" if goal else ""), fontsize=9)
        ax.set_xlabel(f"truth ({unit})" if unit else "truth", fontsize=8)
        ax.set_ylabel(f"estimate ({unit})" if unit else "estimate", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=5.5, frameon=False, loc="upper left")

    files = []
    fig, axes = new_figure((13.5, 8.4), nrows=2, ncols=3)
    for ax, trait in zip(axes.ravel(), PLOT_PLANT_TRAITS, strict=True):
        by: dict[str, list[tuple[float, float]]] = {}
        for r in rows:
            by.setdefault(_group_of(r), []).append(r["traits"][trait])
        panel(ax, trait, by)
    files.append(save_figure(fig, out / "plant_traits.png"))
    fig, axes = new_figure((13.5, 4.4), nrows=1, ncols=3)
    for ax, trait in zip(axes.ravel(), PLOT_LEAF_TRAITS, strict=True):
        by = {}
        for r in rows:
            by.setdefault(_group_of(r), []).extend(lf[trait] for lf in r["leaves"])
        panel(ax, trait, by)
    files.append(save_figure(fig, out / "leaf_traits.png"))
    fig, ax = new_figure((7.0, 0.5 + 0.45 * len(groups)))
    for i, g in enumerate(groups):
        d = np.array([r["leaf_count"][0] - r["leaf_count"][1] for r in rows if _group_of(r) == g])
        vals, counts = np.unique(d, return_counts=True)
        ax.scatter(vals, np.full(len(vals), i), s=30 + 25 * counts, color=colours.get(g, "0.3"), zorder=3)
        for v, c in zip(vals, counts, strict=True):
            ax.annotate(str(c), (v, i), fontsize=6, ha="center", va="center", color="white", zorder=4)
        ax.annotate(f"{summary[g]['leaf_count']['exact_pct']:.0f} % exact", (1.02, i), xycoords=("axes fraction", "data"), fontsize=7, va="center")
    ax.axvline(0, color="0.4", lw=1, ls="--")
    ax.set_yticks(range(len(groups)))
    ax.set_yticklabels(groups, fontsize=7)
    ax.set_xlabel("leaves found - true leaves (plants per dot)", fontsize=8)
    ax.set_title("leaf count (goal: exact on >= 95 % of plants)", fontsize=9)
    ax.grid(alpha=0.3, axis="x")
    files.append(save_figure(fig, out / "leaf_count.png"))
    return files


def _fmt(v: float | None, pct: bool = False) -> str:
    if v is None or not np.isfinite(v):
        return "-"
    return f"{v:.2f}" if pct else f"{v:.4g}"


def print_per_plant(results: list[dict[str, Any]]) -> None:
    """One line per plant: leaf count found / true, the true leaves no found leaf matched (by tip),
    found leaves matching no true leaf, and the stem diameter against the truth (``--per-plant``)."""
    print("\nper plant: leaves found/true, missed true leaves, unmatched found leaves, stem diameter mm (error)")
    for res in results:
        for r in res["rows"]:
            if "traits" not in r:
                print(f"  {r.get('plant_id', '?'):<12} {r.get('status', '')}")
                continue
            c = r["case"]
            nf, nt = r["leaf_count"]
            est, tru = r["traits"]["stem_diameter_m"]
            sd = f"{1000 * est:5.2f}/{1000 * tru:5.2f} ({100 * (est - tru) / tru:+.0f} %)" if tru and est is not None and np.isfinite(est) else "-"
            print(f"  {c['sensor']:<10}{c['species']:<11}{r['plant_id']:<10} {nf:>2}/{nt:<2} {'ok ' if nf == nt else 'BAD'} missed {r['leaves_missed']}"
                  f" unmatched {r['leaves_unmatched_found']}  stem {sd}  {'' if r['status'] == 'ok' else r['status'][:60]}")


def print_report(summary: dict[str, Any], meta: dict[str, Any]) -> None:
    held = f", seeds + {meta['seed_offset']} (held out)" if meta.get("seed_offset") else ""
    stray = "" if meta.get("stray_leaves", True) else ", stray leaves not moved (--no-stray-leaves)"
    print(f"accuracy benchmark — mode {meta['mode']}, {meta['plants']} plants{held}{stray}, {meta['elapsed_s']:.0f} s")
    for g, s in summary.items():
        if g == "failed":
            continue
        print(f"\n[{g}] {s['plants']} plants, {s['leaves_matched']} matched leaves")
        # a space before every number: a failed split's MAPE of thousands of % must not run into the next column
        print(f"  {'trait':<28}{'n':>4} {'R2':>7} {'RMSE':>10} {'MAPE%':>7} {'bias%':>7}  {'goal':<14}{'seed MAPE%':>10}{'ours/seed':>10}  best seed figure")
        for k in (*PLANT_TRAITS, "length_m", "max_width_m", "area_m2"):
            st = s[k]
            goal = GOALS.get(k, (None, None, ""))
            g_txt = (f"<= {goal[0]:g} %" if goal[0] else "") + (f", R2>={goal[1]}" if goal[1] else "")
            ok = ""
            if goal[0] and st.get("n"):
                ok = " PASS" if st["mape_pct"] <= goal[0] and (goal[1] is None or st["r2"] >= goal[1]) else " MISS"
            seed = SEED_MAPE.get(k)
            ratio = st["mape_pct"] / seed if seed and st.get("n") else None
            print(f"  {k:<28}{st.get('n', 0):>4} {_fmt(st.get('r2'), True):>7} {_fmt(st.get('rmse')):>10} {_fmt(st.get('mape_pct'), True):>7}"
                  f" {_fmt(st.get('bias_pct'), True):>7}  {g_txt + ok:<14} {_fmt(seed, True):>9} {_fmt(ratio, True):>9}  {goal[2]}")
        lc = s["leaf_count"]
        print(f"  {'leaf_count exact %':<28}{lc['n']:>4}{'':>8}{'':>11} {_fmt(lc['exact_pct'], True):>7}{'':>8}  >= 95 %{' PASS' if lc['exact_pct'] >= 95 else ' MISS':<7}"
              f"{'':>20}  found {lc['found']} / true {lc['true']}; seed: {GOALS['leaf_count'][2]}")
        for key, what in (("recorded_under_half", "under half of"), ("recorded_few_pixels", f"in fewer than {FEW_PIXELS} depth pixels over every 3rd frame")):
            if key in lc:
                u = lc[key]
                print(f"  {'':<28}{'':>4}  {u['plants']} plants have a leaf their pass recorded {what} (sim/visibility.py); exact on"
                      f" {u['exact_of_the_others']} of the other {u['others']} ({_fmt(100 * u['exact_of_the_others'] / u['others'] if u['others'] else None, True)} %)")
        if "leaves_by_pixels" in lc:
            bins = ", ".join(f"{b['from']}{'-' + str(b['to']) if b['to'] is not None else '+'}: {b['matched']} of {b['leaves']}" for b in lc["leaves_by_pixels"])
            print(f"  {'':<28}{'':>4}  true leaves matched, by the depth pixels their pass recorded over every 3rd frame: {bins}")
        if "partial_leaves" in s:
            pl = s["partial_leaves"]
            print(f"  {'partial leaves':<28}{pl['n']:>4}  matched leaves reported with their base hidden (segment.row.hidden_base_leaves), not in the"
                  f" length/width/area rows; their seen parts read a median {pl['seen_length_m_median_ratio']:.2f} / {pl['seen_max_width_m_median_ratio']:.2f}"
                  f" / {pl['seen_area_m2_median_ratio']:.2f} of the true length / width / area")
        for k in ("inclination_deg", "azimuth_deg"):
            st = s[k]
            print(f"  {k:<28}{st.get('n', 0):>4}{'':>8}{_fmt(st.get('rmse')):>11}  median |err| {_fmt(st.get('median_abs_deg'), True)} deg")
        for what, label in (("seen", "occlusion ceiling: the pass saw"), ("recorded", "sensor ceiling: its valid depth covered")):
            v = s.get("visibility", {}).get(what)
            if v:
                often = (f"; a leaf's samples were recorded in a median {v['frames_median']:.0f} frames (of every"
                         f" {v['frame_step']} looked at), {v['leaves_under_3_frames']} leaves in under 3") if "frames_median" in v else ""
                print(f"  {label} {v['leaf_area_pct']:.1f} % of the true leaf area (median plant, least {v['leaf_area_min_pct']:.1f} %);"
                      f" measuring exactly that reads total leaf area MAPE {v['tla_mape_pct']:.2f} %, area per leaf {v['area_mape_pct']:.2f} %;"
                      f" {v['leaves_under_half']} of {v['leaves']} leaves under half (on {v['plants_with_leaf_under_half']} of"
                      f" {s['plants']} plants){often} (sim/visibility.py)")
    if summary["failed"]:
        print(f"\nnot ok ({len(summary['failed'])}):")
        for f in summary["failed"][:20]:
            print(f"  {f['plant_id']}: {f['status']}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mode", choices=("stores", "mesh", "clouds"), default="stores")
    ap.add_argument("--margin-offset-mm", default=None, help="clouds mode: LeafParams.margin_offset_m per sensor, e.g. d435i=1.0")
    ap.add_argument("--leaf-area", default=None, choices=("auto", "strip", "poisson", "mls"), help="mesh/clouds modes: leaf area method (default LeafParams')")
    ap.add_argument("--maize", type=int, default=20)
    ap.add_argument("--beets", type=int, default=5)
    ap.add_argument("--row", type=int, default=10, help="plants in the seedling row (3-5 leaves, 0.13 m)")
    ap.add_argument("--row-overlap", type=int, default=10, help="plants in the overlapping row (3-8 leaves, 0.13 m); 0 to skip")
    ap.add_argument("--row-sides", type=int, default=10,
                    help="plants of the seedling row scanned from both sides (Kinect v2 at 45 deg, there and back: seed 004); 0 to skip")
    ap.add_argument("--sensors", default="d435i,kinect_v2")
    ap.add_argument("--views", type=int, default=36, help="turntable views per session (stores mode)")
    ap.add_argument("--resolution", default=None, help="stores mode: D435i mode WxH, e.g. 640x480 (default the spec's 1280x720)")
    ap.add_argument("--points", type=int, default=300_000, help="points per plant (mesh mode)")
    ap.add_argument("--noise-mm", default="d435i=1.0,kinect_v2=2.0", help="mesh mode: Gaussian noise per sensor")
    ap.add_argument("--work", default=None, help="stores mode: directory for stores and outputs (kept; reused)")
    ap.add_argument("--seed-offset", type=int, default=0, metavar="K",
                    help="move every simulator seed by K: the same plan on plants no setting was tuned on (e.g. 20)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--stray-leaves", action=argparse.BooleanOptionalAction, default=True,
                    help="stores/clouds modes: AnalyzeParams.stray_leaves (default on; --no-stray-leaves as phenorig analyze --no-stray-leaves)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--per-plant", action="store_true", help="also print one diagnostics line per plant (leaf matches, stem diameter)")
    ap.add_argument("--plots", default=None, metavar="DIR", help="write estimate-vs-truth figures (plant_traits.png, leaf_traits.png, leaf_count.png) into DIR")
    a = ap.parse_args(argv)
    if a.seed_offset < 0:
        ap.error(f"--seed-offset must be >= 0, got {a.seed_offset}")
    plan = cases(a.maize, a.beets, a.row, tuple(a.sensors.split(",")), a.row_overlap, a.row_sides, a.seed_offset)
    noise = {kv.split("=")[0]: float(kv.split("=")[1]) for kv in a.noise_mm.split(",")}
    t0 = time.perf_counter()
    work = a.work or tempfile.mkdtemp(prefix="phenorig-acc-")
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        if a.mode == "stores":
            res_wh = tuple(int(x) for x in a.resolution.split("x")) if a.resolution else None
            futs = [pool.submit(_run_case_stores, c, work, a.views, res_wh, a.stray_leaves) for c in plan]
        elif a.mode == "clouds":
            if not a.work:
                ap.error("--mode clouds needs --work DIR of an earlier --mode stores run")
            missing = [t for t in (_tag(c) for c in plan) if not any((Path(a.work) / "out" / t).glob("*/organs.ply"))]
            if missing:
                ap.error(f"--mode clouds: no organs.ply under {a.work}/out/ for {', '.join(missing[:4])}"
                         f"{' ...' if len(missing) > 4 else ''} ({len(missing)} of {len(plan)} cases); run --mode stores"
                         " with the same --work and plant counts first")
            margin = {kv.split("=")[0]: float(kv.split("=")[1]) for kv in a.margin_offset_mm.split(",")} if a.margin_offset_mm else None
            futs = [pool.submit(_run_case_clouds, c, a.work, a.leaf_area, margin, a.stray_leaves) for c in plan]
        else:
            futs = [pool.submit(_run_case_mesh, c, a.points, noise, a.leaf_area) for c in plan]
        results = []
        for f in futs:
            results.append(f.result())
            if not a.json:
                print(f"  done {results[-1]['case']['rig']}/{results[-1]['case']['sensor']}/{results[-1]['case']['species']}"
                      f" seed {results[-1]['case']['seed']}: {len(results[-1]['rows'])} plants", file=sys.stderr)
    summary = summarise(results)
    meta = {"mode": a.mode, "views": a.views if a.mode == "stores" else None, "resolution": a.resolution, "plants": sum(len(r["rows"]) for r in results), "elapsed_s": time.perf_counter() - t0,
            "work": work if a.mode in ("stores", "clouds") else None, "leaf_area": a.leaf_area, "noise_mm": noise if a.mode == "mesh" else None, "noise_scale": 1.0,
            "seed_offset": a.seed_offset, "stray_leaves": a.stray_leaves}
    if a.json:
        print(json.dumps({"meta": meta, "summary": summary, "goals": GOALS}, indent=1, default=float))
    else:
        print_report(summary, meta)
        if a.per_plant:
            print_per_plant(results)
    if a.plots:
        for f in write_plots(results, summary, a.plots):
            print(f"wrote {f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
