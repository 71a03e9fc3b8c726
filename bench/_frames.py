"""Camera-like RGB-D test frames for the store and recorder benchmarks.

Not random noise (which no codec compresses and no camera produces): depth is a set of smooth
surfaces (a tilted floor, a pot, a few leaf-like ellipses) with holes and stereo-like noise;
colour is a smoothly shaded, textured scene with sensor noise, like a greenhouse view.
"""

from __future__ import annotations

import numpy as np


def make_frames(n: int = 16, width: int = 1280, height: int = 720, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """``n`` distinct (colour RGB uint8, depth uint16 mm) pairs of a slowly moving scene."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float32)
    base_texture = rng.normal(0, 1, (height // 8, width // 8)).astype(np.float32)
    texture = np.kron(base_texture, np.ones((8, 8), np.float32))[:height, :width]
    frames = []
    for i in range(n):
        shift = 6.0 * i
        floor = 900 + 0.35 * yy + 0.05 * (xx + shift)
        depth = floor.copy()
        cx, cy = width * 0.5 + shift, height * 0.62
        pot = ((xx - cx) / 140) ** 2 + ((yy - cy) / 110) ** 2 < 1
        depth[pot] = 760 + 20 * ((xx[pot] - cx) / 140) ** 2
        for k in range(5):
            ang = 2 * np.pi * k / 5 + 0.05 * i
            lx, ly = cx + 180 * np.cos(ang), cy - 160 - 90 * np.sin(ang)
            leaf = ((xx - lx) / 150) ** 2 + ((yy - ly) / 35) ** 2 < 1
            depth[leaf] = 650 + 40 * k + 0.1 * (xx[leaf] - lx)
        depth += rng.normal(0, 1.5, depth.shape).astype(np.float32) * (depth / 1000) ** 2
        holes = rng.random(depth.shape) < 0.02
        depth[holes] = 0
        depth_u16 = np.clip(depth, 0, 65535).astype(np.uint16)
        green = (depth < 720) & (depth > 0)
        color = np.empty((height, width, 3), np.float32)
        color[..., 0] = 120 + 0.04 * xx + 12 * texture
        color[..., 1] = 100 + 0.03 * yy + 12 * texture
        color[..., 2] = 80 + 10 * texture
        color[green] = np.array([60, 150, 50], np.float32) + 8 * texture[green, None]
        color[pot] = np.array([40, 40, 45], np.float32) + 4 * texture[pot, None]
        color += rng.normal(0, 2.0, color.shape).astype(np.float32)
        frames.append((np.clip(color, 0, 255).astype(np.uint8), depth_u16))
    return frames
