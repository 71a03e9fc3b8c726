"""Cloud / mesh file reading (ISSUE 7 deliverable 1): formats, units, up axis, NaN / duplicate cleaning."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from phenorig.analysis.errors import CloudFileError
from phenorig.analysis.io import detect_up_axis, infer_units, parse_up_axis, read_cloud


def potted_plant(rng):
    """Plant scene in metres, z up: a soil disc (z = 0), a stem and a leaf; canopy wider than the stem."""
    r = np.sqrt(rng.uniform(0, 1, 6000)) * 0.08
    t = rng.uniform(0, 2 * np.pi, 6000)
    soil = np.c_[r * np.cos(t), r * np.sin(t), np.zeros(6000)]
    z = rng.uniform(0, 0.4, 2000)
    a = rng.uniform(0, 2 * np.pi, 2000)
    stem = np.c_[0.006 * np.cos(a), 0.006 * np.sin(a), z]
    u = rng.uniform(0, 0.2, 3000)
    leaf = np.c_[u, rng.uniform(-0.02, 0.02, 3000), 0.3 + 0.3 * u - u**2]
    return np.vstack([soil, stem, leaf])


def bare_plant(rng):
    """No soil: a tall stem with a wide canopy on top (the stem end is the bottom)."""
    z = rng.uniform(0, 0.5, 3000)
    a = rng.uniform(0, 2 * np.pi, 3000)
    stem = np.c_[0.006 * np.cos(a), 0.006 * np.sin(a), z]
    u = rng.uniform(-0.15, 0.15, (4000, 2))
    canopy = np.c_[u, 0.45 + 3.0 * (u**2).sum(axis=1)]  # leaves arching up and out
    return np.vstack([stem, canopy])


def to_y_up(pts):
    # file frame: x, y = up, z = -old y  (a common scanner convention)
    return np.c_[pts[:, 0], pts[:, 2], -pts[:, 1]]


def test_ply_in_mm_y_up_is_read_in_metres_z_up(tmp_path):
    rng = np.random.default_rng(0)
    pts = potted_plant(rng)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(to_y_up(pts) * 1000))
    pc.colors = o3d.utility.Vector3dVector(np.tile([0.2, 0.6, 0.1], (len(pts), 1)))
    path = tmp_path / "plant.ply"
    o3d.io.write_point_cloud(str(path), pc)
    lc = read_cloud(path)
    rep = lc.report
    assert rep.units == "mm" and rep.units_inferred
    assert rep.up_axis == (0.0, 1.0, 0.0) and rep.up_axis_detected and rep.up_axis_method == "plane"
    out = np.asarray(lc.cloud.points)
    assert np.isclose(out[:, 2].max(), pts[:, 2].max(), atol=0.002)
    assert abs(np.median(out[: 6000, 2])) < 0.002  # soil at z = 0
    assert lc.cloud.has_colors()


def test_csv_with_header_extra_columns_cm_nans_and_duplicates(tmp_path):
    rng = np.random.default_rng(1)
    pts = potted_plant(rng) * 100  # cm
    rows = [f"{x:.4f},{y:.4f},{z:.4f},0.5,{60},{150},{40}" for x, y, z in pts]
    rows += ["nan,1,2,0.5,1,2,3", "1,inf,2,0.5,1,2,3", "garbage,line,here,,,,"]
    rows += rows[:25]  # 25 duplicates
    path = tmp_path / "scan.csv"
    path.write_text("X,Y,Z,intensity,red,green,blue\n" + "\n".join(rows) + "\n")
    lc = read_cloud(path)
    rep = lc.report
    assert rep.units == "cm"
    assert rep.n_nonfinite == 3 and rep.n_duplicates == 25 and rep.n_kept == len(pts)
    assert rep.columns[:3] == ("x", "y", "z")
    assert np.allclose(np.asarray(lc.cloud.colors)[0], [60 / 255, 150 / 255, 40 / 255])
    assert rep.up_axis == (0.0, 0.0, 1.0)


def test_xyz_whitespace_given_units_and_up_axis(tmp_path):
    rng = np.random.default_rng(2)
    pts = to_y_up(bare_plant(rng))
    path = tmp_path / "plant.xyz"
    np.savetxt(path, pts, fmt="%.6f")
    lc = read_cloud(path, units="m", up_axis="y")
    assert not lc.report.units_inferred and not lc.report.up_axis_detected
    z = np.asarray(lc.cloud.points)[:, 2]
    orig = bare_plant(np.random.default_rng(2))[:, 2]
    assert np.isclose(z.min(), 0.0) and np.isclose(z.max(), orig.max() - orig.min(), atol=1e-5)


def test_up_axis_without_plane_uses_the_narrow_stem_end():
    pts = bare_plant(np.random.default_rng(3))
    for flip in (1, -1):
        up, method = detect_up_axis(to_y_up(pts) * [1, flip, 1])
        assert method == "pca" and np.allclose(up, [0, flip, 0])


def test_obj_mesh_and_pcd(tmp_path):
    mesh = o3d.geometry.TriangleMesh.create_cylinder(0.01, 0.3)  # along z already
    mesh.compute_vertex_normals()
    path = tmp_path / "stem.obj"
    o3d.io.write_triangle_mesh(str(path), mesh)
    lc = read_cloud(path, units="m", up_axis="z", mesh_points=5000)
    assert lc.report.from_mesh and lc.report.n_read == 5000
    pcd = tmp_path / "c.pcd"
    pts = potted_plant(np.random.default_rng(4))
    o3d.io.write_point_cloud(str(pcd), o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    assert read_cloud(pcd).report.units == "m"


def test_units_inference_and_up_axis_parsing():
    pts = potted_plant(np.random.default_rng(5))
    assert [infer_units(pts * s) for s in (1, 100, 1000)] == ["m", "cm", "mm"]
    assert np.allclose(parse_up_axis("-x"), [-1, 0, 0]) and np.allclose(parse_up_axis((0, 0, 2)), [0, 0, 1])
    with pytest.raises(CloudFileError, match="up axis"):
        parse_up_axis("w")
    with pytest.raises(CloudFileError, match="up axis"):
        parse_up_axis((0, 0, 0))


def test_bad_files_raise_typed_errors(tmp_path):
    with pytest.raises(CloudFileError, match="no such file"):
        read_cloud(tmp_path / "missing.ply")
    (tmp_path / "a.las").write_text("x")
    with pytest.raises(CloudFileError, match="unsupported"):
        read_cloud(tmp_path / "a.las")
    (tmp_path / "two.txt").write_text("1 2\n3 4\n")
    with pytest.raises(CloudFileError, match="3 numeric columns"):
        read_cloud(tmp_path / "two.txt")
    (tmp_path / "nan.txt").write_text("nan nan nan\n1 2 3\n")
    with pytest.raises(CloudFileError, match="valid points"):
        read_cloud(tmp_path / "nan.txt")
    (tmp_path / "ok.txt").write_text("1 2 3\n")
    with pytest.raises(CloudFileError, match="units"):
        read_cloud(tmp_path / "ok.txt", units="inch")
