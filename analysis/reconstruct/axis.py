"""The turntable rotation axis in the colour camera frame.

Two sources, tried in this order by the pipeline:

1. :func:`calibrate_axis_charuco`: a calibration session of the plate's ChArUco board (OpenCV aruco).
   The board pose (R_i, t_i) is found in every view by ``cv2.aruco.CharucoDetector`` + ``solvePnP``;
   the relative rotations R_i R_0^T all turn about the table axis (their rotation vectors give its
   direction) and the board origin satisfies t_i = R_i0 (t_0 - p) + p for every axis point p, a
   linear least-squares problem (I - R_i0) p = t_i - R_i0 t_0.
2. :func:`estimate_axis_from_data`: no calibration. The recorded angles are exact (encoder, 0.03 deg
   class), so only the axis is unknown: the normal of the dominant plane facing image-up (table,
   plate or soil) in the first view is its first direction; then :func:`search_axis_point` finds
   the axis that makes the first view, turned by each recorded angle about it, agree with three
   other views in position AND colour: a coarse-to-fine grid over the point (2-D, both rotation
   senses), over the tilt of the direction (the plane normal is 0.1-0.3 deg off: depth bias across
   a grazing table), then the point again; the point is put at the plate's top surface (as the
   ChArUco axis is) when the found plane is the table below. Why not ICP between views and a screw fit (what this
   used to do): near the axis the scene is rotation-symmetric (plate disc, pot, turntable body)
   while stereo edge artefacts are fixed to the camera, so point-to-plane ICP slides back towards
   "no rotation" (initialised at the true 20 / 40 deg it ended at 2-6 deg); the fitted axis was
   1-8 mm (up to 30 mm, run to run) off and up to 0.95 deg tilted on daemon-recorded demo stores,
   and a view at angle theta is then shifted by 2 e sin(theta / 2) (hull volume +64 %, stem
   diameter +127 % on the demo). Colour is what breaks the symmetry: the plate's print and the
   plant turn about the true axis, the black pot agrees with itself anywhere (seed 003 registers
   with colored ICP, Park et al. 2017, for the same reason); here colour only scores candidate
   axes, the angles are never moved. Measured: 0.2-1.2 mm, < 0.25 deg off, 3-8 s (loaded host).

``TurntableAxis.direction`` is oriented so that a positive change of the recorded ``angle_deg``
rotates the scene by +angle about it (right hand). ``up`` is the direction pointing away from the
plate (image up), which is +z of the plant frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import open3d as o3d

from phenorig.analysis.errors import CalibrationError


@dataclass(frozen=True)
class TurntableAxis:
    """Axis ``point`` and unit ``direction`` (colour camera frame, m), how found, and fit residual (m):
    the screw fit's for ChArUco, the RMS distance of the agreeing points (< the search radius) for
    the data axis."""

    point: np.ndarray
    direction: np.ndarray
    source: str
    residual_m: float
    n_views: int

    @property
    def up(self) -> np.ndarray:
        """The axis direction pointing up in the image (camera -y), i.e. plant-frame +z."""
        return self.direction if self.direction @ np.array([0.0, -1.0, 0.0]) >= 0 else -self.direction

    def rotation(self, angle_deg: float) -> np.ndarray:
        """4x4 rotation by ``angle_deg`` about the axis (the motion of the scene for +angle)."""
        return axis_rotation(self.point, self.direction, angle_deg)

    def to_dict(self) -> dict[str, Any]:
        return {
            "point_m": [round(float(v), 6) for v in self.point],
            "direction": [round(float(v), 6) for v in self.direction],
            "source": self.source,
            "residual_m": round(self.residual_m, 6),
            "n_views": self.n_views,
        }


def axis_rotation(point: np.ndarray, direction: np.ndarray, angle_deg: float) -> np.ndarray:
    """Homogeneous rotation by ``angle_deg`` about the line through ``point`` along ``direction``."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    R = o3d.geometry.get_rotation_matrix_from_axis_angle(d * np.radians(angle_deg))
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(point, float) - R @ np.asarray(point, float)
    return T


def screw_axis(relative: list[np.ndarray], dtheta_deg: list[float]) -> tuple[np.ndarray, np.ndarray, float]:
    """Axis (point, direction, RMS residual m) shared by rigid motions ``relative`` (4x4, all turning
    about one fixed axis by ``dtheta_deg``); direction oriented along positive ``dtheta``."""
    if len(relative) < 1:
        msg = "screw-axis fit needs at least one relative motion"
        raise CalibrationError(msg)
    acc = np.zeros(3)
    for T, dth in zip(relative, dtheta_deg, strict=True):
        R = T[:3, :3]
        ang = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
        if ang < 1e-6:
            continue
        if abs(np.sin(ang)) < 1e-3:
            continue  # half a turn: the axis of a 180 deg rotation has no sign
        w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * np.sin(ang))
        wrapped = (dth + 180.0) % 360.0 - 180.0  # 270 deg reads as -90 deg about the same axis
        acc += (w if wrapped >= 0 else -w) * ang
    if np.linalg.norm(acc) < 1e-9:
        msg = "relative motions have no rotation; the turntable did not turn between the views"
        raise CalibrationError(msg)
    d = acc / np.linalg.norm(acc)
    A = np.vstack([np.eye(3) - T[:3, :3] for T in relative])
    b = np.concatenate([T[:3, 3] for T in relative])
    p, *_ = np.linalg.lstsq(A, b, rcond=None)
    p = p - (p @ d) * d  # the point of the axis nearest the camera origin (callers slide it)
    resid = float(np.sqrt(np.mean((A @ p - b) ** 2)))
    return p, d, resid


# -- 1. ChArUco calibration ------------------------------------------------------------------


@dataclass(frozen=True)
class CharucoBoard:
    """The plate's board: squares, square and marker side (m), OpenCV dictionary name."""

    squares_x: int = 7
    squares_y: int = 5
    square_length_m: float = 0.04
    marker_length_m: float = 0.03
    dictionary: str = "DICT_5X5_100"

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CharucoBoard:
        keys = {f: d[f] for f in ("squares_x", "squares_y", "square_length_m", "marker_length_m", "dictionary") if f in d}
        return cls(**keys)


def board_poses(
    images: list[np.ndarray], K: np.ndarray, dist: np.ndarray, board: CharucoBoard, min_corners: int = 6
) -> list[np.ndarray | None]:
    """Board->camera 4x4 pose per image (None where the board is not found with >= min_corners)."""
    import cv2

    try:
        dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, board.dictionary))
    except AttributeError:
        msg = f"unknown ChArUco dictionary {board.dictionary!r}; use an OpenCV name such as DICT_5X5_100"
        raise CalibrationError(msg) from None
    cb = cv2.aruco.CharucoBoard((board.squares_x, board.squares_y), board.square_length_m, board.marker_length_m, dictionary)
    detector = cv2.aruco.CharucoDetector(cb)
    out: list[np.ndarray | None] = []
    for img in images:
        gray = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < min_corners:
            out.append(None)
            continue
        obj, imgp = cb.matchImagePoints(corners, ids)
        ok, rvec, tvec = cv2.solvePnP(obj, imgp, K, dist, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            out.append(None)
            continue
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvec)[0]
        T[:3, 3] = tvec.ravel()
        out.append(T)
    return out


def calibrate_axis_charuco(
    images: list[np.ndarray],
    angles_deg: list[float],
    K: np.ndarray,
    dist: np.ndarray,
    board: CharucoBoard = CharucoBoard(),
    max_residual_m: float = 0.003,
) -> TurntableAxis:
    """Turntable axis from views of the plate's ChArUco board (see module doc).

    Raises CalibrationError when fewer than 3 views show the board, the views span < 20 deg, or the
    screw-axis residual exceeds ``max_residual_m`` (then: check the board spec in the config and
    re-run the calibration session with the board fully visible).
    """
    poses = board_poses(images, K, dist, board)
    found = [(T, a) for T, a in zip(poses, angles_deg, strict=True) if T is not None]
    if len(found) < 3:
        msg = (
            f"ChArUco calibration failed: the board was found in {len(found)} of {len(images)} views (need >= 3); "
            f"check the board spec ({board}) and that the plate is lit and in view, then re-run the calibration session"
        )
        raise CalibrationError(msg)
    T0, a0 = found[0]
    rel = [T @ np.linalg.inv(T0) for T, _ in found[1:]]
    dth = [a - a0 for _, a in found[1:]]
    if max(abs(x) for x in dth) < 20:
        msg = f"ChArUco calibration failed: the views span only {max(abs(x) for x in dth):.1f} deg (need >= 20); rotate further"
        raise CalibrationError(msg)
    _, d, _ = screw_axis(rel, dth)
    # the axis point from the recorded angles (the poses are built from them, not from the board's
    # rotations): board origin t_i = R(d, dtheta_i) (t_0 - p) + p, least squares in p
    Rs = [axis_rotation(np.zeros(3), d, a)[:3, :3] for a in dth]
    A = np.vstack([np.eye(3) - R for R in Rs])
    b = np.concatenate([T[:3, 3] - R @ T0[:3, 3] for (T, _), R in zip(found[1:], Rs, strict=True)])
    p = np.linalg.lstsq(A, b, rcond=None)[0]
    p = p + ((T0[:3, 3] - p) @ d) * d  # at the height of the board (the plate's top surface)
    # residual: where the recorded angle puts the board origin vs where the board was detected
    pred = [R @ (T0[:3, 3] - p) + p for R in Rs]
    resid = float(np.sqrt(np.mean([np.sum((q - T[:3, 3]) ** 2) for q, (T, _) in zip(pred, found[1:], strict=True)])))
    if resid > max_residual_m:
        msg = (
            f"ChArUco calibration failed: axis fit residual {resid * 1e3:.1f} mm > {max_residual_m * 1e3:.1f} mm; "
            "the board moved on the plate or its spec is wrong; fix it and re-run the calibration session"
        )
        raise CalibrationError(msg)
    return TurntableAxis(point=p, direction=d, source="charuco", residual_m=resid, n_views=len(found))


# -- 2. from the data --------------------------------------------------------------------------


def initial_axis_guess(points: np.ndarray, plane_threshold: float = 0.004) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Direction, point and a point on the plane from one view: the largest plane facing image-up
    (table, plate or soil), the median of what stands on it, the foot of that median on the plane."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    o3d.utility.random.seed(0)
    up_img = np.array([0.0, -1.0, 0.0])
    remaining = pc
    for _ in range(3):
        if len(remaining.points) < 100:
            break
        model, inl = remaining.segment_plane(plane_threshold, 3, 500)
        m = np.asarray(model[:3], float)
        n = m / np.linalg.norm(m)
        if abs(n @ up_img) > np.cos(np.radians(50)):
            sgn = 1.0 if n @ up_img > 0 else -1.0
            n = sgn * n
            pts = np.asarray(pc.points)
            h = sgn * (pts @ m + model[3]) / np.linalg.norm(m)  # height above the plane
            above = pts[h > 3 * plane_threshold]
            c = np.median(above if len(above) > 50 else pts, axis=0)
            foot = c - (sgn * (c @ m + model[3]) / np.linalg.norm(m)) * n
            return n, c, foot
        remaining = remaining.select_by_index(inl, invert=True)
    msg = "could not estimate the turntable axis: no plate / soil plane facing up in the first view; record a ChArUco calibration session"
    raise CalibrationError(msg)


def _near_line(cloud: o3d.geometry.PointCloud, point: np.ndarray, direction: np.ndarray, radius: float) -> o3d.geometry.PointCloud:
    """The points of ``cloud`` within ``radius`` of the line (normals and colours kept)."""
    p = np.asarray(cloud.points) - point
    off = p - np.outer(p @ direction, direction)
    return cloud.select_by_index(np.flatnonzero(np.linalg.norm(off, axis=1) <= radius).tolist())


@dataclass(frozen=True)
class AxisSearchParams:
    """Knobs of :func:`search_axis_point` (the data axis).

    ``pair_range_deg``: the views compared with view 0, by recorded angle from it. Below ~15 deg a
    wrong axis point moves view 0 by only 2 e sin(theta / 2) < 0.26 e (too little to see); above
    ~90 deg the camera sees the other side of the plant and the views share little but the plate.
    ``radius_m`` / ``color_tolerance``: a point agrees when a point of the other view lies within
    the radius (the D435i's ~2-4 mm depth noise at 0.7 m) with every RGB channel within the
    tolerance (the black pot agrees everywhere, the plate's print and the plant only about the
    true axis). ``steps_m``: the coarse-to-fine grid spacings; a 5 x 5 grid per level, so the
    search reaches sum(2 * steps) ~ 12 cm from the first guess and ends at the last step.
    ``min_agreement``: below it the views do not show one scene turned by the recorded angles.
    """

    search_voxel_m: float = 0.003
    pair_range_deg: tuple[float, float] = (15.0, 90.0)
    radius_m: float = 0.004
    color_tolerance: float = 0.12
    max_points: int = 6000
    steps_m: tuple[float, ...] = (0.032, 0.016, 0.008, 0.004, 0.002, 0.001, 0.0005)
    min_agreement: float = 0.2
    min_points: int = 200
    tilt_steps_rad: tuple[float, ...] = (0.008, 0.004, 0.002, 0.001, 0.0005)

    def __post_init__(self) -> None:
        if not self.steps_m or min(self.steps_m) <= 0 or self.radius_m <= 0 or self.search_voxel_m <= 0:
            msg = f"AxisSearchParams: steps_m, radius_m and search_voxel_m must be > 0, got {self}"
            raise CalibrationError(msg)
        if not 0.0 <= self.min_agreement <= 1.0 or not 0.0 <= self.pair_range_deg[0] < self.pair_range_deg[1] <= 180.0:
            msg = f"AxisSearchParams: min_agreement must be in [0, 1] and pair_range_deg ascending in [0, 180], got {self}"
            raise CalibrationError(msg)


def _pair_views(angles_deg: list[float], pair_range: tuple[float, float], n: int) -> list[int]:
    """Up to ``n`` views j whose angle from view 0 lies in ``pair_range`` (wrapped to +-180 deg),
    spread over that range; if none does, the best-conditioned of the others (5-175 deg)."""
    wrapped = [abs((a - angles_deg[0] + 180.0) % 360.0 - 180.0) for a in angles_deg]
    span = [j for j in range(1, len(angles_deg)) if pair_range[0] <= wrapped[j] <= pair_range[1]]
    if not span:
        span = sorted((j for j in range(1, len(angles_deg)) if 5.0 <= wrapped[j] <= 175.0), key=lambda j: abs(wrapped[j] - 60.0))
        return span[:n]
    span.sort(key=lambda j: wrapped[j])
    if len(span) <= n:
        return span
    return [span[int(round(k))] for k in np.linspace(0, len(span) - 1, n)]


def search_axis_point(
    views: list[o3d.geometry.PointCloud],
    dtheta_deg: list[float],
    direction: np.ndarray,
    start: np.ndarray,
    params: AxisSearchParams = AxisSearchParams(),
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The axis (point, oriented direction) that makes ``views[0]``, turned by each recorded
    ``dtheta_deg[k]`` about it, agree best with ``views[k + 1]``; ``direction`` is the first guess
    (the plane normal, either sign) and ``start`` a first point.

    A point e off the axis moves every turned point by 2 e sin(theta / 2), so the agreement
    (fraction of points of view 0 with a same-coloured point of view k within ``radius_m``,
    averaged over the views) peaks at the true axis. Coarse to fine: the point in the plane normal
    to the direction on a 5 x 5 grid per ``steps_m`` level, both rotation senses on the coarsest
    (a pot on a plate matches in both; the plant and the print only in one), then on a 3 x 3 grid
    the tilt of the direction about the middle of what turns (``tilt_steps_rad``) and the point
    again at the steps <= 2 mm.
    Returns (point, direction oriented so that +dtheta turns right-handed about it, agreement in
    [0, 1], RMS distance m of the agreeing points).
    """
    from scipy.spatial import cKDTree

    d = np.asarray(direction, float) / np.linalg.norm(direction)
    e1 = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    src = np.asarray(views[0].points)
    colored = all(v.has_colors() for v in views)
    scol = np.asarray(views[0].colors) if colored else None
    if len(src) > params.max_points:
        k = np.random.default_rng(0).choice(len(src), params.max_points, replace=False)
        src = src[k]
        scol = scol[k] if scol is not None else None
    targets = [(cKDTree(np.asarray(v.points)), np.asarray(v.colors) if colored else None) for v in views[1:]]

    def agreement(p: np.ndarray, axis_dir: np.ndarray, full: bool = False) -> tuple[float, float]:
        frac, sq, n = 0.0, 0.0, 0
        for (tree, col), dth in zip(targets, dtheta_deg, strict=True):
            T = axis_rotation(p, axis_dir, dth)
            dist, idx = tree.query(src @ T[:3, :3].T + T[:3, 3], distance_upper_bound=params.radius_m, workers=-1)
            hit = np.isfinite(dist)
            if col is not None and scol is not None:
                hit[hit] = np.abs(scol[hit] - col[idx[hit]]).max(axis=1) < params.color_tolerance
            frac += float(hit.mean())
            if full:
                sq, n = sq + float(np.sum(dist[hit] ** 2)), n + int(hit.sum())
        return frac / len(targets), (float(np.sqrt(sq / n)) if n else float("nan"))

    grid = [(a, b) for a in range(-2, 3) for b in range(-2, 3)]
    start = np.asarray(start, float)
    # the coarsest level for both senses; the better one is refined
    score, d, p = max(
        ((agreement(c, sgn * d)[0], sgn * d, c) for sgn in (1.0, -1.0)
         for c in (start + params.steps_m[0] * (a * e1 + b * e2) for a, b in grid)),
        key=lambda t: t[0],
    )

    # the refinements after the first search start near the optimum: a 3 x 3 grid is enough there
    near = [(a, b) for a in range(-1, 2) for b in range(-1, 2) if (a, b) != (0, 0)]

    def refine_point(p: np.ndarray, score: float, steps: tuple[float, ...], pattern: list[tuple[int, int]]) -> tuple[np.ndarray, float]:
        for step in steps:
            cand = [p + step * (a * e1 + b * e2) for a, b in pattern]
            sc = [agreement(c, d)[0] for c in cand]
            k = int(np.argmax(sc))
            if sc[k] > score:
                p, score = cand[k], sc[k]
        return p, score

    p, score = refine_point(p, score, params.steps_m[1:], [g for g in grid if g != (0, 0)])
    if params.tilt_steps_rad:
        # the plane normal is a few 0.1 deg off (depth bias across a grazing table); tilt the axis
        # about the middle of what turns, where a tilt does not move the points at that height
        pivot = p + float(np.mean((src - p) @ d)) * d
        for step in params.tilt_steps_rad:
            cand = [d + step * (a * e1 + b * e2) for a, b in near]
            cand = [c / np.linalg.norm(c) for c in cand]
            sc = [agreement(pivot, c)[0] for c in cand]
            k = int(np.argmax(sc))
            if sc[k] > score:
                d, score = cand[k], sc[k]
        p = pivot
        e1 = np.cross(d, e2)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(d, e1)
        p, score = refine_point(p, score, tuple(s for s in params.steps_m if s <= 0.002), near)
    score, rms = agreement(p, d, full=True)
    return p, d, score, rms


def estimate_axis_from_data(
    clouds: list[o3d.geometry.PointCloud],
    angles_deg: list[float],
    voxel: float = 0.006,
    max_pairs: int = 3,
    crop_radius_m: float = 0.4,
    min_height_m: float = 0.01,
    params: AxisSearchParams = AxisSearchParams(),
) -> TurntableAxis:
    """Axis from the views themselves and their recorded angles (see module doc, source 2).

    ``clouds`` are the views (colour camera frame, coloured); the plane is found in view 0
    down-sampled to ``voxel``; view 0 and ``max_pairs`` others in ``params.pair_range_deg`` of it
    are cropped to ``crop_radius_m`` about the first guess and to more than ``min_height_m`` above
    the plane (the table does not turn), down-sampled to ``params.search_voxel_m`` and compared.

    Raises CalibrationError when there are < 3 views, no plane faces up in view 0, no view lies
    5-175 deg from view 0, too little stands on the plane, or the views do not agree under the
    recorded angles (then: check the turntable's angle stream, or record a ChArUco calibration).
    """
    if len(clouds) < 3 or len(angles_deg) != len(clouds):
        msg = (f"axis estimate from the data needs >= 3 views with one recorded angle each, got {len(clouds)} views and "
               f"{len(angles_deg)} angles; record more turntable stops or a ChArUco calibration session")
        raise CalibrationError(msg)
    v0 = np.asarray(clouds[0].voxel_down_sample(voxel).points)  # the plane, and at the end the plate's top
    n0, c0, foot = initial_axis_guess(v0)
    js = _pair_views(list(angles_deg), params.pair_range_deg, max(1, max_pairs))
    if not js:
        msg = ("axis estimate from the data: no view is 5-175 deg from the first (the turntable did not turn); "
               "check the turntable angle stream or record a ChArUco calibration session")
        raise CalibrationError(msg)

    def view(i: int) -> o3d.geometry.PointCloud:
        # what stands on the plane near the guessed axis: the table does not turn
        near = _near_line(clouds[i], c0, n0, crop_radius_m)
        h = (np.asarray(near.points) - foot) @ n0
        return near.select_by_index(np.flatnonzero(h > min_height_m).tolist()).voxel_down_sample(params.search_voxel_m)

    views = [view(i) for i in (0, *js)]
    if min(len(v.points) for v in views) < params.min_points:
        msg = (f"axis estimate from the data: only {min(len(v.points) for v in views)} points stand on the plane within "
               f"{crop_radius_m} m of the guessed axis (need >= {params.min_points}); put the plant on the turntable in "
               "view, or record a ChArUco calibration session")
        raise CalibrationError(msg)
    start = c0 - ((c0 - foot) @ n0) * n0  # the first guess, on the plane
    dth = [float(angles_deg[j] - angles_deg[0]) for j in js]
    p, d, score, rms = search_axis_point(views, dth, n0, start, params)
    if score < params.min_agreement:
        msg = (f"axis estimate from the data failed: the views agree at {score:.2f} < {params.min_agreement} under the "
               "recorded angles about any axis searched; check the turntable's angle stream (units, sign, timing) "
               "or record a ChArUco calibration session")
        raise CalibrationError(msg)
    # the point at the plate's top surface, like the ChArUco axis (the pipeline crops and levels
    # from there). The found plane may be the table below, which does not turn: it reaches past the
    # crop radius all round, where a plate (or the soil) ends at its rim.
    up = d if d @ n0 > 0 else -d
    p = p + ((foot - p) @ up) * up
    rel = v0 - p
    h = rel @ up
    r = np.linalg.norm(rel - np.outer(h, up), axis=1)[np.abs(h) < 0.004]
    if len(r) and float(np.quantile(r, 0.98)) > 0.9 * crop_radius_m:
        p = p + _turning_plane_height(views[0], foot, up) * up
    return TurntableAxis(point=p, direction=d, source="data", residual_m=rms, n_views=len(js) + 1)


def _turning_plane_height(view: o3d.geometry.PointCloud, foot: np.ndarray, up: np.ndarray,
                          threshold_m: float = 0.003, min_fraction: float = 0.1) -> float:
    """Height above ``foot`` of the lowest large plane normal to ``up`` among what stands on the
    found plane (the plate's top when the found plane is the table; 0 when there is none, i.e.
    the found plane is the plate or the soil itself)."""
    o3d.utility.random.seed(0)
    rest, heights = view, []
    for _ in range(3):
        if len(rest.points) < 100:
            break
        model, inl = rest.segment_plane(threshold_m, 3, 300)
        n = np.asarray(model[:3], float) / np.linalg.norm(model[:3])
        if abs(n @ up) > np.cos(np.radians(5.0)) and len(inl) >= min_fraction * len(view.points):
            heights.append(float(np.median((np.asarray(rest.points)[inl] - foot) @ up)))
        rest = rest.select_by_index(inl, invert=True)
    return min(heights) if heights else 0.0
