"""Row split under a top-down camera when a stem foot is cut off from its own canopy (the stem's
next centimetres hidden) and a neighbour's leaf lies across the plant's whorl: the points straight
above the foot seed the plant (analysis.segment.row._stem_bridges)."""

from __future__ import annotations

import numpy as np
from test_segment_organs import plant, sample

from phenorig.analysis.segment.row import RowParams, split_row

SPACING = 0.13
DOWN = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.1], [0, 0, 0, 1.0]])  # cam2row: z forward = down


def _scene() -> tuple[np.ndarray, np.ndarray]:
    a, la = sample(plant("maize", 4, 3), 40_000, 0.0005, 1)
    b, _ = sample(plant("maize", 5, 4), 40_000, 0.0005, 2)
    b[:, 0] += SPACING
    # A's stem and leaf bases hidden between 22 and 35 mm within 15 mm of its axis (the top-down
    # camera sees a few voxels of stem between the leaves, nothing of the next centimetres)
    r = np.hypot(a[:, 0], a[:, 1])
    hidden = (r < 0.015) & (a[:, 2] > 0.022) & (a[:, 2] < 0.035)
    a = a[~hidden]
    # B's leaf lying across A's whorl: a 1 cm band from B's stem at 3 cm up to A's axis at 5 cm
    t = np.linspace(0.0, 1.0, 400)[:, None]
    w = np.linspace(-0.005, 0.005, 6)[None, :]
    x = (SPACING - 0.01) * (1 - t) + 0.004 * t
    band = np.stack([np.repeat(x, 6, 1).ravel(), np.repeat(w, 400, 0).ravel(), np.repeat(0.03 + 0.02 * t, 6, 1).ravel()], axis=1)
    pts = np.vstack([a, b, band])
    owner = np.r_[np.zeros(len(a), int), np.ones(len(b), int), np.ones(len(band), int)]
    return pts, owner


def test_the_points_above_a_cut_off_foot_seed_its_plant() -> None:
    pts, owner = _scene()
    ids = ["A", "B"]
    bridged = split_row(pts, ids, view_poses=[DOWN])
    plain = split_row(pts, ids, RowParams(stem_bridge_m=0.0), view_poses=[DOWN])
    assert bridged.method == plain.method == "stem_geodesic"
    share = lambda split: float(np.mean(split.plants[0].mask[owner == 0]))  # noqa: E731
    assert share(plain) < 0.5  # without the bridge A's canopy goes to B through B's leaf
    assert share(bridged) > 0.9
    assert np.mean(bridged.plants[1].mask[owner == 1]) > 0.9


def test_seen_from_the_side_no_bridge_is_added() -> None:
    pts, owner = _scene()
    side = np.eye(4)  # looking along +z: not a top-down view
    off = split_row(pts, ["A", "B"], RowParams(stem_bridge_m=0.0), view_poses=[side])
    assert np.array_equal(split_row(pts, ["A", "B"], view_poses=[side]).plants[0].mask, off.plants[0].mask)
