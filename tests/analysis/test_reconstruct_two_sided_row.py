"""A row scanned there and back (seed 004 §2.2: both sides of the row) fuses into one cloud.

The platform drives out with its side camera at +y, spins on the spot past the row's end (the
VN-100's yaw runs through +-180 deg) and drives back with the camera at -y. The total station and
the IMU put both passes in one frame, so the plant's two sides must land on the truth mesh together:
a heading or lever-arm error across the turn would shift the second pass by centimetres.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from phenorig.analysis.reconstruct.pipeline import reconstruct_session
from phenorig.sim.scoring import analysis_to_sim, score, truth_scene
from phenorig.sim.spec import parse_spec
from phenorig.sim.writers import read_ply_labels, write_session_store
from phenorig.store import SessionReader

RIG = {"kind": "row", "sensor": "kinect_v2", "height_m": 0.94, "tilt_deg": 45, "distance_m": 0.6, "passes": 2,
       "fps": 3, "speed_m_s": 0.5, "seed": 21}


@pytest.fixture(scope="module")
def fused(tmp_path_factory):
    out = tmp_path_factory.mktemp("two_sided") / "sim"
    store = write_session_store(parse_spec({"rig": RIG, "plants": [{"id": "T1", "leaves": 5}]}), out)[0]
    return out, store, reconstruct_session(store)


def test_both_passes_are_used_and_land_on_the_truth_mesh(fused):
    out, store, res = fused
    rep = res.report
    st = SessionReader(store).stream("cameras/kinect_v2").attrs["sim_truth"]
    used = [rep["views"][k]["frame_index"] for k in rep["views_used"]]
    side = np.array([np.asarray(st["cam2row"][f])[1, 3] for f in used])
    assert (side > 0.5).sum() >= 5 and (side < -0.5).sum() >= 5, side  # views from both sides of the row
    fi = rep["views"][rep["views_used"][0]]["frame_index"]
    T = analysis_to_sim(store, fi, res.view_poses[0], "T1")
    s = score(np.asarray(res.cloud.points), T, truth_scene(out / "T1"))
    # measured at 4 fps: median 3.4 mm, p90 7.0 mm (the Kinect's noise at ~1.1 m, 45 deg)
    assert s["points"] > 5000 and s["median_mm"] <= 4.5 and s["p90_mm"] <= 9.0, s


def test_the_plant_is_covered_on_both_sides(fused):
    """Of the plant's organ surface on each side of the row (row frame y), most is within 4 mm of
    the fused cloud: the far side comes from the return pass."""
    out, store, res = fused
    rep = res.report
    fi = rep["views"][rep["views_used"][0]]["frame_index"]
    T = analysis_to_sim(store, fi, res.view_poses[0], "T1")
    v, tri, _, lab = read_ply_labels(out / "T1" / "truth.ply")
    centres = v[tri[lab > 0]].mean(axis=1)
    pts = np.asarray(res.cloud.points) @ T[:3, :3].T + T[:3, 3]
    d, _ = cKDTree(pts).query(centres)
    p2r = np.asarray(SessionReader(store).stream("cameras/kinect_v2").attrs["sim_truth"]["plant2row"]["T1"])
    y = centres @ p2r[1, :3]  # across the row, from the plant's own position
    cover = {name: float(np.mean(d[m] < 0.004)) for name, m in (("+y", y > 0.01), ("-y", y < -0.01)) if m.sum() > 200}
    assert set(cover) == {"+y", "-y"}
    assert min(cover.values()) >= 0.5, cover  # measured 0.56 / 0.71 (3 fps; 0.77 / 0.93 at 4 fps)
