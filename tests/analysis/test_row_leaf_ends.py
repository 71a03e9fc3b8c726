"""A leaf end the row split gave to the wrong plant goes back (analysis.segment.row.neighbour_leaf_ends)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_segment_organs import plant, sample

from phenorig.analysis.segment.organs import leaf_label
from phenorig.analysis.segment.row import RowPlant, RowSplit
from phenorig.analysis.session import AnalyzeParams, measure_row


def side_views() -> np.ndarray:
    """cam2row poses of a camera 0.94 m up at 45 deg passing on both sides of the row (seed 004)."""
    out = []
    for x in np.linspace(-0.3, 0.5, 9):
        for side in (1.0, -1.0):
            z = np.array([0.0, -side, -1.0]) / np.sqrt(2.0)
            xx = np.array([1.0, 0.0, 0.0])
            T = np.eye(4)
            T[:3, :3] = np.c_[xx, np.cross(z, xx), z]
            T[:3, 3] = [x, side * 0.6, 0.94]
            out.append(T)
    return np.array(out)


@pytest.fixture(scope="module")
def two_plants() -> dict:
    """Plant B (5 leaves) at the origin; plant A (4 leaves) stands where B's longest leaf ends, its
    stem 6 mm beyond the tip, as R301_1 stands under R301_2's leaf 3 on the two-sided row."""
    b = plant("maize", 5, 3)
    leaf = max(b.leaves, key=lambda lf: np.linalg.norm(np.diff(lf.midrib, axis=0), axis=1).sum())
    tip = leaf.midrib[-1]
    foot_a = tip[:2] + 0.006 * tip[:2] / np.linalg.norm(tip[:2])
    pb, lb = sample(b, 40_000, 0.001, 1)
    pa, _ = sample(plant("maize", 4, 4), 30_000, 0.001, 2)
    pa[:, :2] += foot_a
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(leaf.midrib, axis=0), axis=1))]
    _, k = cKDTree(leaf.midrib).query(pb)
    end = (lb == leaf_label(leaf.leaf_index)) & (along[k] >= 0.8 * along[-1])  # the leaf's last fifth
    n_a = len(pa)
    return {"points": np.vstack([pa, pb]), "n_a": n_a, "end": np.r_[np.zeros(n_a, dtype=bool), end], "foot_a": foot_a}


def split(s: dict, a_mask: np.ndarray) -> RowSplit:
    b_mask = ~a_mask
    return RowSplit([RowPlant("A", 0, float(s["foot_a"][0]), s["foot_a"], a_mask), RowPlant("B", 1, 0.0, np.zeros(2), b_mask)],
                    np.array([1.0, 0.0]), "stem_geodesic", [])


def test_a_neighbours_leaf_end_goes_back_to_the_neighbour(two_plants: dict) -> None:
    s = two_plants
    a_mask = np.arange(len(s["points"])) < s["n_a"]
    wrong = split(s, a_mask | s["end"])  # the split gave B's leaf end to A
    _, before = measure_row(s["points"], wrong, side_views(), AnalyzeParams(leaf_ends=None))
    assert [p.leaf_count for p in before] == [5, 5]  # the end counted as a leaf of A: what the test is about
    fixed, after = measure_row(s["points"], wrong, side_views(), AnalyzeParams())
    assert [p.leaf_count for p in after] == [4, 5]
    assert fixed.plants[1].mask[s["end"]].all() and not fixed.plants[0].mask[s["end"]].any()
    assert fixed.plants[0].mask[: s["n_a"]].all()  # A kept all of its own points
    moved = after[0].provenance["row_split_leaf_ends"]["moved"]
    assert moved == [{"leaf_end_to": "B", "points": int(s["end"].sum())}]
    assert after[1].provenance["row_split_leaf_ends"]["moved"] == [{"leaf_end_from": "A", "points": int(s["end"].sum())}]


def test_a_right_split_stays_as_it_is(two_plants: dict) -> None:
    """B's leaf ends at A's stem: A's leaves touch it there, and each stays with its own plant."""
    s = two_plants
    a = np.arange(len(s["points"])) < s["n_a"]
    touching = np.isfinite(cKDTree(s["points"][a]).query(s["points"][~a], distance_upper_bound=0.0055)[0]).sum()
    assert touching > 100  # the plants touch, so their leaves are tried with each other
    right = split(s, a)
    out, plants = measure_row(s["points"], right, side_views(), AnalyzeParams())
    assert [p.leaf_count for p in plants] == [4, 5]
    assert all((o.mask == r.mask).all() for o, r in zip(out.plants, right.plants, strict=True))
    assert not any("row_split_leaf_ends" in p.provenance for p in plants)
