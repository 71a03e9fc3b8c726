"""Rigs: where the camera is, frame by frame, and what the other devices report.

Frames (docs/sim.md):

- plant frame: metres, z up, soil surface z = 0, stem on the z axis (``truth.ply``);
- turntable frame: origin on the rotation axis at the plate's top surface, z up along the axis,
  rotating with the plate; ``plant2turntable`` puts the pot ``axis_offset_m`` off the axis (real
  plates are never centred exactly) with a random yaw;
- world (lab) frame: the turntable frame at angle 0; the plate at reported angle theta maps
  turntable points to world by ``Rz(theta_true)`` (counter-clockwise seen from above);
- row frame: ground z = 0, row along +x, plants at ``x = 0.3 + k * spacing_m``; the platform drives
  along +x; the camera looks down (``tilt_deg = 90``: camera x opposite to travel as in seed 003
  §2.1) or obliquely at the row from ``distance_m`` to its side (seed 004 §2.1: 0.94 m, 45 deg).

Camera poses are ``cam2<frame>`` 4x4 matrices of the *depth* camera (x right, y down, z forward).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from phenorig.sim.spec import RigSpec


def rot_z(theta: float | np.ndarray) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def look_pose(position: np.ndarray, yaw: float, pitch: float) -> np.ndarray:
    """cam2frame for a camera at ``position`` looking along heading ``yaw`` (rad, from +x) tilted
    ``pitch`` (rad) below the horizon; camera x stays horizontal (no roll)."""
    f = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), -np.sin(pitch)])
    x = np.array([np.sin(yaw), -np.cos(yaw), 0.0])
    y = np.cross(f, x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, y, f, position
    return m


def euler_zyx(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotations R = Rz(yaw) Ry(pitch) Rx(roll) (body to frame, aerospace order)."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    r = np.empty(np.shape(yaw) + (3, 3))
    r[..., 0, 0], r[..., 0, 1], r[..., 0, 2] = cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr
    r[..., 1, 0], r[..., 1, 1], r[..., 1, 2] = sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr
    r[..., 2, 0], r[..., 2, 1], r[..., 2, 2] = -sp, cp * sr, cp * cr
    return r


@dataclass(frozen=True)
class TurntablePlan:
    """A turntable session: per frame the commanded / reported / true plate angle (deg), the stop
    index, the host time, and the fixed camera pose in the world frame."""

    t_ns: np.ndarray
    stop_index: np.ndarray
    commanded_deg: np.ndarray
    reported_deg: np.ndarray
    true_deg: np.ndarray
    cam2world: np.ndarray
    plant2turntable: np.ndarray
    continuous: bool

    def cam2turntable(self, i: int) -> np.ndarray:
        """Depth camera pose in the (rotating) turntable frame at frame ``i``."""
        m = np.eye(4)
        m[:3, :3] = rot_z(-np.radians(self.true_deg[i]))
        return m @ self.cam2world


STEP_SETTLE_S = 0.6  # per stop: move + settle before the frame is taken


def turntable_plan(rig: RigSpec, soil_z: float, rng: np.random.Generator, t0_ns: int = 1_000_000_000) -> TurntablePlan:
    """Step-and-shoot (``views`` stops over 360 deg) or continuous rotation at ``rotation_deg_s``."""
    off_dir = rng.uniform(0, 2 * np.pi)
    p2t = np.eye(4)
    p2t[:3, :3] = rot_z(rng.uniform(0, 2 * np.pi))
    p2t[:3, 3] = [rig.axis_offset_m * np.cos(off_dir), rig.axis_offset_m * np.sin(off_dir), soil_z]
    pos = np.array([rig.distance_m, 0.0, soil_z + rig.height_m])
    cam2world = look_pose(pos, np.pi, np.radians(rig.tilt_deg))
    ns = rig.noise_scale
    if rig.kind == "turntable":
        n = rig.views
        cmd = np.arange(n) * 360.0 / n
        true = cmd + rng.normal(0, 0.03, n) * ns  # stepper positioning error
        reported = np.round(true / 360 * 1_536_000) * 360 / 1_536_000  # Zaber X-RSW60A microsteps
        t = t0_ns + (np.arange(n) * STEP_SETTLE_S * 1e9).astype(np.int64)
        stops = np.arange(n, dtype=np.int32)
        continuous = False
    else:
        n = int(np.ceil(360.0 / rig.rotation_deg_s * rig.fps))
        t_s = np.arange(n) / rig.fps
        true = rig.rotation_deg_s * t_s + rng.normal(0, 0.02, n) * ns
        cmd = rig.rotation_deg_s * t_s
        reported = np.round(true / 360 * 1_536_000) * 360 / 1_536_000
        t = t0_ns + (t_s * 1e9).astype(np.int64)
        stops = np.full(n, -1, np.int32)
        continuous = True
    return TurntablePlan(t, stops, cmd, reported, true, cam2world, p2t, continuous)


@dataclass(frozen=True)
class PlatformParams:
    """Field platform geometry: lever arms from the platform reference point (ground level, between
    the wheels; x forward, y left, z up) to the prism, the IMU and the camera."""

    prism_lever_m: tuple[float, float, float] = (-0.25, 0.0, 1.55)
    imu_lever_m: tuple[float, float, float] = (0.0, 0.0, 0.75)
    camera_forward_m: float = 0.35  # camera ahead of the reference point
    wobble_deg: float = 0.4  # roll / pitch oscillation amplitude
    wobble_hz: float = 0.7
    lateral_m: float = 0.01  # steering deviation amplitude
    total_station_sigma_m: float = 0.002  # SPS930 sub-centimetre (seed 004 §2.1)
    total_station_hz: float = 20.0
    turn_s: float = 4.0  # two passes: the spin turn at the row's end (yaw 0 -> 180 deg)
    ramp_s: float = 1.0  # two passes: braking before and accelerating after the turn


@dataclass(frozen=True)
class RowPlan:
    """A row session: per camera frame the time and pose; the plants' placement; platform motion.

    ``passes = 1``: the platform drives the row once along +x. ``passes = 2``: at the row's end it
    brakes, spins on the spot (``PlatformParams.turn_s``, yaw 0 -> 180 deg) and drives back along
    the row to where it started, so a camera mounted to one side of the platform sees the row from
    its other side on the way back (seed 004 §2.2: scans from both sides of the row, merged in the
    total station's frame)."""

    t_ns: np.ndarray
    cam2row: np.ndarray  # (n, 4, 4)
    plant2row: list[np.ndarray]
    cam2platform: np.ndarray
    length_m: float
    params: PlatformParams
    x0_m: float
    speed_m_s: float
    t0_ns: int
    wobble_phase: tuple[float, float]
    passes: int = 1

    def _legs(self) -> tuple[float, float, float]:
        """Two passes: (outbound leg at full speed (s), x where the platform spins, return leg at
        full speed (s)). The platform drives out until its reference point is the camera's lead past
        the row's end, so that after the spin the camera (the lead ahead of it, now towards -x) starts
        the return over the row's end; it comes back until the camera is over x = 0 again."""
        v, cf, r = self.speed_m_s, self.params.camera_forward_m, self.params.ramp_s
        x_turn = self.length_m + cf
        return (x_turn - v * r / 2 - self.x0_m) / v, x_turn, (x_turn - v * r / 2 - cf) / v

    @property
    def duration_s(self) -> float:
        """Duration of the whole session (s): one pass, or both passes with the turn between."""
        if self.passes == 1:
            return self.length_m / self.speed_m_s
        out, _, back = self._legs()
        return out + 2 * self.params.ramp_s + self.params.turn_s + back

    def _track(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per time (s from the start): reference point x along the row, base heading (rad) and the
        along-row speed as a fraction of ``speed_m_s`` (0 while turning)."""
        v, x0 = self.speed_m_s, self.x0_m
        x, yaw, f = x0 + v * t, np.zeros_like(t), np.ones_like(t)
        if self.passes == 1:
            return x, yaw, f
        r, turn = self.params.ramp_s, self.params.turn_s
        t1, xf, _ = self._legs()
        xe = xf - v * r / 2
        tau = t - t1
        m = (tau > 0) & (tau <= r)  # braking
        x[m], f[m] = xe + v * (tau[m] - tau[m] ** 2 / (2 * r)), 1 - tau[m] / r
        tau = t - t1 - r
        m = (tau > 0) & (tau <= turn)  # spin on the spot
        s = tau[m] / turn
        x[m], f[m], yaw[m] = xf, 0.0, np.pi * (3 * s**2 - 2 * s**3)
        tau = t - t1 - r - turn
        m = (tau > 0) & (tau <= r)  # accelerating back
        x[m], f[m], yaw[m] = xf - v * tau[m] ** 2 / (2 * r), tau[m] / r, np.pi
        tau = t - t1 - 2 * r - turn
        m = tau > 0  # the return pass
        x[m], yaw[m] = xe - v * tau[m], np.pi
        return x, yaw, f

    def platform2row(self, t_ns: np.ndarray) -> np.ndarray:
        """(n, 4, 4) platform poses at host times ``t_ns``."""
        p = self.params
        t = (np.asarray(t_ns) - self.t0_ns) / 1e9
        x, base, f = self._track(np.atleast_1d(t).astype(np.float64))
        y = p.lateral_m * np.sin(2 * np.pi * 0.15 * t)
        w = 2 * np.pi * p.wobble_hz * t
        roll = np.radians(p.wobble_deg) * np.sin(w + self.wobble_phase[0])
        pitch = np.radians(p.wobble_deg) * 0.7 * np.sin(1.3 * w + self.wobble_phase[1])
        vy = p.lateral_m * 2 * np.pi * 0.15 * np.cos(2 * np.pi * 0.15 * t)
        # the platform heads along its velocity: its sideways drift seen from its own heading, faded
        # out while it stands and turns
        yaw = base + np.arctan2(f * vy * np.cos(base), self.speed_m_s)
        m = np.tile(np.eye(4), (len(x), 1, 1))
        m[:, :3, :3] = euler_zyx(yaw, pitch, roll)
        m[:, 0, 3], m[:, 1, 3], m[:, 2, 3] = x, y, 0.0
        return m

    def attitude(self, t_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(yaw, pitch, roll) in rad of the platform at ``t_ns``."""
        r = self.platform2row(t_ns)[:, :3, :3]
        yaw = np.arctan2(r[:, 1, 0], r[:, 0, 0])
        pitch = -np.arcsin(np.clip(r[:, 2, 0], -1, 1))
        roll = np.arctan2(r[:, 2, 1], r[:, 2, 2])
        return yaw, pitch, roll


def row_plan(rig: RigSpec, n_plants: int, rng: np.random.Generator, t0_ns: int = 1_000_000_000,
             params: PlatformParams = PlatformParams()) -> RowPlan:
    """Plants every ``spacing_m`` along the row; the platform passes the whole row at ``speed_m_s``,
    once or there and back (``rig.passes``, :class:`RowPlan`)."""
    first = 0.3
    length = first * 2 + rig.spacing_m * (n_plants - 1)
    plant2row = []
    for k in range(n_plants):
        m = np.eye(4)
        m[:3, :3] = rot_z(rng.uniform(0, 2 * np.pi))
        m[:3, 3] = [first + k * rig.spacing_m + rng.normal(0, 0.005), rng.normal(0, 0.005), 0.0]
        plant2row.append(m)
    # camera on the platform: looking at the row from distance_m to its side (y), tilted down
    cam_pos_row = np.array([params.camera_forward_m, rig.distance_m, rig.height_m])
    cam2platform = look_pose(cam_pos_row, -np.pi / 2, np.radians(rig.tilt_deg))
    x0 = -params.camera_forward_m  # the camera starts over x = 0
    plan = RowPlan(np.empty(0, np.int64), np.empty((0, 4, 4)), plant2row, cam2platform, length, params, x0, rig.speed_m_s, t0_ns,
                   (float(rng.uniform(0, 6.28)), float(rng.uniform(0, 6.28))), rig.passes)
    n = int(np.floor(plan.duration_s * rig.fps)) + 1
    t = t0_ns + (np.arange(n) / rig.fps * 1e9).astype(np.int64)
    return replace(plan, t_ns=t, cam2row=plan.platform2row(t) @ cam2platform)
