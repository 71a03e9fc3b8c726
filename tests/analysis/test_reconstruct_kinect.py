"""Regressions of the Kinect v2 turntable path (sugar beet / maize accuracy stores):

- the flying-pixel filter dropped every pixel with a depth jump to a neighbour, i.e. the whole of
  anything one or two Kinect pixels wide (beet petioles, 2.2 mm per pixel at 0.8 m): the leaves
  came apart from the crown and the background-cluster removal threw 3 of 6 blades away. Only
  mixed returns (depth between both sides of the edge) are flying pixels;
- 2-3 of 36 colored-ICP edges of a sparse Kinect view wandered 10-20 mm off the encoder prior and
  entered the pose graph as certain odometry: Open3D spread their sum over the turn (up to 6 deg of
  drift, maize leaves twice). Disagreeing edges now have to close the loop (a slipped stop or a
  bumped pot does; ICP noise does not), else the prior is kept.
"""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.deproject import CameraModel, DeprojectParams, deproject, flying_pixels
from phenorig.analysis.reconstruct import registration
from phenorig.analysis.reconstruct.pipeline import ReconstructParams
from phenorig.analysis.reconstruct.axis import axis_rotation
from phenorig.analysis.reconstruct.registration import RegistrationParams, loop_residual, register_views

from registration_scenes import fake_icp, turning_views  # tests/analysis/registration_scenes.py


def _cam(w=80, h=60):
    intr = {"width": w, "height": h, "fx": 365.46, "fy": 365.46, "ppx": w / 2, "ppy": h / 2, "model": "none", "coeffs": [0.0] * 5}
    return CameraModel.from_dict({"depth_intrinsics": intr, "color_intrinsics": intr,
                                  "depth_to_color": {"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "translation": [0, 0, 0]},
                                  "depth_scale": 0.001})


def _petiole_frame():
    """Soil at 0.95 m, a 2-pixel-wide petiole at 0.85 m across it, mixed returns on its upper edge."""
    depth = np.full((60, 80), 950, np.uint16)
    depth[30:32, 10:70] = 850
    depth[29, 10:70:3] = 900  # halfway: 50 mm from either side
    return depth


def test_thin_structures_survive_and_mixed_pixels_go():
    depth = _petiole_frame()
    z = depth * 0.001
    old = flying_pixels(z, depth > 0, 0.03, mode="jump")
    new = flying_pixels(z, depth > 0, 0.03)
    assert old[30:32, 10:70].all()  # the old rule took the whole petiole for flying pixels
    assert not new[30:32, 10:70].any() and new[29, 10:70:3].all()
    assert new.sum() == 20  # exactly the mixed returns
    color = np.full((60, 80, 3), 90, np.uint8)
    d = deproject(depth, _cam(), color, DeprojectParams(depth_range_m=(0.5, 1.6)))
    assert np.sum(np.abs(d.points[:, 2] - 0.85) < 1e-9) == 120 and d.counts["edge"] == 20
    assert not np.any(np.abs(d.points[:, 2] - 0.9) < 1e-9)


def test_old_rule_is_still_selectable():
    depth = _petiole_frame()
    d = deproject(depth, _cam(), None, DeprojectParams(depth_range_m=(0.5, 1.6), edge_mode="jump"))
    assert np.sum(np.abs(d.points[:, 2] - 0.85) < 1e-9) == 0
    with pytest.raises(ValueError, match="edge_mode"):
        DeprojectParams(edge_mode="bogus")
    with pytest.raises(ValueError, match="edge_mode"):
        ReconstructParams(edge_mode="bogus")


def _shift(dx, deg):
    T = axis_rotation(np.zeros(3), np.array([0.0, 0.0, 1.0]), deg)
    T[0, 3] += dx
    return T


def test_icp_noise_that_does_not_close_the_loop_keeps_the_prior(monkeypatch):
    views, truth = turning_views()
    wander = {(3, 4): _shift(0.014, 2.0), (8, 9): _shift(-0.012, -3.0)}
    monkeypatch.setattr(registration, "colored_icp", fake_icp(truth, wander))
    poses, edges = register_views(views, truth, RegistrationParams(), closed=True)
    by_pair = {(e.source, e.target): e for e in edges}
    assert not by_pair[(3, 4)].agrees and not by_pair[(8, 9)].agrees
    assert sum(not e.agrees for e in edges) == 2  # few enough for the disagreement-fraction test
    assert loop_residual(edges, truth, np.asarray(views[0].points)) > 0.008
    assert "loop does not close" in by_pair[(3, 4)].reason
    for a, b in zip(poses, truth, strict=True):
        assert np.allclose(a, b)
    # without the loop test the graph spreads the two errors over the turn (the Kinect drift)
    drift, _ = register_views(views, truth, RegistrationParams(max_loop_residual_m=1.0), closed=True)
    pts = np.asarray(views[6].points)
    moved = [registration.rms_displacement(truth[i], drift[i], pts) for i in range(12)]
    assert max(moved) > 0.003


def test_a_slipped_stop_still_closes_the_loop_and_is_corrected(monkeypatch):
    views, truth = turning_views(seed=1)
    prior = [T.copy() for T in truth]
    prior[5] = _shift(0.015, 0.0) @ prior[5]  # the pot sat 15 mm off at stop 5: its prior pose is wrong
    monkeypatch.setattr(registration, "colored_icp", fake_icp(truth, {}))
    poses, edges = register_views(views, prior, RegistrationParams(), closed=True)
    by_pair = {(e.source, e.target): e for e in edges}
    assert not by_pair[(4, 5)].agrees and not by_pair[(5, 6)].agrees
    assert loop_residual(edges, prior, np.asarray(views[0].points)) < 1e-6
    pts = np.asarray(views[5].points)
    rel = np.linalg.inv(poses[0]) @ poses[5]
    assert registration.rms_displacement(np.linalg.inv(truth[0]) @ truth[5], rel, pts) < 0.002
