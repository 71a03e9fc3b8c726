"""Pose streams of a moving platform are smoothed before they are sampled at the frames
(analysis.reconstruct.platform.PoseSmoothing): white total-station / IMU noise shrinks, the
platform's own motion (a drive with a slow wobble) passes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from phenorig.analysis.errors import PoseStreamError
from phenorig.analysis.reconstruct.platform import (
    PlatformGeometry,
    PoseSmoothing,
    interpolate_attitude,
    local_poly,
    poses_from_streams,
    smooth_attitude,
    smooth_positions,
)


def _track(t_s: np.ndarray) -> np.ndarray:
    # 0.3 m/s along x, 1 cm steering sway at 0.15 Hz, 1 cm prism wobble at 0.7 Hz (rigs.PlatformParams)
    return np.stack([0.3 * t_s, 0.01 * np.sin(2 * np.pi * 0.15 * t_s) + 0.01 * np.sin(2 * np.pi * 0.7 * t_s),
                     1.55 + 0.005 * np.sin(2 * np.pi * 0.7 * t_s)], axis=1)


def _euler(t_s: np.ndarray) -> np.ndarray:
    return np.stack([2.0 * np.sin(2 * np.pi * 0.15 * t_s), 0.3 * np.sin(2 * np.pi * 0.9 * t_s),
                     0.4 * np.sin(2 * np.pi * 0.7 * t_s)], axis=1)


def test_quadratic_motion_is_reproduced_exactly():
    t = np.arange(0, 4e9, 5e7).astype(np.int64)  # 20 Hz
    s = t / 1e9
    xyz = np.stack([0.3 * s, 0.02 * s**2, np.full_like(s, 1.5)], axis=1)
    q = np.array([0.37e9, 1.81e9, 3.5e9])
    out = local_poly(t, xyz, q, 0.45)
    sq = q / 1e9
    np.testing.assert_allclose(out, np.stack([0.3 * sq, 0.02 * sq**2, np.full(3, 1.5)], axis=1), atol=1e-12)


def test_noisy_streams_get_closer_to_the_true_motion():
    rng = np.random.default_rng(3)
    t_ts = np.arange(0, 6e9, 5e7).astype(np.int64)  # total station 20 Hz, 2 mm noise
    t_imu = np.arange(0, 6e9, 1e7).astype(np.int64)  # IMU 100 Hz, 0.5 / 0.1 / 0.1 deg noise
    frames = np.arange(0.5e9, 5.5e9, 1e9 / 30).astype(np.int64)
    xyz = _track(t_ts / 1e9) + rng.normal(0, 0.002, (len(t_ts), 3))
    rot = Rotation.from_euler("ZYX", _euler(t_imu / 1e9) + rng.normal(0, 1, (len(t_imu), 3)) * [0.5, 0.1, 0.1], degrees=True)
    true_p, true_r = _track(frames / 1e9), Rotation.from_euler("ZYX", _euler(frames / 1e9), degrees=True)
    p_raw = np.stack([np.interp(frames, t_ts, xyz[:, j]) for j in range(3)], axis=1)
    p_sm = smooth_positions(t_ts, xyz, frames)
    e_raw, e_sm = (np.sqrt(np.mean(np.sum((p - true_p) ** 2, axis=1))) for p in (p_raw, p_sm))
    assert e_sm < 0.65 * e_raw and e_sm < 0.002
    r_sm = smooth_attitude(t_imu, rot, frames)
    a_sm = np.degrees((r_sm.inv() * true_r).magnitude())
    assert np.sqrt(np.mean(a_sm**2)) < 0.2  # the raw samples are 0.5 deg off in yaw


def test_poses_use_the_smoothing_and_can_skip_it():
    t_ts = np.arange(0, 3e9, 5e7).astype(np.int64)
    xyz = _track(t_ts / 1e9)
    frames = np.array([1.0e9, 1.5e9])
    geom = PlatformGeometry((0.0, 0.0, 1.55), np.eye(4))
    a = poses_from_streams(frames, t_ts, xyz, None, None, geom)
    b = poses_from_streams(frames, t_ts, xyz, None, None, geom, smoothing=None)
    np.testing.assert_allclose(a[:, :3, 3], b[:, :3, 3], atol=2e-4)  # noise-free: both follow the track
    assert PoseSmoothing().ts_window_s > 0


def test_a_gap_in_the_track_is_still_a_typed_error():
    t_ts = np.r_[np.arange(0, 1e9, 5e7), np.arange(2.5e9, 4e9, 5e7)].astype(np.int64)
    with pytest.raises(PoseStreamError, match="gap"):
        smooth_positions(t_ts, _track(t_ts / 1e9), np.array([1.8e9]))


def test_attitude_smoothing_survives_quaternion_sign_flips():
    t = np.arange(0, 2e9, 1e7).astype(np.int64)
    rot = Rotation.from_euler("Z", np.linspace(170, 190, len(t))[:, None], degrees=True)  # crosses 180 deg
    q = rot.as_quat()
    q[::2] *= -1  # the same rotations, alternating quaternion signs
    out = smooth_attitude(t, Rotation.from_quat(q), np.array([1.0e9]))
    assert out.as_euler("ZYX", degrees=True)[0, 0] % 360 == pytest.approx(170 + 20 * 100 / 199, abs=1e-3)  # sample 100 of 200


def test_frames_at_the_ends_of_the_streams_are_not_extrapolated_noise():
    """The first and last frames of a session sit at the pose streams' ends; a half window's
    quadratic extrapolated there doubles the noise. Over 200 noisy IMU streams the attitude error
    at the first frame must stay close to the mid-stream error."""
    rng = np.random.default_rng(5)
    t_imu = np.arange(0, 3e9, 1e7).astype(np.int64)
    frames = np.array([0, 1.5e9, 3e9 - 1e7]).astype(np.int64)  # first sample, middle, last sample
    truth = Rotation.from_euler("ZYX", _euler(frames / 1e9), degrees=True)
    err = []
    for _ in range(200):
        rot = Rotation.from_euler("ZYX", _euler(t_imu / 1e9) + rng.normal(0, 1, (len(t_imu), 3)) * [0.5, 0.1, 0.1], degrees=True)
        err.append(np.degrees((smooth_attitude(t_imu, rot, frames).inv() * truth).magnitude()))
    rms = np.sqrt(np.mean(np.square(err), axis=0))
    # measured: ends 0.18 / 0.20 deg, middle 0.14 deg (the half-window quadratic: 0.33 / 0.36 deg)
    assert rms[0] < 0.25 and rms[2] < 0.25 and rms[1] < 0.15, rms


def _platform(t_s: np.ndarray) -> tuple[np.ndarray, Rotation]:
    """A platform's reference point on the ground and its attitude: 0.3 m/s along x with a 1 cm
    steering sway at 0.15 Hz, heading along the sway, roll / pitch wobble of 0.4 / 0.28 deg at
    0.7 / 0.91 Hz (sim.rigs.PlatformParams)."""
    ref = np.stack([0.3 * t_s, 0.01 * np.sin(2 * np.pi * 0.15 * t_s), np.zeros_like(t_s)], axis=1)
    yaw = np.degrees(np.arctan2(0.01 * 2 * np.pi * 0.15 * np.cos(2 * np.pi * 0.15 * t_s), 0.3))
    ypr = np.stack([yaw, 0.28 * np.sin(2 * np.pi * 0.91 * t_s + 1.0), 0.4 * np.sin(2 * np.pi * 0.7 * t_s)], axis=1)
    return ref, Rotation.from_euler("ZYX", ypr, degrees=True)


def test_the_reference_point_and_heading_windows_halve_the_relative_pose_error():
    """The prism on its 1.55 m mast swings with the wobble; the reference point under it does not.
    Smoothing that point over 1.5 s (and the heading over 1 s) must bring the relative camera
    error between frames 0.2 m apart (what blurs a fused row) well below the 0.45 s prism window's."""
    rng = np.random.default_rng(11)
    geom = PlatformGeometry((-0.25, 0.0, 1.55), np.eye(4))
    geom.cam2platform[:3, 3] = [0.35, 0.0, 1.1]
    t_ts = np.arange(0, 8e9, 5e7).astype(np.int64)
    t_imu = np.arange(0, 8e9, 1e7).astype(np.int64)
    frames = np.arange(1e9, 7e9, 1e9 / 30).astype(np.int64)
    ref_ts, rot_ts = _platform(t_ts / 1e9)
    prism = ref_ts + rot_ts.apply(geom.prism_lever_m) + rng.normal(0, 0.002, (len(t_ts), 3))
    _, rot_imu = _platform(t_imu / 1e9)
    noisy = rot_imu * Rotation.from_euler("ZYX", rng.normal(0, 1, (len(t_imu), 3)) * [0.5, 0.1, 0.1], degrees=True)
    ref_f, rot_f = _platform(frames / 1e9)
    true = np.tile(np.eye(4), (len(frames), 1, 1))
    true[:, :3, :3] = rot_f.as_matrix()
    true[:, :3, 3] = ref_f + rot_f.apply(geom.cam2platform[:3, 3])

    def relative_error(poses: np.ndarray) -> float:
        ground = np.array([0.0, 0.0, -1.1, 1.0])  # under the camera (camera = platform axes here)
        d = []
        for k in range(len(frames) - 20):
            est = np.linalg.inv(poses[k + 20]) @ poses[k] @ ground
            tru = np.linalg.inv(true[k + 20]) @ true[k] @ ground
            d.append(np.linalg.norm((est - tru)[:3]))
        return float(np.median(d))

    old = relative_error(poses_from_streams(frames, t_ts, prism, t_imu, noisy, geom, PoseSmoothing(yaw_window_s=0, reference_window_s=0)))
    new = relative_error(poses_from_streams(frames, t_ts, prism, t_imu, noisy, geom))
    assert new < 0.6 * old, (new, old)
    # noise-free streams: the reference-point path is exact, as the prism path is
    clean = poses_from_streams(frames, t_ts, ref_ts + rot_ts.apply(geom.prism_lever_m), t_imu, rot_imu, geom)
    np.testing.assert_allclose(clean[:, :3, 3], true[:, :3, 3], atol=5e-4)


def test_the_heading_window_keeps_a_spin_turn():
    """A platform spinning on the spot (yaw 0 -> 180 deg over 4 s, smoothstep; rigs.RowPlan): the
    1 s heading window must follow it to within a quarter of a degree (measured 0.19 deg, at the
    steps in angular acceleration where the turn starts and ends; the platform is past the row's
    end then)."""
    t = np.arange(0, 8e9, 1e7).astype(np.int64)
    s = np.clip((t / 1e9 - 2.0) / 4.0, 0, 1)
    rot = Rotation.from_euler("Z", (180 * (3 * s**2 - 2 * s**3))[:, None], degrees=True)
    q = np.arange(1.5e9, 6.5e9, 1e8).astype(np.int64)
    out = smooth_attitude(t, rot, q)
    err = np.degrees((out.inv() * interpolate_attitude(t, rot, q)).magnitude())
    assert err.max() < 0.25, err.max()
