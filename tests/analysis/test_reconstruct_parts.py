"""Reconstruction building blocks: deprojection per distortion model, calibration dicts, the turntable
axis (screw fit, ChArUco), pose-stream interpolation, pose-graph registration on a raycast scene."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from phenorig.analysis.deproject import CameraModel, DeprojectParams, StreamIntrinsics, deproject, project, undistort
from phenorig.analysis.errors import CalibrationError, PoseStreamError
from phenorig.analysis.reconstruct import platform as plat
from phenorig.analysis.reconstruct.axis import (
    CharucoBoard,
    axis_rotation,
    calibrate_axis_charuco,
    screw_axis,
)
from phenorig.analysis.reconstruct.registration import RegistrationParams, prepare, register_views
from phenorig.analysis.reconstruct.turntable import angular_coverage_deg, cam2tt, initial_poses


def intr(model="none", coeffs=(0.0,) * 5, w=64, h=48):
    return {"width": w, "height": h, "fx": 60.0, "fy": 61.0, "ppx": 31.5, "ppy": 24.2, "model": model, "coeffs": list(coeffs)}


def calib(depth=None, color=None, t=(0.0, 0.0, 0.0), scale=0.001):
    return {
        "depth_intrinsics": depth or intr(),
        "color_intrinsics": color or intr(),
        "depth_to_color": {"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "translation": list(t)},
        "depth_scale": scale,
    }


@pytest.mark.parametrize(
    ("model", "coeffs"),
    [
        ("brown_conrady", (0.1, -0.05, 0.001, -0.002, 0.01)),  # Kinect v2-like depth distortion
        ("inverse_brown_conrady", (0.08, -0.02, 0.0005, 0.0007, 0.0)),  # RealSense depth
        ("modified_brown_conrady", (0.12, -0.2, 0.001, 0.0, 0.05)),  # RealSense colour
        ("kannala_brandt4", (0.05, -0.01, 0.002, -0.0005, 0.0)),
    ],
)
def test_project_inverts_undistort_for_every_model(model, coeffs):
    si = StreamIntrinsics.from_dict(intr(model, coeffs), "t")
    v, u = np.mgrid[0:48:4, 0:64:4].astype(float)
    x, y = undistort(si, u.ravel(), v.ravel())
    pts = np.c_[x, y, np.ones_like(x)] * 0.8
    uu, vv = project(si, pts)
    assert np.abs(uu - u.ravel()).max() < 0.05 and np.abs(vv - v.ravel()).max() < 0.05


def test_deproject_flat_wall_counts_invalid_pixels_and_colours():
    cam = CameraModel.from_dict(calib(t=(0.015, 0.0, 0.0)))
    depth = np.full((48, 64), 700, np.uint16)  # 0.7 m wall
    depth[0, :10] = 0  # no return
    depth[1, :5] = 65535  # saturated
    depth[2, :3] = 100  # 0.1 m: below the range
    depth[10:20, 10:20] = 1400  # a clean step: both sides are real surfaces, nothing is dropped
    depth[10:20, 9] = 1000  # mixed returns between the two sides: flying pixels
    color = np.zeros((48, 64, 3), np.uint8)
    color[..., 1] = 200
    d = deproject(depth, cam, color, DeprojectParams(depth_range_m=(0.2, 1.6)))
    c = d.counts
    assert c["no_depth"] == 15 and c["out_of_range"] == 3 and c["edge"] == 10
    assert np.sum(np.abs(d.points[:, 2] - 1.4) < 1e-9) == 100
    wall = d.points[np.abs(d.points[:, 2] - 0.7) < 1e-9]
    assert len(wall) > 0
    # the 15 mm depth->colour baseline moves points in colour-camera x, not z
    assert np.isclose(wall[:, 2].mean(), 0.7)
    assert np.allclose(d.colors[:, 1], 200 / 255)
    # points that project outside the colour image are dropped (colour required) and counted
    assert c["points"] == len(d.points) and c["outside_color"] >= 0
    with pytest.raises(CalibrationError, match="does not match"):
        deproject(np.zeros((10, 10), np.uint16), cam)


def test_calibration_dict_errors_name_the_problem():
    with pytest.raises(CalibrationError, match="no usable calibration"):
        CameraModel.from_dict({}, "d435i")
    bad = calib(depth=intr("fisheye_wrong"))
    with pytest.raises(CalibrationError, match="unknown distortion model"):
        CameraModel.from_dict(bad, "d435i")
    with pytest.raises(CalibrationError, match="malformed"):
        CameraModel.from_dict({**calib(), "depth_intrinsics": {"fx": 1}}, "k")
    with pytest.raises(CalibrationError, match="depth_scale"):
        CameraModel.from_dict({**calib(), "depth_scale": 0}, "k")


def test_screw_axis_recovers_a_known_axis():
    p = np.array([0.01, 0.12, 0.8])
    d = np.array([0.0, -0.93, -0.37])
    d /= np.linalg.norm(d)
    rel = [axis_rotation(p, d, a) for a in (10, 25, 40, 80)]
    p_fit, d_fit, resid = screw_axis(rel, [10, 25, 40, 80])
    assert np.allclose(d_fit, d, atol=1e-9) and resid < 1e-9
    # the fitted point is on the true axis
    off = (p_fit - p) - ((p_fit - p) @ d) * d
    assert np.linalg.norm(off) < 1e-9


def _board_view(board, K, T_board2cam, size=(960, 720)):
    """Render the ChArUco board as the camera sees it (planar homography), grey background."""
    px_per_m = 2000
    img = board.generateImage((int(board.getChessboardSize()[0] * board.getSquareLength() * px_per_m),) * 2)
    s = 1.0 / px_per_m
    A = np.array([[s, 0, 0], [0, s, 0], [0, 0, 1.0]])  # board pixel -> board metres (z = 0)
    H = K @ np.c_[T_board2cam[:3, 0], T_board2cam[:3, 1], T_board2cam[:3, 3]] @ A
    out = cv2.warpPerspective(img, H, size, borderValue=128)
    return cv2.cvtColor(out, cv2.COLOR_GRAY2RGB)


def test_charuco_axis_calibration_and_its_failure():
    spec = CharucoBoard(squares_x=6, squares_y=6, square_length_m=0.04, marker_length_m=0.03, dictionary="DICT_4X4_50")
    board = cv2.aruco.CharucoBoard((6, 6), 0.04, 0.03, cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    K = np.array([[900.0, 0, 480], [0, 900.0, 360], [0, 0, 1]])
    # camera 0.7 m from the axis, 0.4 m up, looking down; board centred on the plate (turntable z = 0)
    pos = np.array([0.7, 0.0, 0.4])
    f = -pos / np.linalg.norm(pos)
    x = np.cross(f, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    cam2tt_true = np.eye(4)
    cam2tt_true[:3, 0], cam2tt_true[:3, 1], cam2tt_true[:3, 2], cam2tt_true[:3, 3] = x, np.cross(f, x), f, pos
    board2tt = np.eye(4)  # OpenCV board frame: x right, y down the printed image, z into the board
    board2tt[:3, :3] = np.diag([1.0, -1.0, -1.0])
    board2tt[:3, 3] = [-0.12, 0.12, 0.0]
    angles = [0.0, 20.0, 40.0, 60.0, 80.0]
    images = []
    for a in angles:
        Rz = np.eye(4)
        Rz[:3, :3] = Rotation.from_euler("z", a, degrees=True).as_matrix()
        images.append(_board_view(board, K, np.linalg.inv(cam2tt_true) @ Rz @ board2tt))
    axis = calibrate_axis_charuco(images, angles, K, np.zeros(5), spec)
    tt2cam = np.linalg.inv(cam2tt_true)
    d_true = tt2cam[:3, :3] @ [0, 0, 1.0]
    assert np.degrees(np.arccos(abs(axis.direction @ d_true))) < 1.0
    assert axis.direction @ d_true > 0  # positive angles turn the scene about +direction
    p_true = tt2cam[:3, 3]
    off = (axis.point - p_true) - ((axis.point - p_true) @ d_true) * d_true
    assert np.linalg.norm(off) < 0.003
    assert abs((axis.point - p_true) @ d_true) < 0.003  # at the board (plate top) height
    blank = [np.full((720, 960, 3), 128, np.uint8)] * 5
    with pytest.raises(CalibrationError, match="board was found in 0 of 5"):
        calibrate_axis_charuco(blank, angles, K, np.zeros(5), spec)


def test_turntable_poses_and_coverage():
    p, d = np.array([0.0, 0.1, 0.8]), np.array([0.0, -0.9, -0.4])
    from phenorig.analysis.reconstruct.axis import TurntableAxis

    axis = TurntableAxis(p, d / np.linalg.norm(d), "test", 0.0, 3)
    base = cam2tt(axis)
    assert np.allclose(base[:3, :3] @ axis.up, [0, 0, 1]) and np.allclose(base[:3, :3] @ p + base[:3, 3], 0)
    poses = initial_poses(axis, np.array([0.0, 90.0]))
    q = np.array([0.05, 0.0, 0.0])  # a point in the turntable frame
    # seen after +90 deg the point sits rotated about the axis; its pose maps it back
    cam_q = np.linalg.inv(base) @ np.r_[q, 1]
    moved = axis.rotation(90.0) @ cam_q
    assert np.allclose((poses[1] @ moved)[:3], q, atol=1e-12)
    assert angular_coverage_deg(np.arange(36) * 10.0) == pytest.approx(360.0)
    assert angular_coverage_deg(np.array([0.0, 10.0, 20.0])) == pytest.approx(30.0)


def test_platform_poses_from_track_and_attitude():
    t = np.arange(0, 5_000_000_001, 50_000_000)
    xs = 0.3 * t / 1e9
    track = np.c_[xs, np.zeros_like(xs), np.full_like(xs, 1.55)]
    down = np.eye(4)  # camera looking straight down, its y pointing backwards
    down[:3, 0], down[:3, 1], down[:3, 2], down[:3, 3] = [0, -1, 0], [-1, 0, 0], [0, 0, -1], [0.35, 0.0, 1.1]
    geom = plat.PlatformGeometry.from_config({"platform": {"prism_lever_m": [-0.25, 0.0, 1.55], "cam2platform": down.tolist()}})
    g2 = plat.PlatformGeometry.from_config(
        {"platform": {"prism_lever_m": [0, 0, 1], "camera_lever_m": [0.35, 0.0, 1.1], "boresight_rpy_deg": [0, 90, 0]}}
    )
    assert np.allclose(g2.cam2platform[:3, :3], Rotation.from_euler("y", 90, degrees=True).as_matrix())
    imu_t = np.arange(0, 5_000_000_001, 10_000_000)
    rot = plat.imu_rotations({"yaw_deg": np.zeros(len(imu_t)), "pitch_deg": np.zeros(len(imu_t)), "roll_deg": np.zeros(len(imu_t))})
    frames = np.array([1_000_000_000, 2_500_000_000])
    poses = plat.poses_from_streams(frames, t, track, imu_t, rot, geom)
    # camera 0.6 m ahead of the prism, 0.45 m lower; the platform reference drove 0.3 m/s
    assert np.allclose(poses[:, :3, 3], [[0.3 + 0.6, 0, 1.1], [0.75 + 0.6, 0, 1.1]], atol=1e-9)
    assert np.allclose(poses[0, :3, 2], [0, 0, -1], atol=1e-9)
    assert np.allclose(plat.track_positions({"easting_m": xs, "northing_m": xs * 0, "elevation_m": xs * 0})[:, 0], xs)
    with pytest.raises(PoseStreamError, match="does not cover"):
        plat.poses_from_streams(np.array([9_000_000_000]), t, track, None, None, geom)
    with pytest.raises(PoseStreamError, match="prism_lever_m"):
        plat.PlatformGeometry.from_config({})
    with pytest.raises(PoseStreamError, match="no attitude"):
        plat.imu_rotations({"accel_m_s2": np.zeros((3, 3))})


def _scene_views(n=8):
    """Raycast an asymmetric scene (box + cylinder + plane) from n turntable angles."""
    parts = [o3d.geometry.TriangleMesh.create_box(0.3, 0.3, 0.01).translate((-0.15, -0.15, -0.01)),
             o3d.geometry.TriangleMesh.create_cylinder(0.02, 0.25).translate((0.03, 0.0, 0.125)),
             o3d.geometry.TriangleMesh.create_box(0.12, 0.05, 0.06).translate((-0.1, 0.02, 0.0))]
    scene = o3d.t.geometry.RaycastingScene()
    for m in parts:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    K = np.array([[220.0, 0, 160], [0, 220.0, 120], [0, 0, 1]])
    pos = np.array([0.6, 0.0, 0.35])
    f = np.array([0, 0, 0.1]) - pos
    f /= np.linalg.norm(f)
    x = np.cross(f, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    cam2w = np.eye(4)
    cam2w[:3, 0], cam2w[:3, 1], cam2w[:3, 2], cam2w[:3, 3] = x, np.cross(f, x), f, pos
    clouds, truth = [], []
    for i in range(n):
        Rz = np.eye(4)
        Rz[:3, :3] = Rotation.from_euler("z", -360.0 * i / n, degrees=True).as_matrix()
        c2t = Rz @ cam2w
        rays = scene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(c2t)), 320, 240)
        hit = scene.cast_rays(rays)["t_hit"].numpy().ravel()
        r = rays.numpy().reshape(-1, 6)
        ok = np.isfinite(hit)
        world = r[ok, :3] + r[ok, 3:] * hit[ok, None]
        cam = (world - c2t[:3, 3]) @ c2t[:3, :3]
        clouds.append(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cam)))
        truth.append(c2t)
    return clouds, truth


def test_pose_graph_keeps_a_good_prior_and_corrects_a_slipped_stop():
    clouds, truth = _scene_views(8)
    slip = np.eye(4)
    slip[:3, :3] = Rotation.from_euler("z", 6.0, degrees=True).as_matrix()  # stop 3 slipped by 6 deg
    init = [slip @ T if i == 3 else T for i, T in enumerate(truth)]
    params = RegistrationParams(voxel_size=0.004)
    poses, edges = register_views([prepare(c, 0.004) for c in clouds], init, params, closed=True)
    assert len(edges) == 8 and all(e.ok for e in edges)
    by_pair = {(e.source, e.target): e for e in edges}
    assert not by_pair[(2, 3)].agrees and not by_pair[(3, 4)].agrees  # the slip is seen on both sides
    assert by_pair[(5, 6)].agrees and by_pair[(7, 0)].agrees

    def err(ps, i):
        rel = np.linalg.inv(ps[0]) @ ps[i]
        return np.linalg.norm(rel[:3, 3] - (np.linalg.inv(truth[0]) @ truth[i])[:3, 3])

    assert err(init, 3) > 0.03
    assert err(poses, 3) < 0.004
    assert max(err(poses, i) for i in range(8)) < 0.004


def test_view_selection_skips_framesets_the_device_did_not_complete(tmp_path):
    """A frameset recorded with its colour image missing (``missing`` bit 1, zeros in the slot)
    is never chosen as a stop's view: the previous complete frame at that stop is."""
    from phenorig.analysis.store_io import open_session
    from phenorig.store import SessionWriter

    path = tmp_path / "s.zarr"
    with SessionWriter(path, kind="turntable", metadata={"plant_id": "P"}, config={}, fsync=False, autoflush=False) as w:
        cam = w.add_camera("d435i", color_shape=(48, 64, 3), depth_shape=(48, 64), calibration=calib(), color_codec="lossless",
                           extra_fields={"missing": ("u1", ()), "stop_index": ("i4", ()), "angle_deg": ("f8", ())})
        #          stop 0    stop 1: last frame lost its colour    stop 2: depth lost
        plan = [(0, 0), (0, 0), (1, 0), (1, 1), (2, 0), (2, 2)]
        for i, (stop, missing) in enumerate(plan):
            color = np.zeros((48, 64, 3), np.uint8) if missing & 1 else np.full((48, 64, 3), 90, np.uint8)
            depth = np.zeros((48, 64), np.uint16) if missing & 2 else np.full((48, 64), 700, np.uint16)
            cam.append(t_host_ns=10**9 + i * 10**8, t_device_ns=i, frame_number=i, color=color, depth=depth,
                       missing=missing, stop_index=stop, angle_deg=stop * 10.0)
    ses = open_session(path)
    assert list(ses.selected) == [1, 2, 4]
    assert ses.info["incomplete_framesets"] == 2
