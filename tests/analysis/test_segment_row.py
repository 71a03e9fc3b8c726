"""Splitting a row into plants (analysis.segment.row)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from test_segment_organs import plant, sample

from phenorig.analysis.errors import SegmentationError
from phenorig.analysis.segment.organs import LABEL_SCENE, OrganParams, segment_organs
from phenorig.analysis.segment.row import RowParams, row_plant_params, split_row
from phenorig.analysis.traits.plant import PlantParams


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
        assert p.stem_foot_xy is p.foot_xy
    assert split.direction_xy[0] > 0.99


def test_density_bbox_method_on_separated_plants() -> None:
    pts, owner, _ = row(3, spacing=0.5)
    split = split_row(pts, None, RowParams(method="density_bbox"))
    assert len(split.plants) == 3
    assert [p.plant_id for p in split.plants] == ["plant_01", "plant_02", "plant_03"]
    for p in split.plants:
        assert np.mean(owner[p.mask] == p.index) > 0.95
        assert p.stem_foot_xy is None  # a cluster's centre, no stem foot to stand the hull on


def test_count_mismatch_is_reported_not_fatal() -> None:
    pts, _, _ = row(2)
    split = split_row(pts, ["A", "B", "C"])
    assert split.problems
    assert len(split.plants) >= 1


def test_empty_row_is_a_typed_error() -> None:
    with pytest.raises(SegmentationError, match="nothing to split"):
        split_row(np.zeros((10, 3)), ["A"])


def _row_with_a_hidden_leaf_base(spacing: float = 0.16) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Three 5-leaf maize; plant B's leaf reaching farthest towards C has no point within 4 cm of
    B's axis, as when the upper leaves hide its base from a top-down camera. Returns the points,
    each point's plant, and the mask of that leaf."""
    clouds, owner, labs = [], [], []
    for i in range(3):
        p, lab = sample(plant("maize", 5, 60 + i), 25_000, 0.001, i)
        p[:, 0] += spacing * i
        clouds.append(p)
        owner.append(np.full(len(p), i))
        labs.append(lab)
    pts, own, lab = np.vstack(clouds), np.concatenate(owner), np.concatenate(labs)
    on_b = own == 1
    k = max((k for k in np.unique(lab[on_b]) if k >= 2), key=lambda k: pts[on_b & (lab == k), 0].max())
    leaf = on_b & (lab == k)
    keep = ~(leaf & (np.linalg.norm(pts[:, :2] - [spacing, 0.0], axis=1) < 0.04))
    return pts[keep], own[keep], leaf[keep]


def test_a_leaf_cut_off_its_plant_goes_whole_to_the_plant_under_its_base() -> None:
    """No path over the surface joins the leaf to any foot, and it reaches past the midpoint
    towards the next plant: it goes whole to the foot nearest its lowest end (its base), where
    the per-point nearest foot (``detached="nearest"``, the old rule) cut it in two."""
    pts, own, leaf = _row_with_a_hidden_leaf_base()
    assert (pts[leaf, 0] - 0.16).max() > 0.08  # beyond the midpoint between the feet
    split = split_row(pts, ["A", "B", "C"])
    assert split.plants[1].mask[leaf].all()
    assert all(np.mean(own[p.mask] == p.index) > 0.9 for p in split.plants)
    old = split_row(pts, ["A", "B", "C"], RowParams(detached="nearest"))
    assert np.mean(old.plants[1].mask[leaf]) < 0.8


def test_row_plants_keep_their_detached_leaves() -> None:
    """The organ segmentation of a lone plant drops a leaf that does not reach its stem (a
    neighbour's, or noise); a row plant keeps it (``OrganParams.detached_leaves``, set by
    ``row_plant_params``): the split gave it to this plant."""
    pts, own, leaf = _row_with_a_hidden_leaf_base()
    b = own == 1
    lone = segment_organs(pts[b], OrganParams(species="maize"))
    assert np.all(lone.labels[leaf[b]] == LABEL_SCENE)
    params = row_plant_params(PlantParams(), None)
    assert params.organs.detached_leaves and params.leaf.lateral_noise_ratio == 1.0  # no views: no noise model
    seg = segment_organs(pts[b], replace(params.organs, species="maize"))
    assert seg.leaf_count == lone.leaf_count + 1
    found = seg.labels[leaf[b]]
    assert np.mean(found == np.bincount(found).argmax()) > 0.95 and found.max() >= 2


def test_unknown_detached_rule_is_named() -> None:
    pts, _, _ = _row_with_a_hidden_leaf_base()
    with pytest.raises(SegmentationError, match="RowParams.detached 'sideways'"):
        split_row(pts, ["A", "B", "C"], RowParams(detached="sideways"))
