"""Sensor-specific depth-edge handling in deprojection (issue 8: systematic area / extent biases).

- Kinect v2 (time of flight): a mixed pixel at a leaf margin whose ray hits the leaf (by the colour
  camera; without colour: its depth lies in the front half of the jump) is a leaf sample; mode
  "snap" keeps it on its ray at the leaf's depth instead of dropping it (dropping took the outermost
  pixel of every margin and ~10 % off leaf widths);
- D435i (stereo): the matching window drags the foreground's depth one pixel past its right edges
  (on the left the occlusion band swallows it); ``stereo_erode_px`` removes that pixel and leaves
  the true margins, the left one beside the occlusion band, and the top / bottom edges.
"""

from __future__ import annotations

from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest

from phenorig.analysis.deproject import (
    CameraModel,
    DeprojectParams,
    colour_foreground,
    deproject,
    flying_pixels,
    snap_mixed_pixels,
    stereo_fattening,
)
from phenorig.analysis.reconstruct.pipeline import EDGE_JUMP_REL, ReconstructParams, deproject_params, sensor_kind


def _cam(w=80, h=60, scale=0.001):
    intr = {"width": w, "height": h, "fx": 365.46, "fy": 365.46, "ppx": w / 2, "ppy": h / 2, "model": "none", "coeffs": [0.0] * 5}
    return CameraModel.from_dict({"depth_intrinsics": intr, "color_intrinsics": intr,
                                  "depth_to_color": {"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "translation": [0, 0, 0]},
                                  "depth_scale": scale})


def _leaf_with_mixed_margin():
    """A 20x30 px leaf at 0.80 m on soil at 1.10 m; its outermost ring is mixed: the left column
    near the leaf (0.85 m, front half), the right column near the soil (1.05 m, rear half)."""
    depth = np.full((60, 80), 1100, np.uint16)
    depth[20:40, 25:55] = 800
    depth[21:39, 25] = 850
    depth[21:39, 54] = 1050
    return depth


def test_snap_keeps_front_half_mixed_pixels_at_the_foreground_depth():
    depth = _leaf_with_mixed_margin()
    z = depth * 0.001
    drop, zs = snap_mixed_pixels(z, depth > 0, 0.03, 0.01)
    mixed = flying_pixels(z, depth > 0, 0.03)
    assert mixed[21:39, 25].all() and mixed[21:39, 54].all()
    assert not drop[21:39, 25].any() and np.allclose(zs[21:39, 25], 0.8)  # leaf side: snapped, kept
    assert drop[21:39, 54].all()  # soil side: dropped as before
    assert np.array_equal(zs[~mixed], z[~mixed])  # nothing else moves
    d_snap = deproject(depth, _cam(), None, DeprojectParams(depth_range_m=(0.5, 1.6), edge_mode="snap"))
    d_mixed = deproject(depth, _cam(), None, DeprojectParams(depth_range_m=(0.5, 1.6), edge_mode="mixed"))
    on_leaf = lambda d: int(np.sum(np.abs(d.points[:, 2] - 0.8) < 1e-9))  # noqa: E731
    assert on_leaf(d_snap) == on_leaf(d_mixed) + 18 and d_snap.counts["edge_snapped"] == 18
    assert d_snap.counts["edge"] == d_mixed.counts["edge"] - 18
    assert not np.any(np.abs(d_snap.points[:, 2] - 0.85) < 1e-6)  # no point left between the surfaces


def test_mixed_returns_of_a_small_jump_are_dropped_by_default():
    """A seedling's lowest leaf 50 mm in front of the ground at 1.2 m: a mixed return on its margin
    22 mm behind the leaf jumps 28 mm to the ground beside it, 2.3 % of its depth, and lies beyond the
    1 % tolerance of both surfaces. The former 3 % jump threshold let such returns through; on the
    two-sided row they fused into a false leaf 16 mm off R301_6's first leaf."""
    depth = np.full((60, 80), 1250, np.uint16)
    depth[20:40, 25:55] = 1200
    depth[21:39, 54] = 1222  # the right margin: mixed
    z = depth * 0.001
    kinect = SimpleNamespace(info={"camera_info": {"model": "Microsoft Kinect v2"}}, camera="kinect_v2", model=_cam(), angles_deg=None)
    params = replace(deproject_params(ReconstructParams(), kinect), depth_range_m=(0.5, 1.6), edge_mode="mixed")
    assert params.edge_jump_rel == EDGE_JUMP_REL["tof"] == 0.02
    assert flying_pixels(z, depth > 0, params.edge_jump_rel, params.flying_tolerance_rel)[21:39, 54].all()
    assert not flying_pixels(z, depth > 0, 0.03, params.flying_tolerance_rel)[21:39, 54].any()
    d = deproject(depth, _cam(), None, params)
    assert not np.any(np.abs(d.points[:, 2] - 1.222) < 1e-6)  # no point left between the surfaces
    assert np.sum(np.abs(d.points[:, 2] - 1.2) < 1e-9) == 20 * 30 - 18  # the leaf itself is whole
    d435 = SimpleNamespace(info={"camera_info": {"model": "Intel RealSense D435I"}}, camera="d435i", model=_cam(), angles_deg=None)
    assert deproject_params(ReconstructParams(), d435).edge_jump_rel == 0.03  # stereo depth has no mixed returns
    assert deproject_params(ReconstructParams(edge_jump_rel=None), kinect).edge_jump_rel is None
    with pytest.raises(ValueError, match="edge_jump_rel"):
        ReconstructParams(edge_jump_rel="tof")


def _fattened_leaf():
    """D435i-like frame (depth in the left imager, right imager at +x): a leaf at 0.75 m (columns
    30-49) on soil at 1.0 m. Left of it the soil is hidden from the right imager (an invalid
    occlusion band, columns 24-29, swallowing the fattening there); on its right the foreground depth
    is dragged one pixel past the margin (column 50) and the jump beyond is invalid (column 51), as
    block matching does along the rows; the top and bottom edges are not fattened."""
    depth = np.full((60, 80), 10000, np.uint16)  # 0.1 mm units
    depth[20:40, 30:51] = 7500
    depth[20:40, 24:30] = 0
    depth[20:40, 51] = 0
    return depth


def test_stereo_fattening_removes_the_spread_pixel_only():
    depth = _fattened_leaf()
    z = depth * 1e-4
    fat = stereo_fattening(z, depth > 0, 1, 0.03)
    assert fat[20:40, 50].all()
    assert not fat[20:40, 30:50].any()  # the true margins (left one beside the occlusion band) stay
    assert not fat[:, :24].any() and not fat[:, 52:].any()  # the soil is the far side: never eroded
    hole = np.full((9, 9), 0.75)
    hole[4, 4] = 0.0  # a dropout inside one surface erodes nothing
    assert not stereo_fattening(hole, hole > 0, 1, 0.03).any()
    cam = _cam(scale=1e-4)
    d0 = deproject(depth, cam, None, DeprojectParams(depth_range_m=(0.2, 1.6)))
    d1 = deproject(depth, cam, None, DeprojectParams(depth_range_m=(0.2, 1.6), stereo_erode_px=1))
    leaf = lambda d: d.points[np.abs(d.points[:, 2] - 0.75) < 1e-9]  # noqa: E731
    assert leaf(d0)[:, 0].min() == leaf(d1)[:, 0].min()
    assert leaf(d0)[:, 0].max() - leaf(d1)[:, 0].max() == pytest.approx(0.75 / 365.46, rel=1e-6)  # the spread pixel
    assert d1.counts["stereo_fattening"] == 20
    with pytest.raises(ValueError, match="stereo_erode_px"):
        DeprojectParams(stereo_erode_px=-1)


def test_edge_handling_follows_the_sensor():
    kinect = SimpleNamespace(info={"camera_info": {"model": "Microsoft Kinect v2"}}, camera="kinect_v2",
                             model=_cam(512, 424), angles_deg=None)
    d435 = SimpleNamespace(info={"camera_info": {"model": "Intel RealSense D435I"}}, camera="d435i", model=_cam(640, 480), angles_deg=None)
    other = SimpleNamespace(info={}, camera="cam0", model=_cam(), angles_deg=None)
    assert [sensor_kind(s) for s in (kinect, d435, other)] == ["tof", "stereo", "unknown"]
    p = ReconstructParams()
    assert (deproject_params(p, kinect).edge_mode, deproject_params(p, kinect).stereo_erode_px) == ("snap", 0)
    assert (deproject_params(p, d435).edge_mode, deproject_params(p, d435).stereo_erode_px) == ("mixed", 1)
    assert (deproject_params(p, other).edge_mode, deproject_params(p, other).stereo_erode_px) == ("mixed", 0)
    forced = ReconstructParams(edge_mode="mixed", stereo_erode_px=0)
    assert (deproject_params(forced, kinect).edge_mode, deproject_params(forced, d435).stereo_erode_px) == ("mixed", 0)


def test_colour_camera_decides_which_mixed_pixels_are_leaf():
    """The mixed depth alone cannot tell a mostly-leaf pixel from a mostly-soil one when the mix is
    not proportional to coverage; the colour camera (here registered 1:1) sees whether the ray hits
    the leaf: column 25 is leaf-coloured although its depth is near the soil, column 54 soil-coloured
    although its depth is near the leaf."""
    depth = np.full((60, 80), 1100, np.uint16)
    depth[20:40, 25:55] = 800
    depth[21:39, 25] = 1050
    depth[21:39, 54] = 850
    color = np.zeros((60, 80, 3), np.uint8)
    color[:] = (120, 90, 60)  # soil
    color[20:40, 25:54] = (40, 160, 40)  # the leaf, column 54 outside it
    z = depth * 0.001
    mixed = flying_pixels(z, depth > 0, 0.03)
    fg = colour_foreground(z, depth > 0, mixed, _cam(), color)
    assert fg[21:39, 25].all() and not fg[21:39, 54].any()
    d = deproject(depth, _cam(), color, DeprojectParams(depth_range_m=(0.5, 1.6), edge_mode="snap"))
    leaf = d.points[np.abs(d.points[:, 2] - 0.8) < 1e-9]
    assert d.counts["edge_snapped"] == 18
    u = leaf[:, 0] / leaf[:, 2] * 365.46 + 40  # back to pixel columns
    v = leaf[:, 1] / leaf[:, 2] * 365.46 + 30
    inner = (v > 20.5) & (v < 38.5)  # the rows with mixed margins
    assert np.isclose(u[inner].min(), 25) and np.isclose(u[inner].max(), 53)  # the leaf spans its true columns
    assert not np.any(np.abs(d.points[:, 2] - 0.85) < 1e-6) and not np.any(np.abs(d.points[:, 2] - 1.05) < 1e-6)


def test_points_the_colour_camera_cannot_see_are_dropped_where_colour_decides():
    """The colour camera sits 5 cm to the side (Kinect v2 class): the soil just right of a leaf, as
    the depth camera sees it, is behind the leaf for the colour camera and would take the leaf's
    green (the parallax between 0.8 m and 1.1 m is fx * 0.05 * (1/0.8 - 1/1.1) = 6.2 px)."""
    fx, b = 365.46, 0.05
    intr = {"width": 80, "height": 60, "fx": fx, "fy": fx, "ppx": 40, "ppy": 30, "model": "none", "coeffs": [0.0] * 5}
    cam = CameraModel.from_dict({"depth_intrinsics": intr, "color_intrinsics": intr,
                                 "depth_to_color": {"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "translation": [b, 0, 0]},
                                 "depth_scale": 0.001})
    depth = np.full((60, 80), 1100, np.uint16)
    depth[20:40, 25:55] = 800
    color = np.zeros((60, 80, 3), np.uint8)
    color[:] = (120, 90, 60)
    shift = fx * b / 0.8  # the leaf in the colour image
    color[20:40, int(np.ceil(25 + shift)):int(np.ceil(55 + shift))] = (40, 160, 40)
    base = DeprojectParams(depth_range_m=(0.5, 1.6), edge_jump_rel=None)
    keep = deproject(depth, cam, color, base)
    drop = deproject(depth, cam, color, DeprojectParams(depth_range_m=(0.5, 1.6), edge_jump_rel=None, color_occluded="drop"))
    flag = deproject(depth, cam, color, DeprojectParams(depth_range_m=(0.5, 1.6), edge_jump_rel=None, color_occluded="flag"))
    soil_keep = keep.points[:, 2] > 1.0
    green_soil = soil_keep & (keep.colors[:, 1] > 0.5)
    assert 100 <= green_soil.sum() <= 140  # ~6 columns x 20 rows of soil painted with the leaf
    # all of them, and at most one more column (the depth buffer's cells are 2 colour pixels wide)
    assert green_soil.sum() <= drop.counts["color_occluded"] <= green_soil.sum() + 20
    assert not np.any((drop.points[:, 2] > 1.0) & (drop.colors[:, 1] > 0.5))  # no green soil left
    assert np.sum(drop.points[:, 2] < 0.9) == np.sum(keep.points[:, 2] < 0.9) == 600  # every leaf point kept
    assert keep.counts["color_occluded"] == 0 and keep.occluded is None
    assert len(flag.points) == len(keep.points) and flag.occluded.sum() == drop.counts["color_occluded"]
    assert np.all(flag.points[flag.occluded, 2] > 1.0)  # only soil is flagged


def test_colour_occluded_points_are_flagged_on_rows_seen_by_a_wide_baseline_camera():
    def cam(baseline):
        intr = {"width": 80, "height": 60, "fx": 365.46, "fy": 365.46, "ppx": 40, "ppy": 30, "model": "none", "coeffs": [0.0] * 5}
        return CameraModel.from_dict({"depth_intrinsics": intr, "color_intrinsics": intr, "depth_scale": 0.001,
                                      "depth_to_color": {"rotation": [1, 0, 0, 0, 1, 0, 0, 0, 1], "translation": [-baseline, 0, 0]}})

    sess = SimpleNamespace(info={"camera_info": {"model": "Kinect v2"}}, camera="kinect_v2", angles_deg=None,
                           model=cam(0.052), session_id="x")
    params = ReconstructParams(stride=1)
    assert deproject_params(params, sess).color_occluded == "flag"  # a row: the colour filter decides what is plant
    sess.model = cam(0.015)  # a D435i's colour camera: its parallax band is under a pixel
    assert deproject_params(params, sess).color_occluded == "keep"
    sess.model = cam(0.052)
    sess.angles_deg = np.zeros(3)
    assert deproject_params(params, sess).color_occluded == "keep"
    assert deproject_params(ReconstructParams(stride=1, color_occlusion="drop"), sess).color_occluded == "drop"
    with pytest.raises(ValueError, match="color_occlusion"):
        ReconstructParams(color_occlusion="maybe")


def test_colour_occluded_points_near_the_plant_are_restored_after_the_colour_filter():
    """Row clouds: the colour-occluded points skip the colour filter; those above 2 cm (no soil
    there) and lower ones next to a plant point that passed it come back, the ground behind the leaf
    edges (low and far from any plant point) does not."""
    from phenorig.analysis.reconstruct.pipeline import _restore_occluded

    g = np.arange(0, 0.05, 0.001)
    leaf = np.array([[x, y, 0.08] for x in g for y in g[:20]])  # passed the colour filter, 8 cm up
    foot = np.array([[0.3, 0.3, 0.005 + 0.001 * k] for k in range(10)])  # passed: a stem foot
    clod = np.array([[0.5, 0.5, 0.01]])  # failed the colour filter (brown)
    strip = np.array([[x, 0.0205 + 0.002 * k, 0.08] for x in g for k in range(3)])  # hidden, along the leaf, up to 5.5 mm off
    foot_hidden = np.array([[0.303, 0.3, 0.008 + 0.001 * k] for k in range(4)])  # hidden, low, 3 mm from the foot
    carpet = np.array([[0.1 + 0.01 * k, 0.1, 0.008] for k in range(10)])  # hidden, green-painted ground, far from both
    pts = np.vstack([leaf, foot, clod, strip, foot_hidden, carpet])
    n_vis = len(leaf) + len(foot) + len(clod)
    passed = np.zeros(len(pts), dtype=bool)
    passed[: len(leaf) + len(foot)] = True
    hidden = np.zeros(len(pts), dtype=bool)
    hidden[n_vis:] = True
    counts: dict[str, int] = {}
    keep = _restore_occluded(pts, passed, hidden, ReconstructParams(), counts)
    assert not keep[:n_vis].any()  # decides on the hidden points only
    assert keep[n_vis:n_vis + len(strip) + len(foot_hidden)].all()
    assert not keep[n_vis + len(strip) + len(foot_hidden):].any()  # no carpet
    assert counts["color_occluded_restored"] == len(strip) + len(foot_hidden)
