"""The framing check (analysis/reconstruct/framing.py): a plant taller than the camera frames is
reported at the edge it crosses, with the fix; a plant inside the frame is not."""

from __future__ import annotations

import numpy as np

from phenorig.analysis.deproject import CameraModel, StreamIntrinsics
from phenorig.analysis.reconstruct.framing import check_framing


def _model() -> CameraModel:
    # a D435i at 640x480: the colour camera is the narrower one (42 deg vertically)
    return CameraModel(color=StreamIntrinsics(640, 480, 616.0, 616.0, 320.0, 240.0),
                       depth=StreamIntrinsics(640, 480, 387.0, 387.0, 320.0, 240.0),
                       depth_to_color=np.eye(4), depth_scale=0.0001)


def _ring_of_views(n: int = 12, distance: float = 0.8, height: float = 0.5, tilt_deg: float = 25.0) -> list[np.ndarray]:
    """colour camera -> plant frame for a camera ``distance`` from the axis, ``height`` up, tilted down."""
    p = np.radians(tilt_deg)
    f = np.array([-np.cos(p), 0.0, -np.sin(p)])  # looking at the axis from +x
    x = np.array([0.0, 1.0, 0.0])  # image x to the right, so image y = f x x points down
    cam = np.eye(4)
    cam[:3, 0], cam[:3, 1], cam[:3, 2], cam[:3, 3] = x, np.cross(f, x), f, [distance, 0.0, height]
    out = []
    for a in np.linspace(0, 2 * np.pi, n, endpoint=False):
        rz = np.eye(4)
        rz[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
        out.append(rz @ cam)
    return out


def _plant(height: float) -> np.ndarray:
    rng = np.random.default_rng(1)
    stem = np.c_[rng.normal(0, 0.004, (3000, 2)), rng.uniform(0.0, height, 3000)]
    r, a = rng.uniform(0.02, 0.15, 4000), rng.uniform(0, 2 * np.pi, 4000)
    leaves = np.c_[r * np.cos(a), r * np.sin(a), 0.5 * height + 0.3 * r]
    return np.vstack([stem, leaves])


def test_a_plant_inside_the_frame_is_not_flagged():
    report, problems = check_framing(_plant(0.3), _ring_of_views(), _model(), has_color=True)
    assert problems == [] and report["cut"] == []
    assert report["touched_view_fraction"]["top"] == 0.0


def test_a_plant_taller_than_the_colour_view_is_cut_at_the_top():
    report, problems = check_framing(_plant(0.7), _ring_of_views(), _model(), has_color=True)
    assert report["cut"] == ["top"]
    assert report["touched_view_fraction"]["top"] == 1.0
    assert len(problems) == 1 and "top edge" in problems[0] and "12 of 12 views" in problems[0]
    assert "raise the camera" in problems[0]


def test_without_colour_only_the_wider_depth_view_counts():
    # 0.55 m: beyond the colour camera's 42 deg, inside the depth camera's 63 deg
    _, with_colour = check_framing(_plant(0.55), _ring_of_views(), _model(), has_color=True)
    report, depth_only = check_framing(_plant(0.55), _ring_of_views(), _model(), has_color=False)
    assert with_colour and not depth_only and report["cut"] == []
