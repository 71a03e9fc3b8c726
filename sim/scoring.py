"""Scoring a reconstruction against the simulator's ground truth (benchmarks and tests only).

The analysis never reads ``sim_truth``; the scorers do: a fused cloud in the analysis' plant frame
is mapped into the simulator's plant frame through the *true* pose of one view it used, then its
distance to the noise-free plant mesh (stem + leaf faces of ``truth.ply``) is measured -- no fitting,
so a misregistration or a wrong axis shows up in full.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from phenorig.store import SessionReader


def truth_scene(plant_dir: str | Path) -> Any:
    """Open3D raycasting scene of the plant organs (labels > 0) of ``plant_dir/truth.ply``."""
    import open3d as o3d

    from phenorig.sim.writers import read_ply_labels

    v, tri, _, lab = read_ply_labels(Path(plant_dir) / "truth.ply")
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(v), o3d.utility.Vector3iVector(tri[lab > 0]))
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(mesh))
    return scene


def analysis_to_sim(store: str | Path, frame_index: int, pose0: np.ndarray, plant_id: str | None = None) -> np.ndarray:
    """4x4: the analysis' plant frame -> the simulator's plant frame, through the true pose of camera
    frame ``frame_index`` whose estimated colour-camera pose is ``pose0``. A row session holds many
    plants: ``plant_id`` names the one whose frame is wanted (default the first)."""
    r = SessionReader(store)
    cam = r.stream(f"cameras/{r.cameras()[0]}")
    st, cal = cam.attrs["sim_truth"], cam.attrs["calibration"]
    d2c = np.eye(4)
    d2c[:3, :3] = np.reshape(cal["depth_to_color"]["rotation"], (3, 3))
    d2c[:3, 3] = cal["depth_to_color"]["translation"]
    if "cam2row" in st:
        plants = st["plant2row"]
        plant2world = np.asarray(plants[plant_id] if plant_id is not None else next(iter(plants.values())))
        cam2world = np.asarray(st["cam2row"][frame_index])
    else:
        plant2world, cam2world = np.asarray(st["plant2turntable"]), np.asarray(st["cam2turntable"][frame_index])
    return np.linalg.inv(plant2world) @ cam2world @ np.linalg.inv(d2c) @ np.linalg.inv(pose0)


def distances_mm(points: np.ndarray, T: np.ndarray, scene: Any) -> np.ndarray:
    """Distance (mm) of each point, mapped by ``T``, to the truth scene."""
    import open3d as o3d

    p = np.asarray(points) @ T[:3, :3].T + T[:3, 3]
    return scene.compute_distance(o3d.core.Tensor(p.astype(np.float32))).numpy() * 1e3


def score(points: np.ndarray, T: np.ndarray, scene: Any) -> dict[str, float]:
    """Median and 90th percentile point-to-surface distance (mm) and the point count."""
    d = distances_mm(points, T, scene)
    return {"median_mm": float(np.median(d)), "p90_mm": float(np.quantile(d, 0.9)), "points": int(len(d))}
