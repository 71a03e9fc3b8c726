"""Simulated sessions as phenorig stores, truth files, determinism, Kinect archives."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from phenorig.drivers.camera import CameraCalibration
from phenorig.sim.spec import parse_spec
from phenorig.sim.writers import read_ply_labels, write_session_store
from phenorig.store import SessionReader, check_store

TRAITS = ["height_m", "stem_diameter_m", "stem_height_m", "canopy_breadth_m", "max_canopy_area_m2",
          "convex_hull_volume_m3", "projected_area_m2", "leaf_count", "total_leaf_area_m2", "mean_leaf_inclination_deg"]
LEAF = ["leaf_index", "length_m", "max_width_m", "area_m2", "inclination_deg", "azimuth_deg"]


def _spec(**rig):
    return parse_spec({"rig": {"kind": "turntable", "resolution": [640, 480], "views": 3, "seed": 5, **rig},
                       "plants": [{"id": "A1", "leaves": 4}]})


def test_turntable_store_truth_and_mesh(tmp_path: Path):
    stores = write_session_store(_spec(), tmp_path / "out")
    assert stores == [tmp_path / "out" / "A1" / "session.zarr"]
    assert check_store(stores[0]).ok
    r = SessionReader(stores[0])
    assert r.kind == "turntable" and r.status == "complete" and r.metadata["plant_id"] == "A1"
    assert {"cameras/d435i", "cameras/d435i/accel", "cameras/d435i/gyro", "turntable", "events", "sim/d435i_labels"} <= set(r.streams)
    lab = r.stream("sim/d435i_labels")
    assert len(lab) == 3 and set(np.unique(lab["label"][0])) >= {-1, 0, 1, 2} and set(np.unique(lab["plant"][0])) == {-1, 0}
    cam = r.stream("cameras/d435i")
    assert len(cam) == 3
    assert cam["stop_index"][:].tolist() == [0, 1, 2]
    assert cam["angle_deg"][:] == pytest.approx([0, 120, 240], abs=0.2)
    cal = CameraCalibration.from_dict(cam.attrs["calibration"])
    assert cal.depth.width == 640 and cal.depth_scale == pytest.approx(1e-4)
    assert np.linalg.norm(cal.depth_to_color.matrix[:3, 3]) == pytest.approx(0.015, abs=0.001)
    st = cam.attrs["sim_truth"]
    assert len(st["cam2turntable"]) == 3 and np.asarray(st["plant2turntable"]).shape == (4, 4)
    depth = cam["depth"][0]
    assert depth.dtype == np.uint16 and (depth > 0).mean() > 0.3
    tt = r.stream("turntable")
    assert len(tt) == 6 and tt["busy"][:].tolist() == [True, False] * 3
    accel = r.stream("cameras/d435i/accel")["xyz"][:]
    assert np.linalg.norm(accel.mean(0)) == pytest.approx(9.81, abs=0.2)
    truth = json.loads((tmp_path / "out" / "A1" / "truth.json").read_text())
    assert all(k in truth for k in TRAITS)
    assert truth["session_id"] == r.session_id and truth["plant_id"] == "A1"
    assert [list(lf)[:6] for lf in truth["leaves"]] == [LEAF] * 4
    assert np.asarray(truth["transforms"]["plant2turntable"]).shape == (4, 4)
    v, t, c, lab = read_ply_labels(tmp_path / "out" / "A1" / "truth.ply")
    assert v[:, 2].max() == pytest.approx(truth["height_m"])
    assert set(np.unique(lab)) == {1, 2, 3, 4, 5}
    import open3d as o3d

    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "out" / "A1" / "truth.ply"))
    assert len(mesh.triangles) == len(t) and mesh.has_vertex_colors()
    # the plant seen by the camera: depth pixels with plant labels back-project near the mesh
    manifest = json.loads((tmp_path / "out" / "manifest.json").read_text())
    assert manifest["stores"] == ["A1/session.zarr"]


def test_same_spec_same_data_and_no_clobber(tmp_path: Path):
    spec = _spec(views=2)
    a = write_session_store(spec, tmp_path / "a")[0]
    b = write_session_store(spec, tmp_path / "b")[0]
    ra, rb = SessionReader(a), SessionReader(b)
    assert ra.session_id == rb.session_id
    for f in ("depth", "color", "t_host_ns", "angle_deg"):
        assert np.array_equal(ra.stream("cameras/d435i")[f][:], rb.stream("cameras/d435i")[f][:])
    assert (tmp_path / "a" / "A1" / "truth.json").read_text() == (tmp_path / "b" / "A1" / "truth.json").read_text()
    from phenorig.sim.errors import SimError

    with pytest.raises(SimError, match="never overwrites"):
        write_session_store(spec, tmp_path / "a")


def test_depth_backprojects_onto_the_plant_surface(tmp_path: Path):
    """Noise-free depth + calibration + sim_truth pose put plant pixels on the truth mesh."""
    import open3d as o3d

    spec = _spec(views=1, noise_scale=0.0)
    store = write_session_store(spec, tmp_path / "o")[0]
    cam = SessionReader(store).stream("cameras/d435i")
    cal = CameraCalibration.from_dict(cam.attrs["calibration"])
    d = cam["depth"][0].astype(float) * cal.depth_scale
    v, u = np.nonzero(d > 0)
    z = d[v, u]
    k = cal.depth
    pc = np.stack([(u - k.ppx) / k.fx * z, (v - k.ppy) / k.fy * z, z, np.ones_like(z)], -1)
    st = cam.attrs["sim_truth"]
    to_plant = np.linalg.inv(np.asarray(st["plant2turntable"])) @ np.asarray(st["cam2turntable"][0])
    pp = (pc @ to_plant.T)[:, :3]
    verts, tris, _, _ = read_ply_labels(tmp_path / "o" / "A1" / "truth.ply")
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(tris.astype(np.uint32)))
    near = pp[pp[:, 2] > 0.03]  # above the pot rim only the plant is there
    dist = scene.compute_distance(o3d.core.Tensor(near.astype(np.float32))).numpy()
    assert len(near) > 150
    assert np.median(dist) < 0.0005


def test_row_session_streams(tmp_path: Path):
    spec = parse_spec({"rig": {"kind": "row", "resolution": [640, 480], "speed_m_s": 0.6, "fps": 6, "seed": 3},
                       "plants": [{"id": "R1", "leaves": 3}, {"id": "R2", "leaves": 4}]})
    store = write_session_store(spec, tmp_path / "row")[0]
    r = SessionReader(store)
    assert r.kind == "continuous" and {"totalstation", "imu/vn100", "cameras/d435i"} <= set(r.streams)
    ts = r.stream("totalstation")
    e = ts["easting_m"][:]
    assert np.all(np.diff(e) > 0)  # driving along the row (+x = east)
    assert (e[-1] - e[0]) / ((ts["t_host_ns"][-1] - ts["t_host_ns"][0]) / 1e9) == pytest.approx(0.6, rel=0.05)
    assert set(json.loads((tmp_path / "row" / "manifest.json").read_text())["plants"]) == {"R1", "R2"}


def test_kinect_archive_round_trip(tmp_path: Path):
    from phenorig.drivers.kinect_archive import read_archive
    from phenorig.sim.devformats import write_kinect_archive

    spec = parse_spec({"rig": {"kind": "turntable", "sensor": "kinect_v2", "views": 4, "seed": 2},
                       "plants": [{"id": "K1", "leaves": 3}]})
    info = write_kinect_archive(tmp_path / "k", spec, max_frames=1)
    a = read_archive(tmp_path / "k")
    assert len(a) == 1 == info["frames"]
    f = a.frame(0)
    assert f.depth.dtype == np.float32 and f.depth.shape == (424, 512) and f.color.shape == (1080, 1920, 4)
    assert a.ir_params.fx == pytest.approx(info["ir_params"]["fx"])
    valid = f.depth[f.depth > 0]
    assert 500 < np.median(valid) < 1500  # mm: the plant and pot about 0.8 m away
    # the Kinect driver replays it through the pylibfreenect2 fake
    from phenorig.drivers.errors import EndOfRecordingError
    from phenorig.drivers.registry import open_device

    with open_device(f"fake+kinect2://{tmp_path / 'k'}?ir=1&pipeline=cpu") as cam:
        cam.start()
        fs = cam.wait_frames(5.0)
        with pytest.raises(EndOfRecordingError):
            cam.wait_frames(2.0)
        cal = cam.calibration
    assert fs.depth.dtype == np.uint16 and fs.color.shape == (1080, 1920, 3)
    assert cal.depth.fx == pytest.approx(info["ir_params"]["fx"])
