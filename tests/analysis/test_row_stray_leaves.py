"""A maize leaf the row split gave to the wrong plant under a top-down camera goes to the plant its
top-view line points at (analysis.segment.row.stray_leaves)."""

from __future__ import annotations

import numpy as np
import pytest
from test_segment_organs import plant, sample

from phenorig.analysis.segment.organs import leaf_label
from phenorig.analysis.segment.row import RowPlant, RowSplit, StrayLeafParams, stray_leaves
from phenorig.analysis.session import AnalyzeParams, measure_row


def strap(foot: np.ndarray, azimuth_deg: float, start: float, end: float, rng: np.random.Generator, n: int = 400) -> np.ndarray:
    """Points of a 3 cm wide blade along ``azimuth_deg`` from ``foot``, ``start``-``end`` m out."""
    u = np.array([np.cos(np.radians(azimuth_deg)), np.sin(np.radians(azimuth_deg))])
    t = rng.uniform(start, end, n)
    w = rng.uniform(-0.015, 0.015, n)
    xy = foot + t[:, None] * u + w[:, None] * np.array([-u[1], u[0]])
    return np.column_stack([xy, 0.1 + 0.2 * t])


def row(pieces: list[tuple[int, int, np.ndarray]], feet: list[np.ndarray]) -> tuple[np.ndarray, RowSplit, list[np.ndarray]]:
    """The row cloud, a split and per-plant organ labels from (plant, label, points) pieces."""
    pts = np.vstack([p for _, _, p in pieces])
    owner = np.concatenate([np.full(len(p), a) for a, _, p in pieces])
    lab = np.concatenate([np.full(len(p), k) for _, k, p in pieces])
    plants = [RowPlant(f"P{a}", a, float(f[0]), f, owner == a) for a, f in enumerate(feet)]
    return pts, RowSplit(plants, np.array([1.0, 0.0]), "stem_geodesic", []), [lab[owner == a] for a in range(len(feet))]


FEET = [np.array([0.0, 0.0]), np.array([0.13, 0.0]), np.array([0.26, 0.0])]


def test_a_leaf_pointing_at_the_neighbours_stem_goes_to_the_neighbour() -> None:
    rng = np.random.default_rng(0)
    stray = strap(FEET[1], 120.0, 0.04, 0.20, rng)  # plant 1's leaf, lying over plant 0's canopy
    pieces = [(0, 2, strap(FEET[0], 60.0, 0.01, 0.15, rng)), (0, 3, strap(FEET[0], 250.0, 0.01, 0.15, rng)),
              (0, 4, stray), (1, 2, strap(FEET[1], 300.0, 0.01, 0.15, rng)), (2, 2, strap(FEET[2], 80.0, 0.01, 0.12, rng))]
    pts, split, labels = row(pieces, FEET)
    moves = stray_leaves(pts, split, labels, [True, True, True])
    assert len(moves) == 1
    assert (moves[0].source, moves[0].target) == (0, 1)
    np.testing.assert_array_equal(np.sort(moves[0].indices), np.flatnonzero(np.isin(pts, stray).all(axis=1)))


@pytest.mark.parametrize("case", ["own", "along_the_row", "spans_the_foot", "sugar_beet", "last_leaf", "already_moved"])
def test_what_stays_with_its_plant(case: str) -> None:
    """A plant's own leaf, a leaf on the row line (it points at every foot), a blade fused across
    the neighbour's foot, a sugar-beet leaf, a plant's only leaf and a leaf another pass moved stay."""
    rng = np.random.default_rng(1)
    own = [(0, 2, strap(FEET[0], 60.0, 0.01, 0.15, rng))]
    stray = {
        "own": strap(FEET[0], 120.0, 0.01, 0.2, rng),
        "along_the_row": strap(FEET[1], 180.0, 0.04, 0.2, rng),
        "spans_the_foot": strap(FEET[1] + [0.08, -0.06], 143.0, 0.0, 0.2, rng),  # from 8 cm past the foot, over it, to plant 0
    }.get(case, strap(FEET[1], 120.0, 0.04, 0.20, rng))
    pieces = ([] if case == "last_leaf" else own) + [(0, 3, stray), (1, 2, strap(FEET[1], 300.0, 0.01, 0.15, rng))]
    pts, split, labels = row(pieces, FEET[:2])
    maize = [case != "sugar_beet", True]
    skip = np.flatnonzero(np.isin(pts, stray).all(axis=1))[:5] if case == "already_moved" else None
    assert stray_leaves(pts, split, labels, maize, StrayLeafParams(), skip) == []


def test_a_leaf_fused_from_two_plants_blades_is_split_between_them() -> None:
    """Plant 0's leaf holds its own blade and plant 1's, which meet at their tips: no one ray from
    plant 0's foot holds it, one from plant 1's holds the rest, which goes to plant 1 but for the
    last cm near the tips, within the own ray's band."""
    rng = np.random.default_rng(2)
    mine, theirs = strap(FEET[0], 60.0, 0.01, 0.13, rng, 1500), strap(FEET[1], 120.0, 0.01, 0.13, rng, 1500)
    pieces = [(0, 2, np.vstack([mine, theirs])), (0, 3, strap(FEET[0], 250.0, 0.01, 0.15, rng)),
              (1, 2, strap(FEET[1], 300.0, 0.01, 0.15, rng)), (2, 2, strap(FEET[2], 80.0, 0.01, 0.12, rng))]
    pts, split, labels = row(pieces, FEET)
    moves = stray_leaves(pts, split, labels, [True, True, True])
    assert len(moves) == 1 and (moves[0].source, moves[0].target) == (0, 1)
    got = np.zeros(len(pts), dtype=bool)
    got[moves[0].indices] = True
    is_theirs = np.isin(pts, theirs).all(axis=1)
    assert got[is_theirs].mean() > 0.5 and got[np.isin(pts, mine).all(axis=1)].mean() < 0.03, (got[is_theirs].mean(), got[np.isin(pts, mine).all(axis=1)].mean())
    assert np.median(np.linalg.norm(pts[is_theirs & ~got, :2] - FEET[1], axis=1)) > 0.09  # what stays is near the tips
    # a single blade, or one along the row towards the neighbour, is not split
    for blade in (strap(FEET[0], 60.0, 0.01, 0.2, rng, 3000), strap(FEET[0], 0.0, 0.01, 0.2, rng, 3000)):
        pts, split, labels = row([(0, 2, blade), (0, 3, strap(FEET[0], 250.0, 0.01, 0.15, rng)), (1, 2, strap(FEET[1], 300.0, 0.01, 0.15, rng))], FEET[:2])
        assert stray_leaves(pts, split, labels, [True, True]) == []
    assert stray_leaves(*row(pieces, FEET), [True, True, True], StrayLeafParams(split_share=0.0)) == []


def _looking_down(x: float) -> np.ndarray:
    """cam2row pose of a camera 1.1 m above the row at ``x``, looking straight down (seed 003)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([-1.0, 1.0, -1.0])
    T[:3, 3] = [x, 0.0, 1.1]
    return T


def test_measure_row_gives_the_leaf_back_and_says_so() -> None:
    """Two simulated seedlings: the split gave one of B's leaves, lying over A's, to A. Under a
    top-down camera both are measured again with the leaf where it belongs; from the side (where
    the stems are in view and the split does not make this mistake) nothing moves."""
    b = plant("maize", 5, 3)
    pb, lb = sample(b, 40_000, 0.001, 1)
    leaf = max(b.leaves, key=lambda lf: abs(np.sin(np.arctan2(*(lf.midrib[-1, :2] - lf.base[:2])[::-1]))) * np.linalg.norm(lf.midrib[-1, :2]))
    tip = leaf.midrib[-1, :2]
    side = np.array([-tip[1], tip[0]]) / np.linalg.norm(tip)
    foot_a = 0.8 * tip + 0.06 * side  # A stands under the leaf's outer part, 6 cm off its line
    pa, _ = sample(plant("maize", 4, 4), 30_000, 0.001, 2)
    pa[:, :2] += foot_a
    pts = np.vstack([pa, pb])
    given = np.r_[np.zeros(len(pa), dtype=bool), lb == leaf_label(leaf.leaf_index)]
    a_mask = (np.arange(len(pts)) < len(pa)) | given
    wrong = RowSplit([RowPlant("A", 0, float(foot_a[0]), foot_a, a_mask), RowPlant("B", 1, 0.0, np.zeros(2), ~a_mask)],
                     np.array([1.0, 0.0]), "stem_geodesic", [])
    views = np.array([_looking_down(x) for x in np.linspace(-0.3, 0.5, 17)])
    _, before = measure_row(pts, wrong, views, AnalyzeParams(leaf_ends=None, stray_leaves=None))
    assert [p.leaf_count for p in before] == [5, 4]  # B's leaf counted as A's: what the test is about
    on = AnalyzeParams(leaf_ends=None, stray_leaves=StrayLeafParams())
    assert AnalyzeParams().stray_leaves == StrayLeafParams()  # on by default (docs/traits.md)
    fixed, after = measure_row(pts, wrong, views, on)
    assert [p.leaf_count for p in after] == [4, 5]
    assert fixed.plants[1].mask[given].mean() > 0.99
    moved = after[0].provenance["row_split_stray_leaves"]
    assert moved["method"] == "segment.row.stray_leaves" and [m["leaf_to"] for m in moved["moved"]] == ["B"]  # once: the second pass moves nothing back
    assert after[1].provenance["row_split_stray_leaves"]["moved"][0]["leaf_from"] == "A"
    oblique = views.copy()
    oblique[:, :3, 2] = [0.0, np.cos(np.radians(45)), -np.sin(np.radians(45))]
    _, sides = measure_row(pts, wrong, oblique, on)
    assert not any("row_split_stray_leaves" in p.provenance for p in sides)


def test_the_analyze_command_has_it_on_unless_told() -> None:
    import argparse

    from phenorig.commands import analyze

    parser = argparse.ArgumentParser()
    analyze.add_arguments(parser)
    assert analyze.analyze_params(parser.parse_args(["s.zarr", "--out", "o"])).stray_leaves == StrayLeafParams()
    assert analyze.analyze_params(parser.parse_args(["s.zarr", "--out", "o", "--no-stray-leaves"])).stray_leaves is None


def _seg(labels: np.ndarray, insertions: tuple[float, ...]):
    from phenorig.analysis.segment.organs import OrganSegmentation, Stem

    stem = Stem(np.zeros(2), 0.05, 0.003, np.zeros((0, 4)))
    return OrganSegmentation(labels, stem, insertions, len(insertions), "test", {})


def test_join_leaves_merges_two_leaves_and_renumbers_the_rest() -> None:
    from phenorig.analysis.segment.organs import join_leaves

    seg = _seg(np.array([0, 1, 2, 3, 4, 5, 3, 2]), (0.01, 0.02, 0.03, 0.04))
    out = join_leaves(seg, keep=1, drop=3)  # leaf 3 (label 4) becomes part of leaf 1 (label 2)
    assert out.labels.tolist() == [0, 1, 2, 3, 2, 4, 3, 2]
    assert out.insertions_z == (0.01, 0.02, 0.04) and out.leaf_count == 3
    with pytest.raises(ValueError, match="cannot join leaf 5"):
        join_leaves(seg, keep=1, drop=5)


def test_a_leaf_in_two_pieces_is_measured_across_the_gap_when_asked() -> None:
    """A strap 20 cm long whose middle 3 cm were not seen: its largest piece alone reads ~10 cm,
    bridged it reads the whole 20 cm."""
    from dataclasses import replace as dc_replace

    from phenorig.analysis.traits.leaf import LeafParams, geodesic_distances, leaf_traits

    rng = np.random.default_rng(3)
    blade = strap(np.zeros(2), 0.0, 0.01, 0.21, rng, 20_000)
    gap = (blade[:, 0] > 0.08) & (blade[:, 0] < 0.11)
    pts = blade[~gap]
    assert not np.isfinite(geodesic_distances(pts, 0, 10)).all()
    assert np.isfinite(geodesic_distances(pts, 0, 10, bridge_m=0.05)).all()
    alone = leaf_traits(pts, np.array([-0.01, 0.0]), LeafParams())
    bridged = leaf_traits(pts, np.array([-0.01, 0.0]), dc_replace(LeafParams(), bridge_gap_m=0.05))
    true_len = np.linalg.norm([0.20, 0.0, 0.2 * 0.2])
    assert alone.length_m < 0.6 * true_len
    assert bridged.length_m == pytest.approx(true_len, rel=0.08)


def test_a_moved_outer_part_joins_the_leaf_it_continues() -> None:
    from phenorig.analysis.segment.row import continuation_join

    rng = np.random.default_rng(4)
    inner, outer = strap(np.zeros(2), 30.0, 0.01, 0.10, rng, 2000), strap(np.zeros(2), 30.0, 0.13, 0.22, rng, 2000)
    other = strap(np.zeros(2), 210.0, 0.01, 0.15, rng, 2000)
    whole = strap(np.zeros(2), 120.0, 0.01, 0.15, rng, 2000)
    pts = np.vstack([inner, other, outer, whole])
    labels = np.repeat([2, 3, 4, 5], 2000)
    seg = _seg(labels, (0.01, 0.02, 0.03, 0.04))
    assert continuation_join([outer], np.zeros(2))(pts, seg) == [(1, 3)]  # leaf 3 (the outer part) joins leaf 1 (bottom-up, 1-based)
    assert continuation_join([whole], np.zeros(2))(pts, seg) == []  # it starts at the stem: a leaf of its own
    off_line = strap(np.zeros(2), 75.0, 0.13, 0.22, rng, 2000)  # no leaf of the plant on its ray
    pts2 = np.vstack([inner, other, off_line, whole])
    assert continuation_join([off_line], np.zeros(2))(pts2, seg) == []


def test_measure_row_joins_a_leafs_outer_part_back_across_its_hidden_middle() -> None:
    """B's longest leaf was seen in two parts (its middle hidden) and the split gave the outer part
    to A. Moved back, it joins the inner part: B keeps 5 leaves and that leaf's length comes out
    whole; without the join B counts it twice."""
    from scipy.spatial import cKDTree

    from phenorig.analysis.segment.row import StrayLeafParams as SLP
    from phenorig.sim.truth import compute_truth

    b = plant("maize", 5, 3)
    pb, lb = sample(b, 40_000, 0.001, 1)
    leaf = max(b.leaves, key=lambda lf: np.linalg.norm(np.diff(lf.midrib, axis=0), axis=1).sum())
    along = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(leaf.midrib, axis=0), axis=1))]
    _, k = cKDTree(leaf.midrib).query(pb)
    on_leaf = lb == leaf_label(leaf.leaf_index)
    frac = along[k] / along[-1]
    hidden = on_leaf & (frac > 0.5) & (frac < 0.6)
    outer = on_leaf & (frac >= 0.6)
    pb, outer = pb[~hidden], outer[~hidden]
    tip = leaf.midrib[-1, :2]
    side = np.array([-tip[1], tip[0]]) / np.linalg.norm(tip)
    foot_a = 0.8 * tip + 0.06 * side
    pa, _ = sample(plant("maize", 4, 4), 30_000, 0.001, 2)
    pa[:, :2] += foot_a
    pts = np.vstack([pa, pb])
    given = np.r_[np.zeros(len(pa), dtype=bool), outer]
    a_mask = (np.arange(len(pts)) < len(pa)) | given
    wrong = RowSplit([RowPlant("A", 0, float(foot_a[0]), foot_a, a_mask), RowPlant("B", 1, 0.0, np.zeros(2), ~a_mask)],
                     np.array([1.0, 0.0]), "stem_geodesic", [])
    views = np.array([_looking_down(x) for x in np.linspace(-0.3, 0.5, 17)])
    _, apart = measure_row(pts, wrong, views, AnalyzeParams(leaf_ends=None, stray_leaves=SLP(join_pieces=False)))
    assert [p.leaf_count for p in apart] == [4, 6]  # moved back, but counted as a leaf of its own
    _, after = measure_row(pts, wrong, views, AnalyzeParams(leaf_ends=None, stray_leaves=SLP()))
    assert [p.leaf_count for p in after] == [4, 5]
    assert after[1].provenance["joined_leaves"]["leaves"] == [leaf.leaf_index]
    true_len = next(t["length_m"] for t in compute_truth(b)["leaves"] if t["leaf_index"] == leaf.leaf_index)
    assert after[1].leaves[leaf.leaf_index - 1].length_m == pytest.approx(true_len, rel=0.12)


def test_hidden_base_leaves_names_the_leaves_that_begin_far_from_the_foot() -> None:
    from phenorig.analysis.segment.row import ObservabilityParams, hidden_base_leaves

    rng = np.random.default_rng(3)
    foot = np.array([0.02, -0.01])
    pts = np.vstack([strap(foot, 30.0, 0.01, 0.15, rng), strap(foot, 210.0, 0.07, 0.20, rng), strap(foot, 100.0, 0.03, 0.12, rng)])
    labels = np.repeat([2, 3, 4], 400)
    starts = hidden_base_leaves(pts, labels, foot)
    assert list(starts) == [3]  # the blade that begins 7 cm out; the ones from 1 and 3 cm are whole
    assert 0.07 <= starts[3] < 0.08
    assert hidden_base_leaves(pts, labels, foot, ObservabilityParams(hidden_base_m=0.0)) == {}


def test_a_leaf_whose_base_the_top_down_view_hid_is_reported_partial(tmp_path) -> None:
    """A seedling under a top-down camera, one of its leaves seen only beyond 7 cm from the stem:
    that leaf's length, width and area are not observable (NaN, the seen part's in its provenance,
    the reason in leaves.csv's status), it is still counted, and the total leaf area keeps what was
    seen of it. From the side (where a leaf's base is in view) the same cloud reports it whole."""
    import csv

    from phenorig.analysis.traits.table import write_tables
    from phenorig.sim.plants._mesh import triangle_areas

    model = plant("maize", 5, 3)
    pts, lab = sample(model, 60_000, 0.001, 3)
    leaf = max(model.leaves, key=lambda lf: np.linalg.norm(lf.midrib[-1, :2]))
    assert np.linalg.norm(leaf.midrib[-1, :2]) > 0.15
    hidden = (lab == leaf_label(leaf.leaf_index)) & (np.linalg.norm(pts[:, :2], axis=1) < 0.07)
    pts = pts[~hidden]
    split = RowSplit([RowPlant("A", 0, 0.0, np.zeros(2), np.ones(len(pts), dtype=bool))], np.array([1.0, 0.0]), "stem_geodesic", [])
    views = np.array([_looking_down(x) for x in np.linspace(-0.3, 0.3, 13)])
    _, (top,) = measure_row(pts, split, views, AnalyzeParams(leaf_ends=None))
    partial = [lt for lt in top.leaves if lt.status != "ok"]
    assert len(partial) == 1 and top.leaf_count == len(top.leaves)
    lt = partial[0]
    assert np.linalg.norm(np.asarray(lt.tip)[:2] - leaf.midrib[-1, :2]) < 0.03  # the cut leaf
    assert lt.status.startswith("partial: its base is hidden") and np.isnan([lt.length_m, lt.max_width_m, lt.area_m2]).all()
    seen = lt.provenance["partial"]["seen"]
    true_area = float(triangle_areas(model.vertices, model.triangles[model.labels == leaf_label(leaf.leaf_index)]).sum())
    assert 0 < seen["area_m2"] < 0.9 * true_area and lt.provenance["partial"]["begins_from_foot_m"] >= 0.05
    assert all(np.isfinite(o.area_m2) for o in top.leaves if o is not lt)
    assert top.total_leaf_area_m2 == pytest.approx(sum(o.area_m2 for o in top.leaves if o is not lt) + seen["area_m2"])
    assert top.provenance["partial_leaves"]["leaves"] == [top.leaves.index(lt) + 1]
    write_tables(tmp_path, [top])
    with (tmp_path / "leaves.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["status"].startswith("partial") for r in rows] == [o is lt for o in top.leaves]
    assert rows[top.leaves.index(lt)]["area_m2"] == ""
    oblique = views.copy()
    oblique[:, :3, 2] = [0.0, np.cos(np.radians(45)), -np.sin(np.radians(45))]
    _, (side,) = measure_row(pts, split, oblique, AnalyzeParams(leaf_ends=None))
    assert all(o.status == "ok" for o in side.leaves) and "partial_leaves" not in side.provenance
