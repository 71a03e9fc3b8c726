"""The turntable axis from the data (no ChArUco calibration): ``estimate_axis_from_data`` on a small
simulated session against the simulator's true axis, and its typed errors.

On this session (12 stops 30 deg apart, D435i 640x480, seed 5) the former estimate (point-to-plane
ICP view 0 -> view j, then a screw fit) found no axis at all: ICP slid off at 60 deg (fitness
< 0.3) and it raised CalibrationError; on the daemon-recorded demo stores it was 1-8 mm off the
true axis and up to 0.95 deg tilted. The known-angle colour search must stay within 2 mm (here
~1.2 mm; the ChArUco axis is ~0.5 mm off on the demo stores).
"""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest

from phenorig.analysis.errors import CalibrationError
from phenorig.analysis.reconstruct.axis import AxisSearchParams, axis_rotation, estimate_axis_from_data, search_axis_point
from phenorig.analysis.reconstruct.pipeline import ReconstructParams, _read_views, _Timer
from phenorig.analysis.store_io import open_session
from phenorig.sim.spec import parse_spec
from phenorig.sim.writers import write_session_store
from phenorig.store import SessionReader


def _true_axis(store):
    """The true axis (point, direction) in the colour camera frame: turntable z through its origin."""
    tj = json.loads((store.parent / "truth.json").read_text())["transforms"]
    cal = SessionReader(store).stream("cameras/d435i").attrs["calibration"]
    d2c = np.eye(4)
    d2c[:3, :3] = np.reshape(cal["depth_to_color"]["rotation"], (3, 3))
    d2c[:3, 3] = cal["depth_to_color"]["translation"]
    world2color = np.linalg.inv(np.asarray(tj["cam2world"]) @ np.linalg.inv(d2c))
    return world2color[:3, 3], world2color[:3, :3] @ np.array([0.0, 0.0, 1.0])


def _off_axis_mm(point, p, d):
    v = point - p
    return float(np.linalg.norm(v - (v @ d) * d) * 1e3)


@pytest.fixture(scope="module")
def sim_store(tmp_path_factory):
    spec = parse_spec({"rig": {"kind": "turntable", "views": 12, "resolution": [640, 480], "seed": 5},
                       "plants": [{"id": "A1", "species": "maize", "leaves": 4}]})
    [store] = write_session_store(spec, tmp_path_factory.mktemp("axis") / "sim")
    return store


@pytest.fixture(scope="module")
def sim_views(sim_store):
    store = sim_store
    sess = open_session(store, turntable_step_deg=30.0)
    clouds, _, _ = _read_views(sess, list(range(len(sess))), ReconstructParams(turntable_step_deg=30.0), _Timer())
    return clouds, [float(a) for a in sess.angles_deg], _true_axis(store)


def test_data_axis_is_within_2_mm_of_the_true_axis(sim_views):
    clouds, angles, (p, d) = sim_views
    axis = estimate_axis_from_data(clouds, angles)
    assert axis.source == "data" and axis.n_views == 4
    # direction: the table's normal, oriented so that +angle turns the scene right-handed about it
    assert np.degrees(np.arccos(min(1.0, abs(axis.direction @ d)))) < 0.5
    assert _off_axis_mm(axis.point, p, d) < 2.0
    # at the plate's top surface (the turntable origin), like the ChArUco axis, not on the table
    assert abs((axis.point - p) @ d) < 0.005
    # what turns (plate, pot, plant: above the table, near the axis) of view 0 lands where the true
    # axis puts it after 90 deg: the 2 e sin(theta / 2) shift that wrecked the fused cloud
    rel = np.asarray(clouds[0].points) - p
    h = rel @ d  # the true axis points up (turntable +z)
    pts = np.asarray(clouds[0].points)[(h > 0.0) & (np.linalg.norm(rel - np.outer(h, d), axis=1) < 0.25)]
    est = axis.rotation(90.0)
    true = axis_rotation(p, d if axis.direction @ d > 0 else -d, 90.0)
    shift = pts @ (est[:3, :3] - true[:3, :3]).T + (est[:3, 3] - true[:3, 3])
    assert len(pts) > 1000 and np.sqrt(np.mean(np.sum(shift**2, axis=1))) < 0.003
    assert 0 < axis.residual_m < 0.004


def test_search_recovers_the_axis_point_and_sense_from_a_far_guess(sim_views):
    """The first guess (median of what stands on the table) is ~5 cm off; start 6 cm off instead."""
    clouds, angles, (p, d) = sim_views
    views = [c.voxel_down_sample(0.003) for c in (clouds[0], clouds[2])]
    e = np.cross(d, [1.0, 0.0, 0.0])
    e /= np.linalg.norm(e)
    point, direction, score, _ = search_axis_point(views, [angles[2] - angles[0]], d, p + 0.06 * e)
    assert direction @ d > 0.9999 and score > AxisSearchParams().min_agreement and _off_axis_mm(point, p, d) < 2.0
    # the other sense of the recorded angles is found too (a turntable wired the other way round)
    point, direction, _, _ = search_axis_point(views, [angles[0] - angles[2]], d, p + 0.06 * e)
    assert direction @ d < -0.9999 and _off_axis_mm(point, p, d) < 2.0


def _floor_scene(n=4000, seed=0):
    rng = np.random.default_rng(seed)
    xyz = np.c_[rng.uniform(-0.3, 0.3, n), np.full(n, 0.3) + rng.normal(0, 5e-4, n), rng.uniform(0.6, 1.0, n)]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pc.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (n, 3)))
    return pc


def test_typed_errors_name_the_fix():
    floor = _floor_scene()
    with pytest.raises(CalibrationError, match="needs >= 3 views"):
        estimate_axis_from_data([floor, floor], [0.0, 30.0])
    with pytest.raises(CalibrationError, match="did not turn"):
        estimate_axis_from_data([floor] * 3, [0.0, 0.0, 0.0])
    # a wall facing the camera: no plane faces up
    wall = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(floor.points)[:, [0, 2, 1]]))
    with pytest.raises(CalibrationError, match="no plate / soil plane facing up"):
        estimate_axis_from_data([wall] * 3, [0.0, 30.0, 60.0])
    with pytest.raises(CalibrationError, match="must be > 0"):
        AxisSearchParams(steps_m=())
    # a bare table: nothing stands on the plane to turn
    with pytest.raises(CalibrationError, match="stand on the plane"):
        estimate_axis_from_data([floor] * 3, [0.0, 30.0, 60.0])


def test_views_that_do_not_turn_by_the_recorded_angles_are_refused():
    """Random clutter above a floor: nothing agrees under any axis, the estimate must not be returned."""
    rng = np.random.default_rng(1)
    views = []
    for k in range(3):
        fl = _floor_scene(seed=k)
        n = 3000
        blob = np.c_[rng.uniform(-0.2, 0.2, n), rng.uniform(0.05, 0.28, n), rng.uniform(0.6, 1.0, n)]
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack([np.asarray(fl.points), blob])))
        pc.colors = o3d.utility.Vector3dVector(rng.uniform(0, 1, (len(pc.points), 3)))
        views.append(pc)
    with pytest.raises(CalibrationError, match="views agree at"):
        estimate_axis_from_data(views, [0.0, 30.0, 60.0], params=AxisSearchParams(min_agreement=0.2))


def test_reconstruct_axis_data_ignores_the_board_the_config_states(sim_store, tmp_path):
    """``phenorig reconstruct --axis data``: the simulated store's config states the plate's board
    (as a rig config would), and the option still takes the axis from the data."""
    from phenorig.cli import main

    assert main(["reconstruct", str(sim_store), "--out", str(tmp_path / "r"), "--axis", "data"]) == 0
    report = json.loads(next((tmp_path / "r").glob("*.json")).read_text())
    assert report["axis"]["source"] == "data"
    with pytest.raises(ValueError, match="axis 'board' is not one of auto, data"):
        ReconstructParams(axis="board")
