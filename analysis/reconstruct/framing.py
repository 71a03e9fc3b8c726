"""Is the whole plant in view? Turntable checks for plants cut off by the image border or the crop.

A camera framed for young plants cuts the top off an older one: the D435i's colour camera sees
only 42 deg vertically (69 x 42 deg against the depth camera's 87 x 58), so at the simulator's
default mount (0.8 m away, 0.5 m up, 25 deg down) nothing above ~0.45 m is ever coloured, and the
fused cloud of a 0.53 m maize plant ends 6 cm below its top. Turning the plant does not help: every
view sees the same elevations. Height, hull volume and projected area then read low without any
other sign, so the reconstruction looks for it.

The fused plant cloud is projected back into every used view; a plant point within ``edge_px`` of
an image border means the plant continues beyond it. An edge is reported when that happens in at
least ``min_view_fraction`` of the views (a leaf swinging out of one view at the side is seen whole
in the others; a cut top is cut in all of them). Colour and depth images are both checked when the
points needed colour, since a point must lie in both.

The views are cropped to a vertical cylinder about the axis before fusion (ReconstructParams
``crop_radius_m``): the scene beyond it (table, walls, the next plant) is not the plant. A plant
wider than the cylinder loses its leaf tips there without any other sign — at 0.35 m the
benchmark's 10-leaf maize (tips 0.45 m from the axis) read 17 % narrow and 12 % small in hull
volume. :func:`check_crop_wall` reports plant points that reach the cylinder's wall.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from phenorig.analysis.deproject import CameraModel, StreamIntrinsics, project

EDGES = ("top", "bottom", "left", "right")
_FIX = {
    "top": "raise the camera, tilt it up or move it back",
    "bottom": "lower the camera, tilt it down or move it back",
    "left": "move the camera back or centre the plant on the turntable",
    "right": "move the camera back or centre the plant on the turntable",
}


@dataclass(frozen=True)
class FramingParams:
    edge_px: float = 3.0  # a plant point this close to a border: the plant continues beyond it
    min_points: int = 10  # ... at least this many of them in a view (stray points are not a plant)
    min_view_fraction: float = 0.5  # an edge is cut when it is so in at least this share of the views
    max_points: int = 40000  # the cloud is subsampled to this many points for the check
    crop_wall_m: float = 0.005  # a plant point this close to the crop cylinder's wall: the plant continues beyond it


def _edge_counts(pts_cam: np.ndarray, intr: StreamIntrinsics, edge_px: float) -> dict[str, int]:
    front = pts_cam[:, 2] > 1e-6
    u, v = project(intr, pts_cam[front])
    inside = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    u, v = u[inside], v[inside]
    return {
        "top": int((v < edge_px).sum()),
        "bottom": int((v >= intr.height - edge_px).sum()),
        "left": int((u < edge_px).sum()),
        "right": int((u >= intr.width - edge_px).sum()),
    }


def check_framing(
    points: np.ndarray, view_poses: list[np.ndarray], model: CameraModel, has_color: bool,
    params: FramingParams = FramingParams(),
) -> tuple[dict[str, Any], list[str]]:
    """Per image edge, the share of views in which the plant touches it; and one problem line (naming
    the edge and the fix) per edge that cuts the plant. ``points`` are in the plant frame,
    ``view_poses`` colour camera -> plant frame (ReconstructionResult.view_poses)."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) > params.max_points:
        pts = pts[np.random.default_rng(0).choice(len(pts), params.max_points, replace=False)]
    report: dict[str, Any] = {"edge_px": params.edge_px, "min_points": params.min_points, "views": len(view_poses)}
    if not len(pts) or not view_poses:
        return report, []
    images = [("color", model.color, np.eye(4))] if has_color else []
    images.append(("depth", model.depth, np.linalg.inv(model.depth_to_color)))
    touched = {e: 0 for e in EDGES}
    worst = {e: 0 for e in EDGES}
    for pose in view_poses:
        cam = np.linalg.inv(pose)  # plant frame -> colour camera
        pc = pts @ cam[:3, :3].T + cam[:3, 3]
        counts = {e: 0 for e in EDGES}
        for _, intr, to_img in images:
            p = pc @ to_img[:3, :3].T + to_img[:3, 3]
            for e, n in _edge_counts(p, intr, params.edge_px).items():
                counts[e] = max(counts[e], n)
        for e in EDGES:
            worst[e] = max(worst[e], counts[e])
            touched[e] += counts[e] >= params.min_points
    n = len(view_poses)
    report["touched_view_fraction"] = {e: round(touched[e] / n, 3) for e in EDGES}
    cut = [e for e in EDGES if touched[e] / n >= params.min_view_fraction]
    report["cut"] = cut
    problems = [
        f"plant cut off at the {e} edge of the image in {touched[e]} of {n} views (up to {worst[e]} of {len(pts)} sampled "
        f"plant points within {params.edge_px:g} px of it): the plant continues beyond the frame, so height and the "
        f"canopy traits read low; {_FIX[e]} and record again"
        for e in cut
    ]
    return report, problems


def check_crop_wall(
    points_tt: np.ndarray, radius_m: float, params: FramingParams = FramingParams(),
) -> tuple[dict[str, Any], list[str]]:
    """Plant points (turntable frame: the axis is z) within ``crop_wall_m`` of the crop cylinder of
    ``radius_m`` (module doc); a problem line naming the fix when at least ``min_points`` are."""
    pts = np.asarray(points_tt, dtype=np.float64)
    r = np.hypot(pts[:, 0], pts[:, 1]) if len(pts) else np.zeros(0)
    n = int((r >= radius_m - params.crop_wall_m).sum())
    report = {"crop_radius_m": radius_m, "wall_m": params.crop_wall_m, "points_at_wall": n,
              "max_radius_m": round(float(r.max()), 4) if len(r) else None}
    if n < params.min_points:
        return report, []
    return report, [
        f"plant cut off at the crop cylinder: {n} plant points lie within {params.crop_wall_m * 1000:g} mm of its "
        f"{radius_m:g} m radius, so leaves continue beyond it and canopy breadth, hull volume, projected and leaf "
        f"area read low; analyse again with a larger crop radius (--crop-radius, ReconstructParams.crop_radius_m)"
    ]
