"""Exports: trait tables as CSV + Parquet, point clouds and leaf meshes as PLY (issue 9, deliverable 5).

The column names are a contract with users' scripts (ARCHITECTURE.md "Outputs"): the contract
columns come first in the documented order, anything else (``timestamp_utc``, ``campaign``,
``store``) after them, so ``pandas.read_csv(...)[["plant_id", "height_m"]]`` keeps working whatever
we add later. Parquet keeps dtypes (int leaf counts stay ints) for the large campaign tables; CSV is
what a spreadsheet opens.

Clouds are written with Open3D's tensor I/O because its PLY writer keeps extra per-point
attributes: an organ-labelled cloud carries an ``int label`` property next to x/y/z/colour, with
the labels of :func:`phenorig.analysis.session.analyze_session`'s ``organs.ply`` (0 = scene,
1 = stem/crown, leaf_index + 1 for a leaf; :data:`LABEL_NAMES`), which CloudCompare and Open3D both
read back.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterable, Mapping
from pathlib import Path

import numpy as np
import pandas as pd

from phenorig.analysis.columns import LEAF_COLUMNS, TRAIT_COLUMNS
from phenorig.analysis.errors import AnalysisError

#: meaning of the ``label`` property of an organ-labelled cloud
LABEL_NAMES = {0: "scene", 1: "stem"}  # >= 2: leaf (label - 1)


class ExportError(AnalysisError, OSError):
    """An export could not be written (bad array shapes, unwritable directory)."""


def order_columns(df: pd.DataFrame, contract: Iterable[str]) -> pd.DataFrame:
    """Contract columns first, in contract order; the rest after them in their current order."""
    first = [c for c in contract if c in df.columns]
    return df[first + [c for c in df.columns if c not in first]]


def write_table(df: pd.DataFrame, directory: str | os.PathLike[str], stem: str,
                contract: Iterable[str] = ()) -> tuple[Path, Path]:
    """Write ``<stem>.csv`` and ``<stem>.parquet`` into ``directory``; returns both paths.

    Files are written to a temporary name and renamed, so a reader (or a resumed campaign) never
    sees half a table.
    """
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    df = order_columns(df, contract)
    csv = directory / f"{stem}.csv"
    parquet = directory / f"{stem}.parquet"
    tmp_csv = csv.with_suffix(".csv.tmp")
    tmp_pq = parquet.with_suffix(".parquet.tmp")
    df.to_csv(tmp_csv, index=False)
    df.to_parquet(tmp_pq, index=False)
    os.replace(tmp_csv, csv)
    os.replace(tmp_pq, parquet)
    return csv, parquet


def _points(points: np.ndarray, what: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        msg = f"{what}: points must be an (N, 3) array in metres, got shape {arr.shape}; pass cloud.points as numpy"
        raise ExportError(msg)
    return arr


def _cloud(points: np.ndarray, colors: np.ndarray | None, what: str):  # -> o3d.t.geometry.PointCloud
    import open3d as o3d

    pts = _points(points, what)
    pc = o3d.t.geometry.PointCloud()
    pc.point.positions = o3d.core.Tensor(pts.astype(np.float32))
    if colors is not None:
        col = np.asarray(colors)
        if col.shape != pts.shape:
            msg = f"{what}: colors shape {col.shape} differs from points shape {pts.shape}; pass one RGB per point"
            raise ExportError(msg)
        if col.dtype != np.uint8:
            # floats 0-1 (Open3D legacy clouds) or 0-255; PLY viewers expect uchar red/green/blue
            scale = 255.0 if col.max(initial=0) <= 1.0 else 1.0
            col = np.clip(np.rint(col * scale), 0, 255).astype(np.uint8)
        pc.point.colors = o3d.core.Tensor(col)
    return pc


def _write(pc, path: Path, what: str) -> Path:
    import open3d as o3d

    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.t.io.write_point_cloud(str(path), pc, write_ascii=False):
        msg = f"{what}: Open3D could not write {path}; check the directory is writable and has space"
        raise ExportError(msg)
    return path


def write_cloud_ply(path: str | os.PathLike[str], points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write a fused cloud (metres, optional RGB as uint8 0-255 or float 0-1) as binary PLY."""
    return _write(_cloud(points, colors, f"cloud {path}"), Path(path), f"cloud {path}")


def write_labelled_ply(path: str | os.PathLike[str], points: np.ndarray, labels: np.ndarray,
                       colors: np.ndarray | None = None) -> Path:
    """Write an organ-labelled cloud: an ``int label`` per point (:data:`LABEL_NAMES`)."""
    import open3d as o3d

    what = f"labelled cloud {path}"
    pc = _cloud(points, colors, what)
    lab = np.asarray(labels)
    if lab.shape != (len(points),):
        msg = f"{what}: labels shape {lab.shape} must be ({len(points)},), one organ label per point"
        raise ExportError(msg)
    pc.point["label"] = o3d.core.Tensor(lab.astype(np.int32).reshape(-1, 1))
    return _write(pc, Path(path), what)


def read_labelled_ply(path: str | os.PathLike[str]) -> tuple[np.ndarray, np.ndarray | None]:
    """Points and labels (``None`` when the file has no ``label`` property) of a PLY file."""
    import open3d as o3d

    pc = o3d.t.io.read_point_cloud(str(path))
    pts = pc.point.positions.numpy().astype(np.float64)
    labels = pc.point["label"].numpy().ravel() if "label" in pc.point else None
    return pts, labels


def write_leaf_meshes(directory: str | os.PathLike[str],
                      meshes: Mapping[int, tuple[np.ndarray, np.ndarray]], stem: str = "leaf") -> list[Path]:
    """Write one ``<stem>_<index>.ply`` triangle mesh per leaf from ``{leaf_index: (vertices, triangles)}``.

    The same meshes whose triangle areas (Heron, seed 002 §2.2) give ``area_m2``, so a reviewer can
    open the leaf that looks wrong.
    """
    import open3d as o3d

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    out: list[Path] = []
    for index, (vertices, triangles) in sorted(meshes.items()):
        what = f"leaf {index} mesh"
        v = _points(vertices, what)
        t = np.asarray(triangles)
        if t.ndim != 2 or t.shape[1] != 3 or (t.size and (t.min() < 0 or t.max() >= len(v))):
            msg = f"{what}: triangles must be (M, 3) indices into {len(v)} vertices, got shape {t.shape}"
            raise ExportError(msg)
        mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(t.astype(np.int32)))
        path = directory / f"{stem}_{int(index):02d}.ply"
        if not o3d.io.write_triangle_mesh(str(path), mesh):
            msg = f"{what}: Open3D could not write {path}; check the directory is writable"
            raise ExportError(msg)
        out.append(path)
    return out


def read_ply_fields(path: str | os.PathLike[str]) -> dict[str, np.ndarray]:
    """Every per-point property of a PLY cloud: ``positions`` (N, 3), ``colors`` (N, 3) if any, and
    each extra scalar property (``label``, ``plant``, ...) as an (N,) array."""
    import open3d as o3d

    pc = o3d.t.io.read_point_cloud(str(path))
    out: dict[str, np.ndarray] = {}
    for key in pc.point:
        arr = pc.point[key].numpy()
        out[key] = arr if key in ("positions", "colors", "normals") else arr.reshape(-1)
    return out


def leaf_mesh(points: np.ndarray, max_edge_m: float = 0.008) -> tuple[np.ndarray, np.ndarray]:
    """A triangle mesh over one leaf's points, for viewing and export.

    The points are projected on their best-fit plane (PCA), triangulated (Delaunay) and triangles
    with an edge longer than ``max_edge_m`` are dropped, which keeps the blade's concave outline (an
    alpha-shape in the leaf plane). Vertices stay the 3D points, so the mesh follows the blade's
    curvature; its triangle areas sum to about the leaf area (Heron's formula, seed 002 §2.2).
    """
    from scipy.spatial import Delaunay, QhullError

    pts = _points(points, "leaf mesh")
    if len(pts) < 3:
        return pts, np.zeros((0, 3), np.int32)
    centred = pts - pts.mean(axis=0)
    _u, _s, vt = np.linalg.svd(centred, full_matrices=False)
    uv = centred @ vt[:2].T
    try:
        tri = Delaunay(uv).simplices
    except QhullError:  # all points on a line: no surface to mesh
        return pts, np.zeros((0, 3), np.int32)
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    longest = np.max([np.linalg.norm(a - b, axis=1), np.linalg.norm(b - c, axis=1), np.linalg.norm(c - a, axis=1)], axis=0)
    return pts, tri[longest <= max_edge_m].astype(np.int32)


def export_plants(session_dir: str | os.PathLike[str], plant_ids: list[str], plants_dir: str | os.PathLike[str],
                  label: str, cloud: str = "organs.ply") -> list[Path]:
    """Per-plant PLY files from a session's organ-labelled cloud (issue 9 deliverable 5).

    ``cloud`` (written by :func:`phenorig.analysis.session.analyze_session`) has x y z, colours, an
    organ ``label`` (0 scene, 1 stem/crown, leaf_index + 1) and, for row sessions, a ``plant``
    index into the session's traits.csv rows. For each plant, into
    ``plants_dir/<plant_id>/<label>/``: ``fused.ply`` (the plant's points), ``organs.ply`` (the
    same with ``label``) and ``leaves/leaf_<index>.ply`` meshes (:func:`leaf_mesh`).
    """
    src = Path(session_dir) / cloud
    if not src.is_file():
        return []
    f = read_ply_fields(src)
    pts, colors = f["positions"], f.get("colors")
    labels = f.get("label")
    which = f.get("plant", np.zeros(len(pts), np.int64))
    written: list[Path] = []
    for i, pid in enumerate(plant_ids):
        m = which == i if len(plant_ids) > 1 else np.ones(len(pts), bool)
        if not m.any():
            continue
        d = Path(plants_dir) / _safe(pid) / _safe(label)
        col = colors[m] if colors is not None else None
        written.append(write_cloud_ply(d / "fused.ply", pts[m], col))
        if labels is not None:
            lab = labels[m].astype(np.int64)
            written.append(write_labelled_ply(d / "organs.ply", pts[m], lab, col))
            meshes = {int(k) - 1: leaf_mesh(pts[m][lab == k]) for k in np.unique(lab) if k >= 2}
            written.extend(write_leaf_meshes(d / "leaves", {k: v for k, v in meshes.items() if len(v[1])}))
    return written


def collect_plant_files(session_dirs: Iterable[tuple[str, str, Path]], plants_dir: str | os.PathLike[str]) -> list[Path]:
    """Gather every session's PLY files per plant: ``plants/<plant_id>/<timestamp>_<session>/<file>.ply``.

    ``session_dirs`` yields ``(plant_id, label, session_out_dir)``; ``label`` orders a plant's
    sessions (the batch passes the UTC timestamp). Files are hard-linked when the file system allows
    it (a campaign's clouds are large) and copied otherwise.
    """
    plants_dir = Path(plants_dir)
    written: list[Path] = []
    for plant_id, label, session_dir in session_dirs:
        for src in sorted(Path(session_dir).rglob("*.ply")):
            dst = plants_dir / _safe(plant_id) / _safe(label) / src.relative_to(session_dir)
            dst.parent.mkdir(parents=True, exist_ok=True)
            if dst.exists():
                dst.unlink()
            try:
                os.link(src, dst)
            except OSError:
                shutil.copy2(src, dst)
            written.append(dst)
    return written


def _safe(name: str) -> str:
    """A file-system-safe version of an id (plant ids come from operators' spreadsheets)."""
    keep = "".join(c if c.isalnum() or c in "-_.+" else "_" for c in str(name)).strip("._")
    return keep or "unnamed"
