"""Row split with the row's regular spacing (analysis.segment.row._feet): a second stem fragment a
few cm from a found foot is not another plant, and a plant whose stem is not in view at all gets a
virtual foot where the spacing puts it."""

from __future__ import annotations

import numpy as np
from test_segment_row import row

from phenorig.analysis.segment.row import RowParams, split_row


def test_a_plant_with_no_stem_in_view_gets_a_virtual_foot() -> None:
    pts, owner, xs = row(6)
    # plant 2's stem and lower leaves are hidden below 9 cm, above the raised foot slab (8 cm)
    hidden = (owner == 2) & (pts[:, 2] < 0.09)
    pts, owner = pts[~hidden], owner[~hidden]
    ids = [f"P{i}" for i in range(6)]
    split = split_row(pts, ids)
    assert split.method == "stem_geodesic"
    assert any("regular spacing" in p for p in split.problems)
    assert [p.plant_id for p in split.plants] == ids
    for p, x in zip(split.plants, xs, strict=True):
        assert abs(p.position_m - x) < 0.03
        assert np.mean(owner[p.mask] == p.index) > 0.7
    # without the spacing prior the same row falls back to seed 003's density clustering
    off = split_row(pts, ids, RowParams(virtual_feet=False))
    assert off.method == "density_bbox" or len(off.plants) != 6 or any("fell back" in q for q in off.problems)


def test_the_spacing_comes_from_every_foot_found_not_only_the_ground_slab() -> None:
    # plants 1, 3 and 5 show their stems only above 3.5 cm, so the ground slab holds the feet of
    # 0, 2, 4 and 7 (gaps of two and three spacings: 0.26 m); plant 6 shows none below 9 cm
    pts, owner, xs = row(8)
    hidden = (np.isin(owner, [1, 3, 5]) & (pts[:, 2] < 0.035)) | ((owner == 6) & (pts[:, 2] < 0.09))
    pts, owner = pts[~hidden], owner[~hidden]
    ids = [f"P{i}" for i in range(8)]
    split = split_row(pts, ids)
    assert split.method == "stem_geodesic", split.problems
    assert [p.plant_id for p in split.plants] == ids
    assert abs(split.plants[6].position_m - xs[6]) < 0.03
    for p in split.plants:
        assert np.mean(owner[p.mask] == p.index) > 0.7


def test_a_stray_cluster_near_a_foot_is_not_another_plant() -> None:
    pts, owner, xs = row(5)
    rng = np.random.default_rng(7)
    # a clod / leaf-tip cluster 4 cm beside plant 1's foot (along the row) and 4 cm to the side,
    # 5.7 cm from the foot: further than min_spacing_m, closer than half the 0.13 m spacing
    clod = np.c_[xs[1] + 0.04 + rng.normal(0, 0.002, 60), 0.04 + rng.normal(0, 0.002, 60), rng.uniform(0.005, 0.015, 60)]
    hidden = (owner == 3) & (pts[:, 2] < 0.05)
    pts = np.vstack([pts[~hidden], clod])
    owner = np.r_[owner[~hidden], np.full(60, 1)]
    split = split_row(pts, [f"P{i}" for i in range(5)])
    pos = [p.position_m for p in split.plants]
    assert len(pos) == 5
    np.testing.assert_allclose(pos, xs, atol=0.03)


def test_a_missing_plant_goes_on_the_sowing_grid_not_halfway_between_mislocated_feet() -> None:
    from phenorig.analysis.segment.row import _gap_feet

    # a 0.13 m row of 10 with plant 4 missing; plant 3's foot found 5.8 cm short of its stem (a low
    # leaf in the raised slab) and plant 5's 2.4 cm long: their gap is 2.6 spacings
    x = 0.29 + 0.13 * np.arange(10)
    x[3] -= 0.058
    x[5] += 0.024
    feet = [np.array([xi, 0.01]) for i, xi in enumerate(x) if i != 4]
    got = _gap_feet(feet, np.array([1.0, 0.0]), 0.1245, 1)  # the median gap reads short
    assert len(got) == 1 and abs(got[0][0] - (0.29 + 0.13 * 4)) < 0.01
    # with feet that fit no grid (two in one slot) the gap is split evenly, as before
    odd = [np.array([0.0, 0.0]), np.array([0.02, 0.0]), np.array([0.39, 0.0])]
    got = _gap_feet(odd, np.array([1.0, 0.0]), 0.13, 2)
    assert sorted(round(float(g[0]), 3) for g in got) == [0.143, 0.267]


def test_the_spacing_holds_when_an_end_plant_shows_no_foot_in_the_ground_slab() -> None:
    """The held-out overlapping row R360 (seed offset 60, docs/traits.md): the last plant's stem
    shows only above the ground slab, so the slab's feet span 8 of the 9 gaps and their span over
    9 gaps read the spacing 12 % short; a leaf touching the ground 6 cm before the first plant's
    foot then passed the spacing rule as a foot, the plant with no stem in view got no virtual foot,
    and every plant after it was named with the id of the plant before it. The spacing whose whole multiples the gaps fit
    (``_slot_spacing``) reads 0.13 m, and the row splits into its 10 plants under their own ids."""
    from phenorig.analysis.segment.row import _nominal_spacing, _slot_spacing

    pts, owner, xs = row(10)
    rng = np.random.default_rng(3)
    hidden = ((owner == 9) & (pts[:, 2] < 0.03)) | ((owner == 5) & (pts[:, 2] < 0.09))
    tip = np.c_[xs[0] - 0.06 + rng.normal(0, 0.002, 60), 0.03 + rng.normal(0, 0.002, 60), rng.uniform(0.04, 0.055, 60)]
    pts = np.vstack([pts[~hidden], tip])
    owner = np.r_[owner[~hidden], np.full(60, 0)]
    ids = [f"P{i}" for i in range(10)]
    split = split_row(pts, ids)
    assert split.method == "stem_geodesic" and not any("ids assigned in row order" in p for p in split.problems), split.problems
    assert [p.plant_id for p in split.plants] == ids
    for p, x in zip(split.plants, xs, strict=True):
        assert abs(p.position_m - x) < 0.03, (p.plant_id, p.position_m, x)
    # the slab's feet of plants 0-4 and 6-8: a gap of two spacings among ones of one
    feet = [np.array([x, 0.0]) for i, x in enumerate(xs) if i not in (5, 9)]
    assert abs(_nominal_spacing(feet, np.array([1.0, 0.0]), 10) - 0.13) < 0.005
    # every other plant seen: the gaps are two spacings, the half spacing fits too but needs 16 slots
    assert abs(_slot_spacing(np.array([0.26, 0.13, 0.26, 0.39]), 9) - 0.13) < 1e-6


def test_a_plant_missing_from_the_middle_of_the_row_costs_only_its_own_id() -> None:
    """A listed plant that is not in the cloud (a gap in the row) leaves its slot on the row's sowing
    grid empty: the neighbours' blades that reach over it are one sheet, not a plant whose stem is
    hidden (``_stands_up``: they made a 2317-point phantom plant), the split keeps the stem feet (it
    fell back to seed 003's density clustering before) and the plants after the gap keep their ids
    (in row order each was named with the id of the plant before it, as the held-out row R360's last 4 plants were)."""
    from phenorig.analysis.segment.row import _id_slots, _stands_up

    pts, owner, xs = row(6)
    keep = owner != 3
    pts, owner = pts[keep], owner[keep]
    ids = [f"P{i}" for i in range(6)]
    split = split_row(pts, ids)
    assert split.method == "stem_geodesic", split.problems
    assert any("1 listed plant(s) with no points at their place" in p for p in split.problems), split.problems
    assert any("ids assigned by the row's sowing grid" in p for p in split.problems), split.problems
    assert [p.plant_id for p in split.plants] == ["P0", "P1", "P2", "P4", "P5"]
    for p in split.plants:
        assert np.mean(owner[p.mask] == int(p.plant_id[1:])) > 0.7
    # a hidden stem's whorl stands up over several cm, a blade across a gap does not
    assert not _stands_up(np.full(50, 0.108) + np.linspace(-0.003, 0.003, 50), RowParams().virtual_min_span_m)
    assert _stands_up(np.linspace(0.09, 0.16, 50), RowParams().virtual_min_span_m)
    # the first listed plant missing: the metadata order cannot place it, the ids shift and the
    # problem says which plant they took as missing and what the other reading would be
    pts, owner, _ = row(6)
    split = split_row(pts[owner != 0], ids)
    assert [p.plant_id for p in split.plants] == ["P0", "P1", "P2", "P3", "P4"]
    note = next(p for p in split.problems if "ids assigned" in p)
    assert "taken to be the last listed (P5)" in note and "if P0 is missing instead" in note, note
    # a plant missing inside the row is placed by the grid: no such note
    assert not any("taken to be the last listed" in p for p in split_row(pts[owner != 3], ids).problems)
    # more plants than listed, or positions on no grid: row order, said so
    assert _id_slots([0.0, 0.13, 0.26], 2) == ([0, 1, 2], "in row order")
    assert _id_slots([0.0, 0.02, 0.26], 4)[1] == "in row order"
    assert _id_slots([0.0, 0.13, 0.39, 0.52], 5) == ([0, 1, 3, 4], "by the row's sowing grid")


def test_a_weed_in_the_row_is_not_listed_and_the_plants_keep_their_ids() -> None:
    """One plant more than listed (a weed with a foot of its own between P2 and P3): the one off the
    sowing grid is named plant_07, not P3, and P3-P5 keep their ids (in row order each was named
    with the id of the plant after it)."""
    from phenorig.analysis.segment.row import _extra_plants

    pts, owner, xs = row(6)
    rng = np.random.default_rng(5)
    r, a = 0.03 * np.sqrt(rng.random(3000)), rng.uniform(0, 2 * np.pi, 3000)
    weed = np.c_[0.5 * (xs[2] + xs[3]) + r * np.cos(a), 0.02 + r * np.sin(a), rng.uniform(0.004, 0.05, 3000)]
    pts, owner = np.vstack([pts, weed]), np.r_[owner, np.full(3000, -1)]
    split = split_row(pts, [f"P{i}" for i in range(6)])
    assert [p.plant_id for p in split.plants] == ["P0", "P1", "P2", "plant_07", "P3", "P4", "P5"], split.problems
    assert any("1 off the row's sowing grid not listed (plant_07 at" in p for p in split.problems), split.problems
    for p in split.plants:
        if p.plant_id != "plant_07":
            assert np.mean(owner[p.mask] == int(p.plant_id[1:])) > 0.7
    assert np.mean(split.plants[3].mask[owner == -1]) > 0.8  # the weed's points
    # the one whose removal leaves a grid; between equal fits the smaller; positions on no grid: None
    assert _extra_plants([0.0, 0.13, 0.15, 0.26], [900, 900, 100, 900], 3) == [2]
    assert _extra_plants([0.0, 0.13, 0.13, 0.26], [900, 900, 100, 900], 3) == [2]
    assert _extra_plants([0.0, 0.13, 0.13, 0.26], [900, 100, 900, 900], 3) == [1]
    assert _extra_plants([0.0, 0.05, 0.07, 0.31], [900, 900, 900, 900], 3) is None
