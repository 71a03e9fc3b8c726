"""Inertial sensors: the D435i's BMI055 (accel 250 Hz, gyro 200 Hz) and the VN-100 AHRS on the platform.

Measurements come from the true motion: specific force ``f = R^T (a - g)`` (gravity g = -9.80665 z)
and body rate from the rotation increments, plus white noise, a constant bias drawn per session
and a bias random walk (each scaled by ``noise_scale``). The D435i reports motion in the depth
camera's axes (x right, y down, z forward), so a level camera at rest reads accel ~ (0, -9.81, 0)
as librealsense does. Noise figures are the BMI055 data sheet's (accel 150 ug/sqrt(Hz), gyro
0.014 deg/s/sqrt(Hz)) and the VN-100's (attitude 0.5 deg yaw, 0.1 deg pitch/roll RMS).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

G = 9.80665


@dataclass(frozen=True)
class ImuNoise:
    accel_density: float = 150e-6 * G  # m/s^2/sqrt(Hz)
    gyro_density: float = np.radians(0.014)  # rad/s/sqrt(Hz)
    accel_bias_sd: float = 0.04  # m/s^2, per axis, per session
    gyro_bias_sd: float = np.radians(0.3)
    accel_walk: float = 1e-4  # m/s^2/sqrt(s)
    gyro_walk: float = 2e-5  # rad/s/sqrt(s)


def _log_so3(r: np.ndarray) -> np.ndarray:
    """Rotation vectors (n, 3) of rotation matrices (n, 3, 3) (vectorised Rodrigues inverse)."""
    cos = np.clip((np.trace(r, axis1=1, axis2=2) - 1) / 2, -1, 1)
    ang = np.arccos(cos)
    vee = np.stack([r[:, 2, 1] - r[:, 1, 2], r[:, 0, 2] - r[:, 2, 0], r[:, 1, 0] - r[:, 0, 1]], -1) / 2
    sin = np.sin(ang)
    scale = np.where(sin > 1e-9, ang / np.where(sin > 1e-9, sin, 1.0), 1.0)  # small angles: vee itself
    return vee * scale[:, None]


def _rates(rot: np.ndarray, t_s: np.ndarray) -> np.ndarray:
    """Body angular rates (n, 3) from rotations (n, 3, 3) sampled at t_s (central differences)."""
    n = len(t_s)
    if n < 2:
        return np.zeros((n, 3))
    a = np.maximum(np.arange(n) - 1, 0)
    b = np.minimum(np.arange(n) + 1, n - 1)
    d = np.einsum("nji,njk->nik", rot[a], rot[b])  # R_a^T R_b: the rotation between neighbours, body frame
    return _log_so3(d) / (t_s[b] - t_s[a])[:, None]


def simulate_imu(sensor2world: Callable[[np.ndarray], np.ndarray], t_ns: np.ndarray, rate_hz: float, kind: str,
                 rng: np.random.Generator, noise_scale: float = 1.0, noise: ImuNoise = ImuNoise()) -> np.ndarray:
    """(n, 3) accelerometer (m/s^2, ``kind='accel'``) or gyroscope (rad/s, ``'gyro'``) readings in the
    sensor frame at times ``t_ns``; ``sensor2world(t_ns) -> (n, 4, 4)`` is the true sensor pose."""
    t_s = (t_ns - t_ns[0]) / 1e9
    pose = sensor2world(t_ns)
    rot = pose[:, :3, :3]
    if kind == "accel":
        pos = pose[:, :3, 3]
        if len(t_s) > 2:
            acc = np.gradient(np.gradient(pos, t_s, axis=0), t_s, axis=0)
        else:
            acc = np.zeros_like(pos)
        true = np.einsum("nji,nj->ni", rot, acc + np.array([0.0, 0.0, G]))
        dens, bias_sd, walk = noise.accel_density, noise.accel_bias_sd, noise.accel_walk
    elif kind == "gyro":
        true = _rates(rot, t_s)
        dens, bias_sd, walk = noise.gyro_density, noise.gyro_bias_sd, noise.gyro_walk
    else:
        msg = f"IMU kind {kind!r} must be 'accel' or 'gyro'"
        raise ValueError(msg)
    if noise_scale <= 0:
        return true
    dt = 1.0 / rate_hz
    white = rng.normal(0, dens * np.sqrt(rate_hz / 2), true.shape)
    bias = rng.normal(0, bias_sd, 3) + np.cumsum(rng.normal(0, walk * np.sqrt(dt), true.shape), axis=0)
    return true + noise_scale * (white + bias)


def sample_times(t0_ns: int, t1_ns: int, rate_hz: float, rng: np.random.Generator, jitter: float = 0.0) -> np.ndarray:
    """Sample times at ``rate_hz`` from t0 to t1 with optional timing jitter (fraction of the period)."""
    n = int((t1_ns - t0_ns) * rate_hz / 1e9) + 1
    t = t0_ns + np.arange(n) * (1e9 / rate_hz)
    if jitter > 0:
        t = t + rng.uniform(-jitter, jitter, n) * 1e9 / rate_hz
    return np.sort(t).astype(np.int64)
