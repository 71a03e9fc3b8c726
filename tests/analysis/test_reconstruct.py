"""``reconstruct_session`` and ``phenorig reconstruct`` end to end on small raycast turntable stores,
plus the ISSUE 7 bad-input cases (no camera, too few views, failing calibration)."""

from __future__ import annotations

import json

import numpy as np
import open3d as o3d
import pytest
from scipy.spatial.transform import Rotation

from phenorig.analysis.errors import CalibrationError, NoCameraStreamError, TooFewViewsError
from phenorig.analysis.reconstruct import ReconstructParams, reconstruct_session
from phenorig.analysis.reconstruct.pipeline import save_result
from phenorig.cli import main
from phenorig.store import SessionWriter

W, H = 424, 240
SOIL_Z = 0.10  # the pot's top cap: what the camera sees as "soil"


def _parts():
    """Plate, pot (top cap = soil), stem and three tilted leaves, coloured; turntable frame."""
    parts = []

    def add(m, rgb):
        m.compute_vertex_normals()
        m.paint_uniform_color(rgb)
        parts.append(m)

    add(o3d.geometry.TriangleMesh.create_cylinder(0.16, 0.02, 64).translate((0, 0, -0.01)), (0.3, 0.3, 0.35))
    add(o3d.geometry.TriangleMesh.create_cylinder(0.07, 0.10, 64).translate((0.004, 0, 0.05)), (0.45, 0.3, 0.2))
    add(o3d.geometry.TriangleMesh.create_cylinder(0.006, 0.30, 24).translate((0.004, 0, SOIL_Z + 0.15)), (0.3, 0.6, 0.2))
    for k, (h, yaw, length) in enumerate([(0.08, 0.3, 0.18), (0.16, 2.5, 0.16), (0.24, 4.4, 0.14)]):
        leaf = o3d.geometry.TriangleMesh.create_box(length, 0.04, 0.002).translate((0, -0.02, 0))
        leaf.rotate(o3d.geometry.get_rotation_matrix_from_xyz((0.0, -0.5, yaw)), center=(0, 0, 0))
        add(leaf.translate((0.004, 0, SOIL_Z + h)), (0.2, 0.55 + 0.1 * k, 0.15))
    return parts


def _cam2world():
    pos = np.array([0.75, 0.0, 0.45])
    f = np.array([0.0, 0.0, 0.15]) - pos
    f /= np.linalg.norm(f)
    x = np.cross(f, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = x, np.cross(f, x), f, pos
    return T


def write_store(path, n_views=12, *, camera=True, noise=0.0005, seed=0, step_deg=None):
    """A turntable session in the store format, rendered by ray casting (depth unit 0.1 mm).
    ``step_deg``: a continuous-rotation session (no stop_index; angles from the turntable stream)."""
    rng = np.random.default_rng(seed)
    parts = _parts()
    scene = o3d.t.geometry.RaycastingScene()
    for m in parts:
        scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))
    pal = np.array([np.asarray(m.vertex_colors)[0] for m in parts]) * 255
    fx = 0.5 * W / np.tan(np.radians(69 / 2))
    K = np.array([[fx, 0, W / 2], [0, fx, H / 2], [0, 0, 1.0]])
    intr = {"width": W, "height": H, "fx": fx, "fy": fx, "ppx": W / 2, "ppy": H / 2, "model": "none", "coeffs": [0.0] * 5}
    calib = {"color_intrinsics": intr, "depth_intrinsics": intr, "depth_scale": 0.0001,
             "depth_to_color": {"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "translation": [0, 0, 0]}}
    kind = "turntable" if step_deg is None else "continuous"
    with SessionWriter(path, kind=kind, metadata={"plant_id": "S1"}, config={}) as w:
        tt = w.add_stream("turntable", fields={"angle_deg": ("f8", ()), "commanded_deg": ("f8", ())})
        cam = None
        extra = {"angle_deg": ("f8", ()), "stop_index": ("i4", ())} if step_deg is None else {}
        if camera:
            cam = w.add_camera("d435i", color_shape=(H, W, 3), depth_shape=(H, W), calibration=calib, color_codec="lossless",
                               extra_fields=extra)
        for i in range(n_views):
            a = 360.0 * i / n_views if step_deg is None else step_deg * i
            t = 1_000_000_000 + i * 600_000_000
            tt.append(t_host_ns=t, angle_deg=a, commanded_deg=a)
            if cam is None:
                continue
            Rz = np.eye(4)
            Rz[:3, :3] = Rotation.from_euler("z", -a, degrees=True).as_matrix()
            c2t = Rz @ _cam2world()
            rays = scene.create_rays_pinhole(o3d.core.Tensor(K), o3d.core.Tensor(np.linalg.inv(c2t)), W, H)
            hit = scene.cast_rays(rays)
            d_cam = rays.numpy()[..., 3:] @ np.linalg.inv(c2t)[:3, :3].T
            z = np.nan_to_num(hit["t_hit"].numpy() * d_cam[..., 2], posinf=0.0)
            z = np.where(z > 0, z + rng.normal(0, noise, z.shape), 0.0)
            gid = hit["geometry_ids"].numpy()
            img = np.zeros((H, W, 3), np.uint8)
            ok = gid != scene.INVALID_ID
            img[ok] = pal[gid[ok]]
            yy, xx = np.mgrid[0:H, 0:W]
            img = np.clip(img + ((xx // 6 + yy // 6) % 2 * 14)[..., None], 0, 255).astype(np.uint8)
            ex = {"angle_deg": a, "stop_index": i} if step_deg is None else {}
            cam.append(t_host_ns=t, t_device_ns=t, frame_number=i, color=img,
                       depth=np.clip(np.rint(z / 0.0001), 0, 65535).astype(np.uint16), **ex)
    return parts


PARAMS = ReconstructParams(stride=1, output_voxel_m=0.002, ror_radius_m=0.008)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "s.zarr"
    parts = write_store(path)
    return path, parts


@pytest.fixture(scope="module")
def result(session):
    return reconstruct_session(session[0], PARAMS)


def _truth_distance(points, parts):
    mesh = o3d.geometry.TriangleMesh()
    for m in parts[2:]:  # stem and leaves
        mesh += m
    mesh.translate((0, 0, -SOIL_Z))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene.compute_distance(o3d.core.Tensor(np.asarray(points, np.float32))).numpy()


def test_turntable_fusion_is_levelled_and_accurate(result, session):
    rep = result.report
    assert rep["rig"] == "turntable" and len(rep["views_used"]) == 12 and rep["views_rejected"] == []
    assert rep["axis"]["source"] == "data"
    pts = np.asarray(result.cloud.points)
    # plant frame: soil at z = 0, stem on the axis (the pot is 4 mm off it), top of stem at 0.30 m
    assert np.allclose(result.soil_plane.normal, [0, 0, 1], atol=1e-3) and abs(result.soil_plane.d) < 1e-3
    assert pts[:, 2].min() > 0 and np.isclose(pts[:, 2].max(), 0.30, atol=0.006)
    stem = pts[(pts[:, 2] > 0.02) & (pts[:, 2] < 0.06)]
    assert np.linalg.norm(np.median(stem[:, :2], axis=0)) < 0.012
    # compare with the truth: find the yaw (our x axis follows the first camera), then distances
    best = min(
        (np.median(_truth_distance(pts @ Rotation.from_euler("z", y, degrees=True).as_matrix().T, session[1])), y)
        for y in range(0, 360, 5)
    )
    assert best[0] < 0.004
    # every stage is counted and the report is JSON-able
    for stage in ("views_points", "merged_voxel", "soil_pot_removed", "statistical_outlier", "radius_outlier", "background_removed"):
        assert rep["points"][stage] > 0
    assert all(v["fitness"] is not None and v["fitness"] > 0.3 for v in rep["views"])
    assert len(result.view_poses) == 12


def test_save_result_and_cli(result, session, tmp_path, capsys):
    paths = save_result(result, tmp_path / "out")
    doc = json.loads(paths["report"].read_text())
    assert doc["views_used"] == list(range(12)) and "timings_s" in doc and len(doc["view_poses_cam2plant"]) == 12
    assert len(o3d.io.read_point_cloud(str(paths["cloud"])).points) == len(result.cloud.points)
    rc = main(["reconstruct", str(session[0]), "--out", str(tmp_path / "cli"), "--stride", "1", "--voxel", "0.003", "--no-refine"])
    assert rc == 0
    out = capsys.readouterr().out
    assert "12 views used" in out and (tmp_path / "cli" / "plant_cloud.ply").exists()


def test_a_plant_wider_than_the_crop_cylinder_is_reported(result, session, tmp_path):
    # the leaves reach 0.16 m from the axis: the default cylinder holds them, 0.12 m cuts their tips
    assert result.report["crop_wall"]["points_at_wall"] < 10 and result.report["problems"] == []
    assert 0.15 < result.report["crop_wall"]["max_radius_m"] < 0.17
    rc = main(["reconstruct", str(session[0]), "--out", str(tmp_path / "cli"), "--stride", "1", "--voxel", "0.003",
               "--no-refine", "--crop-radius", "0.12"])
    assert rc == 0
    doc = json.loads((tmp_path / "cli" / "reconstruction.json").read_text())
    assert doc["crop_wall"]["crop_radius_m"] == 0.12 and doc["crop_wall"]["points_at_wall"] >= 10
    assert doc["crop_wall"]["max_radius_m"] <= 0.12
    assert len(doc["problems"]) == 1 and "crop cylinder" in doc["problems"][0] and "--crop-radius" in doc["problems"][0]


def test_bad_inputs_raise_typed_errors(tmp_path, session, capsys):
    no_cam = tmp_path / "nocam.zarr"
    write_store(no_cam, 3, camera=False)
    with pytest.raises(NoCameraStreamError, match="no camera stream"):
        reconstruct_session(no_cam)
    with pytest.raises(NoCameraStreamError, match="no camera 'kinect'"):
        reconstruct_session(session[0], ReconstructParams(camera="kinect"))
    few = tmp_path / "few.zarr"
    write_store(few, 2)
    with pytest.raises(TooFewViewsError, match="2 views, need >= 3"):
        reconstruct_session(few)
    # a "calibration session" without a ChArUco board in view fails with what to do
    with pytest.raises(CalibrationError, match="ChArUco calibration failed"):
        reconstruct_session(session[0], ReconstructParams(calibration_store=str(session[0])))
    # the CLI prints the typed error as one line, no traceback
    rc = main(["reconstruct", str(no_cam), "--out", str(tmp_path / "x")])
    assert rc != 0 and "error:" in capsys.readouterr().err


def test_continuous_rotation_selects_a_view_per_step(tmp_path):
    from phenorig.analysis.store_io import open_session

    path = tmp_path / "cont.zarr"
    write_store(path, 24, step_deg=5.0)  # 0 .. 115 deg, angles only in the turntable stream
    sess = open_session(path, turntable_step_deg=10.0)
    assert sess.kind == "continuous" and len(sess) == 12
    assert np.allclose(sess.angles_deg, np.arange(12) * 10.0)
    v = sess.view(3)
    assert v.angle_deg == 30.0 and v.depth.shape == (H, W) and v.color.shape == (H, W, 3)
