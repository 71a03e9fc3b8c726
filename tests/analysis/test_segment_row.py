"""Splitting a row into plants (analysis.segment.row)."""

from __future__ import annotations

import numpy as np
import pytest
from test_segment_organs import plant, sample

from phenorig.analysis.errors import SegmentationError
from phenorig.analysis.segment.row import RowParams, split_row


def row(n: int, spacing: float = 0.13) -> tuple[np.ndarray, np.ndarray, list[float]]:
    clouds, owner, xs = [], [], []
    for i in range(n):
        p, _ = sample(plant("maize", 3 + i % 3, 40 + i), 25_000, 0.001, i)
        x = spacing * i + 0.004 * (-1) ** i
        p[:, 0] += x
        clouds.append(p)
        owner.append(np.full(len(p), i))
        xs.append(x)
    return np.vstack(clouds), np.concatenate(owner), xs


def test_row_split_by_stem_feet_with_ids_in_metadata_order() -> None:
    pts, owner, xs = row(4)
    ids = ["A1", "A2", "A3", "A4"]
    split = split_row(pts, ids)
    assert split.method == "stem_geodesic" and not split.problems
    assert [p.plant_id for p in split.plants] == ids
    for p, x in zip(split.plants, xs, strict=True):
        assert abs(p.position_m - x) < 0.01
        lab = owner[p.mask]
        assert np.mean(lab == p.index) > 0.85
    assert split.direction_xy[0] > 0.99


def test_density_bbox_method_on_separated_plants() -> None:
    pts, owner, _ = row(3, spacing=0.5)
    split = split_row(pts, None, RowParams(method="density_bbox"))
    assert len(split.plants) == 3
    assert [p.plant_id for p in split.plants] == ["plant_01", "plant_02", "plant_03"]
    for p in split.plants:
        assert np.mean(owner[p.mask] == p.index) > 0.95


def test_count_mismatch_is_reported_not_fatal() -> None:
    pts, _, _ = row(2)
    split = split_row(pts, ["A", "B", "C"])
    assert split.problems
    assert len(split.plants) >= 1


def test_empty_row_is_a_typed_error() -> None:
    with pytest.raises(SegmentationError, match="nothing to split"):
        split_row(np.zeros((10, 3)), ["A"])
