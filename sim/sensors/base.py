"""What a simulated RGB-D capture returns, and helpers shared by the sensor models."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from phenorig.drivers.camera import CameraCalibration


@dataclass
class SimFrame:
    """One simulated frameset: ``depth_m`` float32 metres (0 invalid) in the depth camera,
    ``depth_raw`` as the device delivers it (uint16 in ``calibration.depth_scale`` units),
    ``color`` HxWx3 uint8 RGB, ``ir`` uint16 (Kinect amplitude) or None, and for scoring the
    per-pixel organ ``labels`` and ``plants`` (index in the spec) of the depth image (-1 miss / scene)."""

    depth_m: np.ndarray
    depth_raw: np.ndarray
    color: np.ndarray
    ir: np.ndarray | None
    labels: np.ndarray
    plants: np.ndarray


def pixel_truth(scene, prim: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel organ label and plant index of the triangles hit (-1 where nothing was hit)."""
    hit = prim >= 0
    p = np.maximum(prim, 0)
    return (np.where(hit, scene.labels.take(p), -1).astype(np.int8), np.where(hit, scene.plant_index.take(p), -1).astype(np.int8))


def _srgb_lut(n: int = 4096) -> np.ndarray:
    x = np.linspace(0, 1, n)
    return (np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055) * 255.0).astype(np.float32)


_LUT = _srgb_lut()
_NOISE = np.random.default_rng(12345).standard_normal(1 << 23, dtype=np.float32)


def _noise_like(shape: tuple[int, ...], rng: np.random.Generator) -> np.ndarray:
    """Unit Gaussian noise for colour images: a random window of a fixed buffer (fast; colour noise is
    cosmetic, depth noise is always drawn afresh)."""
    n = int(np.prod(shape))
    if n >= len(_NOISE) // 2:
        return rng.standard_normal(shape, dtype=np.float32)
    off = int(rng.integers(0, len(_NOISE) - n))
    return _NOISE[off:off + n].reshape(shape)


def color_to_uint8(linear: np.ndarray, rng: np.random.Generator, sigma_dn: float) -> np.ndarray:
    """sRGB-encode a linear image in [0, 1] and add sensor noise of ``sigma_dn`` digital numbers."""
    img = _LUT[(linear * (len(_LUT) - 1) + 0.5).astype(np.int32)]
    if sigma_dn > 0:
        img += _noise_like(img.shape, rng) * np.float32(sigma_dn)
    img += 0.5
    return np.clip(img, 0, 255, out=img).astype(np.uint8)


def color_pose(calib: CameraCalibration, depth2rig: np.ndarray) -> np.ndarray:
    """cam2rig of the colour camera: ``depth_to_color`` maps depth-frame points into the colour frame."""
    return depth2rig @ np.linalg.inv(calib.depth_to_color.matrix)


def quantize(depth_m: np.ndarray, scale: float) -> np.ndarray:
    raw = np.rint(depth_m / scale)
    return np.where((raw > 0) & (raw <= 65535), raw, 0).astype(np.uint16)
