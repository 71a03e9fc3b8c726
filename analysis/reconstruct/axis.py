"""The turntable rotation axis in the colour camera frame.

Two sources, tried in this order by the pipeline:

1. :func:`calibrate_axis_charuco`: a calibration session of the plate's ChArUco board (OpenCV aruco).
   The board pose (R_i, t_i) is found in every view by ``cv2.aruco.CharucoDetector`` + ``solvePnP``;
   the relative rotations R_i R_0^T all turn about the table axis (their rotation vectors give its
   direction) and the board origin satisfies t_i = R_i0 (t_0 - p) + p for every axis point p, a
   linear least-squares problem (I - R_i0) p = t_i - R_i0 t_0.
2. :func:`estimate_axis_from_data`: no calibration: the dominant plane of the first view whose normal
   points up in the image (plate or soil) gives the direction, the centroid of what stands on it an
   initial axis point; point-to-plane ICP between the first view and a few others (initialised by
   the recorded angles, both rotation senses tried) gives relative rigid motions, and the same
   screw-axis least squares as in 1. refines direction and point.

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
    """Axis ``point`` and unit ``direction`` (colour camera frame, m), how found, and fit residual (m)."""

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


def _agreement(src: o3d.geometry.PointCloud, dst: o3d.geometry.PointCloud, T: np.ndarray, radius: float) -> float:
    """Fraction of ``src`` points (moved by T) with a ``dst`` point within ``radius`` of similar colour."""
    from scipy.spatial import cKDTree

    p = np.asarray(src.points) @ T[:3, :3].T + T[:3, 3]
    d, idx = cKDTree(np.asarray(dst.points)).query(p, distance_upper_bound=radius, workers=-1)
    hit = np.isfinite(d)
    if src.has_colors() and dst.has_colors():
        cs, cd = np.asarray(src.colors), np.asarray(dst.colors)
        hit[hit] = np.abs(cs[hit] - cd[idx[hit]]).max(axis=1) < 0.12
    return float(hit.mean()) if len(hit) else 0.0


def _rotation_sense(view: Any, angles_deg: list[float], c0: np.ndarray, n0: np.ndarray,
                    radius: float, js: list[int]) -> float:
    """+1 or -1: which sense of rotation about ``n0`` maps view 0 onto the views ``js`` best."""
    score = {1.0: 0.0, -1.0: 0.0}
    for j in js[:3]:
        for sgn in score:
            score[sgn] += _agreement(view(0), view(j), axis_rotation(c0, sgn * n0, angles_deg[j] - angles_deg[0]), radius)
    return max(score, key=lambda k: score[k])


def estimate_axis_from_data(
    clouds: list[o3d.geometry.PointCloud],
    angles_deg: list[float],
    voxel: float = 0.006,
    max_pairs: int = 6,
    crop_radius_m: float = 0.4,
    min_height_m: float = 0.01,
) -> TurntableAxis:
    """Axis from the views themselves (see module doc). ``clouds`` are the views (colour camera
    frame); only the few used here are down-sampled to ``voxel`` (with normals)."""
    from phenorig.analysis.reconstruct.registration import prepare

    reg = o3d.pipelines.registration
    if len(clouds) < 3:
        msg = f"axis estimate needs >= 3 views, got {len(clouds)}"
        raise CalibrationError(msg)
    # the guess from the first view; then only what is near the guessed axis is registered (the
    # far table and the room would only slow ICP down)
    n0, c0, foot = initial_axis_guess(np.asarray(clouds[0].voxel_down_sample(voxel).points))
    cache: dict[int, o3d.geometry.PointCloud] = {}

    def view(i: int) -> o3d.geometry.PointCloud:
        # what stands on the plane near the axis: the table below does not turn and would pull
        # every ICP towards "no rotation"
        if i not in cache:
            near = _near_line(clouds[i], c0, n0, crop_radius_m)
            h = (np.asarray(near.points) - foot) @ n0
            cache[i] = prepare(near.select_by_index(np.flatnonzero(h > min_height_m).tolist()), voxel)
        return cache[i]

    # pairs (0, j) at growing angle: small angles for a safe start, larger ones for conditioning
    span = [j for j in range(1, len(clouds)) if 5 <= abs(angles_deg[j] - angles_deg[0]) <= 60]
    js = span[:: max(1, len(span) // max_pairs)][:max_pairs] or [1, 2]
    # the sense of rotation: a pot on a plate is nearly rotation-symmetric, so geometry alone
    # matches both senses; the plant and the plate's texture only match in the right one
    sense = _rotation_sense(view, angles_deg, c0, n0, 2 * voxel, js)
    rel, dth = [], []
    for j in js:
        dtheta = angles_deg[j] - angles_deg[0]
        init = axis_rotation(c0, sense * n0, dtheta)  # motion of the scene from view 0 to view j
        res = reg.registration_icp(
            view(0), view(j), 3 * voxel, init, reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(max_iteration=30),
        )
        if res.fitness > 0.3:
            rel.append(np.asarray(res.transformation))
            dth.append(dtheta)
    if len(rel) < 2:
        msg = "could not estimate the turntable axis from the data (views do not overlap); record a ChArUco calibration session"
        raise CalibrationError(msg)
    p, d, resid = screw_axis(rel, dth)
    if np.degrees(np.arccos(min(1.0, abs(d @ n0)))) > 20:
        # ICP drifted (a bare, symmetric scene): keep the plane normal, the screw fit's point
        d = (sense or 1.0) * n0
    p = p + ((foot - p) @ d) * d  # slide along the axis to the plate / soil plane
    return TurntableAxis(point=p, direction=d, source="data", residual_m=resid, n_views=len(rel) + 1)
