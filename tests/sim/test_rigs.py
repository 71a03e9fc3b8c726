"""Rig geometry: camera placement, plate axis offset, platform track and lever arms."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.sim.rigs import row_plan, turntable_plan
from phenorig.sim.spec import parse_spec


def _rig(**kw):
    return parse_spec({"rig": kw, "plants": [{"id": "A"}]}).rig


def test_turntable_camera_distance_height_tilt_and_axis_offset():
    rig = _rig(kind="turntable", views=12, distance_m=0.7, height_m=0.45, tilt_deg=30, axis_offset_m=0.005)
    plan = turntable_plan(rig, 0.16, np.random.default_rng(0))
    c = plan.cam2world
    assert np.hypot(c[0, 3], c[1, 3]) == pytest.approx(0.7) and c[2, 3] == pytest.approx(0.16 + 0.45)
    forward = c[:3, 2]
    assert np.degrees(np.arcsin(-forward[2])) == pytest.approx(30.0)
    assert forward[:2] @ -c[:2, 3] > 0  # looking at the axis
    assert np.hypot(*plan.plant2turntable[:2, 3]) == pytest.approx(0.005)
    assert plan.commanded_deg.tolist() == pytest.approx(list(np.arange(12) * 30.0))
    assert np.abs(plan.true_deg - plan.commanded_deg).max() < 0.2
    # the camera pose in the rotating plate frame turns the other way round
    assert plan.cam2turntable(3)[:3, 3] == pytest.approx(
        np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]]) @ c[:3, 3], abs=0.005)


def test_row_nadir_camera_as_in_seed_003():
    rig = _rig(kind="row", speed_m_s=0.4, fps=30)
    plan = row_plan(rig, 5, np.random.default_rng(1))
    cam = plan.cam2row
    assert cam[:, 2, 3] == pytest.approx(np.full(len(cam), 1.1), abs=0.02)
    assert cam[0, :3, 2] == pytest.approx([0, 0, -1], abs=0.02)  # z perpendicular to the ground
    assert cam[0, :3, 0] == pytest.approx([-1, 0, 0], abs=0.05)  # x opposite to the travel (steering wobble ~1 deg)
    x = cam[:, 0, 3]
    ref = plan.platform2row(plan.t_ns)[:, 0, 3]
    assert np.diff(ref) * rig.fps == pytest.approx(np.full(len(ref) - 1, 0.4), rel=1e-3)
    assert np.abs(x - ref - plan.params.camera_forward_m).max() < 0.02  # wobble of the mast only
    xs = [m[0, 3] for m in plan.plant2row]
    assert np.diff(xs) == pytest.approx(np.full(4, 0.13), abs=0.03)
    assert x[0] <= xs[0] - 0.25 and x[-1] >= xs[-1] + 0.25  # the pass covers the whole row


def test_row_oblique_kinect_mount_as_in_seed_004_and_lever_arms():
    rig = _rig(kind="row", sensor="kinect_v2", height_m=0.94, tilt_deg=45, distance_m=0.6)
    plan = row_plan(rig, 3, np.random.default_rng(2))
    c = plan.cam2platform
    assert c[2, 3] == pytest.approx(0.94) and c[1, 3] == pytest.approx(0.6)
    assert np.degrees(np.arcsin(-c[2, 2])) == pytest.approx(45.0)
    t = plan.t_ns[:5]
    prism = plan.platform2row(t) @ np.array([*plan.params.prism_lever_m, 1.0])
    assert prism[:, 2] == pytest.approx(np.full(5, 1.55), abs=0.02)
    yaw, pitch, roll = plan.attitude(t)
    assert np.abs(np.degrees([yaw, pitch, roll])).max() < 2.0


def test_row_there_and_back_sees_the_row_from_both_sides():
    """passes = 2 (seed 004 §2.2): out along +x with the side camera at +y, a spin turn past the
    row's end, back along -x with the camera at -y; smooth motion for the IMU models throughout."""
    rig = _rig(kind="row", sensor="kinect_v2", height_m=0.94, tilt_deg=45, distance_m=0.6, passes=2, fps=30)
    one = row_plan(_rig(kind="row", sensor="kinect_v2", height_m=0.94, tilt_deg=45, distance_m=0.6, fps=30), 5, np.random.default_rng(3))
    plan = row_plan(rig, 5, np.random.default_rng(3))
    n_one = len(one.t_ns)
    # the outbound leg starts as the single pass does
    assert np.abs(plan.cam2row[:n_one] - one.cam2row).max() < 1e-9
    pos, fwd = plan.cam2row[:, :3, 3], plan.cam2row[:, :3, 2]
    xs = [m[0, 3] for m in plan.plant2row]
    out = pos[:, 1] > 0.5
    back = pos[:, 1] < -0.5
    for side, sign in ((out, 1), (back, -1)):
        assert np.all(np.sign(fwd[side, 1]) == -sign)  # looking across at the row
        assert pos[side, 0].min() <= xs[0] - 0.25 and pos[side, 0].max() >= xs[-1] + 0.25  # each pass covers the row
    assert np.flatnonzero(out).max() < np.flatnonzero(back).min()  # out first, then back
    assert pos[-1, 0] == pytest.approx(0.0, abs=0.02)  # back with the camera over x = 0
    assert plan.duration_s == pytest.approx(len(plan.t_ns) / rig.fps, abs=1 / rig.fps)
    # smooth: no position or heading jumps from frame to frame, speed never above the set speed
    ref = plan.platform2row(plan.t_ns)
    speed = np.linalg.norm(np.diff(ref[:, :2, 3], axis=0), axis=1) * rig.fps
    assert speed.max() <= rig.speed_m_s * 1.02
    yaw = np.unwrap(plan.attitude(plan.t_ns)[0])
    assert np.degrees(yaw[-1] - yaw[0]) == pytest.approx(180.0, abs=3.0)
    assert np.degrees(np.abs(np.diff(yaw))).max() < 2.5  # smoothstep over 4 s: at most 67.5 deg/s, 2.25 deg per frame
