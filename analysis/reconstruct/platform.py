"""Moving-platform rows (ISSUE 7 deliverable 4): per-frame camera poses.

With pose streams (seed 004 §2.1: a robotic total station tracking a prism + a VN-100 IMU): the prism
position (``totalstation`` x_m, y_m, z_m) is interpolated linearly and the attitude (``imu/<name>``
``ypr_deg``, yaw-pitch-roll, R = Rz(yaw) Ry(pitch) Rx(roll), body -> world; or ``quat_wxyz``) by
slerp, both at each frame's host time. With the lever arm (prism -> camera, platform frame) and the
boresight (camera -> platform rotation) from the config:

    cam2world = [ R_wb R_bc | p_prism + R_wb (c_b - prism_b) ]

Without pose streams: seed 003 §2.2: SIFT matches between adjacent colour frames, their 3-D
displacement (from depth) as the travelled distance, a frame kept every ``step_m`` of travel, the
median displacement as the coarse (translation) transform S, then colored ICP.

Both pose streams are smoothed before they are sampled at the frames (:class:`PoseSmoothing`): a
local quadratic fit in time. A ground platform moves slowly against the sensors' rates (seed 004:
<= 0.8 m/s, seed 003: 0.2-0.6 m/s) while the total station's few-mm noise (SPS930, seed 004 §2.1)
and the IMU's attitude noise are white at 20 Hz / 100 Hz. What is smooth differs by part:

- roll and pitch wobble at up to ~1 Hz: a quadratic over ``imu_window_s`` = 0.3 s passes them;
- the heading follows the steering (a fraction of a Hz, and a spin turn over seconds): smoothed
  over ``yaw_window_s`` = 1 s;
- the prism on its 1.5 m mast swings with the wobble (1 cm at 0.4 deg), but the platform's
  reference point on the ground does not: with an IMU, the prism positions less the IMU-rotated
  mast (``p_prism - R_wb prism_b``) are smoothed over ``reference_window_s`` = 1.5 s and the
  camera put back on with the frame's attitude. Without an IMU the prism track itself is smoothed
  over ``ts_window_s`` = 0.45 s, which passes the wobble.

Relative pose error is what blurs a fused row: carry the ground point under one frame's camera
to the frame 20 frames (0.2 m) on, once by the estimated and once by the true poses. Median
distance between the two on the benchmark's simulated rows (``bench/platform_poses.py``, which
prints these side by side):

=====================================  =======  ==========================  ===========
row                                    ours     prism over 0.45 s (before)  raw streams
=====================================  =======  ==========================  ===========
seedlings, top-down D435i (seed 301)   1.21 mm  2.88 mm                     6.43 mm
overlapping, top-down D435i (seed 300) 1.56 mm  3.17 mm                     6.54 mm
two-sided Kinect v2, 45 deg (seed 301) 1.68 mm  3.04 mm                     7.18 mm
=====================================  =======  ==========================  ===========

Platform frame (config): x forward, y left, z up, origin at the reference point on the ground.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from phenorig.analysis.deproject import CameraModel, undistort
from phenorig.analysis.errors import PoseStreamError


@dataclass(frozen=True)
class PlatformGeometry:
    """Prism position and camera pose on the platform (platform frame, m). In the config the camera
    pose is the *depth* camera's (x right, y down, z forward); the pipeline turns it into the colour
    camera's with the stored depth->colour extrinsics."""

    prism_lever_m: tuple[float, float, float]
    cam2platform: np.ndarray

    @classmethod
    def from_config(cls, config: dict[str, Any]) -> PlatformGeometry:  # noqa: C901
        """Read ``config["platform"]``: ``prism_lever_m`` and either ``cam2platform`` (4x4, row-major
        16-list ok) or ``camera_lever_m`` + ``boresight_rpy_deg`` (camera -> platform, Rz Ry Rx).
        Raises PoseStreamError naming the missing key."""
        plat = config.get("platform") or (config.get("rig") or {}).get("platform") or {}
        if "prism_lever_m" not in plat:
            msg = "config has no platform.prism_lever_m (prism position on the platform); add it to the rig config"
            raise PoseStreamError(msg)
        if "cam2platform" in plat:
            T = np.asarray(plat["cam2platform"], dtype=float).reshape(4, 4)
        elif "camera_lever_m" in plat and "boresight_rpy_deg" in plat:
            r, p, y = plat["boresight_rpy_deg"]
            T = np.eye(4)
            T[:3, :3] = Rotation.from_euler("ZYX", [y, p, r], degrees=True).as_matrix()
            T[:3, 3] = plat["camera_lever_m"]
        else:
            msg = "config platform section needs cam2platform or camera_lever_m + boresight_rpy_deg (lever arm and boresight)"
            raise PoseStreamError(msg)
        return cls(prism_lever_m=tuple(float(v) for v in plat["prism_lever_m"]), cam2platform=T)  # type: ignore[arg-type]


@dataclass(frozen=True)
class PoseSmoothing:
    """Local quadratic (Savitzky-Golay-like, on timestamps so gaps and jitter are fine) smoothing of
    the pose streams at the frame times (module doc). A window with fewer than ``min_samples``
    samples falls back to plain interpolation."""

    ts_window_s: float = 0.45  # 9 samples of a 20 Hz total station (the prism track, no IMU)
    imu_window_s: float = 0.3  # 30 samples of a 100 Hz VN-100
    yaw_window_s: float = 1.0  # the heading; <= imu_window_s: smoothed with roll and pitch
    reference_window_s: float = 1.5  # with an IMU: the reference point under the prism; 0: the prism track
    polyorder: int = 2
    min_samples: int = 5


def local_poly(t_src: np.ndarray, values: np.ndarray, t_query: np.ndarray, window_s: float, polyorder: int = 2,
               min_samples: int = 5) -> np.ndarray | None:
    """(n, k) values of a least-squares polynomial of ``polyorder`` in time fitted, per query, to the
    samples within +-window_s/2; None for a query whose window holds fewer than ``min_samples``
    (the caller interpolates those).

    Near the stream's ends the window would be cut in half and the quadratic extrapolated to its
    edge, which doubles the noise there (VN-100-like attitude noise: 0.33 / 0.36 deg RMS at the
    first / last sample against 0.14 deg mid-stream): such a window is slid inside the stream at its
    full width and the fit made linear (the platform's motion is smooth over a fraction of a second):
    0.18 / 0.20 deg. On the simulated seedling row the levelled ground then lies flat under all ten
    plants (-1.1 to -0.8 mm from the true soil, against +0.3 to -1.6 mm: the first frames' tilt)."""
    t = np.asarray(t_src, dtype=np.float64) / 1e9
    q = np.asarray(t_query, dtype=np.float64) / 1e9
    vals = np.asarray(values, dtype=np.float64).reshape(len(t), -1)
    half = window_s / 2
    start = np.clip(q - half, t[0], max(t[0], t[-1] - window_s))
    edge = (q - half < t[0]) | (q + half > t[-1])
    lo = np.searchsorted(t, np.where(edge, start, q - half))
    hi = np.searchsorted(t, np.where(edge, start + window_s, q + half), side="right")
    out = np.empty((len(q), vals.shape[1]))
    for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
        order = min(polyorder, 1) if edge[i] else polyorder
        if b - a < max(min_samples, order + 1):
            return None
        dt = t[a:b] - q[i]
        V = np.vander(dt / half, order + 1)
        coef, *_ = np.linalg.lstsq(V, vals[a:b], rcond=None)
        out[i] = coef[-1]  # the constant term: the fit's value at the query time
    return out


def smooth_positions(t_src: np.ndarray, xyz: np.ndarray, t_query: np.ndarray, params: PoseSmoothing = PoseSmoothing()) -> np.ndarray:
    """Prism positions at the query times from a local quadratic fit (module doc); checks the track
    covers the queries as :func:`interpolate_positions` does."""
    p = interpolate_positions(t_src, xyz, t_query)  # raises for gaps / queries outside the track
    sm = local_poly(t_src, xyz, t_query, params.ts_window_s, params.polyorder, params.min_samples)
    return p if sm is None else sm


def smooth_attitude(t_src: np.ndarray, rot: Rotation, t_query: np.ndarray, params: PoseSmoothing = PoseSmoothing()) -> Rotation:
    """Attitudes at the query times: quaternions made sign-continuous, fitted locally, renormalised."""
    r = interpolate_attitude(t_src, rot, t_query)
    q = rot.as_quat()
    flip = np.cumsum(np.r_[0, np.sum(q[1:] * q[:-1], axis=1) < 0]) % 2 == 1
    q = np.where(flip[:, None], -q, q)
    tq = np.clip(np.asarray(t_query), t_src[0], t_src[-1])
    sm = local_poly(t_src, q, tq, params.imu_window_s, params.polyorder, params.min_samples)
    if sm is None:
        return r
    out = Rotation.from_quat(sm / np.linalg.norm(sm, axis=1, keepdims=True))
    if params.yaw_window_s <= params.imu_window_s:
        return out
    # the heading over its own, longer window (module doc); roll and pitch as fitted above
    yaw = np.unwrap(rot.as_euler("ZYX")[:, 0])
    ys = local_poly(t_src, yaw, tq, params.yaw_window_s, params.polyorder, params.min_samples)
    if ys is None:
        return out
    ypr = out.as_euler("ZYX")
    ypr[:, 0] = ys[:, 0]
    return Rotation.from_euler("ZYX", ypr)


def interpolate_positions(t_src: np.ndarray, xyz: np.ndarray, t_query: np.ndarray, max_gap_s: float = 0.5) -> np.ndarray:
    """Linear interpolation of (N, 3) positions; raises PoseStreamError when a query falls outside the
    track or in a gap longer than ``max_gap_s``."""
    if len(t_src) < 2:
        msg = f"total station track has {len(t_src)} samples; need >= 2 covering the frames"
        raise PoseStreamError(msg)
    t_src = t_src.astype(np.float64)
    q = np.asarray(t_query, dtype=np.float64)
    if q.min() < t_src[0] - max_gap_s * 1e9 or q.max() > t_src[-1] + max_gap_s * 1e9:
        msg = "total station track does not cover the camera frames in time; check the clocks or record the whole pass"
        raise PoseStreamError(msg)
    k = np.clip(np.searchsorted(t_src, q), 1, len(t_src) - 1)
    gap = (t_src[k] - t_src[k - 1]) / 1e9
    if np.any(gap > max_gap_s):
        msg = f"total station track has a {gap.max():.2f} s gap under camera frames (> {max_gap_s} s); those frames have no pose"
        raise PoseStreamError(msg)
    return np.stack([np.interp(q, t_src, xyz[:, j]) for j in range(3)], axis=1)


def interpolate_attitude(t_src: np.ndarray, rot: Rotation, t_query: np.ndarray) -> Rotation:
    """Slerp of body->world attitudes at the query times (clamped to the stream's span)."""
    if len(t_src) < 2:
        msg = f"IMU stream has {len(t_src)} samples; need >= 2 covering the frames"
        raise PoseStreamError(msg)
    t = t_src.astype(np.float64)
    q = np.clip(np.asarray(t_query, dtype=np.float64), t[0], t[-1])
    return Slerp(t, rot)(q)


IMU_FIELDS = ("quat_wxyz", "ypr_deg", "yaw_deg", "pitch_deg", "roll_deg")
TS_FIELDS = (("x_m", "y_m", "z_m"), ("easting_m", "northing_m", "elevation_m"))


#: ENU world <- NED world, and FRD body <- FLU body (both are their own inverses)
_ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
_FRD_FROM_FLU = np.diag([1.0, -1.0, -1.0])


def ned_to_enu(r_ned: Rotation) -> Rotation:
    """An aerospace attitude (FRD body -> NED world, heading clockwise from north, as the VN-100
    and most IMUs report it) as FLU body -> ENU world, the z-up frame the rest of the platform
    pipeline uses. Equivalent to yaw = 90 deg - heading, pitch = -pitch, roll = roll."""
    return Rotation.from_matrix(_ENU_FROM_NED @ r_ned.as_matrix() @ _FRD_FROM_FLU)


def imu_rotations(fields: dict[str, np.ndarray], attitude_frame: str = "NED") -> Rotation:
    """Body -> world (FLU -> ENU) attitudes from an IMU stream.

    ``ypr_deg`` (3-vector) is what the IMU drivers record: the device's own yaw, pitch, roll with
    R = Rz(yaw) Ry(pitch) Rx(roll); ``attitude_frame`` "NED" (the default: VN-100 heading from north,
    FRD body) is converted, "ENU" taken as it is. ``yaw_deg`` / ``pitch_deg`` / ``roll_deg`` fields
    and ``quat_wxyz`` are taken as FLU -> ENU already."""
    if "quat_wxyz" in fields:
        q = np.asarray(fields["quat_wxyz"], float)
        return Rotation.from_quat(q[:, [1, 2, 3, 0]])
    if "ypr_deg" in fields:
        r = Rotation.from_euler("ZYX", np.asarray(fields["ypr_deg"], float), degrees=True)
        frame = attitude_frame.upper()
        if frame not in ("NED", "ENU"):
            msg = f"IMU attitude_frame {attitude_frame!r} is not NED or ENU; set the imu stream's attitude_frame attribute"
            raise PoseStreamError(msg)
        return ned_to_enu(r) if frame == "NED" else r
    if all(f in fields for f in ("yaw_deg", "pitch_deg", "roll_deg")):
        ypr = np.stack([fields["yaw_deg"], fields["pitch_deg"], fields["roll_deg"]], axis=1).astype(float)
        return Rotation.from_euler("ZYX", ypr, degrees=True)
    msg = f"IMU stream has no attitude (need quat_wxyz, ypr_deg or yaw/pitch/roll_deg; fields: {', '.join(fields)})"
    raise PoseStreamError(msg)


def track_positions(fields: dict[str, np.ndarray], site_axes: str = "ENU") -> np.ndarray:
    """(N, 3) prism positions from ``x_m, y_m, z_m`` or ``easting_m, northing_m, elevation_m``.

    ``site_axes`` maps the site axes to a right-handed world: "ENU" (x = easting, y = northing,
    z = up; a right-handed grid) or "NEU" (x = northing, y = easting, z = up: for a site grid whose
    northing / easting axes are mirrored, as surveying grids with clockwise bearings are). The IMU's
    yaw must be measured from the same world x (config ``platform.site_axes``)."""
    if all(n in fields for n in TS_FIELDS[0]):
        return np.stack([fields[n] for n in TS_FIELDS[0]], axis=1).astype(float)
    if all(n in fields for n in TS_FIELDS[1]):
        e, n, u = (np.asarray(fields[k], float) for k in TS_FIELDS[1])
        if site_axes.upper() == "NEU":
            return np.stack([n, e, u], axis=1)
        return np.stack([e, n, u], axis=1)
    msg = f"total station stream has no position fields (need x_m/y_m/z_m or easting_m/northing_m/elevation_m; got {', '.join(fields)})"
    raise PoseStreamError(msg)


def poses_from_streams(
    frame_t_ns: np.ndarray,
    ts_t_ns: np.ndarray,
    prism_xyz: np.ndarray,
    imu_t_ns: np.ndarray | None,
    imu_rot: Rotation | None,
    geometry: PlatformGeometry,
    smoothing: PoseSmoothing | None = PoseSmoothing(),
) -> np.ndarray:
    """(n, 4, 4) cam2world per frame (module doc). Without an IMU the heading comes from the track
    (platform x along the velocity, level). ``smoothing=None`` interpolates the raw streams."""
    prism_b = np.asarray(geometry.prism_lever_m, dtype=np.float64)
    has_imu = imu_rot is not None and imu_t_ns is not None
    if has_imu:
        if smoothing is None:
            R_wb = interpolate_attitude(imu_t_ns, imu_rot, frame_t_ns).as_matrix()
        else:
            R_wb = smooth_attitude(imu_t_ns, imu_rot, frame_t_ns, smoothing).as_matrix()
    if has_imu and smoothing is not None and smoothing.reference_window_s > 0:
        # the reference point on the ground: the prism less its mast, turned by the attitude at each
        # total-station sample; it has no wobble, so it takes the long window (module doc)
        R_ts = smooth_attitude(imu_t_ns, imu_rot, ts_t_ns, smoothing).as_matrix()
        ground = prism_xyz - np.einsum("nij,j->ni", R_ts, prism_b)
        p = smooth_positions(ts_t_ns, ground, frame_t_ns, replace(smoothing, ts_window_s=smoothing.reference_window_s))
        lever = geometry.cam2platform[:3, 3]
    else:
        p = interpolate_positions(ts_t_ns, prism_xyz, frame_t_ns) if smoothing is None else smooth_positions(ts_t_ns, prism_xyz, frame_t_ns, smoothing)
        lever = geometry.cam2platform[:3, 3] - prism_b
    if not has_imu:
        vel = np.gradient(p, axis=0)
        yaw = np.arctan2(vel[:, 1], vel[:, 0])
        R_wb = Rotation.from_euler("Z", yaw[:, None]).as_matrix()  # (n, 1): one angle per frame
    out = np.tile(np.eye(4), (len(frame_t_ns), 1, 1))
    out[:, :3, :3] = R_wb @ geometry.cam2platform[:3, :3]
    out[:, :3, 3] = p + np.einsum("nij,j->ni", R_wb, lever)
    return out


# -- seed 003: poses from the images ------------------------------------------------------------


@dataclass(frozen=True)
class VisualOdometryParams:
    """Seed 003 frame selection. The paper keeps descriptor matches closer than 0.3 (normalised
    distance); we use Lowe's ratio test at 0.7, its usual equivalent. ``step_m``: travel between
    kept frames (seed 003 picks frames when the distance is "in the setting range")."""

    step_m: float = 0.05
    ratio: float = 0.7
    image_scale: float = 0.5
    min_matches: int = 12
    probe_every: int = 2


def sift_displacement(
    img_a: np.ndarray, depth_a: np.ndarray, img_b: np.ndarray, depth_b: np.ndarray, cam: CameraModel,
    params: VisualOdometryParams = VisualOdometryParams(),
) -> tuple[np.ndarray, int] | None:
    """Median 3-D displacement (colour-camera frame, m) of SIFT matches from frame a to b, and the
    match count; None with too few matches. Depth is looked up at the match pixels (seed 003 eq. 2-5:
    the depth image is taken as registered to colour when both have the same size; otherwise the
    depth pixel is found through the intrinsics)."""
    import cv2

    sift = cv2.SIFT_create()
    s = params.image_scale

    def feats(img: np.ndarray) -> tuple[Any, Any]:
        g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
        g = cv2.resize(g, None, fx=s, fy=s, interpolation=cv2.INTER_AREA)
        return sift.detectAndCompute(g, None)

    ka, da = feats(img_a)
    kb, db = feats(img_b)
    if da is None or db is None or len(ka) < params.min_matches or len(kb) < params.min_matches:
        return None
    matches = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m[0] for m in matches if len(m) == 2 and m[0].distance < params.ratio * m[1].distance]
    if len(good) < params.min_matches:
        return None
    ua = np.array([ka[m.queryIdx].pt for m in good]) / s
    ub = np.array([kb[m.trainIdx].pt for m in good]) / s

    def lift(uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        # colour pixel -> depth pixel by scaling (registered streams share the optical axis closely
        # enough for a displacement estimate); then deproject with the depth intrinsics
        sx, sy = cam.depth.width / cam.color.width, cam.depth.height / cam.color.height
        u = np.clip(np.rint(uv[:, 0] * sx).astype(int), 0, cam.depth.width - 1)
        v = np.clip(np.rint(uv[:, 1] * sy).astype(int), 0, cam.depth.height - 1)
        z = depth[v, u].astype(float) * cam.depth_scale
        x, y = undistort(cam.depth, u.astype(float), v.astype(float))
        return np.stack([x * z, y * z, z], axis=1)

    pa, pb = lift(ua, depth_a), lift(ub, depth_b)
    ok = (pa[:, 2] > 0) & (pb[:, 2] > 0)
    if ok.sum() < params.min_matches:
        return None
    return np.median(pb[ok] - pa[ok], axis=0), int(ok.sum())
