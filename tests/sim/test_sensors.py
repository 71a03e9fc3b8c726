"""Sensor models: D435i depth noise on a flat target matches z^2 sigma_d / (f B) within 10 %."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.sim.plants._mesh import grid_triangles
from phenorig.sim.rigs import look_pose
from phenorig.sim.scene import Scene
from phenorig.sim.sensors import D435iModel, KinectV2Model


def _wall(z: float, half: float = 3.0) -> Scene:
    g = np.linspace(-half, half, 3)
    gx, gy = np.meshgrid(g, g)
    v = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)], -1)
    t = grid_triangles(3, 3)
    n = len(t)
    return Scene(v, t.astype(np.int32), np.full((len(v), 3), 0.5), np.zeros(n, np.int32), np.full(n, -1, np.int32),
                 np.zeros(n, np.int32), np.full(n, 0.5, np.float32))


CAM = np.eye(4)  # camera at the origin looking along +z at a wall z metres away


@pytest.mark.parametrize("z", [0.5, 1.0, 2.0])
def test_d435i_flat_target_noise_matches_model(z):
    cam = D435iModel((640, 480))
    f = cam.capture(_wall(z), CAM, np.random.default_rng(1), with_color=False)
    d = f.depth_m[140:340, 220:420]
    valid = d > 0
    assert valid.mean() > 0.99
    measured = d[valid].std()
    model = cam.depth_sigma(z)
    assert measured == pytest.approx(model, rel=0.10)
    assert d[valid].mean() == pytest.approx(z, abs=3 * model / np.sqrt(valid.sum()) + 1e-4)


def test_noise_scale_zero_gives_exact_depth():
    cam = D435iModel((640, 480))
    f = cam.capture(_wall(1.234), CAM, np.random.default_rng(1), noise_scale=0.0)
    d = f.depth_m[f.depth_m > 0]
    band = cam.calibration.depth.fx * 0.05 / 1.234  # left columns the right imager does not see
    assert (f.depth_m[:, : int(band) - 1] == 0).all()
    assert (f.depth_m[:, int(band) + 1:] > 0).mean() > 0.99
    assert np.abs(d - 1.234).max() <= 0.5e-4 + 1e-7  # the 100 um depth unit only
    assert f.depth_raw.dtype == np.uint16 and f.color.shape == (480, 640, 3)


def test_d435i_invalid_near_range_and_stereo_shadow():
    cam = D435iModel((640, 480))
    near = cam.capture(_wall(0.09), CAM, np.random.default_rng(1), with_color=False)
    assert (near.depth_m > 0).mean() == 0  # below the 0.11 m minimum
    # a small plate in front of a wall: the stereo shadow is a band of invalid pixels beside it
    plate = _wall(0.6, half=0.05)
    wall = _wall(1.5)
    v = np.vstack([plate.vertices, wall.vertices])
    t = np.vstack([plate.triangles, wall.triangles + len(plate.vertices)])
    n = len(t)
    sc = Scene(v, t, np.full((len(v), 3), 0.5), np.zeros(n, np.int32), np.full(n, -1, np.int32), np.zeros(n, np.int32),
               np.full(n, 0.5, np.float32))
    f = cam.capture(sc, CAM, np.random.default_rng(1), noise_scale=0.0, with_color=False)
    row = f.depth_m[240]
    fx = cam.calibration.depth.fx
    expected_band = fx * 0.05 * (1 / 0.6 - 1 / 1.5)  # disparity difference in pixels
    left_band = fx * 0.05 / 1.5
    invalid = np.flatnonzero((row == 0)[int(left_band) + 2:320])
    assert len(invalid) == pytest.approx(expected_band, abs=3)


def test_kinect_noise_and_flying_pixels():
    cam = KinectV2Model()
    f = cam.capture(_wall(1.0), CAM, np.random.default_rng(2), with_color=False)
    d = f.depth_m[150:270, 190:320]
    assert d[d > 0].std() == pytest.approx(cam.depth_sigma(1.0, 0.5, 1.0), rel=0.15)
    assert f.ir is not None and f.ir.shape == (424, 512) and f.color.shape == (1080, 1920, 3) and not f.color.any()
    assert 0.0012 < float(cam.depth_sigma(1.0)) < 0.0018  # ~1.5 mm at 1 m
    assert cam.depth_sigma(2.0) > cam.depth_sigma(1.0) and cam.depth_sigma(1.0, 0.1) > cam.depth_sigma(1.0, 0.5)
