"""Ray casting a :class:`~phenorig.sim.scene.Scene` through a camera (``open3d.t.geometry.RaycastingScene``).

One ray per pixel centre. Directions are built in the camera frame (x right, y down, z forward,
OpenCV / librealsense convention) with z = 1, so the ray parameter ``t_hit`` *is* the depth z of
the hit. Lens distortion (Brown-Conrady, Kinect v2 depth) is honoured by undistorting the pixel
centres with OpenCV, so the rendered image has the distortion its intrinsics declare.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from phenorig.drivers.camera import Intrinsics
from phenorig.sim.scene import MAT_CHARUCO, Scene


@lru_cache(maxsize=16)
def pixel_directions(intr: Intrinsics) -> np.ndarray:
    """(H*W, 3) float32 ray directions (z = 1) through every pixel centre, row-major."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=np.float64), np.arange(intr.height, dtype=np.float64))
    if intr.model == "none" or not any(intr.coeffs):
        x = (u - intr.ppx) / intr.fx
        y = (v - intr.ppy) / intr.fy
    else:
        import cv2

        pts = np.stack([u.ravel(), v.ravel()], -1).reshape(-1, 1, 2)
        und = cv2.undistortPoints(pts, intr.matrix, np.asarray(intr.coeffs, float), None, None,
                                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-10)).reshape(-1, 2)
        x, y = und[:, 0].reshape(u.shape), und[:, 1].reshape(u.shape)
    d = np.stack([x.ravel(), y.ravel(), np.ones(x.size)], -1).astype(np.float32)
    d.setflags(write=False)
    return d


@lru_cache(maxsize=16)
def _direction_norms(intr: Intrinsics) -> np.ndarray:
    n = np.linalg.norm(pixel_directions(intr), axis=1).astype(np.float32)
    n.setflags(write=False)
    return n


@dataclass
class Hits:
    """Per-pixel result of one render (H, W): ``depth`` z in metres (inf where nothing was hit)."""

    depth: np.ndarray
    prim: np.ndarray  # triangle index, -1 for a miss
    cos_incidence: np.ndarray  # |cos| of the angle between the ray and the surface normal
    uv: np.ndarray  # (H, W, 2) barycentric coordinates of the hit
    normals: np.ndarray  # (H, W, 3) face normals, rig frame
    origin: np.ndarray  # (3,) camera centre, rig frame
    dirs: np.ndarray  # (H*W, 3) ray directions (z_cam = 1), rig frame

    def points(self, mask: np.ndarray) -> np.ndarray:
        """Hit points (rig frame) of the pixels in boolean ``mask`` (H, W)."""
        m = mask.ravel()
        return self.origin + self.dirs[m] * self.depth.ravel()[m][:, None]


def cast(scene: Scene, intr: Intrinsics, cam2rig: np.ndarray) -> Hits:
    """Render depth and surface attributes of ``scene`` seen by a camera at ``cam2rig`` (4x4)."""
    import open3d as o3d

    d_cam = pixel_directions(intr)
    r = cam2rig[:3, :3].astype(np.float32)
    rays = np.empty((len(d_cam), 6), np.float32)
    rays[:, :3] = cam2rig[:3, 3]
    x, y = d_cam[:, 0], d_cam[:, 1]
    for j in range(3):  # R @ (x, y, 1) column by column: numpy's (N,3)@(3,3) float32 matmul is ~7x slower
        rays[:, 3 + j] = x * r[j, 0] + y * r[j, 1] + r[j, 2]
    dirs = rays[:, 3:]
    res = scene.raycasting.cast_rays(o3d.core.Tensor.from_numpy(rays))
    t = res["t_hit"].numpy()
    prim = res["primitive_ids"].numpy().astype(np.int64)
    prim[~np.isfinite(t)] = -1
    n = res["primitive_normals"].numpy()
    cosi = np.abs(n[:, 0] * dirs[:, 0] + n[:, 1] * dirs[:, 1] + n[:, 2] * dirs[:, 2]) / _direction_norms(intr)
    h, w = intr.height, intr.width
    return Hits(t.reshape(h, w), prim.reshape(h, w), cosi.reshape(h, w),
                res["primitive_uvs"].numpy().reshape(h, w, 2), n.reshape(h, w, 3),
                cam2rig[:3, 3].astype(np.float32), dirs)


def albedo(scene: Scene, hits: Hits) -> np.ndarray:
    """(H, W, 3) surface colour at the hits: barycentric vertex colours, ChArUco lookup on the plate,
    the background colour for misses. (Written without boolean-mask gathers: 3x faster.)"""
    h, w = hits.depth.shape
    prim = hits.prim.ravel()
    p = np.maximum(prim, 0)
    c = scene.corner_colors.take(p, axis=0)  # (n, 3 corners, rgb)
    uv = hits.uv.reshape(-1, 2)
    out = c[:, 1] - c[:, 0]
    out *= uv[:, :1]
    d2 = c[:, 2] - c[:, 0]
    d2 *= uv[:, 1:]
    out += d2
    out += c[:, 0]
    plate = scene.material.take(p) == MAT_CHARUCO
    plate &= prim >= 0
    if plate.any():
        out[plate] = scene.charuco_rgb(hits.points(plate.reshape(h, w))[:, :2])
    out[prim < 0] = scene.background_rgb
    return out.reshape(h, w, 3)


def shade(scene: Scene, hits: Hits) -> np.ndarray:
    """Linear-light colour image (H, W, 3) in [0, 1]: ambient + a light at the camera + skylight."""
    a = albedo(scene, hits)
    hit = hits.prim >= 0
    sky = np.abs(hits.normals[..., 2])
    light = np.where(hit, 0.35 + 0.45 * hits.cos_incidence + 0.25 * sky, 1.0).astype(np.float32)
    a *= light[..., None]
    return np.clip(a, 0, 1, out=a)
