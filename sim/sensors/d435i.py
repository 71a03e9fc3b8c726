"""Intel RealSense D435i: active-stereo depth + RGB, modelled after the real unit.

Depth is rendered in the left imager's frame (the depth origin in librealsense); the right imager
sits ``baseline_m`` = 50 mm to its +x. Error model (each noise term multiplied by ``noise_scale``):

- sub-pixel disparity noise sigma_d ~ 0.08 px (Intel's "subpixel RMS"), so depth RMS grows with the
  square of the distance: ``sigma_z = z^2 * sigma_d / (f * B)`` (Intel whitepaper "Tuning depth
  cameras for best performance"; seed 003 §2.1 used the D435i at 1.1 m for this reason);
- edge fattening: the matching window drags foreground depth ``fatten_px`` pixels over the background;
- invalid (0) pixels where the right imager cannot see the point (stereo shadow, left image band),
  at grazing incidence, across depth edges, nearer than ``min_z_m`` = 0.11 m (seed 003 §2.1) or
  farther than ``max_z_m``.

Colour comes from the separate RGB camera ~15 mm to the side (``depth_to_color`` extrinsics) with
its own intrinsics. Intrinsics are those a D435i reports for each mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from phenorig.drivers.camera import CameraCalibration, DeviceInfo, Extrinsics, Intrinsics
from phenorig.sim.render import cast, shade
from phenorig.sim.scene import Scene
from phenorig.sim.sensors.base import SimFrame, color_pose, color_to_uint8, pixel_truth, quantize

#: (depth fx, ppx, ppy), (colour fx, fy, ppx, ppy) per mode, as a typical D435i reports them
_MODES = {
    (1280, 720): ((645.3, 639.4, 358.7), (910.8, 910.4, 648.2, 366.9)),
    (848, 480): ((427.5, 423.6, 239.3), (606.9, 606.6, 431.8, 244.6)),
    (640, 480): ((386.9, 319.6, 239.2), (615.9, 616.1, 318.6, 243.4)),
}


@dataclass(frozen=True)
class D435iParams:
    baseline_m: float = 0.050
    sigma_d_px: float = 0.08
    min_z_m: float = 0.11
    max_z_m: float = 6.5
    fatten_px: float = 2.0
    grazing_deg: float = 80.0  # incidence beyond this gives no valid match
    edge_jump: float = 0.04  # relative depth jump that counts as a depth edge
    dropout: float = 0.002  # random invalid pixels (specularities, low texture)
    color_sigma_dn: float = 2.0
    depth_units_m: float = 0.0001


class D435iModel:
    """Renders a :class:`~phenorig.sim.scene.Scene` as a D435i does at one resolution."""

    name = "d435i"
    info = DeviceInfo(model="Intel RealSense D435I", serial="SIM00D435I01", firmware="5.16.0.1", usb_type="3.2")

    def __init__(self, resolution: tuple[int, int] = (1280, 720), params: D435iParams = D435iParams()) -> None:
        if tuple(resolution) not in _MODES:
            msg = f"the D435i has no {resolution[0]}x{resolution[1]} mode; use one of {', '.join(f'{w}x{h}' for w, h in _MODES)}"
            raise ValueError(msg)
        self.resolution = tuple(resolution)
        self.params = params
        (dfx, dpx, dpy), (cfx, cfy, cpx, cpy) = _MODES[self.resolution]
        w, h = self.resolution
        depth = Intrinsics(w, h, dfx, dfx, dpx, dpy, "brown_conrady", (0.0,) * 5)
        color = Intrinsics(w, h, cfx, cfy, cpx, cpy, "inverse_brown_conrady", (0.0,) * 5)
        rot = cv2.Rodrigues(np.radians(np.array([0.06, -0.1, 0.04])))[0]
        ext = Extrinsics(rotation=tuple(rot.ravel().tolist()), translation=(0.01487, 0.00011, 0.00035))
        self.calibration = CameraCalibration(color=color, depth=depth, depth_to_color=ext, depth_scale=params.depth_units_m)

    @property
    def color_shape(self) -> tuple[int, int, int]:
        return (self.resolution[1], self.resolution[0], 3)

    @property
    def depth_shape(self) -> tuple[int, int]:
        return (self.resolution[1], self.resolution[0])

    def depth_sigma(self, z: np.ndarray | float, noise_scale: float = 1.0) -> np.ndarray | float:
        """Model depth RMS (m) at distance z: z^2 sigma_d / (f B)."""
        p = self.params
        return noise_scale * np.square(z) * p.sigma_d_px / (self.calibration.depth.fx * p.baseline_m)

    def depth_from_hits(self, z: np.ndarray, cosi: np.ndarray, rng: np.random.Generator, noise_scale: float) -> np.ndarray:
        """Apply the stereo error model to exact depth ``z`` (inf = miss); returns metres, 0 invalid."""
        p = self.params
        f = self.calibration.depth.fx
        h, w = z.shape
        hit = np.isfinite(z)
        zf = np.where(hit, z, 1e6).astype(np.float32)
        # stereo shadow: a left pixel u with disparity d appears at u - d in the right imager; it is
        # hidden when a pixel further right lands at or left of it (nearer surface in front).
        disp = np.where(hit, f * p.baseline_m / zf, 0.0)
        u = np.arange(w, dtype=np.float32)[None, :]
        ur = u - disp
        rev_min = np.minimum.accumulate(ur[:, ::-1], axis=1)[:, ::-1]
        right_min = np.full_like(ur, np.inf)
        right_min[:, :-1] = rev_min[:, 1:]
        shadow = (right_min < ur - 0.5) | (ur < 0)
        # edge fattening: foreground depth spreads over the background next to it
        fat = int(round(p.fatten_px * noise_scale))
        if fat > 0:
            zmin = cv2.erode(zf, np.ones((fat + 1, 2 * fat + 1), np.uint8))
            spread = (zf - zmin) > p.edge_jump * zmin
            zf = np.where(spread, zmin, zf)
            hit = hit | spread
        # depth edges: no valid match across a jump
        zmax3 = cv2.dilate(zf, np.ones((3, 3), np.uint8))
        zmin3 = cv2.erode(zf, np.ones((3, 3), np.uint8))
        edge = (zmax3 - zmin3) > p.edge_jump * zmin3
        grazing = cosi < np.cos(np.radians(p.grazing_deg))
        valid = hit & ~shadow & ~edge & ~grazing & (zf >= p.min_z_m) & (zf <= p.max_z_m)
        if p.dropout * noise_scale > 0:  # random holes are a noise term too
            valid &= rng.random((h, w), dtype=np.float32) >= p.dropout * noise_scale
        if noise_scale > 0:
            d = f * p.baseline_m / zf
            d = d + rng.standard_normal((h, w), dtype=np.float32) * (p.sigma_d_px * noise_scale)
            zf = f * p.baseline_m / np.maximum(d, 1e-3)
        return np.where(valid, zf, 0.0).astype(np.float32)

    def capture(self, scene: Scene, depth2rig: np.ndarray, rng: np.random.Generator, noise_scale: float = 1.0,
                with_color: bool = True) -> SimFrame:
        """Render one frameset with the depth camera at ``depth2rig`` (4x4, rig frame)."""
        hits = cast(scene, self.calibration.depth, depth2rig)
        depth_m = self.depth_from_hits(hits.depth, hits.cos_incidence, rng, noise_scale)
        if with_color:
            chits = cast(scene, self.calibration.color, color_pose(self.calibration, depth2rig))
            color = color_to_uint8(shade(scene, chits), rng, self.params.color_sigma_dn * noise_scale)
        else:  # depth-only renders (tests, benchmarks of the depth model)
            color = np.zeros((self.calibration.color.height, self.calibration.color.width, 3), np.uint8)
        raw = quantize(depth_m, self.calibration.depth_scale)
        labels, plants = pixel_truth(scene, hits.prim)
        return SimFrame(depth_m=raw.astype(np.float32) * self.calibration.depth_scale, depth_raw=raw, color=color,
                        ir=None, labels=labels, plants=plants)
