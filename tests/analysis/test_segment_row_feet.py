"""Row split when a top-down camera does not see the lowest centimetres of the tall plants' stems
(a simulated 5-plant row: only 3 feet in the 2 cm ground slab, the density fallback merged the
touching canopies into 3 plants): the foot slab is raised until every listed plant has a foot."""

from __future__ import annotations

import numpy as np
from test_segment_row import row

from phenorig.analysis.segment.row import split_row


def test_hidden_stem_feet_are_found_higher_up() -> None:
    pts, owner, xs = row(5)
    # the two last plants' stems are hidden below 3.5 cm (their leaves cover them from above)
    hidden = np.isin(owner, [3, 4]) & (pts[:, 2] < 0.035)
    pts, owner = pts[~hidden], owner[~hidden]
    ids = [f"P{i}" for i in range(5)]
    split = split_row(pts, ids)
    assert split.method == "stem_geodesic" and not split.problems
    assert [p.plant_id for p in split.plants] == ids
    for p, x in zip(split.plants, xs, strict=True):
        assert abs(p.position_m - x) < 0.015
        assert np.mean(owner[p.mask] == p.index) > 0.8
