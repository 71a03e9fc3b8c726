"""The plate's ChArUco board is detectable by OpenCV and gives back the true camera pose."""

from __future__ import annotations

import cv2
import numpy as np

from phenorig.sim.scene import board2turntable, charuco_board
from phenorig.sim.sensors.base import color_pose
from phenorig.sim.spec import parse_spec
from phenorig.sim.writers import simulate_turntable


def test_charuco_pose_from_a_rendered_view_matches_truth():
    spec = parse_spec({"rig": {"kind": "turntable", "views": 4, "resolution": [848, 480], "tilt_deg": 35, "seed": 3},
                       "plants": [{"id": "A1", "leaves": 4}]})
    sim = simulate_turntable(spec, 0)
    pose = sim.plan.cam2turntable(1)
    frame = sim.sensor.capture(sim.scene, pose, np.random.default_rng(0))
    board = charuco_board(sim.plate)
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board).detectBoard(cv2.cvtColor(frame.color, cv2.COLOR_RGB2GRAY))
    assert ids is not None and len(ids) >= 8
    obj, img = board.matchImagePoints(corners, ids)
    cal = sim.sensor.calibration
    ok, rvec, tvec = cv2.solvePnP(obj, img, cal.color.matrix, np.zeros(5))
    assert ok
    true = np.linalg.inv(color_pose(cal, pose)) @ board2turntable(sim.plate)
    assert np.linalg.norm(tvec.ravel() - true[:3, 3]) < 0.005
    r_err = cv2.Rodrigues(cv2.Rodrigues(rvec)[0] @ true[:3, :3].T)[0]
    assert np.degrees(np.linalg.norm(r_err)) < 0.5
