"""A leaf end the row split gave to the wrong plant goes back (analysis.segment.row.neighbour_leaf_ends)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from test_segment_organs import plant, sample

from phenorig.analysis.segment.organs import leaf_label
from phenorig.analysis.segment.row import LeafEndParams, RowPlant, RowSplit, kinked_end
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


def _arc(midrib: np.ndarray) -> np.ndarray:
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(midrib, axis=0), axis=1))]


@pytest.fixture(scope="module")
def crossing() -> dict:
    """Plant A's 3rd leaf crosses plant B's 3rd leaf at 0.75 of B's length, A's blade 0.8 along its own
    length and at 90 deg to B's, as R321_1's leaf 4 crosses R321_2's leaf 3 on the held-out two-sided
    row; ``end`` is B's blade past the crossing, which the split gives to A."""
    b, a = plant("maize", 5, 3), plant("maize", 4, 4)
    lb, la = (next(lf for lf in p.leaves if lf.leaf_index == 3) for p in (b, a))
    sb, sa = _arc(lb.midrib), _arc(la.midrib)
    ka = int(np.searchsorted(sa, 0.8 * sa[-1]))
    cand = np.flatnonzero((sb > 0.55 * sb[-1]) & (sb < 0.9 * sb[-1]))
    kb = int(cand[np.argmin(np.abs(lb.midrib[cand, 2] - la.midrib[ka, 2]))])
    d_b = lb.midrib[kb + 1, :2] - lb.midrib[kb - 1, :2]
    d_a = la.midrib[ka, :2] - la.midrib[ka - 3, :2]
    th = np.arctan2(d_b[0], -d_b[1]) - np.arctan2(d_a[1], d_a[0])  # A's blade turned to 90 deg from B's
    rot = np.array([[np.cos(th), -np.sin(th), 0.0], [np.sin(th), np.cos(th), 0.0], [0.0, 0.0, 1.0]])
    pa, lab_a = sample(a, 30_000, 0.001, 2)
    pb, lab_b = sample(b, 40_000, 0.001, 1)
    foot_a = lb.midrib[kb, :2] - (rot @ la.midrib[ka])[:2]
    pa = pa @ rot.T + np.r_[foot_a, 0.0]
    _, k = cKDTree(lb.midrib).query(pb)
    end = (lab_b == leaf_label(3)) & (sb[k] > sb[kb] + 0.003)
    n_a = len(pa)
    return {"points": np.vstack([pa, pb]), "n_a": n_a, "end": np.r_[np.zeros(n_a, dtype=bool), end], "foot_a": foot_a,
            "own": np.r_[lab_a == leaf_label(3), np.zeros(len(pb), dtype=bool)], "lengths": (sa[-1], sb[-1])}


def test_a_crossing_leaf_turns_where_the_foreign_tip_starts(crossing: dict) -> None:
    s = crossing
    fused = s["own"] | s["end"]
    k = kinked_end(s["points"][fused], s["foot_a"])
    assert k is not None
    piece, turn = k
    assert turn > LeafEndParams().kink_deg
    foreign = s["end"][fused]
    assert foreign[piece].sum() > 0.8 * foreign.sum()  # most of B's end
    assert (~foreign[piece]).sum() < 0.1 * (~foreign).sum()  # little of A's own blade


def test_a_whole_leaf_does_not_turn() -> None:
    """No leaf of an intact plant turns more than kink_deg past 0.4 of its length."""
    for species_seed in ((5, 3), (4, 4), (7, 5)):
        pts, lab = sample(plant("maize", *species_seed), 60_000, 0.001, 0)
        for i in range(1, species_seed[0] + 1):
            assert kinked_end(pts[lab == leaf_label(i)], np.zeros(2)) is None, f"plant {species_seed} leaf {i}"
    assert kinked_end(np.zeros((10, 3)), np.zeros(2)) is None  # too few points to say


def test_a_crossing_leafs_end_goes_back(crossing: dict) -> None:
    s = crossing
    a_mask = (np.arange(len(s["points"])) < s["n_a"]) | s["end"]
    wrong = RowSplit([RowPlant("B", 0, 0.0, np.zeros(2), ~a_mask),
                      RowPlant("A", 1, float(np.linalg.norm(s["foot_a"])), s["foot_a"], a_mask)],
                     s["foot_a"] / np.linalg.norm(s["foot_a"]), "stem_geodesic", [])
    off, before = measure_row(s["points"], wrong, side_views(), AnalyzeParams(leaf_ends=LeafEndParams(kink_deg=0)))
    assert off.plants[1].mask[s["end"]].all()  # whole-leaf moves alone leave it with A: what the test is about
    fixed, after = measure_row(s["points"], wrong, side_views(), AnalyzeParams())
    assert fixed.plants[0].mask[s["end"]].mean() > 0.8
    assert fixed.plants[1].mask[: s["n_a"]].mean() > 0.95  # A kept its own points
    assert [p.leaf_count for p in after] == [5, 4]
    for b_or_a, truth in ((1, s["lengths"][0]), (0, s["lengths"][1])):  # each plant's 3rd leaf, bottom-up
        err = [abs(p[b_or_a].leaves[2].length_m / truth - 1) for p in (before, after)]
        assert err[1] < 0.1 < 0.25 < err[0]  # A +32 % and B -37 % before; -8 % and +2 % after
    assert after[1].provenance["row_split_leaf_ends"]["moved"][0]["leaf_end_to"] == "B"
