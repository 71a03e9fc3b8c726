"""Microsoft Kinect v2 (time of flight): 512x424 depth (float mm) + IR amplitude, 1920x1080 colour.

Error model (noise terms multiplied by ``noise_scale``):

- axial noise ~1.5 mm at 1 m (seed 000 §4 cites a few mm SD near, growing with distance), growing
  with the square of the distance and with 1/sqrt of the returned amplitude (low reflectance,
  oblique surfaces): ``sigma = sigma_1m (z / 1 m)^2 sqrt(rho_ref / (rho cos i))``;
- flying pixels at depth discontinuities: a pixel straddling a foreground edge integrates both
  returns and reports a depth in between (seed 000 §4: "loss of pixels at the edge of leaves");
- invalid (0) pixels outside 0.5-4.5 m and where the amplitude is too low.

Intrinsics are those a real unit reports through libfreenect2 (IR camera with radial distortion
k1..k3; colour camera without), the colour camera ~52 mm beside the IR camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from phenorig.drivers.camera import CameraCalibration, DeviceInfo, Extrinsics, Intrinsics
from phenorig.sim.render import cast, shade
from phenorig.sim.scene import Scene
from phenorig.sim.sensors.base import SimFrame, color_pose, color_to_uint8, pixel_truth, quantize


@dataclass(frozen=True)
class KinectV2Params:
    sigma_1m_m: float = 0.0015
    reflectance_ref: float = 0.5
    min_z_m: float = 0.5
    max_z_m: float = 4.5
    min_amplitude: float = 0.004  # rho cos(i) / z^2 below this returns nothing
    flying_jump_m: float = 0.03
    flying_fraction: float = 0.6  # of the pixels at a discontinuity
    ir_gain: float = 6000.0  # IR value of a rho = 1 surface facing the camera at 1 m
    color_sigma_dn: float = 2.5


class KinectV2Model:
    """Renders a :class:`~phenorig.sim.scene.Scene` as a Kinect v2 does."""

    name = "kinect_v2"
    info = DeviceInfo(model="Microsoft Kinect v2", serial="SIM000KINECT2", firmware="2.0.0.0", usb_type="3.0")

    def __init__(self, params: KinectV2Params = KinectV2Params()) -> None:
        self.params = params
        depth = Intrinsics(512, 424, 365.46, 365.46, 257.14, 205.08, "brown_conrady", (0.0905, -0.2663, 0.0, 0.0, 0.0934))
        color = Intrinsics(1920, 1080, 1063.86, 1063.86, 961.26, 540.43, "none", (0.0,) * 5)
        rot = cv2.Rodrigues(np.radians(np.array([0.1, 0.25, -0.05])))[0]
        ext = Extrinsics(rotation=tuple(rot.ravel().tolist()), translation=(0.0519, -0.0003, 0.0012))
        self.calibration = CameraCalibration(color=color, depth=depth, depth_to_color=ext, depth_scale=0.001, ir=depth)

    color_shape = (1080, 1920, 3)
    depth_shape = (424, 512)

    def depth_sigma(self, z: np.ndarray | float, reflectance: float = 0.5, cos_i: float = 1.0,
                    noise_scale: float = 1.0) -> np.ndarray | float:
        p = self.params
        return noise_scale * p.sigma_1m_m * np.square(z) * np.sqrt(p.reflectance_ref / np.maximum(reflectance * cos_i, 1e-3))

    def capture(self, scene: Scene, depth2rig: np.ndarray, rng: np.random.Generator, noise_scale: float = 1.0,
                with_color: bool = True) -> SimFrame:
        p = self.params
        hits = cast(scene, self.calibration.depth, depth2rig)
        z = hits.depth
        hit = np.isfinite(z)
        rho = np.where(hit, scene.reflectance[np.maximum(hits.prim, 0)], 0.0).astype(np.float32)
        zf = np.where(hit, z, 0.0).astype(np.float32)
        amp = np.where(hit, rho * hits.cos_incidence / np.maximum(zf, 0.1) ** 2, 0.0)
        ir = amp * p.ir_gain
        valid = hit & (zf >= p.min_z_m) & (zf <= p.max_z_m) & (amp >= p.min_amplitude)
        if noise_scale > 0:
            sigma = self.depth_sigma(zf, rho, hits.cos_incidence, noise_scale)
            zf = zf + rng.standard_normal(zf.shape, dtype=np.float32) * sigma.astype(np.float32)
            ir = ir * (1 + 0.03 * noise_scale * rng.standard_normal(ir.shape, dtype=np.float32))
            # flying pixels: mixed returns at discontinuities take a depth between both surfaces
            zbig = np.where(hit, z, 10.0).astype(np.float32)
            zmax = cv2.dilate(zbig, np.ones((3, 3), np.uint8))
            zmin = cv2.erode(zbig, np.ones((3, 3), np.uint8))
            jump = (zmax - zmin) > p.flying_jump_m
            fly = jump & (rng.random(z.shape, dtype=np.float32) < p.flying_fraction * min(noise_scale, 1.0))
            mix = zmin + rng.random(z.shape, dtype=np.float32) * (np.minimum(zmax, p.max_z_m) - zmin)
            zf = np.where(fly, mix, zf)
            valid = valid | (fly & (mix <= p.max_z_m))
        depth_m = np.where(valid, zf, 0.0).astype(np.float32)
        if with_color:
            chits = cast(scene, self.calibration.color, color_pose(self.calibration, depth2rig))
            color = color_to_uint8(shade(scene, chits), rng, p.color_sigma_dn * noise_scale)
        else:  # depth-only renders (tests, benchmarks of the depth model)
            color = np.zeros((self.calibration.color.height, self.calibration.color.width, 3), np.uint8)
        labels, plants = pixel_truth(scene, hits.prim)
        return SimFrame(depth_m=depth_m, depth_raw=quantize(depth_m, 0.001), color=color,
                        ir=np.clip(ir, 0, 65535).astype(np.uint16), labels=labels, plants=plants)
