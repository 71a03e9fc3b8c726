"""``reconstruct_session``: a session store -> one fused, filtered, levelled plant cloud (ISSUE 7).

Stages (each timed and counted in the report): read + deproject every view (early voxel
down-sampling keeps a 36-view 1280x720 session small) -> poses (turntable: axis + angles + colored
ICP pose graph; continuous rotation: views selected evenly by angle from the frames first,
reconstruct/continuous.py; platform: total station + IMU, or seed 003's SIFT odometry) -> merge + voxel grid
(seed 003: 1 mm) -> statistical (seed 004) and radius (seed 003) outlier removal -> RANSAC soil plane
and Rodrigues levelling (seed 002 eq. 1-6) -> pot / plate removal -> Euclidean background removal
(seed 001) -> optional colour filter (seed 001 / 002 / 003).

Output frame (the "plant frame", used by analysis.segment and analysis.traits): metres,
right-handed, z up = the soil plane's normal, the soil plane at z = 0. Turntable sessions: x = y = 0
on the turntable axis. Platform sessions: x along the direction of travel (total-station frame
axes when pose streams exist; the first frame's camera otherwise), the ground plane at z = 0.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d

from phenorig.analysis.deproject import EDGE_MODES, DeprojectParams, deproject
from phenorig.analysis.errors import CalibrationError, RegistrationError, TooFewViewsError
from phenorig.analysis.filters import (
    Plane,
    apply_mask,
    exg_otsu_mask,
    g_minus_r_mask,
    level_to_plane,
    radius_outlier_removal,
    remove_background,
    remove_pot,
    statistical_outlier_removal,
    table1_color_mask,
)
from phenorig.analysis.filters._util import select
from phenorig.analysis.reconstruct import platform as plat
from phenorig.analysis.reconstruct.axis import CharucoBoard, TurntableAxis, calibrate_axis_charuco, estimate_axis_from_data
from phenorig.analysis.reconstruct.continuous import ContinuousParams
from phenorig.analysis.reconstruct.framing import FramingParams, check_crop_wall, check_framing
from phenorig.analysis.reconstruct.freespace import DepthBuffers, FreeSpaceParams, restore_unseen_through
from phenorig.analysis.reconstruct.registration import Edge, RegistrationParams, deterministic_threads, prepare, register_views
from phenorig.analysis.reconstruct.turntable import angular_coverage_deg, crop_cylinder, initial_poses, merge
from phenorig.analysis.segment.row import top_down_view
from phenorig.analysis.store_io import Session, open_session

COLOR_FILTERS = ("auto", "none", "table1", "g_minus_r", "exg_otsu")


@dataclass(frozen=True)
class ReconstructParams:
    """Every knob of :func:`reconstruct_session`, with the papers' defaults where they give one.

    ``stride`` (deproject every Nth pixel) is a spacing, not a pixel count: every 2nd pixel of a
    1280x720 D435i (fx ~ 640) is 2.3 mm apart at 0.75 m, ample after fusing 36 views, but every
    2nd pixel of the Kinect v2's fixed 512x424 depth (fx 365) or a 640x480 D435i (fx ~ 383) is
    4-5.5 mm apart: a small plant then keeps ~20 points per view above the soil, colored ICP finds
    no correspondences and the radius filter strips the leaves. ``None`` picks the stride from the
    depth intrinsics (:func:`auto_stride`).

    ``ror_radius_m``: seed 003's 12 neighbours in 2 mm assume its full-density D435i cloud; after the
    1 mm voxel grid a surface holds ~12 points in a 2 mm ball only where it is perfectly sampled
    (thin leaves seen from few views are not), so we count 12 in 5 mm.
    """

    camera: str | None = None
    calibration_store: str | None = None  # a ChArUco calibration session of the plate
    charuco: CharucoBoard | None = None  # None: from the calibration session's / this session's config
    # "auto": a calibration session, else the plate's board when one is known, else the data;
    # "data": the data alone (a board hidden under leaves, or a check of the board's axis)
    axis: str = "auto"
    stride: int | None = None  # None: auto_stride() from the depth camera's focal length
    stride_spacing_m: float = 0.0025  # auto stride: the coarsest pixel step whose spacing at 0.75 m stays below this
    depth_range_m: tuple[float, float] = (0.2, 1.6)
    edge_jump_rel: float | str | None = "auto"  # deproject.DeprojectParams; "auto": EDGE_JUMP_REL by sensor_kind; None: no flying-pixel filter
    flying_tolerance_rel: float = 0.01  # deproject.flying_pixels: mixed returns only, thin structures kept
    # "auto": "snap" on time-of-flight cameras (Kinect v2: mixed margin pixels keep their ray,
    # deproject.snap_mixed_pixels), "mixed" otherwise; "jump": drop every depth-edge pixel (the old
    # rule; loses Kinect petioles)
    edge_mode: str = "auto"
    # edge fattening of stereo depth (deproject.stereo_fattening); None: from the camera, 1 px for
    # the D4xx stereo cameras (sensor_kind), 0 for time of flight
    stereo_erode_px: int | None = None
    view_voxel_m: float = 0.0015
    registration: RegistrationParams = RegistrationParams()
    refine: bool = True
    min_views: int = 3
    turntable_step_deg: float = 10.0
    continuous: ContinuousParams | None = None  # continuous rotation; None: 360 / turntable_step_deg views per turn
    # turntable: the views are cropped to this cylinder about the axis (reconstruct/framing.py
    # check_crop_wall reports a plant reaching it); a 10-leaf maize spreads 0.45 m from its axis
    crop_radius_m: float = 0.6
    crop_z_m: tuple[float, float] = (-0.08, 1.6)
    output_voxel_m: float = 0.001  # seed 003
    sor_neighbors: int = 20  # seed 004
    sor_std_ratio: float = 1.0  # seed 004
    ror_points: int = 12  # seed 003
    ror_radius_m: float = 0.005
    soil_threshold_m: float = 0.004
    soil_axis_radius_m: float = 0.06
    soil_tolerance_m: float = 0.006
    background_tolerance_m: float = 0.01
    background_reattach_m: float = 0.04  # turntable: clusters this close to the plant are the plant's (blades on unresolved petioles; remove_background)
    background_reattach_min_z_m: float = 0.04  # ... when they reach this high above the soil (the pot rim and clods do not)
    color_filter: str = "auto"  # auto: none on a turntable (pot removal suffices), exg_otsu on rows (seed 003)
    # points whose colour pixel shows a nearer surface (deproject.colour_occluded) carry an
    # occluder's colour: "neighbours" lets them skip the colour filter and keeps those higher than
    # occlusion_ground_m above the ground, and lower ones within occlusion_neighbour_m of a plant
    # point that passed it (_restore_occluded); "drop", "keep" (as any point); "auto": neighbours
    # where the colour filter decides what is plant (rows) and the colour camera sits at least
    # occlusion_baseline_m from the depth camera, keep otherwise (deproject_params)
    color_occlusion: str = "auto"
    occlusion_baseline_m: float = 0.03
    occlusion_ground_m: float = 0.02
    occlusion_neighbour_m: float = 0.005
    platform_step_m: float = 0.05
    # under top-down cameras (segment.row.top_down_view of the track's poses) a frame every this
    # much travel: a low blade shows between the upper leaves in a few oblique frames only, which
    # the 5 cm selection mostly skips (docs/analysis-reconstruct.md); None: platform_step_m
    nadir_step_m: float | None = 0.02
    # pose streams: the local-quadratic windows (reconstruct/platform.py module doc); None: the raw
    # streams interpolated
    pose_smoothing: plat.PoseSmoothing | None = plat.PoseSmoothing()
    platform_icp: bool = False  # optional: ICP on flat rows slides along the track (see docs)
    # platform: points the outlier filters dropped go back when no frame saw through them
    # (reconstruct/freespace.py, FreeSpaceParams()); off by default: its gain on the top-down rows
    # did not hold on other plants (docs/analysis-reconstruct.md)
    free_space: FreeSpaceParams | None = None
    platform: dict[str, Any] | None = field(default=None, hash=False)  # overrides config["platform"]
    framing: FramingParams = FramingParams()  # turntable: is the whole plant in view (reconstruct/framing.py)
    threads: int | None = 1  # Open3D threads; 1: bit-identical output run to run (registration.deterministic_threads)

    def __post_init__(self) -> None:
        if self.color_filter not in COLOR_FILTERS:
            msg = f"color_filter {self.color_filter!r} is not one of {', '.join(COLOR_FILTERS)}"
            raise ValueError(msg)
        if self.min_views < 2:
            msg = f"min_views must be >= 2, got {self.min_views}"
            raise ValueError(msg)
        if self.axis not in ("auto", "data"):
            msg = f"axis {self.axis!r} is not one of auto, data"
            raise ValueError(msg)
        if self.color_occlusion not in ("auto", "neighbours", "drop", "keep"):
            msg = f"color_occlusion {self.color_occlusion!r} is not one of auto, neighbours, drop, keep"
            raise ValueError(msg)
        if isinstance(self.edge_jump_rel, str) and self.edge_jump_rel != "auto":
            msg = f"edge_jump_rel {self.edge_jump_rel!r} is not a fraction of the depth, 'auto' or None"
            raise ValueError(msg)
        if self.edge_mode not in (*EDGE_MODES, "auto"):
            msg = f"edge_mode {self.edge_mode!r} is not one of auto, {', '.join(EDGE_MODES)}"
            raise ValueError(msg)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class ReconstructionResult:
    """The plant cloud and what produced it.

    cloud: the plant (soil, pot, plate, background removed), plant frame (module doc).
    scene: the filtered, levelled scene before soil / pot / background removal (plant frame).
    soil_plane: the fitted soil / ground plane in the plant frame (z = 0 up to the fit: (0, 0, 1, 0)).
    view_poses: per used view, its colour-camera -> plant-frame 4x4 pose.
    report: JSON-able dict: views used / rejected, registration figures, points kept per stage, timings.
    """

    cloud: o3d.geometry.PointCloud
    scene: o3d.geometry.PointCloud
    soil_plane: Plane
    view_poses: list[np.ndarray]
    report: dict[str, Any] = field(default_factory=dict)


class _Timer:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.marks: dict[str, float] = {}
        self._last = self.t0

    def mark(self, name: str) -> None:
        now = time.perf_counter()
        self.marks[name] = round(self.marks.get(name, 0.0) + now - self._last, 3)
        self._last = now


def _to_cloud(points: np.ndarray, colors: np.ndarray | None) -> o3d.geometry.PointCloud:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if colors is not None:
        pc.colors = o3d.utility.Vector3dVector(colors)
    return pc


def _transformed(cloud: o3d.geometry.PointCloud, T: np.ndarray) -> o3d.geometry.PointCloud:
    """Points only, moved by T (for crop masks; colours and normals are not needed)."""
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(cloud.points) @ T[:3, :3].T + T[:3, 3]))


def _board_from_config(config: dict[str, Any]) -> CharucoBoard | None:
    for sect in (config.get("charuco"), (config.get("turntable") or {}).get("charuco"), (config.get("rig") or {}).get("charuco")):
        if isinstance(sect, dict):
            return CharucoBoard.from_dict(sect)
    return None


def _charuco_axis(store: str, params: ReconstructParams) -> TurntableAxis:
    """Axis from a calibration session (every frame's colour image and turntable angle)."""
    cal = open_session(store, params.camera, turntable_step_deg=params.turntable_step_deg, min_views=3,
                       continuous=params.continuous)
    if cal.angles_deg is None or not cal.has_color:
        msg = f"calibration session {store} has no turntable angles or no colour frames; record it with the turntable and colour on"
        raise CalibrationError(msg)
    board = params.charuco or _board_from_config(cal.config) or CharucoBoard()
    images = [cal.view(k).color for k in range(len(cal))]
    c = cal.model.color
    K = np.array([[c.fx, 0, c.ppx], [0, c.fy, c.ppy], [0, 0, 1.0]])
    dist = np.asarray(c.coeffs if c.model in ("brown_conrady", "modified_brown_conrady") else (0.0,) * 5, float)
    return calibrate_axis_charuco(images, list(cal.angles_deg), K, dist, board)  # type: ignore[arg-type]


def auto_stride(depth_fx_px: float, spacing_m: float = 0.0025, distance_m: float = 0.75) -> int:
    """The largest pixel step whose sample spacing at ``distance_m`` (the rigs' working distance)
    stays <= ``spacing_m``; 1 for low-resolution depth (Kinect v2, 640x480 D435i), 2 for 1280x720."""
    pitch = distance_m / max(float(depth_fx_px), 1e-9)
    return max(1, int(spacing_m / pitch))


def effective_stride(params: ReconstructParams, sess: Session) -> int:
    return int(params.stride) if params.stride is not None else auto_stride(sess.model.depth.fx, params.stride_spacing_m)


#: net edge fattening (pixels along the rows, on the edges facing away from the occlusion shadow)
#: of each camera family's depth, see deproject.stereo_fattening. D4xx: the matching window spreads
#: the foreground about half a window past a depth edge and the jump it leaves is invalidated, a
#: net pixel (the simulator's D435i model: 2 px spread, 1 px invalid band). It is a pixel count, so
#: it holds at every resolution; a real unit's preset (window size) can change it: check it on a
#: recording of a plate edge (ReconstructParams.stereo_erode_px overrides it)
STEREO_FATTENING_PX = {"stereo": 1, "tof": 0, "unknown": 0}

#: the depth jump (fraction of the depth) that makes a pixel a depth-edge pixel whose depth the
#: flying-pixel filter checks (deproject.flying_pixels). A time-of-flight pixel mixes the returns of
#: both sides, and a mixed return jumps only part of the way to either: at 3 % (36 mm at 1.2 m) the
#: Kinect v2's returns between a seedling's lowest leaf and the ground a few cm behind it stayed, and
#: on the two-sided row they fused into a 68-point false leaf 16 mm off R301_6's first leaf (2 %:
#: leaf count 80 -> 90 %, hull 12.3 -> 7.8 %, total leaf area 6.6 -> 4.7 % MAPE, the turntable
#: Kinect v2 figures within 0.7 points). Stereo depth has no mixed returns; there 2 % only ate leaf
#: margins (D435i maize total leaf area 2.94 -> 3.94 %, projected area 1.00 -> 1.64 %)
EDGE_JUMP_REL = {"tof": 0.02, "stereo": 0.03, "unknown": 0.03}


def sensor_kind(sess: Session) -> str:
    """"stereo" (RealSense D4xx), "tof" (Kinect v2 / Azure Kinect) or "unknown", from the stored
    DeviceInfo model name, else the camera stream's name."""
    model = str((sess.info.get("camera_info") or {}).get("model", "")).lower() + " " + str(sess.camera).lower()
    if "kinect" in model or "tof" in model:
        return "tof"
    if "realsense" in model or "d4" in model:
        return "stereo"
    return "unknown"


def deproject_params(params: ReconstructParams, sess: Session) -> DeprojectParams:
    """The per-view deprojection parameters, with the sensor-dependent edge handling resolved."""
    kind = sensor_kind(sess)
    mode = params.edge_mode if params.edge_mode != "auto" else ("snap" if kind == "tof" else "mixed")
    erode = params.stereo_erode_px if params.stereo_erode_px is not None else STEREO_FATTENING_PX[kind]
    jump = EDGE_JUMP_REL[kind] if params.edge_jump_rel == "auto" else params.edge_jump_rel
    occl = params.color_occlusion
    if occl == "auto":
        # the band of ground a leaf edge paints is baseline x f x (1/z_leaf - 1/z_ground) wide: a
        # Kinect v2 (52 mm) at 45 deg over seedlings ~3 px, a D435i (15 mm) looking down < 1 px,
        # below the colour lookup's own rounding, where the flagged points are mostly plant
        baseline = float(np.linalg.norm(sess.model.depth_to_color[:3, 3]))
        occl = "neighbours" if sess.angles_deg is None and baseline >= params.occlusion_baseline_m else "keep"
    return DeprojectParams(depth_range_m=params.depth_range_m, stride=effective_stride(params, sess), edge_jump_rel=jump,
                           flying_tolerance_rel=params.flying_tolerance_rel, edge_mode=mode, stereo_erode_px=int(erode),
                           color_occluded={"neighbours": "flag"}.get(occl, occl))


def _read_views(sess: Session, ks: list[int], params: ReconstructParams, timer: _Timer
                ) -> tuple[list[o3d.geometry.PointCloud], list[dict[str, Any]], list[o3d.geometry.PointCloud]]:
    """Per view: the cloud, its info, and the points whose colour is an occluder's
    (``DeprojectParams.color_occluded = "flag"``; empty clouds otherwise)."""
    dp = deproject_params(params, sess)
    clouds, infos, hidden = [], [], []
    for k in ks:
        v = sess.view(k)
        timer.mark("read")
        d = deproject(v.depth, sess.model, v.color, dp)
        occ = d.occluded if d.occluded is not None else np.zeros(len(d.points), dtype=bool)
        cols = d.colors[~occ] if d.colors is not None else None
        pc = _to_cloud(d.points[~occ], cols).voxel_down_sample(params.view_voxel_m)
        hidden.append(_to_cloud(d.points[occ], None).voxel_down_sample(params.view_voxel_m))
        timer.mark("deproject")
        clouds.append(pc)
        infos.append({"view": k, "frame_index": v.index, "angle_deg": v.angle_deg, "deproject": d.counts, "points": len(pc.points)})
    return clouds, infos, hidden


def _edge_summary(n: int, edges: list[Edge]) -> list[dict[str, Any]]:
    out = []
    for i in range(n):
        mine = [e for e in edges if i in (e.source, e.target)]
        ok = [e for e in mine if e.ok]
        out.append({
            "edges": len(mine),
            "edges_ok": len(ok),
            "fitness": round(float(np.mean([e.fitness for e in (ok or mine)])), 4) if mine else None,
            "inlier_rmse_m": round(float(np.mean([e.inlier_rmse for e in (ok or mine)])), 6) if mine else None,
            "accepted": bool(ok) or not mine,
            "reason": "" if ok or not mine else "; ".join(sorted({e.reason for e in mine})),
        })
    return out


def _accept_views(infos: list[dict[str, Any]], edges: list[Edge] | None, report: dict[str, Any]) -> list[int]:
    """Per-view registration figures into ``infos`` and the report's ``views`` / ``views_used`` /
    ``views_rejected``; returns the indices of the accepted views (all of them without ``edges``:
    registration was off)."""
    summary = _edge_summary(len(infos), edges) if edges is not None else [{"accepted": True} for _ in infos]
    for info, s in zip(infos, summary, strict=True):
        info.update(s)
    used = [i for i, s in enumerate(summary) if s["accepted"]]
    report["views"] = infos
    report["views_used"] = used
    report["views_rejected"] = [i for i in range(len(infos)) if i not in used]
    return used


def _horizontal_planes(cloud: o3d.geometry.PointCloud, threshold: float, max_planes: int = 6) -> list[tuple[Plane, np.ndarray]]:
    """Up to ``max_planes`` RANSAC planes within 25 deg of +z, each with its inlier points."""
    pts = np.asarray(cloud.points)
    out = []
    remaining = np.arange(len(pts))
    o3d.utility.random.seed(0)
    for _ in range(max_planes):
        if len(remaining) < 100:
            break
        sub = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts[remaining]))
        model, inl = sub.segment_plane(threshold, 3, 500)
        inl = np.asarray(inl, dtype=np.int64)
        if len(inl) < 30:
            break
        plane = Plane(*(float(v) for v in model))
        plane = plane if plane.c >= 0 else plane.flipped()
        if plane.c >= np.cos(np.radians(25.0)):
            out.append((plane, pts[remaining[inl]]))
        remaining = np.delete(remaining, inl)
    return out


def _refit(plane: Plane, pts: np.ndarray, threshold: float, converge: bool = False) -> Plane:
    """Least-squares plane through the full-resolution inliers (RANSAC's plane is only as good as
    its best 3-point sample). ``converge``: a band of 2.5 x ``threshold`` about the plane, repeated
    on the new plane until it moves less than 0.1 mm (at most 20 times). One refit in the RANSAC
    band keeps part of RANSAC's offset: rough ground's heights are flat-topped, and a band within
    them has a mean wherever it sits. On the simulated seedling row the ground plane came out
    1.6 mm apart for two point orders of the same merged cloud (RANSAC's draws differ)."""
    band = 2.5 * threshold if converge else threshold
    for _ in range(20 if converge else 1):
        inl = pts[np.abs(plane.signed_distance(pts)) < band]
        if len(inl) < 3:
            return plane
        c = inl.mean(axis=0)
        n = np.linalg.svd(inl - c, full_matrices=False)[2][2]
        n = n if n @ plane.normal > 0 else -n
        new = Plane(float(n[0]), float(n[1]), float(n[2]), float(-n @ c))
        moved = abs(new.signed_distance(c[None])[0] - plane.signed_distance(c[None])[0])
        plane = new
        if moved < 1e-4:
            break
    return plane


def _lowest_surface_z(pts: np.ndarray, radius: float, bin_m: float = 0.002, frac: float = 0.25) -> float | None:
    """Height of the lowest dense surface near the turntable axis (z of a tt-frame cloud).

    Within ``radius`` of the axis nothing below the soil is visible (the pot hides the plate and its
    own inside; ``radius`` stays inside the pot's foot so its tapered outer wall is excluded), and the
    plant stands above it: the soil is the first height bin holding >= ``frac`` of the fullest bin,
    followed up to its local peak. Sparse flying pixels below the soil stay under ``frac``."""
    near = pts[np.hypot(pts[:, 0], pts[:, 1]) < radius]
    if len(near) < 50:
        return None
    z = near[:, 2]
    edges = np.arange(z.min(), z.max() + 2 * bin_m, bin_m)
    if len(edges) < 2:
        return float(np.median(z))
    h = np.convolve(np.histogram(z, bins=edges)[0], np.ones(3) / 3.0, mode="same")
    k = int(np.argmax(h >= frac * h.max()))
    while k + 1 < len(h) and h[k + 1] >= h[k]:
        k += 1
    return float(0.5 * (edges[k] + edges[k + 1]))


def _soil_near_axis(pts: np.ndarray, params: ReconstructParams, log: list[dict[str, Any]]) -> Plane | None:
    """Turntable soil plane from the lowest dense surface near the axis (:func:`_lowest_surface_z`),
    fitted by RANSAC + least squares to the near-axis points of a slab about it; None when the soil
    is not visible there (the plant hides it) or no horizontal plane fits."""
    r = params.soil_axis_radius_m
    z0 = _lowest_surface_z(pts, r)
    if z0 is None:
        return None
    near = pts[(np.hypot(pts[:, 0], pts[:, 1]) < r) & (np.abs(pts[:, 2] - z0) < max(4 * params.soil_threshold_m, 0.012))]
    if len(near) < 50:
        return None
    o3d.utility.random.seed(0)
    model, inl = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(near)).segment_plane(params.soil_threshold_m, 3, 500)
    plane = Plane(*(float(v) for v in model))
    plane = plane if plane.c >= 0 else plane.flipped()
    ok = plane.c >= np.cos(np.radians(25.0)) and len(inl) >= 50
    log.append({"method": "near_axis", "z_m": round(z0, 4), "inliers": len(inl), "candidate": bool(ok)})
    return _refit(plane, near, params.soil_threshold_m) if ok else None


def _soil_plane(scene: o3d.geometry.PointCloud, params: ReconstructParams, turntable: bool, log: list[dict[str, Any]]) -> Plane:
    """The soil (turntable) or ground (platform) plane of a z-up scene.

    Platform: the largest horizontal plane (seed 002 / 003 / 004 RANSAC). Turntable: a pot's soil
    is a small disc above the larger plate and table, so "largest" is wrong (seed 002 §4 warns the
    same). First choice: the lowest dense surface within ``soil_axis_radius_m`` of the axis
    (:func:`_soil_near_axis`). RANSAC over the whole scene is only the fallback (the plant hides the
    soil near the axis): the highest horizontal plane whose inliers form a filled disc centred on
    the axis. It is the fallback because it fails on the cases the first choice handles: a noisy
    plate yields several slices that use up the plane budget before the soil is found (the plate
    is taken for the soil and the pot kept), and a noisy soil's upper tail with the pot rim is a
    "plane" 1 cm above the soil.
    """
    pts = np.asarray(scene.points)
    if len(pts) < 200:
        msg = f"only {len(pts)} points left before the soil-plane fit; check the depth range and crop parameters"
        raise RegistrationError(msg)
    if turntable:
        near = _soil_near_axis(pts, params, log)
        if near is not None:
            return near
    coarse = scene.voxel_down_sample(max(0.005, params.soil_threshold_m))
    cands = _horizontal_planes(coarse, params.soil_threshold_m)
    if not turntable:
        if not cands:
            msg = "no horizontal ground plane found; the ground must be in view (check the depth range / mount tilt)"
            raise RegistrationError(msg)
        return _refit(max(cands, key=lambda c: len(c[1]))[0], pts, params.soil_threshold_m, converge=True)
    good = []
    for plane, inl in cands:
        centre = inl[:, :2].mean(axis=0)
        r = np.linalg.norm(inl[:, :2] - centre, axis=1)
        filled = float(np.mean(r < 0.5 * np.quantile(r, 0.9))) if len(r) else 0.0
        ok = bool(np.linalg.norm(centre) <= params.soil_axis_radius_m and filled >= 0.1 and len(inl) >= 50)
        log.append({"z_m": round(float(np.median(inl[:, 2])), 4), "inliers": len(inl), "centre_r_m": round(float(np.linalg.norm(centre)), 4),
                    "filled": round(filled, 3), "candidate": ok})
        if ok:
            good.append((plane, inl))
    if not good:
        msg = (
            f"no soil plane found: none of {len(cands)} horizontal planes is a disc about the turntable axis; "
            "the soil must be in view (camera tilt / crop_z_m) and the axis calibration right"
        )
        raise RegistrationError(msg)
    top = max(good, key=lambda c: float(np.median(c[1][:, 2])))
    return _refit(top[0], pts, params.soil_threshold_m)


def _finish(
    merged: o3d.geometry.PointCloud, params: ReconstructParams, counts: dict[str, int], timer: _Timer,
    report: dict[str, Any], origin: np.ndarray | None, turntable: bool, occluded: o3d.geometry.PointCloud | None = None,
    free_space: tuple[DepthBuffers, list[np.ndarray]] | None = None,
) -> tuple[o3d.geometry.PointCloud, o3d.geometry.PointCloud, Plane, np.ndarray]:
    # level first: soil / pot / plate removal is a cheap height cut afterwards, so the
    # neighbourhood filters only run on the plant's points (a fifth of the scene on a turntable)
    log: list[dict[str, Any]] = []
    report["soil_candidates"] = log
    plane = _soil_plane(merged, params, turntable, log)
    scene, world2plant = level_to_plane(merged, plane, origin=origin)
    timer.mark("level")
    plant = remove_pot(scene, soil_tolerance=params.soil_tolerance_m) if turntable else select(
        scene, np.asarray(scene.points)[:, 2] > params.soil_tolerance_m
    )
    n_occluded = 0
    if occluded is not None and len(occluded.points) and plant.has_colors():
        # the points whose colour is an occluder's go through the outlier filters with the others,
        # marked by a colour no camera gives (_restore_occluded decides on them after the colour filter)
        q = np.asarray(occluded.transform(world2plant).points)
        q = q[q[:, 2] > params.soil_tolerance_m]
        n_occluded = counts["color_occluded"] = len(q)
        plant = _to_cloud(np.vstack([np.asarray(plant.points), q]), np.vstack([np.asarray(plant.colors), np.full((len(q), 3), OCCLUDED_COLOR)]))
    counts["soil_pot_removed"] = len(plant.points)
    unfiltered = plant
    plant = statistical_outlier_removal(plant, params.sor_neighbors, params.sor_std_ratio)
    counts["statistical_outlier"] = len(plant.points)
    plant = radius_outlier_removal(plant, params.ror_points, params.ror_radius_m)
    counts["radius_outlier"] = len(plant.points)
    if free_space is not None and params.free_space is not None and len(plant.points):
        plant = _restore_free_space(unfiltered, plant, free_space, world2plant, params, counts)
    timer.mark("outliers")
    if turntable:
        plant = remove_background(plant, params.background_tolerance_m, anchor=np.zeros(3), reattach_m=params.background_reattach_m,
                                  reattach_min_z=params.background_reattach_min_z_m)
        counts["background_removed"] = len(plant.points)
    # the colour-occluded points left after the outlier filters
    hidden = np.all(np.asarray(plant.colors) == OCCLUDED_COLOR, axis=1) if n_occluded else np.zeros(len(plant.points), dtype=bool)
    cf = params.color_filter if params.color_filter != "auto" else ("none" if turntable else "exg_otsu")
    if cf != "none" and plant.has_colors() and len(plant.points):
        # on rows the soil is rough: the height cut leaves clods, the colour filter removes them
        mask = {"table1": table1_color_mask, "g_minus_r": g_minus_r_mask, "exg_otsu": exg_otsu_mask}[cf](select(plant, ~hidden))
        full = np.zeros(len(hidden), dtype=bool)
        full[~hidden] = mask
        if hidden.any():
            full |= _restore_occluded(np.asarray(plant.points), full, hidden, params, counts)
        plant, hidden = apply_mask(plant, full), hidden[full]
        counts["color_filter"] = len(plant.points)
    if hidden.any():  # a kept colour-occluded point takes its nearest neighbour's colour
        _recolour(plant, hidden)
    report["color_filter"] = cf
    timer.mark("plant")
    soil = plane.transformed(world2plant)
    return plant, scene, soil, world2plant


def _restore_free_space(unfiltered: o3d.geometry.PointCloud, kept: o3d.geometry.PointCloud, free_space: tuple[DepthBuffers, list[np.ndarray]],
                        world2plant: np.ndarray, params: ReconstructParams, counts: dict[str, int]) -> o3d.geometry.PointCloud:
    """``kept`` plus the points of ``unfiltered`` the outlier filters dropped that no frame saw
    through (reconstruct/freespace.py); ``free_space``: the frames' depth buffers and their
    world -> colour-camera transforms (world: before levelling)."""
    from scipy.spatial import cKDTree

    buffers, world2cam = free_space
    pre = np.asarray(unfiltered.points)
    post = np.asarray(kept.points)
    d, _ = cKDTree(post).query(pre, distance_upper_bound=1e-7)
    dropped = np.flatnonzero(~np.isfinite(d))
    plant2world = np.linalg.inv(world2plant)
    plant2cam = [T @ plant2world for T in world2cam]
    back = restore_unseen_through(post, pre[dropped], buffers, plant2cam, params.ror_radius_m, params.free_space)
    counts["free_space_restored"] = int(back.sum())
    extra = select(unfiltered, dropped[back])
    pts = np.vstack([post, np.asarray(extra.points)])
    cols = np.vstack([np.asarray(kept.colors), np.asarray(extra.colors)]) if kept.has_colors() else None
    return _to_cloud(pts, cols)


#: the colour that marks colour-occluded points between the outlier filters and the colour filter
OCCLUDED_COLOR = -1.0


def _restore_occluded(pts: np.ndarray, passed: np.ndarray, hidden: np.ndarray, params: ReconstructParams,
                      counts: dict[str, int]) -> np.ndarray:
    """Which of the ``hidden`` points (levelled; their colour was an occluder's, so they had no say
    in the colour filter) are plant. What the filter is for, soil and clods, lies low: a hidden point
    higher than ``occlusion_ground_m`` is plant (a lower leaf's strip under an upper leaf's edge in
    the colour image: the colour camera sits to the same side in every view of a single pass, so no
    view may show it in colour, and dropping it cuts leaves apart); a lower one is plant only within
    ``occlusion_neighbour_m`` of a point that passed the filter (a stem foot); the rest is the ground
    behind leaf edges, painted with the leaf's colour."""
    from scipy.spatial import cKDTree

    out = np.zeros(len(pts), dtype=bool)
    idx = np.flatnonzero(hidden)
    if not len(idx):
        return out
    high = pts[idx, 2] > params.occlusion_ground_m
    if passed.any():
        d, _ = cKDTree(pts[passed]).query(pts[idx], distance_upper_bound=params.occlusion_neighbour_m)
        high |= d <= params.occlusion_neighbour_m
    out[idx[high]] = True
    counts["color_occluded_restored"] = int(high.sum())
    return out


def _recolour(cloud: o3d.geometry.PointCloud, marked: np.ndarray) -> None:
    """Give the ``marked`` points of ``cloud`` their nearest unmarked neighbour's colour."""
    from scipy.spatial import cKDTree

    if not marked.any() or marked.all():
        return
    pts, cols = np.asarray(cloud.points), np.asarray(cloud.colors).copy()
    _, j = cKDTree(pts[~marked]).query(pts[marked])
    cols[marked] = cols[~marked][j]
    cloud.colors = o3d.utility.Vector3dVector(cols)


def _turntable(sess: Session, params: ReconstructParams, report: dict[str, Any], timer: _Timer) -> ReconstructionResult:
    angles = np.asarray(sess.angles_deg, float)
    clouds, infos, _ = _read_views(sess, list(range(len(sess))), params, timer)
    rp = params.registration
    if params.axis == "data":
        axis = estimate_axis_from_data(clouds, list(angles), voxel=0.006)
    elif params.calibration_store:
        axis = _charuco_axis(params.calibration_store, params)
    elif params.charuco is not None or _board_from_config(sess.config) is not None:
        # the plate's board is in view in the session itself: try it, else fall back to the data
        try:
            axis = _charuco_axis(str(sess.path), params)
        except CalibrationError as exc:
            report["axis_charuco_failed"] = str(exc)
            axis = estimate_axis_from_data(clouds, list(angles), voxel=0.006)
    else:
        axis = estimate_axis_from_data(clouds, list(angles), voxel=0.006)
    report["axis"] = axis.to_dict()
    timer.mark("axis")
    poses0 = initial_poses(axis, angles)
    cropped = []
    for c, T, info in zip(clouds, poses0, infos, strict=True):
        m = crop_cylinder(_transformed(c, T), params.crop_radius_m, params.crop_z_m)
        cropped.append(select(c, m))
        info["cropped"] = int(m.sum())
    clouds.clear()
    timer.mark("crop")
    if params.refine:
        # register on what turns and has shape: the plant above the soil. The plate, pot and soil
        # are (nearly) rotation-symmetric and whatever does not turn (turntable body, table)
        # biases ICP towards "no rotation"; the soil height comes from a first merge.
        rough = merge(cropped, poses0, 2 * rp.voxel_size)
        soil0 = _soil_plane(rough, params, True, [])
        prepared = []
        for c, T in zip(cropped, poses0, strict=True):
            h = soil0.signed_distance(np.asarray(_transformed(c, T).points))
            prepared.append(prepare(select(c, h > params.soil_tolerance_m), rp.voxel_size))
        report["registration_points"] = [len(p.points) for p in prepared]
        timer.mark("prepare")
        closed = angular_coverage_deg(angles) >= 300.0
        poses, edges = register_views(prepared, poses0, rp, closed=closed)
        timer.mark("register")
        report["edges"] = [e.to_dict() for e in edges]
    else:
        poses, edges = poses0, None
    used = _accept_views(infos, edges, report)
    if len(used) < params.min_views:
        msg = (
            f"{sess.path}: only {len(used)} of {len(cropped)} views passed registration (need >= {params.min_views}); "
            "see the report's per-view fitness / RMSE: check the axis calibration, or lower registration.min_fitness"
        )
        raise RegistrationError(msg)
    counts: dict[str, int] = {"views_points": int(sum(len(cropped[i].points) for i in used))}
    merged = merge([cropped[i] for i in used], [poses[i] for i in used], params.output_voxel_m)
    counts["merged_voxel"] = len(merged.points)
    timer.mark("merge")
    plant, scene, soil, world2plant = _finish(merged, params, counts, timer, report, np.zeros(3), turntable=True)
    report["points"] = counts
    view_poses = [world2plant @ poses[i] for i in used]
    report["framing"], problems = check_framing(np.asarray(plant.points), view_poses, sess.model, sess.has_color, params.framing)
    report.setdefault("problems", []).extend(problems)
    plant2tt = np.linalg.inv(world2plant)
    report["crop_wall"], problems = check_crop_wall(np.asarray(plant.points) @ plant2tt[:3, :3].T + plant2tt[:3, 3], params.crop_radius_m, params.framing)
    report["problems"].extend(problems)
    timer.mark("framing")
    return ReconstructionResult(plant, scene, soil, view_poses, report)


def _platform_poses(sess: Session, params: ReconstructParams, report: dict[str, Any]) -> tuple[list[int], list[np.ndarray], bool]:
    """(selected views, cam2world poses, world is z-up) for a moving-platform session."""
    streams = sess.stream_names()
    r = sess.reader
    t = sess.frame_t_ns[sess.selected]
    if "totalstation" in streams:
        ts = r.stream("totalstation")
        pconf = params.platform or sess.config.get("platform") or {}
        xyz = plat.track_positions({f: ts[f][:] for f in ts.fields if f.endswith("_m")}, str(pconf.get("site_axes", "ENU")))
        imu_names = [s for s in streams if s.startswith("imu/")]
        imu_t = imu_rot = None
        if imu_names:
            imu = r.stream(imu_names[0])
            imu_t = imu.t_host_ns
            imu_rot = plat.imu_rotations({f: imu[f][:] for f in imu.fields if f in plat.IMU_FIELDS},
                                         str(imu.attrs.get("attitude_frame", "NED")))
        config = {"platform": params.platform} if params.platform else sess.config
        geom = plat.PlatformGeometry.from_config(config)
        # the mount is the depth camera's (the sensor's reference frame); our views are colour-frame
        geom = plat.PlatformGeometry(geom.prism_lever_m, geom.cam2platform @ np.linalg.inv(sess.model.depth_to_color))
        poses = plat.poses_from_streams(t, ts.t_host_ns, xyz, imu_t, imu_rot, geom, params.pose_smoothing)
        # a local origin under the first frame: site coordinates (km-scale eastings) would cost
        # precision in the 1 mm voxel grid
        origin = poses[0, :3, 3].copy()
        origin[2] = 0.0
        poses[:, :3, 3] -= origin
        report["site_origin_m"] = origin.tolist()
        pos = poses[:, :3, 3]
        travelled = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
        nadir = params.nadir_step_m is not None and top_down_view(poses)
        step = params.nadir_step_m if nadir else params.platform_step_m
        ks = list(np.unique(np.searchsorted(travelled, np.arange(0, travelled[-1] + 1e-9, step))))
        ks = [k for k in ks if k < len(t)]
        report["poses"] = {"source": "totalstation+imu" if imu_names else "totalstation", "imu": imu_names[:1],
                           "smoothing": asdict(params.pose_smoothing) if params.pose_smoothing is not None else None,
                           "step_m": step, "step": "nadir_step_m (top-down cameras)" if nadir else "platform_step_m"}
        return ks, [poses[k] for k in ks], True
    # seed 003: SIFT displacement between adjacent colour frames
    if not sess.has_color:
        msg = f"{sess.path}: moving-platform session without pose streams and without colour: no way to get poses"
        raise TooFewViewsError(msg)
    vo = plat.VisualOdometryParams(step_m=params.platform_step_m)
    ks, poses = [0], [np.eye(4)]
    ref = sess.view(0)
    matches = []
    for k in range(1, len(sess), vo.probe_every):
        cur = sess.view(k)
        res = plat.sift_displacement(ref.color, ref.depth, cur.color, cur.depth, sess.model, vo)  # type: ignore[arg-type]
        if res is None:
            continue
        disp, n = res
        if np.linalg.norm(disp) >= vo.step_m or k == len(sess) - 1:
            T = np.eye(4)
            T[:3, 3] = -disp  # the camera moved opposite to the scene's apparent displacement (matrix S)
            poses.append(poses[-1] @ T)  # cam_k -> cam_ref -> ... -> first camera
            ks.append(k)
            matches.append(n)
            ref = cur
    report["poses"] = {"source": "sift", "matches": matches}
    return ks, poses, False


def _platform(sess: Session, params: ReconstructParams, report: dict[str, Any], timer: _Timer) -> ReconstructionResult:
    ks, poses, z_up = _platform_poses(sess, params, report)
    timer.mark("poses")
    if len(ks) < params.min_views:
        msg = f"{sess.path}: only {len(ks)} frames selected along the track (need >= {params.min_views}); drive further or lower platform_step_m"
        raise TooFewViewsError(msg)
    clouds, infos, hidden = _read_views(sess, ks, params, timer)
    rp = params.registration
    if params.platform_icp:
        prepared = [prepare(c, rp.voxel_size) for c in clouds]
        poses, edges = register_views(prepared, poses, rp, closed=False)
        report["edges"] = [e.to_dict() for e in edges]
        timer.mark("register")
    else:
        edges = None
    used = _accept_views(infos, edges, report)
    if len(used) < params.min_views:
        msg = f"{sess.path}: only {len(used)} frames passed registration (need >= {params.min_views}); see the report"
        raise RegistrationError(msg)
    counts: dict[str, int] = {"views_points": int(sum(len(clouds[i].points) for i in used))}
    merged = merge([clouds[i] for i in used], [poses[i] for i in used], params.output_voxel_m, backend="numpy")
    occluded = merge([hidden[i] for i in used], [poses[i] for i in used], params.output_voxel_m, backend="numpy")
    if not z_up:
        # first camera frame: level with up = against the mean viewing direction
        fwd = np.mean([p[:3, 2] for p in poses], axis=0)
        from phenorig.analysis.filters import rodrigues_rotation

        T = np.eye(4)
        T[:3, :3] = rodrigues_rotation(-fwd)
        merged.transform(T)
        occluded.transform(T)
        poses = [T @ p for p in poses]
    counts["merged_voxel"] = len(merged.points)
    timer.mark("merge")
    fs = None
    # top-down passes only by default: there the lower canopy is seen through gaps in a few frames
    # and what the outlier filters drop includes those blades; seen from the side every blade of a
    # row is in a few dozen frames (the two-sided row's leaf samples: a median 79, sim/visibility.py),
    # the filters drop noise, and putting back what no frame saw through read its area per leaf
    # 5.85 -> 7.32 %, projected area 2.82 -> 3.46 % (bench/accuracy.py --mode stores, views="all")
    if params.free_space is not None and (params.free_space.views == "all" or top_down_view([poses[i] for i in used])):
        cell = effective_stride(params, sess) * sess.model.color.fx / sess.model.depth.fx
        fs = (DepthBuffers([np.asarray(clouds[i].points) for i in used], sess.model.color, cell, params.free_space.window),
              [np.linalg.inv(poses[i]) for i in used])
    plant, scene, soil, world2plant = _finish(merged, params, counts, timer, report, None, turntable=False, occluded=occluded, free_space=fs)
    report["points"] = counts
    return ReconstructionResult(plant, scene, soil, [world2plant @ poses[i] for i in used], report)


def reconstruct_session(store_path: str | Path, params: ReconstructParams = ReconstructParams()) -> ReconstructionResult:
    """Reconstruct one session store (see the module doc for stages and the output frame).

    Raises:
        NoCameraStreamError: the store has no camera stream with depth.
        TooFewViewsError: fewer than ``params.min_views`` views / frames.
        CalibrationError: camera calibration attrs unusable, or the turntable axis calibration /
            estimate failed.
        RegistrationError: too few views passed registration, or no soil plane.
        TurntableStreamError: a continuous turntable session without a turntable stream, or whose
            angles do not cover its frames (reconstruct/continuous.py).
        phenorig.store.StoreError: the store is missing or damaged.

    Open3D runs on ``params.threads`` threads (default 1) for the whole call, so the same store
    gives bit-identical output run to run (registration.deterministic_threads).
    """
    with deterministic_threads(params.threads):
        return _reconstruct_session(store_path, params)


def _reconstruct_session(store_path: str | Path, params: ReconstructParams) -> ReconstructionResult:
    timer = _Timer()
    sess = open_session(store_path, params.camera, turntable_step_deg=params.turntable_step_deg, min_views=1,
                        continuous=params.continuous)
    report: dict[str, Any] = {
        "store": str(store_path),
        "session_id": sess.session_id,
        "kind": sess.kind,
        "camera": sess.camera,
        "camera_info": sess.info.get("camera_info", {}),
        "frames": sess.info.get("frames"),
        "params": params.to_dict(),
    }
    report["stride"] = effective_stride(params, sess)
    dp = deproject_params(params, sess)
    report["deproject"] = {"sensor_kind": sensor_kind(sess), "edge_mode": dp.edge_mode, "stereo_erode_px": dp.stereo_erode_px,
                           "color_occluded": dp.color_occluded}
    turntable = sess.angles_deg is not None
    report["rig"] = "turntable" if turntable else "platform"
    if "continuous" in sess.info:
        report["continuous"] = sess.info["continuous"]
    if turntable and len(sess) < params.min_views:
        if "continuous" in sess.info:
            c = sess.info["continuous"]
            msg = (
                f"{store_path}: continuous turntable session gives {len(sess)} views, need >= {params.min_views}: "
                f"the plate turned {c['rotation_deg']:.1f} deg over the {c['frames'] - c.get('frames_without_angle', 0)} "
                f"frames with an angle ({c.get('frames_without_angle', 0)} of {c['frames']} outside the turntable stream); "
                "record a full turn with the turntable polled throughout, or raise continuous.views"
            )
            raise TooFewViewsError(msg)
        msg = (
            f"{store_path}: turntable session has {len(sess)} views, need >= {params.min_views} "
            "for fusion; record more stops (e.g. 36 x 10 deg)"
        )
        raise TooFewViewsError(msg)
    timer.mark("open")
    result = _turntable(sess, params, report, timer) if turntable else _platform(sess, params, report, timer)
    result.report["soil_plane"] = result.soil_plane.to_dict()
    result.report["plant_points"] = len(result.cloud.points)
    result.report["timings_s"] = timer.marks
    result.report["total_s"] = round(time.perf_counter() - timer.t0, 3)
    return result


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, float) and not np.isfinite(x):
        return None
    return x


#: artifact names written by :func:`save_result` (a contract with ``phenorig analyze`` and users)
CLOUD_FILE = "plant_cloud.ply"
SCENE_FILE = "scene_cloud.ply"
REPORT_FILE = "reconstruction.json"


def save_result(result: ReconstructionResult, out_dir: str | Path, scene: bool = False) -> dict[str, Path]:
    """Write the plant cloud (binary PLY, plant frame), optionally the levelled scene, and the JSON
    report into ``out_dir`` (created). Returns the written paths by role."""
    import json

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"cloud": out / CLOUD_FILE, "report": out / REPORT_FILE}
    o3d.io.write_point_cloud(str(paths["cloud"]), result.cloud, write_ascii=False)
    if scene:
        paths["scene"] = out / SCENE_FILE
        o3d.io.write_point_cloud(str(paths["scene"]), result.scene, write_ascii=False)
    report = dict(result.report)
    report["frame"] = "plant: metres, z up = soil normal, soil plane z = 0; turntable: x = y = 0 on the axis"
    report["view_poses_cam2plant"] = [np.round(p, 6) for p in result.view_poses]
    paths["report"].write_text(json.dumps(_jsonable(report), indent=1), encoding="utf-8")
    return paths
