"""Depth frame -> coloured point cloud for RealSense D435i and Kinect v2 (ISSUE 7 deliverable 2).

The calibration is read from the camera stream's attributes, a plain dict in the format of
``CameraCalibration.to_dict()`` (drivers/camera.py; re-read here because analysis may only import
the store). Deprojection follows librealsense's ``rs2_deproject_pixel_to_point`` per distortion
model, then the depth->colour extrinsics (seed 003 eq. 2: P_rgb = R P_ir + T) and a projection into
the colour image (seed 003 eq. 4) to pick each point's colour. Points are returned in the COLOUR
camera frame (x right, y down, z forward, metres): that is the frame the ChArUco board pose is
measured in, so turntable calibration and clouds agree.

Invalid pixels: raw 0 (no return) and 65535 (saturated), depth outside ``depth_range_m``, points
that project outside the colour image (when colour is required) and, optionally, "flying pixels" on
depth edges: mixed returns whose depth lies between the two sides of a jump (:func:`flying_pixels`).
Sensor-specific edge artefacts at leaf margins (issue 8's area and extent biases): a time-of-flight
camera's mixed margin pixels whose ray hits the leaf are kept at the leaf's depth
(:func:`snap_mixed_pixels`, :func:`colour_foreground`); a stereo camera's edge fattening is eroded
along the rows (:func:`stereo_fattening`). reconstruct.pipeline picks them per camera.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np

from phenorig.analysis.errors import CalibrationError

EDGE_MODES = ("mixed", "jump", "snap")
MODELS = ("none", "brown_conrady", "modified_brown_conrady", "inverse_brown_conrady", "kannala_brandt4")


@dataclass(frozen=True)
class StreamIntrinsics:
    """Pinhole + distortion of one stream (same fields as drivers.camera.Intrinsics)."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str = "none"
    coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    @classmethod
    def from_dict(cls, d: dict[str, Any], what: str) -> StreamIntrinsics:
        try:
            out = cls(
                width=int(d["width"]),
                height=int(d["height"]),
                fx=float(d["fx"]),
                fy=float(d["fy"]),
                ppx=float(d["ppx"]),
                ppy=float(d["ppy"]),
                model=str(d.get("model", "none")),
                coeffs=tuple(float(c) for c in (list(d.get("coeffs") or []) + [0.0] * 5)[:5]),
            )
        except (KeyError, TypeError, ValueError) as exc:
            msg = f"camera calibration {what} is malformed ({exc!r}); re-record with a driver that stores CameraCalibration.to_dict()"
            raise CalibrationError(msg) from None
        if out.model not in MODELS:
            msg = f"camera calibration {what}: unknown distortion model {out.model!r}; known: {', '.join(MODELS)}"
            raise CalibrationError(msg)
        if out.fx <= 0 or out.fy <= 0 or out.width <= 0 or out.height <= 0:
            msg = f"camera calibration {what}: non-positive focal length or size ({out}); fix the stored calibration"
            raise CalibrationError(msg)
        return out


@dataclass(frozen=True)
class CameraModel:
    """A camera's static calibration: colour and depth intrinsics, depth->colour (4x4), depth scale (m/unit)."""

    color: StreamIntrinsics
    depth: StreamIntrinsics
    depth_to_color: np.ndarray = field(compare=False)
    depth_scale: float

    @classmethod
    def from_dict(cls, d: dict[str, Any], camera: str = "camera") -> CameraModel:
        """Read ``CameraCalibration.to_dict()``; raises CalibrationError naming what is missing."""
        if not isinstance(d, dict) or "depth_intrinsics" not in d or "depth_scale" not in d:
            msg = (
                f"camera {camera!r} has no usable calibration in its stream attributes "
                "(need depth_intrinsics, depth_scale, color_intrinsics, depth_to_color); re-record it"
            )
            raise CalibrationError(msg)
        depth = StreamIntrinsics.from_dict(d["depth_intrinsics"], f"{camera}.depth_intrinsics")
        color = StreamIntrinsics.from_dict(d.get("color_intrinsics") or d["depth_intrinsics"], f"{camera}.color_intrinsics")
        ext = d.get("depth_to_color") or {}
        T = np.eye(4)
        try:
            T[:3, :3] = np.asarray(ext.get("rotation", np.eye(3).ravel()), dtype=float).reshape(3, 3)
            T[:3, 3] = np.asarray(ext.get("translation", (0, 0, 0)), dtype=float).reshape(3)
        except ValueError:
            msg = f"camera {camera!r}: depth_to_color extrinsics malformed ({ext!r}); need a 9-vector rotation and a 3-vector translation"
            raise CalibrationError(msg) from None
        scale = float(d["depth_scale"])
        if not scale > 0:
            msg = f"camera {camera!r}: depth_scale {scale} must be > 0 m per unit"
            raise CalibrationError(msg)
        return cls(color=color, depth=depth, depth_to_color=T, depth_scale=scale)


# -- distortion models (librealsense rsutil.h) --------------------------------------------------


def _brown_forward(x: np.ndarray, y: np.ndarray, c: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Brown-Conrady distortion of normalised coordinates (OpenCV order k1, k2, p1, p2, k3)."""
    r2 = x * x + y * y
    f = 1 + c[0] * r2 + c[1] * r2 * r2 + c[4] * r2 * r2 * r2
    xd = x * f + 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x)
    yd = y * f + 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)
    return xd, yd


def _brown_inverse(xd: np.ndarray, yd: np.ndarray, c: tuple[float, ...], iters: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Undistort by fixed-point iteration (librealsense's brown_conrady deprojection, 10 iterations)."""
    x, y = xd.copy(), yd.copy()
    for _ in range(iters):
        r2 = x * x + y * y
        icdist = 1.0 / (1 + ((c[4] * r2 + c[1]) * r2 + c[0]) * r2)
        dx = 2 * c[2] * x * y + c[3] * (r2 + 2 * x * x)
        dy = 2 * c[3] * x * y + c[2] * (r2 + 2 * y * y)
        x = (xd - dx) * icdist
        y = (yd - dy) * icdist
    return x, y


def _kb4_forward(x: np.ndarray, y: np.ndarray, c: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    r = np.sqrt(x * x + y * y)
    th = np.arctan(r)
    th2 = th * th
    rd = th * (1 + th2 * (c[0] + th2 * (c[1] + th2 * (c[2] + th2 * c[3]))))
    s = np.where(r > 1e-12, rd / np.where(r > 1e-12, r, 1.0), 1.0)
    return x * s, y * s


def _kb4_inverse(xd: np.ndarray, yd: np.ndarray, c: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    rd = np.sqrt(xd * xd + yd * yd)
    th = rd.copy()
    for _ in range(10):  # Newton on theta_d(theta) = rd
        th2 = th * th
        f = th * (1 + th2 * (c[0] + th2 * (c[1] + th2 * (c[2] + th2 * c[3])))) - rd
        df = 1 + th2 * (3 * c[0] + th2 * (5 * c[1] + th2 * (7 * c[2] + 9 * th2 * c[3])))
        th = th - f / df
    s = np.where(rd > 1e-12, np.tan(th) / np.where(rd > 1e-12, rd, 1.0), 1.0)
    return xd * s, yd * s


def undistort(intr: StreamIntrinsics, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates -> normalised ray coordinates (x / z, y / z), per librealsense's deprojection."""
    x = (u - intr.ppx) / intr.fx
    y = (v - intr.ppy) / intr.fy
    c = intr.coeffs
    if intr.model == "none" or not any(c):
        return x, y
    if intr.model == "inverse_brown_conrady":
        # the stored coefficients map undistorted -> distorted for deprojection (librealsense)
        return _brown_forward(x, y, c)
    if intr.model == "kannala_brandt4":
        return _kb4_inverse(x, y, c)
    return _brown_inverse(x, y, c)


def project(intr: StreamIntrinsics, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points (N, 3) -> pixel coordinates (u, v), with the stream's distortion."""
    z = np.where(pts[:, 2] > 1e-9, pts[:, 2], np.nan)
    x, y = pts[:, 0] / z, pts[:, 1] / z
    c = intr.coeffs
    if intr.model != "none" and any(c):
        if intr.model == "kannala_brandt4":
            x, y = _kb4_forward(x, y, c)
        elif intr.model == "inverse_brown_conrady":
            x, y = _brown_inverse(x, y, c)
        else:
            x, y = _brown_forward(x, y, c)
    return x * intr.fx + intr.ppx, y * intr.fy + intr.ppy


@lru_cache(maxsize=8)
def _ray_map(intr: StreamIntrinsics, stride: int) -> tuple[np.ndarray, np.ndarray]:
    v, u = np.mgrid[0 : intr.height : stride, 0 : intr.width : stride].astype(np.float64)
    x, y = undistort(intr, u, v)
    return x, y


@dataclass(frozen=True)
class DeprojectParams:
    """Depth validity limits. D435i: 0.3-1.5 m suits a 0.6-0.9 m turntable (ideal range 0.3-3 m);
    Kinect v2 measures from 0.5 m (seed 004 mounts it at 0.94 m).

    Flying pixels (:func:`flying_pixels`): ``edge_jump_rel`` x depth is the jump to a 4-neighbour
    that makes a pixel a depth-edge pixel (None: no filter); in ``edge_mode`` "mixed" (default) an
    edge pixel is dropped only when its depth is more than ``flying_tolerance_rel`` x depth away from
    both its nearest and its farthest 8-neighbour (a mixed return jumps only part of the way to
    either side: the reconstruction takes 2 % for time-of-flight cameras,
    ``reconstruct.pipeline.EDGE_JUMP_REL``);
    "jump" drops every edge pixel (the old rule);
    "snap" (time of flight, :func:`snap_mixed_pixels`) gives a mixed pixel whose ray hits the
    foreground (by the colour image, :func:`colour_foreground`; without colour: its depth lies in the
    front half of the jump) its foreground neighbours' depth and drops the others.

    ``stereo_erode_px`` (stereo cameras, :func:`stereo_fattening`): drop valid pixels within this
    many pixels along the baseline (image rows) of an invalid pixel or of a jump to a farther
    surface: the matching window's edge fattening. 0: off."""

    depth_range_m: tuple[float, float] = (0.2, 1.6)
    stride: int = 1
    edge_jump_rel: float | None = 0.03
    flying_tolerance_rel: float = 0.01
    edge_mode: str = "mixed"
    stereo_erode_px: int = 0
    require_color: bool = True
    # points whose colour pixel shows a nearer surface (:func:`colour_occluded`), for clouds whose
    # colour decides what is plant (the rows' colour filter): "keep" them as any other point, "drop"
    # them, or "flag" them (``Deprojected.occluded``) for the caller to decide
    color_occluded: str = "keep"
    occlusion_tolerance_m: float = 0.02

    def __post_init__(self) -> None:
        if self.edge_mode not in EDGE_MODES:
            msg = f"DeprojectParams.edge_mode {self.edge_mode!r} is unknown; use one of {', '.join(EDGE_MODES)}"
            raise ValueError(msg)
        if self.stereo_erode_px < 0:
            msg = f"DeprojectParams.stereo_erode_px must be >= 0, got {self.stereo_erode_px}"
            raise ValueError(msg)
        if self.color_occluded not in ("keep", "drop", "flag"):
            msg = f"DeprojectParams.color_occluded {self.color_occluded!r} is unknown; use keep, drop or flag"
            raise ValueError(msg)


def _neighbours(z: np.ndarray, valid: np.ndarray, offsets: tuple[tuple[int, int], ...]) -> tuple[np.ndarray, np.ndarray]:
    """(nearest, farthest) valid neighbour depth per pixel over ``offsets`` (inf / -inf where none)."""
    h, w = z.shape
    near = np.pad(np.where(valid, z, np.inf), 1, mode="constant", constant_values=np.inf)
    far = np.pad(np.where(valid, z, -np.inf), 1, mode="constant", constant_values=-np.inf)
    zmin = np.full(z.shape, np.inf)
    zmax = np.full(z.shape, -np.inf)
    for dy, dx in offsets:
        zmin = np.minimum(zmin, near[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w])
        zmax = np.maximum(zmax, far[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w])
    return zmin, zmax


_N4 = ((0, 1), (0, -1), (1, 0), (-1, 0))
_N8 = _N4 + ((1, 1), (1, -1), (-1, 1), (-1, -1))


def flying_pixels(z: np.ndarray, valid: np.ndarray, jump_rel: float, tolerance_rel: float = 0.01, mode: str = "mixed") -> np.ndarray:
    """Mask of flying pixels of a depth image ``z`` (m; ``valid`` marks pixels with a return).

    A time-of-flight pixel that straddles a depth edge integrates both returns and reports a depth in
    between (seed 000 §4, "loss of pixels at the edge of leaves"; the simulator's Kinect v2 model
    does this to 60 % of the pixels at a jump). Edge pixels are those with a jump > ``jump_rel`` x z
    to a valid 4-neighbour. Mode "jump" drops all of them; that also drops the real surface on both
    sides of every edge, i.e. everything one or two pixels wide: a sugar-beet petiole (3-5 mm) seen
    by the Kinect v2 (2.2 mm per pixel at 0.8 m) vanished in every view, the blades came apart from
    the crown and the background-cluster removal dropped half of them (coverage of the truth mesh
    37 %). Mode "mixed" (default) drops an edge pixel only when it is a mixed return: more than
    ``tolerance_rel`` x z (1 %: 8 mm at 0.8 m, about 4x the Kinect's noise there) beyond its nearest
    valid 8-neighbour and short of its farthest. Mixed returns that land within the tolerance of one
    side stay; they sit within 8 mm of a real surface along the ray, and, unlike the surface, they
    are at a different place in every view, so the fused cloud's outlier filters remove them.
    """
    zmin4, zmax4 = _neighbours(z, valid, _N4)
    jump = np.maximum(np.where(np.isfinite(zmin4), z - zmin4, 0.0), np.where(np.isfinite(zmax4), zmax4 - z, 0.0))
    edge = valid & (jump > jump_rel * z)
    if mode == "jump":
        return edge
    zmin8, zmax8 = _neighbours(z, valid, _N8)
    tol = tolerance_rel * z
    return edge & (z - zmin8 > tol) & (zmax8 - z > tol)


def _extreme_neighbours(z: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets index (into _N8) of each pixel's nearest and farthest valid 8-neighbour (-1: none)."""
    h, w = z.shape
    near = np.pad(np.where(valid, z, np.inf), 1, mode="constant", constant_values=np.inf)
    far = np.pad(np.where(valid, z, -np.inf), 1, mode="constant", constant_values=-np.inf)
    stack_n = np.stack([near[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy, dx in _N8])
    stack_f = np.stack([far[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w] for dy, dx in _N8])
    i_n = np.where(np.isfinite(stack_n.min(axis=0)), stack_n.argmin(axis=0), -1)
    i_f = np.where(np.isfinite(stack_f.max(axis=0)), stack_f.argmax(axis=0), -1)
    return i_n, i_f


def snap_mixed_pixels(
    z: np.ndarray, valid: np.ndarray, jump_rel: float, tolerance_rel: float = 0.01, foreground: np.ndarray | None = None,
    mixed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(drop mask, depth with the foreground's mixed pixels snapped) for a time-of-flight depth image.

    A ToF pixel straddling a depth edge integrates both returns and reports a depth in between
    (:func:`flying_pixels`). When its centre is on the foreground (a leaf), it is a real leaf-margin
    sample with a corrupted depth: mode "mixed" drops it, and with it the outermost pixel of every
    leaf margin in every view where it is mixed. On fused Kinect v2 turntable clouds of maize the band
    within ~1.5 pixels (3 mm at 0.8 m) of each margin then held 55-65 % of the interior's point
    density, which took ~10 % off the (variance-based) leaf widths and areas (seed 000 §4: "loss of
    pixels at the edge of leaves"). Here a mixed pixel that belongs to the foreground keeps its ray and
    takes the foreground's depth (the mean of its valid 8-neighbours within ``tolerance_rel`` x z of
    the nearest one); the others are dropped as in mode "mixed".

    ``foreground`` says which mixed pixels are the foreground's (:func:`colour_foreground`: from the
    colour camera, which resolves the edge 3x finer); without it, those whose depth lies in the front
    half of the jump (a phase mix weighted by the covered footprint and by the nearer surface's
    stronger return puts a mostly-foreground pixel there). ``mixed``: the mixed pixels when the
    caller has them already (:func:`flying_pixels` mode "mixed" with the same thresholds)."""
    if mixed is None:
        mixed = flying_pixels(z, valid, jump_rel, tolerance_rel, "mixed")
    zmin8, zmax8 = _neighbours(z, valid, _N8)
    front = mixed & ((z - zmin8 < zmax8 - z) if foreground is None else foreground)
    h, w = z.shape
    pad = np.pad(np.where(valid, z, np.nan), 1, mode="constant", constant_values=np.nan)
    tol = tolerance_rel * np.where(np.isfinite(zmin8), zmin8, 0.0)
    acc = np.zeros(z.shape)
    cnt = np.zeros(z.shape)
    for dy, dx in _N8:
        zn = pad[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w]
        near = np.isfinite(zn) & (np.abs(np.where(np.isfinite(zn), zn, 0.0) - zmin8) <= tol)
        acc += np.where(near, zn, 0.0)
        cnt += near
    fg = np.where(cnt > 0, acc / np.maximum(cnt, 1), zmin8)
    out = np.where(front, fg, z)
    return mixed & ~front, out


def colour_foreground(
    z: np.ndarray, valid: np.ndarray, mixed: np.ndarray, cam: CameraModel, color: np.ndarray, stride: int = 1
) -> np.ndarray:
    """Which mixed pixels' rays hit the foreground, judged by the colour camera.

    The mixed pixel's ray is put at its nearest 8-neighbour's depth and that point projected into the
    colour image (seed 003 eq. 2, 4): if the ray hits the foreground there, the colour camera sees
    the foreground's colour at that point; if it passes beside the edge, the colour camera looks
    through the empty point at the background. A pixel is the foreground's when that colour is
    nearer (RGB distance) to the colour of its nearest neighbour's point than to its farthest
    neighbour's. Where a point falls outside the colour image the front-half depth rule decides
    (as in :func:`snap_mixed_pixels` without colour)."""
    zmin8, zmax8 = _neighbours(z, valid, _N8)
    out = mixed & (z - zmin8 < zmax8 - z)
    iy, ix = np.nonzero(mixed)
    if len(iy) == 0:
        return out
    i_n, i_f = _extreme_neighbours(z, valid)
    kn, kf = i_n[iy, ix], i_f[iy, ix]
    ok = (kn >= 0) & (kf >= 0)
    iy, ix, kn, kf = iy[ok], ix[ok], kn[ok], kf[ok]
    off = np.array(_N8)
    rx, ry = _ray_map(cam.depth, stride)
    R, t = cam.depth_to_color[:3, :3], cam.depth_to_color[:3, 3]
    h, w = color.shape[:2]

    def colour_at(yy: np.ndarray, xx: np.ndarray, zz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.stack([rx[yy, xx] * zz, ry[yy, xx] * zz, zz], axis=1) @ R.T + t
        u, v = project(cam.color, p)
        u, v = np.rint(u), np.rint(v)
        inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        c = np.zeros((len(zz), 3))
        c[inside] = color[v[inside].astype(np.int64), u[inside].astype(np.int64), :3]
        return c, inside

    ny, nx = iy + off[kn, 0], ix + off[kn, 1]
    fy, fx = iy + off[kf, 0], ix + off[kf, 1]
    c_s, in_s = colour_at(iy, ix, z[ny, nx])
    c_f, in_f = colour_at(ny, nx, z[ny, nx])
    c_b, in_b = colour_at(fy, fx, z[fy, fx])
    seen = in_s & in_f & in_b
    fg = np.linalg.norm(c_s - c_f, axis=1) < np.linalg.norm(c_s - c_b, axis=1)
    out[iy[seen], ix[seen]] = fg[seen]
    return out


def stereo_fattening(z: np.ndarray, valid: np.ndarray, erode_px: int, jump_rel: float, gap_px: int = 4, side: int = 1) -> np.ndarray:
    """Mask of edge-fattened pixels of a stereo depth image (rows = the epipolar lines).

    Block matching aggregates its cost over a window: next to a depth edge the window still sees the
    foreground's texture, so pixels of the background up to about half a window from the edge match
    the foreground's disparity ("edge fattening", Scharstein & Szeliski 2002 §5.3; the simulator's
    D435i model spreads the foreground 2 px along the rows and invalidates the jump it leaves, a net
    1 px). Fattening runs along the baseline: a fattened pixel is the foreground's depth placed on a
    background pixel's ray, i.e. a sample 1 px beyond a leaf margin in every view, consistent
    from view to view (it lies in the leaf's plane), so the fused cloud's outlier filters
    keep it; on 640x480 D435i turntable clouds (1.9 mm per pixel at 0.75 m) it widened the convex
    hull of maize by ~10 %.

    Only one side of a foreground shows it: depth lives in the left imager's frame and the right
    imager sits at +x (librealsense D4xx), so the background just left of a foreground edge is hidden
    from the right imager (the occlusion "shadow", an invalid band several pixels wide: f B (1/z_f -
    1/z_b) = 6 px for a leaf at 0.75 m over soil at 1 m, 640x480) and the fattening there falls into
    it; the leaf's own left margin borders that band and must stay. Eroding both sides took the true
    left margins off (the band within 2 mm of the margins kept 55-70 % of the interior's density).
    So we drop every valid pixel within ``erode_px`` pixels towards ``side`` (+1: +u, the right
    edges) of a pixel farther by more than ``jump_rel`` x z, or of an invalid run (the jump's
    unmatched band) whose far side, within ``gap_px`` more pixels, is farther. A pixel beside a hole
    inside one surface (a dropout: the next valid pixel is at the same depth), beside an invalid run
    with no farther surface behind it, and the background beside an edge are kept."""
    h, w = z.shape
    reach = erode_px + gap_px
    zp = np.pad(np.where(valid, z, np.nan), ((0, 0), (reach, reach)), mode="edge")  # the image border is no edge
    fat = np.zeros(z.shape, dtype=bool)
    active = valid.copy()  # still scanning towards ``side``
    gap = np.zeros(z.shape, dtype=bool)  # an invalid run starts within erode_px
    for o in range(1, reach + 1):
        zn = zp[:, reach + side * o : reach + side * o + w]
        vn = np.isfinite(zn)
        far = vn & (np.where(vn, zn, 0.0) - z > jump_rel * z)
        if o <= erode_px:
            fat |= active & far
            active &= ~far & ~(gap & vn)  # stop at a jump, or at the far side of a hole inside one surface
            gap |= active & ~vn
        else:
            fat |= active & gap & far
            active &= ~vn
    return valid & fat


def colour_occluded(pts: np.ndarray, u: np.ndarray, v: np.ndarray, shape: tuple[int, int], cell_px: float,
                    tolerance_m: float = 0.02) -> np.ndarray:
    """Which points (colour camera frame, projected to colour pixels ``u, v``) the colour camera
    does not see: a nearer surface covers their colour pixel, so the colour they would take is the
    occluder's. The depth and colour cameras sit a baseline apart (Kinect v2: ~5 cm, D435i: 1.5 cm),
    so the ground just behind a leaf's edge, as the depth camera sees it, lies under the leaf in the
    colour image and is painted green; on a row seen at 45 deg those ground points pass the colour
    filter as plant (a sparse green carpet between the stems that joined the stem feet of six
    seedlings into one). libfreenect2's ``Registration::apply`` filters the same way with a depth
    buffer in colour space.

    The depth buffer holds per cell of ``2 x cell_px`` colour pixels (``cell_px``: one depth sample's
    footprint, so a surface facing the camera puts ~4 samples in each cell and leaves no holes) the
    nearest depth; a point is occluded when it lies more than ``tolerance_m`` behind that (a leaf's
    own slope across a cell stays well inside 2 cm)."""
    h, w = shape
    cell = 2.0 * max(1.0, float(cell_px))
    gh, gw = int(np.ceil(h / cell)), int(np.ceil(w / cell))
    inside = np.isfinite(u) & np.isfinite(v) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    cu = np.clip((u[inside] / cell).astype(np.int64), 0, gw - 1)
    cv = np.clip((v[inside] / cell).astype(np.int64), 0, gh - 1)
    z = pts[inside, 2]
    buf = np.full((gh, gw), np.inf)
    np.minimum.at(buf, (cv, cu), z)
    out = np.zeros(len(pts), dtype=bool)
    out[np.flatnonzero(inside)] = z > buf[cv, cu] + tolerance_m
    return out


@dataclass
class Deprojected:
    """Points (N, 3) in the colour camera frame, colours (N, 3) in [0, 1] or None, and counts;
    ``occluded`` (N,) with ``color_occluded = "flag"``: the points whose colour is an occluder's."""

    points: np.ndarray
    colors: np.ndarray | None
    counts: dict[str, int]
    occluded: np.ndarray | None = None


def deproject(
    depth: np.ndarray, cam: CameraModel, color: np.ndarray | None = None, params: DeprojectParams = DeprojectParams()
) -> Deprojected:
    """Deproject one depth frame (uint16 raw units) to a coloured cloud in the colour camera frame."""
    s = max(1, int(params.stride))
    if depth.shape != (cam.depth.height, cam.depth.width):
        msg = f"depth frame {depth.shape} does not match the calibrated depth size {(cam.depth.height, cam.depth.width)}"
        raise CalibrationError(msg)
    raw = np.asarray(depth)[::s, ::s]
    z = raw.astype(np.float64) * cam.depth_scale
    valid = (raw > 0) & (raw < 65535)
    n_pixels = raw.size
    n_nodepth = int(n_pixels - valid.sum())
    in_range = valid & (z >= params.depth_range_m[0]) & (z <= params.depth_range_m[1])
    n_range = int(valid.sum() - in_range.sum())
    ok = in_range
    n_edge = n_snapped = n_fat = 0
    if params.stereo_erode_px > 0:
        fat = ok & stereo_fattening(z, valid, params.stereo_erode_px, params.edge_jump_rel if params.edge_jump_rel is not None else 0.03)
        n_fat = int(fat.sum())
        ok = ok & ~fat
    if params.edge_jump_rel is not None:
        if params.edge_mode == "snap":
            mixed = flying_pixels(z, valid, params.edge_jump_rel, params.flying_tolerance_rel, "mixed")
            fgm = colour_foreground(z, valid, mixed, cam, color, s) if color is not None else None
            drop, zs = snap_mixed_pixels(z, valid, params.edge_jump_rel, params.flying_tolerance_rel, fgm, mixed)
            n_snapped = int((ok & (zs != z)).sum())
            z = zs
            edge = ok & drop
        else:
            edge = ok & flying_pixels(z, valid, params.edge_jump_rel, params.flying_tolerance_rel, params.edge_mode)
        n_edge = int(edge.sum())
        ok = ok & ~edge
    rx, ry = _ray_map(cam.depth, s)
    zz = z[ok]
    pts = np.stack([rx[ok] * zz, ry[ok] * zz, zz], axis=1)
    R, t = cam.depth_to_color[:3, :3], cam.depth_to_color[:3, 3]
    pts = pts @ R.T + t  # seed 003 eq. 2
    cols = occluded = None
    n_outside = n_occluded = 0
    if color is not None:
        u, v = project(cam.color, pts)  # seed 003 eq. 4
        ui = np.rint(u)
        vi = np.rint(v)
        h, w = color.shape[:2]
        inside = np.isfinite(ui) & np.isfinite(vi) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        cols = np.zeros((len(pts), 3))
        cols[inside] = color[vi[inside].astype(np.int64), ui[inside].astype(np.int64), :3] / 255.0
        if params.color_occluded != "keep":
            footprint = s * cam.color.fx / cam.depth.fx  # colour pixels between two depth samples
            occluded = colour_occluded(pts, u, v, (h, w), footprint, params.occlusion_tolerance_m)
            n_occluded = int(occluded.sum())
            if params.color_occluded == "drop":
                pts, cols, inside, occluded = pts[~occluded], cols[~occluded], inside[~occluded], None
        if params.require_color:
            n_outside = int((~inside).sum())
            pts, cols = pts[inside], cols[inside]
            occluded = occluded[inside] if occluded is not None else None
    counts = {
        "pixels": int(n_pixels),
        "no_depth": n_nodepth,
        "out_of_range": n_range,
        "edge": n_edge,
        "edge_snapped": n_snapped,
        "stereo_fattening": n_fat,
        "outside_color": n_outside,
        "color_occluded": n_occluded,
        "points": int(len(pts)),
    }
    return Deprojected(points=pts, colors=cols, counts=counts, occluded=occluded)
