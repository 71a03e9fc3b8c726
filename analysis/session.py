"""``analyze_session``: one session store -> fused cloud -> plants -> organs -> traits -> files.

A pure function of (store path, output directory, parameters): it reads the store, writes
``traits.csv``, ``leaves.csv``, ``traits.provenance.json``, ``organs.ply`` and ``preview.png`` into the
output directory and returns a :class:`SessionResult` with a status; it never raises for a bad plant
or a bad store (the status says why), so a campaign on Dask (issue 9) can map it over stores.

Turntable sessions (step-and-shoot or continuous rotation) hold one plant (``metadata["plant_id"]``);
moving-platform (row) sessions are split into plants along the row
(:mod:`phenorig.analysis.segment.row`), ids from ``metadata["plants"]`` in row order.
"""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.analysis.errors import AnalysisError
from phenorig.analysis.segment.row import (
    NADIR_LEAF_COUNT_WHY,
    LeafEnd,
    LeafEndParams,
    RowParams,
    RowPlant,
    RowSplit,
    StrayLeafParams,
    apply_partial_leaves,
    apply_unobservable,
    continuation_join,
    hidden_base_leaves,
    nadir_unobservable,
    neighbour_leaf_ends,
    row_plant_params,
    split_row,
    stray_leaves,
    top_down_view,
)
from phenorig.analysis.traits.plant import PlantParams, PlantTraits, measure_plant, plant_organ_params
from phenorig.analysis.traits.table import write_tables
from phenorig.store import SessionReader
from phenorig.store.errors import StoreError


@dataclass(frozen=True)
class AnalyzeParams:
    plant: PlantParams = field(default_factory=PlantParams)
    row: RowParams = field(default_factory=RowParams)
    reconstruct: Any = None  # phenorig.analysis.reconstruct.pipeline.ReconstructParams (None: its defaults)
    species: str | None = None  # None: from the store's config (sim spec) or metadata, else maize
    inter_row_m: float = 0.75  # row spacing for the leaf area index (seed 004 §2.2: 0.75 m)
    leaf_ends: LeafEndParams | None = field(default_factory=LeafEndParams)  # rows: neighbours' leaf ends back to them; None: off
    # top-down maize rows: a leaf whose top-view line points at another plant's stem goes there (stray_leaves); None: off
    # (docs/traits.md, "Leaves the split gave to the wrong plant under a top-down camera")
    stray_leaves: StrayLeafParams | None = field(default_factory=StrayLeafParams)
    preview: bool = True


@dataclass
class SessionResult:
    store: str
    out_dir: str
    session_id: str = ""
    kind: str = ""
    status: str = "ok"  # ok | partial: ... | failed: ...
    plants: list[PlantTraits] = field(default_factory=list)
    files: dict[str, str] = field(default_factory=dict)
    timings_s: dict[str, float] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def _species(reader: Any, metadata: dict[str, Any], params: AnalyzeParams) -> dict[str, str]:
    """Species per plant id: explicit > sim spec in the store config > metadata ``species`` > maize."""
    out: dict[str, str] = {}
    try:
        for p in reader.config.get("sim", {}).get("plants", []):
            out[str(p.get("id"))] = str(p.get("species", "maize"))
    except AttributeError:
        pass
    default = params.species or str(metadata.get("species") or "maize")
    return {"*": default, **({} if params.species else out)}


def write_labelled_ply(path: str | Path, points: np.ndarray, labels: np.ndarray, plant_index: np.ndarray | None = None) -> Path:
    """Binary PLY with x y z, organ colours, ``label`` (0 scene, 1 stem, leaf + 1) and ``plant`` columns."""
    from phenorig.analysis.preview import label_colors

    n = len(points)
    plant_index = np.zeros(n, dtype=np.int32) if plant_index is None else plant_index.astype(np.int32)
    col = (label_colors(labels) * 255).astype(np.uint8) if n else np.zeros((0, 3), np.uint8)
    rec = np.empty(n, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("label", "<i4"), ("plant", "<i4")])
    if n:
        rec["x"], rec["y"], rec["z"] = points[:, 0], points[:, 1], points[:, 2]
        rec["red"], rec["green"], rec["blue"] = col[:, 0], col[:, 1], col[:, 2]
        rec["label"], rec["plant"] = labels, plant_index
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment phenorig organ labels: 0 scene, 1 stem/crown, leaf_index + 1\n"
        f"element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\nproperty int label\nproperty int plant\nend_header\n"
    )
    p = Path(path)
    with p.open("wb") as f:
        f.write(header.encode("ascii"))
        f.write(rec.tobytes())
    return p


def write_outputs(out_dir: Path, points: np.ndarray, plants: list[PlantTraits], masks: list[np.ndarray], title: str,
                  extra_provenance: dict[str, Any], preview: bool = True) -> dict[str, str]:
    """Tables + labelled PLY + preview for plants measured on ``points`` (``masks`` select each plant's points)."""
    from phenorig.analysis.preview import render_preview

    files = {k: str(v) for k, v in write_tables(out_dir, plants, extra_provenance).items()}
    labels = np.zeros(len(points), dtype=np.int64)
    plant_idx = np.full(len(points), -1, dtype=np.int64)
    for i, (p, m) in enumerate(zip(plants, masks, strict=True)):
        if p.labels is not None and m.sum() == len(p.labels):
            labels[m] = p.labels
        plant_idx[m] = i
    files["ply"] = str(write_labelled_ply(out_dir / "organs.ply", points, labels, plant_idx))
    if preview:
        files["preview"] = str(render_preview(out_dir / "preview.png", points, labels, title))
    return files


def _measure(points: np.ndarray, params: PlantParams, plant_id: str, session_id: str, join: Any = None) -> PlantTraits:
    """:func:`measure_plant`, with an unexpected error (a bug: bad input is reported in the status
    by measure_plant itself) made this plant's failure, so the session's other plants are still
    measured and written; the traceback goes into the plant's provenance for the bug report."""
    try:
        return measure_plant(points, params, plant_id=plant_id, session_id=session_id, join=join)
    except Exception as e:  # noqa: BLE001 - one plant's bug must not lose a row's other plants
        out = PlantTraits(plant_id=plant_id, session_id=session_id, n_points=len(points), labels=np.zeros(len(points), dtype=np.int64))
        out.status = f"failed: internal error while measuring this plant ({type(e).__name__}: {e}); please report it with the store and traits.provenance.json"
        out.problems.append(out.status)
        out.provenance["error"] = {"type": type(e).__name__, "traceback": traceback.format_exc()}
        return out


def analyze_session(store_path: str | Path, out_dir: str | Path, params: AnalyzeParams = AnalyzeParams()) -> SessionResult:
    """Reconstruct, segment and measure one session store; write its files into ``out_dir`` (module doc)."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    res = SessionResult(store=str(store_path), out_dir=str(out))
    try:
        reader = SessionReader(store_path)
        metadata = dict(reader.metadata)
        res.session_id, res.kind = reader.session_id, reader.kind
        from phenorig.analysis.reconstruct.pipeline import ReconstructParams, reconstruct_session  # the reconstruction stage

        rec = reconstruct_session(store_path, params.reconstruct or ReconstructParams())
    except (AnalysisError, StoreError, OSError, ValueError) as e:
        res.status = f"failed: {e.__class__.__name__}: {e}"
        res.problems.append(res.status)
        out.mkdir(parents=True, exist_ok=True)
        write_tables(out, [], {"store": str(store_path), "status": res.status})
        return res
    res.timings_s["reconstruct"] = round(time.perf_counter() - t0, 3)
    points = np.asarray(rec.cloud.points, dtype=np.float64)
    species = _species(reader, metadata, params)
    t1 = time.perf_counter()
    plants: list[PlantTraits] = []
    masks: list[np.ndarray] = []
    # the reconstruction decided the rig (a continuous session may be a turning turntable with one
    # plant, reconstruct/continuous.py); only a moving platform holds a row of plants
    row = rec.report.get("rig") == "platform"
    if row:
        ids = [str(x) for x in metadata.get("plants", [])] or None
        try:
            split = split_row(points, ids, params.row, rec.view_poses)
        except AnalysisError as e:
            res.status = f"failed: {e}"
            res.problems.append(str(e))
            write_tables(out, [], {"store": str(store_path), "status": res.status})
            return res
        res.problems.extend(split.problems)
        split, plants = measure_row(points, split, rec.view_poses, params, species, res.session_id)
        masks = [rp.mask for rp in split.plants]
    else:
        pid = str(metadata.get("plant_id", "")) or res.session_id[:8]
        pp = replace(params.plant, species=species.get(pid, species["*"]))
        pt = _measure(points, pp, pid, res.session_id)
        rec_problems = rec.report.get("problems", [])
        if rec_problems:  # e.g. the plant cut off by the image border (reconstruct/framing.py): its traits read low
            res.problems.extend(rec_problems)
            pt.problems.extend(rec_problems)
            pt.status = ("partial: " if pt.status == "ok" else pt.status + "; ") + "; ".join(rec_problems)
        plants.append(pt)
        masks.append(np.ones(len(points), dtype=bool))
    res.timings_s["traits"] = round(time.perf_counter() - t1, 3)
    res.plants = plants
    extra = {
        "store": str(store_path),
        "session_id": res.session_id,
        "kind": res.kind,
        "reconstruction": {k: rec.report.get(k) for k in ("rig", "camera", "deproject", "plant_points", "soil_plane", "total_s")}
        | {"view_poses_cam2plant": [np.round(p, 6).tolist() for p in rec.view_poses]},
        "problems": res.problems,
    }
    out.mkdir(parents=True, exist_ok=True)
    title = f"{res.kind} {res.session_id[:8]}: " + ", ".join(f"{p.plant_id} ({p.leaf_count} leaves)" for p in plants[:6])
    res.files = write_outputs(out, points, plants, masks, title, extra, params.preview)
    res.timings_s["total"] = round(time.perf_counter() - t0, 3)
    failed = [p for p in plants if p.status != "ok"]
    if not plants:
        res.status = "failed: no plants found"
    elif failed or res.problems:
        n_bad = len(failed)
        res.status = f"partial: {n_bad} of {len(plants)} plants not ok" + (f"; {'; '.join(res.problems)}" if res.problems else "")
    return res


#: the row passes that move points between plants: provenance key suffix -> (method, word of its entries)
_MOVES = {"leaf_ends": ("segment.row.neighbour_leaf_ends", "leaf_end"), "stray_leaves": ("segment.row.stray_leaves", "leaf")}


def measure_row(points: np.ndarray, split: RowSplit, view_poses: list[np.ndarray], params: AnalyzeParams = AnalyzeParams(),
                species: dict[str, str] | None = None, session_id: str = "") -> tuple[RowSplit, list[PlantTraits]]:
    """Measure each plant of a split row cloud (z up, ground z = 0) seen from ``view_poses``
    (cam2row): its share of the row's ground for the leaf area index, ``row_plant_params`` from the
    views, and, under top-down cameras only (``top_down_view``), the stem traits the canopy hid
    reported as not observable (seed 003's nadir mount sees the lower stem of few plants). A leaf
    the split cut off a neighbour's (``neighbour_leaf_ends``) goes back to that neighbour, and,
    under top-down cameras (``params.stray_leaves``), so does a whole maize leaf whose top-view
    line points at the neighbour's stem (``stray_leaves``); both plants are measured again, and
    looked at again (``StrayLeafParams.rounds``). A maize leaf whose base such a view hid is
    reported partial (``hidden_base_leaves``). Returns the split with the plants' final masks, and
    the plants."""
    species = species or {"*": params.species or params.plant.species}
    nadir = top_down_view(view_poses)
    positions = [p.position_m for p in split.plants]

    def measure(i: int, rp: RowPlant, join: Any = None) -> tuple[PlantParams, PlantTraits]:
        spacing = _local_spacing(positions, i)
        pp = replace(params.plant, species=species.get(rp.plant_id, species["*"]), ground_area_m2=spacing * params.inter_row_m)
        own = points[rp.mask]
        pp = row_plant_params(pp, view_poses, rp.stem_foot_xy)
        pt = _measure(own, pp, rp.plant_id, session_id, join)
        if nadir:
            apply_unobservable(pt, nadir_unobservable(own, rp.foot_xy))
            if pp.species == "maize" and pt.labels is not None:
                apply_partial_leaves(pt, hidden_base_leaves(own, pt.labels, rp.foot_xy))
            if isinstance(pt.provenance.get("leaf_count"), dict):
                pt.provenance["leaf_count"]["caveat"] = NADIR_LEAF_COUNT_WHY
        pt.position_m = rp.position_m
        pt.provenance["position_m"] = {"method": split.method, "source": "seed 003 §2.3 (density clustering + bbox merge)" if split.method == "density_bbox" else "stem feet + geodesic assignment"}
        return pp, pt

    done = [measure(i, rp) for i, rp in enumerate(split.plants)]
    if len(split.plants) < 2:
        return split, [pt for _, pt in done]
    notes: dict[int, dict[str, list[dict[str, Any]]]] = {}
    received: dict[int, list[np.ndarray]] = {}  # points of stray_leaves' pieces, per plant, for continuation_join
    moved = np.zeros(len(points), dtype=bool)
    # stray_leaves again on the plants measured anew: a moved piece changes both plants'
    # segmentations, and a neighbour's blade that was one leaf with the own can come out as a leaf
    # of its own that points at the neighbour (R300_4's part of R300_5's leaf 8)
    rounds = max(1, params.stray_leaves.rounds) if nadir and params.stray_leaves is not None else 1
    for k in range(rounds):
        labels = [pt.labels if pt.labels is not None else np.zeros(int(rp.mask.sum()), dtype=np.int64) for rp, (_, pt) in zip(split.plants, done, strict=True)]
        moves: list[tuple[str, LeafEnd]] = []
        if k == 0 and params.leaf_ends is not None:
            ends = neighbour_leaf_ends(points, split, labels, [plant_organ_params(pp) for pp, _ in done], [pt.leaf_count for _, pt in done], params.leaf_ends)
            moves += [("leaf_ends", e) for e in ends]
        if nadir and params.stray_leaves is not None:
            for _, e in moves:
                moved[e.indices] = True
            maize = [pp.species == "maize" for pp, _ in done]
            moves += [("stray_leaves", e) for e in stray_leaves(points, split, labels, maize, params.stray_leaves, np.flatnonzero(moved))]
        if not moves:
            break
        masks = [rp.mask.copy() for rp in split.plants]
        changed: set[int] = set()
        for kind, e in moves:
            masks[e.source][e.indices] = False
            masks[e.target][e.indices] = True
            moved[e.indices] = True
            changed |= {e.source, e.target}
            word = _MOVES[kind][1]
            notes.setdefault(e.source, {}).setdefault(kind, []).append({f"{word}_to": split.plants[e.target].plant_id, "points": len(e.indices)})
            notes.setdefault(e.target, {}).setdefault(kind, []).append({f"{word}_from": split.plants[e.source].plant_id, "points": len(e.indices)})
            if kind == "stray_leaves" and params.stray_leaves is not None and params.stray_leaves.join_pieces:
                received.setdefault(e.target, []).append(points[e.indices])
        split = replace(split, plants=[replace(rp, mask=m) for rp, m in zip(split.plants, masks, strict=True)])
        for i in sorted(changed):  # a moved piece is never moved again (skip), so a plant holds all it received
            join = continuation_join(received[i], split.plants[i].foot_xy, params.stray_leaves) if i in received else None
            done[i] = measure(i, split.plants[i], join)
    plants = [pt for _, pt in done]
    for i, by_kind in notes.items():
        for kind, entries in by_kind.items():
            plants[i].provenance[f"row_split_{kind}"] = {"moved": entries, "method": _MOVES[kind][0]}
    return split, plants


def _local_spacing(positions: list[float], i: int) -> float:
    """Half the distance to each neighbour along the row (the plant's share of the row length)."""
    if len(positions) < 2:
        return 0.13  # seed 004 §2.2 intra-row spacing
    left = positions[i] - positions[i - 1] if i > 0 else positions[i + 1] - positions[i]
    right = positions[i + 1] - positions[i] if i + 1 < len(positions) else left
    return 0.5 * (left + right)
