"""``measure_plant``: organ segmentation + every trait of one plant, with provenance and a status.

Input is one plant's cloud in the plant frame (metres, z up, soil at z = 0), as
``phenorig.analysis.reconstruct.pipeline.reconstruct_session`` returns it or as ``phenorig traits``
reads it from a file. Nothing here raises for a bad plant: the result's ``status`` says what failed
(``ok``; ``partial: ...`` when some traits could not be measured; ``failed: ...`` when none could),
so a batch keeps going (issue 8 "Bad input").
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Callable

import numpy as np

from phenorig.analysis.errors import AnalysisError, NotObservableError
from phenorig.analysis.segment.organs import (
    LABEL_SCENE,
    LABEL_STEM,
    OrganParams,
    OrganSegmentation,
    join_leaves,
    leaf_label,
    segment_organs,
    stem_fit_mask,
)
from phenorig.analysis.traits.canopy import (
    CanopyParams,
    canopy_breadth,
    canopy_from_outlines,
    closed_outlines,
    convex_hull_volume,
    max_canopy_area,
    projected_area,
    projected_area_outlines,
    smooth_outline,
)
from phenorig.analysis.traits.height import HeightParams, height_sphere, height_zrange, plant_height
from phenorig.analysis.traits.leaf import LeafParams, LeafTraits, leaf_traits
from phenorig.analysis.traits.stem import StemParams, stem_diameter, stem_height


@dataclass(frozen=True)
class PlantParams:
    """Every stage's parameters (papers' defaults); ``species`` is copied into the organ stage."""

    species: str = "maize"
    soil_tolerance_m: float = 0.003
    organs: OrganParams = field(default_factory=OrganParams)
    height: HeightParams = field(default_factory=HeightParams)
    stem: StemParams = field(default_factory=StemParams)
    canopy: CanopyParams = field(default_factory=CanopyParams)
    leaf: LeafParams = field(default_factory=LeafParams)
    min_points: int = 200
    ground_area_m2: float | None = None  # rows: plant spacing x row spacing, for the leaf area index
    # rows under a top-down camera: the stem foot the row split found (x, y on the ground); the
    # lowest stem is hidden under the leaves, and the canopy model stands on the ground there
    foot_xy: tuple[float, float] | None = None


@dataclass
class PlantTraits:
    """One plant's ``traits.csv`` row (ARCHITECTURE.md names) plus extras, leaves and labels."""

    plant_id: str = ""
    session_id: str = ""
    status: str = "ok"
    height_m: float = float("nan")
    stem_diameter_m: float = float("nan")
    stem_height_m: float = float("nan")
    canopy_breadth_m: float = float("nan")
    max_canopy_area_m2: float = float("nan")
    convex_hull_volume_m3: float = float("nan")
    projected_area_m2: float = float("nan")
    leaf_count: int = 0
    total_leaf_area_m2: float = float("nan")
    mean_leaf_inclination_deg: float = float("nan")
    # extras (documented in docs/traits.md)
    height_zrange_m: float = float("nan")
    height_sphere_m: float = float("nan")
    total_leaf_area_lxw_m2: float = float("nan")
    total_leaf_area_075lxw_m2: float = float("nan")
    leaf_area_index: float = float("nan")
    position_m: float = float("nan")
    n_points: int = 0
    leaves: list[LeafTraits] = field(default_factory=list)
    labels: np.ndarray | None = None  # per input point organ label (0 scene, 1 stem, leaf + 1)
    segmentation: OrganSegmentation | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    problems: list[str] = field(default_factory=list)


def _canopy(out: PlantTraits, plant_pts: np.ndarray, stem_pts: np.ndarray, params: PlantParams, prov: dict[str, Any], attempt: Any,
            ring: tuple[float, str] = (float("nan"), "tracker rings")) -> None:
    """Canopy traits. With measured leaves they use the leaves' outlines (noise-free blade edges) plus
    the stem points — the primary values; the point-cloud variants of the seeds are kept in the
    provenance as ``alternatives``. Without leaves the point-cloud variants are the values. Two
    exceptions: the canopy breadth is the points' (``CanopyParams.breadth``, the outlines' value its
    alternative) and, with ``CanopyParams.projected="grid"``, so is the projected area, its sparse
    blades filled by the middle of their outlines (``CanopyParams.outline_fill``).
    ``ring``: (diameter, its source) the maize stem's rings are scaled to (:func:`stem_rings`)."""
    point_based = {
        "canopy_breadth_m": lambda p: canopy_breadth(p),
        "max_canopy_area_m2": lambda p: max_canopy_area(p),
        "convex_hull_volume_m3": lambda p: convex_hull_volume(p),
    }
    alt: dict[str, Any] = {}
    for name, fn in (*point_based.items(), ("projected_area_m2", lambda p: projected_area(p, params.canopy))):
        r = attempt(name, lambda fn=fn: fn(plant_pts))
        if r is not None:
            setattr(out, name, r[0])
            prov[name] = r[1]
            alt[name] = {"value": r[0], **r[1]}
    if not out.leaves:
        return
    outlines = [lt.outline for lt in out.leaves]
    # slices the hull's margins are averaged over (maize only: canopy.smooth_outline); 0: raw chord ends
    smooth = params.canopy.hull_smooth_slices if params.species == "maize" and params.canopy.hull_smooth_slices > 1 else 0
    hull_outlines = [smooth_outline(o, smooth) for o in outlines] if smooth else outlines
    seg = out.segmentation
    stem_model: dict[str, Any] = {"points": "stem points"}
    if seg is not None and params.species == "maize" and len(seg.stem.slabs) > 1:
        # the stem as its fitted rings (noise-free), like the leaves as their outlines
        sl = stem_rings(seg.stem.slabs, ring[0])
        stem_model = {"points": "stem rings", "ring_diameter_m": round(float(ring[0]), 5) if np.isfinite(ring[0]) else None, "ring_diameter": ring[1]}
        ang = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        rings = np.concatenate([np.c_[c[1] + c[3] * np.cos(ang), c[2] + c[3] * np.sin(ang), np.full(24, c[0])] for c in sl])
        model_pts = canopy_from_outlines(hull_outlines, rings)
    else:
        model_pts = canopy_from_outlines(hull_outlines, stem_pts)
    if params.foot_xy is not None:
        # the stem's foot on the ground: a top-down view rarely sees the lowest stem, which the hull
        # then misses (seedling row: hull MAPE 16.3 -> 12.0 %, recomputed on the same clouds)
        model_pts = np.vstack([model_pts, [[float(params.foot_xy[0]), float(params.foot_xy[1]), 0.0]]])
    for name, fn in point_based.items():
        r = attempt(name, lambda fn=fn: fn(model_pts))
        if r is None:
            continue
        model = {**r[1], "points": "leaf outlines + stem" + (" + stem foot" if params.foot_xy is not None else ""),
                 "outline_smooth_slices": smooth, "stem": stem_model}
        if name == "canopy_breadth_m" and params.canopy.breadth == "points" and name in alt:
            prov[name] = {**prov[name], "alternatives": {"outlines": {"value": r[0], **model}}}
            continue
        setattr(out, name, r[0])
        prov[name] = {**model, "alternatives": {"point_cloud": alt.get(name)}}
    # maize blades closed to their midrib's base and tip (canopy.projected_area_outlines)
    ends = [(lt.midrib[0], lt.midrib[-1]) for lt in out.leaves] if params.species == "maize" else None
    if params.canopy.projected == "grid":  # the points' grid, its sparse blades filled (CanopyParams.projected, outline_fill)
        if params.canopy.outline_fill > 0:
            filled = closed_outlines(outlines, ends) if ends is not None else outlines
            r = attempt("projected_area_m2", lambda: projected_area(plant_pts, params.canopy, outlines=filled))
            if r is not None:
                out.projected_area_m2 = r[0]
                prov["projected_area_m2"] = {**r[1], "alternatives": {"grid_occupancy_1mm": alt.get("projected_area_m2")}}
        return
    r = attempt("projected_area_m2", lambda: projected_area_outlines(outlines, stem_pts, params.canopy, ends=ends))
    if r is not None:
        out.projected_area_m2 = r[0]
        prov["projected_area_m2"] = {**r[1], "alternatives": {"grid_occupancy_1mm": alt.get("projected_area_m2")}}


def stem_rings(slabs: np.ndarray, stem_diameter_m: float) -> np.ndarray:
    """The tracker's stem rings ``(z, cx, cy, r)`` rescaled so that their median radius is half the
    fitted stem diameter. The tracker's rings follow the innermost points of a noisy, leaf-base
    cluttered shell and come out several mm off (5-6 mm on a stem of 2.2 mm radius), which inflates
    the canopy hull; the cylinder fit (``stem_diameter``) is the better radius, the rings keep the
    stem's axis and taper. Without a finite diameter the rings are returned unchanged."""
    sl = np.array(slabs, dtype=np.float64, copy=True)
    med = float(np.median(sl[:, 3])) if len(sl) else 0.0
    if np.isfinite(stem_diameter_m) and stem_diameter_m > 0 and med > 0:
        sl[:, 3] *= 0.5 * stem_diameter_m / med
    return sl


def _apex_ring(stem_pts: np.ndarray, nodes: list[float], params: StemParams, leaf_pts: np.ndarray) -> tuple[float, str]:
    """The stem rings' diameter for the canopy hull where ``stem_diameter_m`` is not observable
    (its internode is the youngest, inside the sheath): the same fit taken there anyway
    (``apex_internode="fit"``). Within the sheath's noise it is still about the stem's width; the
    tracker's raw rings were about twice it and inflated the hulls of 3-leaf plants (two-sided row
    R301_6 +14.1 -> +11.9 %, D435i turntable M108 +3.8 -> -0.4 %). The value goes to the hull's
    provenance only; the trait stays NaN with its reason."""
    try:
        return stem_diameter(stem_pts, nodes, replace(params, apex_internode="fit", wrapped_internode="fit"), leaf_points=leaf_pts)[0], "apex internode fit (hull only)"
    except AnalysisError:
        return float("nan"), "tracker rings"


def _radius_at(seg: OrganSegmentation, leaf_index: int) -> float | None:
    """Stem radius at the leaf's insertion (maize); sugar beet leaves start at the crown."""
    if seg.params.get("species") != "maize":
        return None
    sl = seg.stem.slabs
    return float(np.interp(seg.insertions_z[leaf_index - 1], sl[:, 0], sl[:, 3]))


def _as_points(cloud: Any) -> np.ndarray:
    if hasattr(cloud, "points"):
        return np.asarray(cloud.points, dtype=np.float64)
    return np.asarray(cloud, dtype=np.float64).reshape(-1, 3)


def plant_organ_params(params: PlantParams) -> OrganParams:
    """The segmentation parameters :func:`measure_plant` uses: the organs' own, with the plant's
    species and soil tolerance."""
    o = params.organs
    if o.species != params.species or o.soil_tolerance_m != params.soil_tolerance_m:
        o = replace(o, species=params.species, soil_tolerance_m=params.soil_tolerance_m)
    return o


#: ``measure_plant(join=...)``: given the points and their segmentation, the (keep, drop) leaf
#: pairs that are one leaf in pieces
Join = Callable[[np.ndarray, OrganSegmentation], list[tuple[int, int]]]

#: the longest gap a joined leaf's midrib and strips run across (LeafParams.bridge_gap_m)
JOINED_LEAF_GAP_M = 0.10


def measure_plant(cloud: Any, params: PlantParams = PlantParams(), plant_id: str = "", session_id: str = "",
                  join: Join | None = None) -> PlantTraits:
    """Segment ``cloud`` (numpy (N, 3) or an open3d PointCloud) into organs and measure every trait.
    ``join`` names leaves the segmentation found in pieces (segment.row.stray_leaves); each is
    measured across its gap (``JOINED_LEAF_GAP_M``)."""
    pts = _as_points(cloud)
    out = PlantTraits(plant_id=plant_id, session_id=session_id, n_points=len(pts))
    pts_ok = pts[np.isfinite(pts).all(axis=1)]
    if len(pts_ok) < params.min_points:
        out.status = f"failed: cloud has {len(pts_ok)} finite points, fewer than {params.min_points}"
        out.labels = np.zeros(len(pts), dtype=np.int64)
        return out
    if pts_ok[:, 2].max() <= params.soil_tolerance_m:
        out.status = "failed: no points above the soil plane; the cloud holds no plant (check --up and --units)"
        out.labels = np.zeros(len(pts), dtype=np.int64)
        return out
    organ_params = plant_organ_params(params)
    prov: dict[str, Any] = {}
    labels = np.zeros(len(pts), dtype=np.int64)
    finite = np.isfinite(pts).all(axis=1)
    seg: OrganSegmentation | None = None
    joined: set[int] = set()
    try:
        seg = segment_organs(pts_ok, organ_params)
        if join is not None:
            now = {i: i for i in range(1, seg.leaf_count + 1)}  # the found leaves' indices as leaves are joined
            kept: list[int] = []
            for keep, drop in join(pts_ok, seg):
                k, d = now[keep], now[drop]
                if k == d:
                    continue
                seg = join_leaves(seg, k, d)
                now = {i: (k if j == d else j) for i, j in now.items()}
                now = {i: j - 1 if j > d else j for i, j in now.items()}
                kept.append(keep)
            joined = {now[k] for k in kept}
            if joined:
                prov["joined_leaves"] = {"leaves": sorted(joined), "bridge_gap_m": JOINED_LEAF_GAP_M, "method": "segment.row.stray_leaves"}
        labels[finite] = seg.labels
        prov["segmentation"] = {"method": seg.method, "source": "stem ring tracking; leaves split by persistent geodesic tips (ToMATo, Chazal et al. 2013); seeds 001/002 Euclidean recovery", **seg.params}
    except AnalysisError as e:
        out.problems.append(f"segmentation: {e}")
    out.labels, out.segmentation = labels, seg
    plant_pts = pts[(labels != LABEL_SCENE)] if seg is not None else pts_ok[pts_ok[:, 2] > params.soil_tolerance_m]

    def attempt(name: str, fn: Any) -> Any:
        try:
            return fn()
        except (AnalysisError, ValueError, np.linalg.LinAlgError) as e:
            out.problems.append(f"{name}: {e}")
            if isinstance(e, NotObservableError):
                prov[name] = {"status": "not_observable", "reason": str(e)}
            return None

    out.height_m = attempt("height_m", lambda: plant_height(plant_pts, params.height)) or out.height_m
    prov["height_m"] = {"method": params.height.method, "source": {"soil_plane": "seed 003", "zrange": "seed 001 eq. 3", "sphere": "seed 000 eq. 16"}[params.height.method], "top_quantile": params.height.top_quantile}
    out.height_zrange_m = attempt("height_zrange_m", lambda: height_zrange(plant_pts, params.height)) or out.height_zrange_m
    prov["height_zrange_m"] = {"method": "zrange", "source": "seed 001 eq. 3 / seed 002 eq. 7"}
    out.height_sphere_m = attempt("height_sphere_m", lambda: height_sphere(plant_pts, params.height)) or out.height_sphere_m
    prov["height_sphere_m"] = {"method": "sphere", "source": "seed 000 §2.5.1 eq. 16"}

    ring: tuple[float, str] = (float("nan"), "tracker rings")
    if seg is not None:
        stem_pts = pts[labels == LABEL_STEM]
        centre = seg.stem.centre_xy
        leaf_params = replace(params.leaf, petiole=params.species == "sugar_beet") if params.leaf.petiole != (params.species == "sugar_beet") else params.leaf
        for i in range(1, seg.leaf_count + 1):
            # maize: (insertion height, stem top) for leaf.extend_down_stem (the youngest leaf's sheath)
            sheath = (seg.insertions_z[i - 1], seg.stem.top_z) if params.species == "maize" else None
            lp = replace(leaf_params, bridge_gap_m=JOINED_LEAF_GAP_M) if i in joined else leaf_params
            lt = attempt(f"leaf {i}", lambda i=i, sh=sheath, lp=lp: leaf_traits(pts[labels == leaf_label(i)], centre, lp, _radius_at(seg, i), sh))
            if lt is not None:
                out.leaves.append(replace(lt, segment_label=leaf_label(i)))
        if params.species == "maize":
            # nodes: where each blade leaves the stem zone (the segmentation's insertions): median
            # |error| 1.8 mm on the D435i turntable benchmark's 122 leaves, 1.6 mm on the Kinect's,
            # against 6.4 and 4.0 mm for the leaves' bases prolonged to the stem surface (extend_to_stem)
            nodes, node_source = list(seg.insertions_z), "segmentation insertions"
            # the fit's band is wider than the labels' stem shell (segment.organs._refine_rings), and
            # the leaves' points beyond it let the fit drop blade bases fused with the stem (stem.py module doc)
            band = np.zeros(len(pts), dtype=bool)
            band[finite] = stem_fit_mask(pts_ok, seg, organ_params.soil_tolerance_m)
            fit_pts, blade_pts = pts[band], pts[(labels >= leaf_label(1)) & ~band]
            r = attempt("stem_diameter_m", lambda: stem_diameter(fit_pts, nodes, params.stem, leaf_points=blade_pts))
            if r is not None:
                out.stem_diameter_m, prov["stem_diameter_m"] = r[0], {**r[1], "nodes": node_source, "band_beyond_shell_m": round(seg.stem.fit_band_m, 6)}
                ring = (r[0], "stem_diameter_m")
            elif prov.get("stem_diameter_m", {}).get("status") == "not_observable":
                ring = _apex_ring(fit_pts, nodes, params.stem, blade_pts)
            r = attempt("stem_height_m", lambda: stem_height(stem_pts, params.stem))
            if r is not None:
                out.stem_height_m, prov["stem_height_m"] = r
        out.leaf_count = seg.leaf_count
        prov["leaf_count"] = {"method": "organ_segmentation", "source": "the leaves the organ segmentation found (the segmentation entry)"}
        if out.leaves:
            out.total_leaf_area_m2 = float(sum(lt.area_m2 for lt in out.leaves))
            out.total_leaf_area_lxw_m2 = float(sum(lt.area_lxw_m2 for lt in out.leaves))
            out.total_leaf_area_075lxw_m2 = float(sum(lt.area_075lxw_m2 for lt in out.leaves))
            # area-weighted, as the truth (docs/sim.md) and as a canopy's light interception sees it
            a = np.array([lt.area_m2 for lt in out.leaves])
            inc = np.array([lt.inclination_deg for lt in out.leaves])
            ok = np.isfinite(inc) & (a > 0)
            out.mean_leaf_inclination_deg = float(np.sum(a[ok] * inc[ok]) / np.sum(a[ok])) if ok.any() else float("nan")
            prov["leaves"] = out.leaves[0].provenance
            prov["total_leaf_area_m2"] = {"method": "sum_of_leaf_areas", "leaf_area": out.leaves[0].provenance["area_m2"]}
            if params.ground_area_m2:
                out.leaf_area_index = out.total_leaf_area_m2 / params.ground_area_m2
                prov["leaf_area_index"] = {"method": "total_leaf_area / ground_area", "ground_area_m2": params.ground_area_m2, "source": "seed 000 §5 (LAI definition)"}
        else:
            out.problems.append("no leaves found")
    _canopy(out, plant_pts, pts[labels == LABEL_STEM] if seg is not None else np.empty((0, 3)), params, prov, attempt, ring)
    out.provenance = prov
    if out.problems:
        measured = np.isfinite(out.height_m)
        out.status = ("partial: " if measured else "failed: ") + "; ".join(out.problems)
    return out
