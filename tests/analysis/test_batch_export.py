"""Exports: trait tables as CSV + Parquet in contract order, PLY clouds (plain, organ-labelled), leaf meshes."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import open3d as o3d
import pandas as pd
import pytest

from phenorig.analysis.export import (
    TRAIT_COLUMNS,
    ExportError,
    read_labelled_ply,
    write_cloud_ply,
    write_labelled_ply,
    write_leaf_meshes,
    write_table,
)


def test_table_contract_order_and_parquet_dtypes(tmp_path: Path) -> None:
    df = pd.DataFrame({"timestamp_utc": ["2026-05-01T00:00:00Z"], "leaf_count": [5], "height_m": [0.4],
                       "session_id": ["s"], "plant_id": ["A1"]})
    csv, pq = write_table(df, tmp_path, "traits", TRAIT_COLUMNS)
    assert pd.read_csv(csv).columns.tolist() == ["plant_id", "session_id", "height_m", "leaf_count", "timestamp_utc"]
    back = pd.read_parquet(pq)
    assert back["leaf_count"].dtype == np.int64 and back["plant_id"].iloc[0] == "A1"
    assert not list(tmp_path.glob("*.tmp"))


def test_clouds_round_trip(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    pts = rng.random((200, 3))
    rgb = (rng.random((200, 3)) * 255).astype(np.uint8)
    labels = rng.integers(-1, 5, 200)
    fused = write_cloud_ply(tmp_path / "fused.ply", pts, rgb)
    pc = o3d.io.read_point_cloud(str(fused))
    assert np.allclose(np.asarray(pc.points), pts, atol=1e-6)
    assert np.allclose(np.asarray(pc.colors), rgb / 255.0, atol=1 / 255)
    lab = write_labelled_ply(tmp_path / "organs.ply", pts, labels, rgb)
    p2, l2 = read_labelled_ply(lab)
    assert np.allclose(p2, pts, atol=1e-6) and np.array_equal(l2, labels)
    assert b"property int label" in lab.read_bytes()[:400]
    assert read_labelled_ply(fused)[1] is None
    with pytest.raises(ExportError, match=r"points must be an \(N, 3\) array"):
        write_cloud_ply(tmp_path / "x.ply", pts[:, :2])
    with pytest.raises(ExportError, match="one organ label per point"):
        write_labelled_ply(tmp_path / "x.ply", pts, labels[:10])


def test_leaf_meshes(tmp_path: Path) -> None:
    v = np.array([[0, 0, 0], [0.1, 0, 0], [0, 0.05, 0.01], [0.1, 0.05, 0.02]], float)
    t = np.array([[0, 1, 2], [1, 3, 2]])
    paths = write_leaf_meshes(tmp_path / "leaves", {1: (v, t), 0: (v * 2, t)})
    assert [p.name for p in paths] == ["leaf_00.ply", "leaf_01.ply"]
    mesh = o3d.io.read_triangle_mesh(str(paths[1]))
    assert len(mesh.triangles) == 2 and mesh.get_surface_area() == pytest.approx(
        o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t)).get_surface_area())
    with pytest.raises(ExportError, match="indices into 4 vertices"):
        write_leaf_meshes(tmp_path / "bad", {0: (v, np.array([[0, 1, 9]]))})


def test_leaf_mesh_area_and_outline() -> None:
    from phenorig.analysis.export import leaf_mesh

    # an L-shaped, curved blade sampled at 1 mm: the mesh must not bridge the notch of the L
    g = np.stack(np.meshgrid(np.arange(0, 0.03, 0.001), np.arange(0, 0.02, 0.001)), -1).reshape(-1, 2)
    g = g[(g[:, 0] < 0.01) | (g[:, 1] < 0.01)]
    pts = np.c_[g, 0.2 * g[:, 0] ** 2]
    v, t = leaf_mesh(pts, max_edge_m=0.002)
    a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    assert area == pytest.approx(0.029 * 0.009 + 0.009 * 0.01, rel=0.05)  # the L, not its convex hull (5.1 cm^2)
    assert leaf_mesh(pts[:2])[1].shape == (0, 3)


def test_export_plants_from_analyze_session_cloud(tmp_path: Path) -> None:
    session = pytest.importorskip("phenorig.analysis.session")
    g = np.stack(np.meshgrid(np.arange(20), np.arange(8)), -1).reshape(-1, 2) * 0.001
    leaf = np.c_[g, np.full(len(g), 0.1)]
    pts = np.vstack([leaf, leaf + [0.5, 0, 0], np.zeros((5, 3))])
    labels = np.r_[np.full(len(g), 2), np.full(len(g), 3), np.zeros(5)]
    plant = np.r_[np.zeros(len(g)), np.ones(len(g)), np.full(5, -1)]
    (tmp_path / "s").mkdir()
    session.write_labelled_ply(tmp_path / "s" / "organs.ply", pts, labels.astype(int), plant.astype(int))
    from phenorig.analysis.export import export_plants

    files = export_plants(tmp_path / "s", ["R1", "R2"], tmp_path / "plants", "2026-05-01_row")
    rel = sorted(p.relative_to(tmp_path / "plants").as_posix() for p in files)
    assert rel == ["R1/2026-05-01_row/fused.ply", "R1/2026-05-01_row/leaves/leaf_01.ply", "R1/2026-05-01_row/organs.ply",
                   "R2/2026-05-01_row/fused.ply", "R2/2026-05-01_row/leaves/leaf_02.ply", "R2/2026-05-01_row/organs.ply"]
    p2, l2 = read_labelled_ply(tmp_path / "plants" / "R2" / "2026-05-01_row" / "organs.ply")
    assert len(p2) == len(g) and set(l2) == {3} and p2[:, 0].min() >= 0.5
    mesh = o3d.io.read_triangle_mesh(str(tmp_path / "plants" / "R1" / "2026-05-01_row" / "leaves" / "leaf_01.ply"))
    assert mesh.get_surface_area() == pytest.approx(0.019 * 0.007, rel=0.02)
