"""Moving-platform rows end to end on a small raycast row: poses from the total station + IMU
(lever arm and boresight from the config), and seed 003's SIFT odometry when no pose stream exists."""

from __future__ import annotations

import dataclasses

import numpy as np
import open3d as o3d
import pytest

from phenorig.analysis.errors import PoseStreamError
from phenorig.analysis.reconstruct import ReconstructParams, reconstruct_session
from phenorig.analysis.reconstruct.freespace import FreeSpaceParams
from phenorig.store import SessionWriter

W, H = 320, 240
BOXES = [(0.35, 0.10), (0.65, 0.16), (0.95, 0.12)]  # (x, height) of three green "plants"
CAM2PLATFORM = np.array([[0, -1, 0, 0.35], [-1, 0, 0, 0.0], [0, 0, -1, 0.8], [0, 0, 0, 1.0]])
PRISM = [-0.25, 0.0, 1.2]


def _scene():
    scene = o3d.t.geometry.RaycastingScene()
    ground = o3d.geometry.TriangleMesh.create_box(2.0, 1.0, 0.01).translate((-0.5, -0.5, -0.01))
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(ground))
    for x, h in BOXES:
        box = o3d.geometry.TriangleMesh.create_box(0.06, 0.06, h).translate((x - 0.03, -0.03, 0.0))
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(box))
    return scene


def _texture(p, gid):
    """World-fixed colours: a random soil texture (SIFT needs one), green plants."""
    cell = np.floor(p[:, :2] / 0.006).astype(np.int64)
    h = (cell[:, 0] * 73856093 ^ cell[:, 1] * 19349663) % 255
    soil = np.stack([90 + h * 0.4, 70 + h * 0.3, 50 + h * 0.2], axis=1)
    green = np.stack([40 + h * 0.1, 150 + h * 0.2, 40 + h * 0.1], axis=1)
    return np.where((gid > 0)[:, None], green, soil).astype(np.uint8)


def write_row(path, *, pose_streams=True, n=24, floating_patch=False):
    scene = _scene()
    fx = 0.5 * W / np.tan(np.radians(69 / 2))
    K = np.array([[fx, 0, W / 2], [0, fx, H / 2], [0, 0, 1.0]])
    intr = {"width": W, "height": H, "fx": fx, "fy": fx, "ppx": W / 2, "ppy": H / 2, "model": "none", "coeffs": [0.0] * 5}
    calib = {"color_intrinsics": intr, "depth_intrinsics": intr, "depth_scale": 0.0001,
             "depth_to_color": {"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "translation": [0, 0, 0]}}
    config = {"platform": {"prism_lever_m": PRISM, "cam2platform": CAM2PLATFORM.tolist()}}
    speed, t0 = 0.3, 1_000_000_000
    with SessionWriter(path, kind="continuous", metadata={"plant_id": ""}, config=config) as w:
        cam = w.add_camera("d435i", color_shape=(H, W, 3), depth_shape=(H, W), calibration=calib, color_codec="lossless")
        if pose_streams:
            ts = w.add_stream("totalstation", {"easting_m": ("f8", ()), "northing_m": ("f8", ()), "elevation_m": ("f8", ())})
            tt = t0 + np.arange(0, int(n / 10 * 20) + 2) * 50_000_000
            x = speed * (tt - t0) / 1e9
            ts.extend(t_host_ns=tt, easting_m=500.0 + x + PRISM[0], northing_m=np.full(len(tt), 800.0), elevation_m=np.full(len(tt), PRISM[2]))
            imu = w.add_stream("imu/vn100", {"yaw_deg": ("f8", ()), "pitch_deg": ("f8", ()), "roll_deg": ("f8", ())})
            ti = t0 + np.arange(0, int(n / 10 * 100) + 2) * 10_000_000
            imu.extend(t_host_ns=ti, yaw_deg=np.zeros(len(ti)), pitch_deg=np.zeros(len(ti)), roll_deg=np.zeros(len(ti)))
        for i in range(n):
            t = t0 + i * 100_000_000
            plat = np.eye(4)
            plat[0, 3] = speed * i / 10
            c2w = plat @ CAM2PLATFORM
            rays = scene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(c2w)), W, H)
            hit = scene.cast_rays(rays)
            r = rays.numpy().reshape(-1, 6)
            th = hit["t_hit"].numpy().ravel()
            ok = np.isfinite(th)
            p = r[:, :3] + r[:, 3:] * np.where(ok, th, 0)[:, None]
            z = ((p - c2w[:3, 3]) @ c2w[:3, :3])[:, 2]
            img = np.zeros((W * H, 3), np.uint8)
            img[ok] = _texture(p[ok], hit["geometry_ids"].numpy().ravel()[ok])
            depth = np.where(ok, np.rint(z / 0.0001), 0).astype(np.uint16).reshape(H, W)
            if floating_patch and i == n // 2:
                # a green streak one pixel high floating halfway to the ground in one frame: what
                # mixed pixels along a leaf edge over the soil look like (too sparse for the radius
                # filter, dense enough to put back); every other frame sees the soil through it
                img = img.reshape(H, W, 3)
                img[H // 2, W // 2 - 7:W // 2 + 8] = (30, 220, 30)
                depth[H // 2, W // 2 - 7:W // 2 + 8] = int(0.4 / 0.0001)
            cam.append(t_host_ns=t, t_device_ns=t, frame_number=i, color=img.reshape(H, W, 3), depth=depth)


def _floating(cloud) -> int:
    z = np.asarray(cloud.points)[:, 2]
    return int(((z > 0.3) & (z < 0.5)).sum())  # the boxes stand 0.10-0.16 m, the camera at 0.8 m


PARAMS = ReconstructParams(stride=1, output_voxel_m=0.002, ror_radius_m=0.01, platform_icp=False)


def _box_heights(cloud):
    pts = np.asarray(cloud.points)
    xy = pts[:, :2] - pts[:, :2].mean(axis=0)
    along = xy @ np.linalg.svd(xy, full_matrices=False)[2][0]  # the row direction, whatever the frame
    xs = along - along.min()
    out = []
    for k in range(3):
        sel = pts[np.abs(xs - (BOXES[k][0] - BOXES[0][0])) < 0.04]
        out.append(float(sel[:, 2].max()) if len(sel) else 0.0)
    return out


def _heights_ok(cloud, atol):
    """Box heights in row order (the row may run either way along the principal direction)."""
    got, want = np.array(_box_heights(cloud)), np.array([h for _, h in BOXES])
    pts = np.asarray(cloud.points)
    xy = pts[:, :2] - pts[:, :2].mean(axis=0)
    along = xy @ np.linalg.svd(xy, full_matrices=False)[2][0]
    got_rev = np.array(_box_heights_along(pts, -along))
    return np.allclose(got, want, atol=atol) or np.allclose(got_rev, want, atol=atol)


def _box_heights_along(pts, along):
    xs = along - along.min()
    return [float(pts[np.abs(xs - (x - BOXES[0][0])) < 0.04][:, 2].max(initial=0.0)) for x, _ in BOXES]


def test_row_from_total_station_and_imu(tmp_path):
    path = tmp_path / "row.zarr"
    write_row(path)
    res = reconstruct_session(path, PARAMS)
    rep = res.report
    assert rep["rig"] == "platform" and rep["poses"]["source"] == "totalstation+imu"
    # a top-down pass keeps a frame per 2 cm of track (ReconstructParams.nadir_step_m): here every frame (3 cm apart)
    assert rep["poses"]["step_m"] == 0.02 and len(rep["views_used"]) == 24
    assert rep["color_filter"] == "exg_otsu"
    assert np.allclose(res.soil_plane.normal, [0, 0, 1], atol=1e-3)
    assert _heights_ok(res.cloud, 0.006)
    # the total station's site coordinates end up relative to the first frame
    assert np.isclose(rep["site_origin_m"][0], 500.0 + 0.35, atol=1e-6)
    assert rep["poses"]["smoothing"]["reference_window_s"] == 1.5  # the report names the pose windows
    raw = reconstruct_session(path, dataclasses.replace(PARAMS, pose_smoothing=None, nadir_step_m=None))
    assert raw.report["poses"]["smoothing"] is None and _heights_ok(raw.cloud, 0.006)
    assert raw.report["poses"]["step_m"] == 0.05 and 10 <= len(raw.report["views_used"]) <= 16  # a frame per 5 cm over 0.69 m


def test_points_the_filters_dropped_go_back_only_where_no_frame_saw_through_them(tmp_path):
    path = tmp_path / "row.zarr"
    write_row(path, floating_patch=True)
    res = reconstruct_session(path, dataclasses.replace(PARAMS, free_space=FreeSpaceParams()))  # a top-down pass: it runs
    assert res.report["points"]["free_space_restored"] >= 1
    assert _floating(res.cloud) == 0 and _heights_ok(res.cloud, 0.006)
    # a check that let every frame see through a point would have put the patch back
    loose = reconstruct_session(path, dataclasses.replace(PARAMS, free_space=FreeSpaceParams(max_violations=10**6)))
    assert _floating(loose.cloud) >= 4
    off = reconstruct_session(path, PARAMS)  # the default: off
    assert "free_space_restored" not in off.report["points"] and _floating(off.cloud) == 0


def test_row_without_pose_streams_uses_sift_odometry(tmp_path):
    path = tmp_path / "vo.zarr"
    write_row(path, pose_streams=False)
    res = reconstruct_session(path, PARAMS)
    rep = res.report
    assert rep["poses"]["source"] == "sift" and len(rep["views_used"]) >= 6
    assert min(rep["poses"]["matches"]) >= 12
    assert _heights_ok(res.cloud, 0.01)


def test_row_without_lever_arm_is_a_typed_error(tmp_path):
    path = tmp_path / "row.zarr"
    write_row(path, n=12)
    with pytest.raises(PoseStreamError, match="prism_lever_m"):
        reconstruct_session(path, ReconstructParams(platform={"cam2platform": CAM2PLATFORM.tolist()}))
