"""Reading point clouds and meshes from other scanners (ISSUE 7 deliverable 1).

Formats: PLY, PCD (Open3D readers), OBJ and PLY meshes (sampled on the surface), and XYZ / TXT / CSV
text with any delimiter, an optional header and extra columns (intensity, normals, labels...).
Every file ends up in the same shape as a reconstructed session: metres, z up (the stem / pot
direction), the soil or lowest point at z = 0. Units are taken from the caller or inferred from the
cloud's size and point spacing; the up axis is taken from the caller or detected: the normal of
the dominant plane (soil, bench, plate), else the principal axis of an elongated plant, its sign
chosen so the plant stands on the narrow (stem) end. Non-finite and duplicate points are dropped
and counted in the :class:`CloudReport` (ISSUE 7 "Bad input").
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import open3d as o3d

from phenorig.analysis.errors import CloudFileError
from phenorig.analysis.filters.plane import rodrigues_rotation

UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001}
TEXT_SUFFIXES = (".xyz", ".txt", ".csv", ".pts", ".asc")
MESH_SUFFIXES = (".obj", ".stl", ".off", ".gltf", ".glb")
CLOUD_SUFFIXES = (".ply", ".pcd")
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class CloudReport:
    """What reading one file did: counts per cleaning step, units and up axis (given or inferred)."""

    path: str
    format: str
    n_read: int
    n_nonfinite: int
    n_duplicates: int
    n_kept: int
    units: str
    units_inferred: bool
    up_axis: tuple[float, float, float]
    up_axis_detected: bool
    up_axis_method: str
    columns: tuple[str, ...]
    from_mesh: bool

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["up_axis"] = list(self.up_axis)
        d["columns"] = list(self.columns)
        return d


@dataclass
class LoadedCloud:
    """A cloud in metres, z up, ground (or lowest point) at z = 0, plus how it got there.

    ``file2plant`` is the 4x4 transform from the file's coordinates, scaled to metres, to the cloud.
    """

    cloud: o3d.geometry.PointCloud
    report: CloudReport
    file2plant: np.ndarray


# -- text files --------------------------------------------------------------------------------

_NUM = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^nan$|^[-+]?inf$", re.IGNORECASE)


def _split(line: str, delim: str | None) -> list[str]:
    return line.split() if delim is None else [t.strip() for t in line.split(delim)]


def _read_text(path: Path) -> tuple[np.ndarray, np.ndarray | None, tuple[str, ...]]:
    """XYZ (and RGB when present) from a delimited text file; returns xyz, rgb in [0, 1] or None, columns."""
    lines = [ln.strip() for ln in path.read_text(encoding="utf-8", errors="replace").splitlines()]
    lines = [ln for ln in lines if ln and not ln.startswith(("#", "//", "%"))]
    if not lines:
        msg = f"{path}: no data lines; expected rows of 'x y z [r g b ...]'"
        raise CloudFileError(msg)
    sample = lines[:20]
    delim: str | None = None
    for cand in (",", ";", "\t"):
        if all(cand in ln for ln in sample[1:] or sample):
            delim = cand
            break
    first = _split(lines[0], delim)
    header: list[str] | None = None
    if not all(_NUM.match(t) for t in first):
        header = [t.strip().strip('"').lower() for t in first]
        lines = lines[1:]
    # a single leading count line (PTS format)
    if lines and len(_split(lines[0], delim)) == 1 and len(lines) > 1 and len(_split(lines[1], delim)) >= 3:
        lines = lines[1:]
    rows: list[list[float]] = []
    width = None
    for ln in lines:
        toks = _split(ln, delim)
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            continue  # a stray non-numeric row is garbage: skipped (counted as non-finite below)
        if width is None:
            width = len(vals)
        if len(vals) != width:
            vals = (vals + [np.nan] * width)[:width]
        rows.append(vals)
    if not rows or (width or 0) < 3:
        msg = f"{path}: fewer than 3 numeric columns; expected 'x y z [r g b ...]'"
        raise CloudFileError(msg)
    data = np.asarray(rows, dtype=np.float64)
    n_garbage = len(lines) - len(rows)
    if n_garbage:
        data = np.vstack([data, np.full((n_garbage, data.shape[1]), np.nan)])
    names = header if header is not None and len(header) == data.shape[1] else [f"c{i}" for i in range(data.shape[1])]

    def find(*cands: str) -> int | None:
        for c in cands:
            if c in names:
                return names.index(c)
        return None

    ix, iy, iz = find("x", "//x", "px"), find("y", "py"), find("z", "pz")
    xyz_idx = [ix, iy, iz] if None not in (ix, iy, iz) else [0, 1, 2]
    ir, ig, ib = find("r", "red"), find("g", "green"), find("b", "blue")
    rgb = None
    if None not in (ir, ig, ib):
        rgb = data[:, [ir, ig, ib]]
    elif header is None and data.shape[1] >= 6:
        cand = data[:, 3:6]
        finite = cand[np.all(np.isfinite(cand), axis=1)]
        if finite.size and finite.min() >= 0 and finite.max() <= 255:
            rgb = cand
    if rgb is not None:
        finite = rgb[np.all(np.isfinite(rgb), axis=1)]
        rgb = rgb / 255.0 if finite.size and finite.max() > 1.0 else rgb
        rgb = np.clip(np.nan_to_num(rgb), 0.0, 1.0)
    return data[:, xyz_idx], rgb, tuple(names)


# -- units and up axis ---------------------------------------------------------------------------


def infer_units(xyz: np.ndarray) -> str:
    """'m', 'cm' or 'mm': the unit under which the cloud looks most like a plant scene.

    Score = |log10(extent / 0.5 m)| + |log10(spacing / 2 mm)|: a potted plant or a row section is
    decimetres across and scanners / RGB-D cameras sample it every few millimetres.
    """
    if len(xyz) < 2:
        return "m"
    extent = float(np.max(xyz.max(axis=0) - xyz.min(axis=0)))
    from scipy.spatial import cKDTree

    sub = xyz[np.random.default_rng(0).choice(len(xyz), min(len(xyz), 5000), replace=False)]
    d, _ = cKDTree(xyz).query(sub, k=2)
    spacing = float(np.median(d[:, 1])) or extent / max(len(xyz), 1)
    if extent <= 0 or spacing <= 0:
        return "m"

    def score(s: float) -> float:
        return abs(np.log10(s * extent / 0.5)) + abs(np.log10(s * spacing / 0.002))

    return min(UNITS, key=lambda u: score(UNITS[u]))


def parse_up_axis(up: str | np.ndarray | tuple[float, float, float]) -> np.ndarray:
    """'z', '+y', '-x' or a 3-vector -> unit vector. Raises CloudFileError for anything else."""
    if isinstance(up, str):
        s = up.strip().lower()
        sign = -1.0 if s.startswith("-") else 1.0
        s = s.lstrip("+-")
        if s not in _AXES:
            msg = f"up axis {up!r} is not one of x, y, z, -x, -y, -z (or a 3-vector)"
            raise CloudFileError(msg)
        return sign * np.array(_AXES[s])
    v = np.asarray(up, dtype=float).ravel()
    if v.shape != (3,) or not np.all(np.isfinite(v)) or np.linalg.norm(v) == 0:
        msg = f"up axis {up!r} is not a non-zero 3-vector"
        raise CloudFileError(msg)
    return v / np.linalg.norm(v)


def detect_up_axis(xyz: np.ndarray, plane_threshold: float = 0.005, min_plane_fraction: float = 0.08) -> tuple[np.ndarray, str]:
    """The stem / pot direction of a cloud in metres, and how it was found ('plane' or 'pca').

    1. The dominant RANSAC plane (>= ``min_plane_fraction`` of the points, with >= 90 % of the
       off-plane points on one side) is the soil, bench or plate: its normal, towards them, is up.
    2. Otherwise the principal axis of the points; of its two ends the one whose slice is narrower
       (a stem rather than a canopy) is the bottom.
    A result within 10 deg of a coordinate axis is snapped to it (files are usually axis-aligned).
    """
    pts = xyz[np.random.default_rng(0).choice(len(xyz), min(len(xyz), 60000), replace=False)]
    up: np.ndarray | None = None
    method = "pca"
    if len(pts) >= 100:
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        o3d.utility.random.seed(0)
        model, inl = pc.segment_plane(plane_threshold, 3, 500)
        if len(inl) >= min_plane_fraction * len(pts):
            n = np.asarray(model[:3], float)
            n /= np.linalg.norm(n)
            dist = pts @ n + model[3] / np.linalg.norm(model[:3])
            off = np.abs(dist) > 3 * plane_threshold
            above = int((dist[off] > 0).sum())
            below = int(off.sum()) - above
            # soil / bench / plate: nearly everything off the plane stands on one side of it
            if off.sum() > 0.05 * len(pts) and max(above, below) >= 0.9 * off.sum():
                up = n if above >= below else -n
                method = "plane"
    if up is None:
        c = pts - pts.mean(axis=0)
        _, _, vt = np.linalg.svd(c[:: max(1, len(c) // 20000)], full_matrices=False)
        axis = vt[0]
        h = c @ axis
        radial = np.linalg.norm(c - np.outer(h, axis), axis=1)
        lo, hi = np.quantile(h, [0.15, 0.85])
        up = axis if np.median(radial[h <= lo]) <= np.median(radial[h >= hi]) else -axis
    for v in np.eye(3):
        for s in (1.0, -1.0):
            if np.degrees(np.arccos(np.clip(up @ (s * v), -1, 1))) < 10.0:
                return s * v, method
    return up / np.linalg.norm(up), method


# -- the reader ----------------------------------------------------------------------------------


def _read_geometry(path: Path, mesh_points: int) -> tuple[np.ndarray, np.ndarray | None, str, bool]:
    suffix = path.suffix.lower()
    if suffix in MESH_SUFFIXES or suffix == ".ply":
        mesh = o3d.io.read_triangle_mesh(str(path))
        if len(mesh.triangles) > 0:
            o3d.utility.random.seed(0)
            pc = mesh.sample_points_uniformly(number_of_points=mesh_points)
            colors = np.asarray(pc.colors) if pc.has_colors() else None
            return np.asarray(pc.points), colors, suffix.lstrip(".") + "-mesh", True
        if suffix != ".ply":
            msg = f"{path}: mesh has no triangles (or could not be parsed); check the file"
            raise CloudFileError(msg)
    pc = o3d.io.read_point_cloud(str(path), remove_nan_points=False, remove_infinite_points=False)
    return np.asarray(pc.points), (np.asarray(pc.colors) if pc.has_colors() else None), suffix.lstrip("."), False


def read_cloud(
    path: str | Path,
    units: str | None = None,
    up_axis: str | np.ndarray | None = None,
    mesh_points: int = 200_000,
) -> LoadedCloud:
    """Read a cloud or mesh file into metres, z up, ground at z = 0 (see module doc).

    ``units`` is 'm', 'cm' or 'mm' (None: inferred); ``up_axis`` is 'x'/'-y'/... or a vector in
    the file's frame (None: detected). Meshes are sampled with ``mesh_points`` surface points.
    Raises CloudFileError for a missing, unreadable, unsupported or empty file or bad arguments.
    """
    path = Path(path)
    if not path.is_file():
        msg = f"{path}: no such file; give a PLY, PCD, OBJ or XYZ/TXT/CSV file"
        raise CloudFileError(msg)
    suffix = path.suffix.lower()
    if units is not None and units not in UNITS:
        msg = f"units {units!r} is not one of {', '.join(UNITS)}"
        raise CloudFileError(msg)
    if suffix in TEXT_SUFFIXES:
        xyz, rgb, columns = _read_text(path)
        fmt, from_mesh = suffix.lstrip("."), False
    elif suffix in CLOUD_SUFFIXES or suffix in MESH_SUFFIXES:
        xyz, rgb, fmt, from_mesh = _read_geometry(path, mesh_points)
        columns = ("x", "y", "z") + (("r", "g", "b") if rgb is not None else ())
    else:
        msg = f"{path}: unsupported file type {suffix!r}; supported: {', '.join(CLOUD_SUFFIXES + MESH_SUFFIXES + TEXT_SUFFIXES)}"
        raise CloudFileError(msg)
    n_read = len(xyz)
    finite = np.all(np.isfinite(xyz), axis=1)
    xyz = xyz[finite]
    rgb = rgb[finite] if rgb is not None else None
    _, first = np.unique(xyz, axis=0, return_index=True)
    first = np.sort(first)
    n_dup = len(xyz) - len(first)
    xyz = xyz[first]
    rgb = rgb[first] if rgb is not None else None
    if len(xyz) < 3:
        msg = f"{path}: only {len(xyz)} valid points after dropping {n_read - len(xyz)} non-finite/duplicate ones"
        raise CloudFileError(msg)
    inferred = units is None
    unit = infer_units(xyz) if units is None else units
    xyz = xyz * UNITS[unit]
    detected = up_axis is None
    if up_axis is None:
        up, method = detect_up_axis(xyz)
    else:
        up, method = parse_up_axis(up_axis), "given"
    T = np.eye(4)
    T[:3, :3] = rodrigues_rotation(up)  # seed 002 eq. 5: up -> +z
    z = xyz @ T[:3, :3].T
    ground = float(np.quantile(z[:, 2], 0.01)) if method == "plane" else float(z[:, 2].min())
    T[2, 3] = -ground
    z[:, 2] -= ground
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(z))
    if rgb is not None:
        cloud.colors = o3d.utility.Vector3dVector(np.clip(rgb, 0, 1))
    report = CloudReport(
        path=str(path),
        format=fmt,
        n_read=n_read,
        n_nonfinite=int((~finite).sum()),
        n_duplicates=int(n_dup),
        n_kept=len(z),
        units=unit,
        units_inferred=inferred,
        up_axis=tuple(float(v) for v in up),  # type: ignore[arg-type]
        up_axis_detected=detected,
        up_axis_method=method,
        columns=tuple(columns),
        from_mesh=from_mesh,
    )
    return LoadedCloud(cloud=cloud, report=report, file2plant=T)
