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
