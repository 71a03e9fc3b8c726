"""Organ segmentation (analysis.segment.organs, region_growing) on simulator plants sampled as clouds."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.errors import SegmentationError
from phenorig.analysis.segment.organs import LABEL_STEM, OrganParams, _petiole_strand, segment_organs
from phenorig.analysis.segment.region_growing import RegionGrowingParams, region_growing
from phenorig.sim.plants import build_plant, plant_rng
from phenorig.sim.spec import PlantSpec


def sample(model, n: int, noise_m: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Surface samples of the plant triangles (labels >= 1) with Gaussian noise, and their labels."""
    return model.sample_surface(n, noise_m, np.random.default_rng(seed))


def plant(species: str, leaves: int, seed: int):
    return build_plant(PlantSpec(id=f"p{seed}", species=species, leaves=leaves), np.random.default_rng(seed))


@pytest.mark.parametrize(("leaves", "seed"), [(4, 2), (7, 5)])
def test_maize_leaves_counted_and_separated(leaves: int, seed: int) -> None:
    pts, truth = sample(plant("maize", leaves, seed), 80_000, 0.001, seed)
    seg = segment_organs(pts, OrganParams(species="maize"))
    assert seg.leaf_count == leaves
    # each found leaf is (mostly) one true leaf, and bottom-up order matches the simulator's
    for i in range(1, leaves + 1):
        lab = truth[seg.leaf_mask(i)]
        assert np.mean(lab == i + 1) > 0.9, f"leaf {i} purity"
    assert np.mean(truth[seg.stem_mask] == LABEL_STEM) > 0.7
    assert list(seg.insertions_z) == sorted(seg.insertions_z)
    assert abs(seg.stem.top_z - plant("maize", leaves, seed).stem.top_z) < 0.015


def test_sugar_beet_rosette() -> None:
    pts, truth = sample(plant("sugar_beet", 6, 1), 80_000, 0.001, 1)
    seg = segment_organs(pts, OrganParams(species="sugar_beet"))
    assert seg.leaf_count == 6
    purities = []
    for i in range(1, 7):
        lab = truth[seg.leaf_mask(i)]
        purities.append(np.mean(lab == np.bincount(lab).argmax()))
    assert min(purities) > 0.85


def test_region_growing_splits_a_crease() -> None:
    # two flat 6 x 6 cm sheets meeting at 90 degrees: one region each
    rng = np.random.default_rng(0)
    a = np.c_[rng.uniform(0, 0.06, 3000), rng.uniform(0, 0.06, 3000), np.zeros(3000)]
    b = np.c_[rng.uniform(0, 0.06, 3000), np.zeros(3000), rng.uniform(0.002, 0.06, 3000)]
    lab = region_growing(np.vstack([a, b]), RegionGrowingParams(angle_deg=10.0))
    la, lb = lab[:3000], lab[3000:]
    assert np.bincount(la[la >= 0]).argmax() != np.bincount(lb[lb >= 0]).argmax()
    assert np.mean(la == np.bincount(la[la >= 0]).argmax()) > 0.9


def test_region_growing_method_runs_and_counts_leaves() -> None:
    pts, _ = sample(plant("maize", 4, 2), 60_000, 0.0005, 2)
    seg = segment_organs(pts, OrganParams(method="region_growing"))
    assert seg.method == "region_growing"
    assert seg.leaf_count >= 1


def test_region_growing_on_a_noisy_cloud_says_why_it_found_nothing() -> None:
    """At the fused cloud's 1 mm of noise seed 002's method grows no region: a typed error naming
    the method and the default to use, not an empty plant whose every trait then fails."""
    pts, _ = sample(plant("maize", 4, 2), 60_000, 0.001, 2)
    with pytest.raises(SegmentationError, match="grew no region.*stem_cylinder"):
        segment_organs(pts, OrganParams(method="region_growing"))


@pytest.mark.parametrize("n", [0, 5])
def test_tiny_cloud_is_a_typed_error(n: int) -> None:
    with pytest.raises(SegmentationError, match="points"):
        segment_organs(np.random.default_rng(0).random((n, 3)) * 0.1)


def test_flat_soil_only_cloud_is_a_typed_error() -> None:
    rng = np.random.default_rng(0)
    soil = np.c_[rng.uniform(-0.1, 0.1, 5000), rng.uniform(-0.1, 0.1, 5000), rng.normal(0, 0.0005, 5000)]
    with pytest.raises(SegmentationError, match="no plant"):
        segment_organs(soil)


def test_unknown_species_and_method_named() -> None:
    pts = np.random.default_rng(0).random((500, 3)) * 0.1
    with pytest.raises(SegmentationError, match="species"):
        segment_organs(pts, OrganParams(species="rice"))
    with pytest.raises(SegmentationError, match="method"):
        segment_organs(pts, OrganParams(method="magic"))


def test_sugar_beet_blade_on_an_unresolved_petiole_stays_a_leaf() -> None:
    # leaf 3 is cut out from 9 to 12 cm from the axis (a petiole thinner than the camera resolves):
    # its blade is a cluster of its own, beyond the reach of an attached leaf (crown_clear_m +
    # attach_max_m) but 3 cm from the rosette; a blob 30 cm away is not this plant's
    pts, truth = sample(plant("sugar_beet", 6, 1), 80_000, 0.001, 1)
    r = np.hypot(pts[:, 0], pts[:, 1])
    gap = (truth == 4) & (r > 0.09) & (r < 0.12)
    blade = (truth == 4) & (r >= 0.12)
    far = np.random.default_rng(3).normal([0.3, 0.0, 0.05], 0.01, (3000, 3))
    cloud = np.vstack([pts[~gap], far])
    blade_in_cloud = np.concatenate([blade[~gap], np.zeros(len(far), bool)])
    far_in_cloud = np.concatenate([np.zeros((~gap).sum(), bool), np.ones(len(far), bool)])
    assert blade_in_cloud.sum() > 1000
    seg = segment_organs(cloud, OrganParams(species="sugar_beet"))
    assert np.mean(seg.labels[blade_in_cloud] >= 2) > 0.95
    assert np.all(seg.labels[far_in_cloud] == 0)
    dropped = segment_organs(cloud, OrganParams(species="sugar_beet", detached_join_m=0.0))
    assert np.mean(dropped.labels[blade_in_cloud] >= 2) < 0.05


@pytest.mark.parametrize("seed", [0, 3])
def test_sugar_beet_young_leaf_on_an_older_petiole_is_split_off(seed: int) -> None:
    # 2/5 phyllotaxis: the youngest leaves rise above the petioles of leaves five older and their
    # blades rest on them; the pair leaves the crown zone together and the young tip is no geodesic
    # maximum, so only _split_neck (the petiole's strand beside the blade, or the neck of the pair's
    # width profile) separates them
    model = plant("sugar_beet", 10, seed)
    pts, truth = model.sample_surface(150_000, 0.0015, np.random.default_rng(seed))
    seg = segment_organs(pts, OrganParams(species="sugar_beet"))
    merged = segment_organs(pts, OrganParams(species="sugar_beet", neck_ratio=0.0))
    assert seg.leaf_count == 10
    assert merged.leaf_count == 9
    # every true leaf is (mostly) one found leaf of its own
    owners = [np.bincount(seg.labels[truth == k + 1]).argmax() for k in range(1, 11)]
    assert len(set(owners)) == 10 and min(owners) >= 2


def test_sugar_beet_young_blade_reaching_the_older_blade_is_split_off_by_the_petiole_strand() -> None:
    # the accuracy benchmark's B204: leaf 13 (7.5 cm) rests on leaf 8's petiole from the crown out
    # to leaf 8's blade, so the pair's width never narrows to a neck and the neck split leaves them
    # one leaf; in cross-section they are two pieces, the blade's and the petiole's, along the way
    model = build_plant(PlantSpec(id="B204_0", species="sugar_beet", leaves=14), plant_rng(204, 0))
    pts, truth = model.sample_surface(150_000, 0.0015, np.random.default_rng(0))
    seg = segment_organs(pts, OrganParams(species="sugar_beet"))
    neck_only = segment_organs(pts, OrganParams(species="sugar_beet", petiole_strands=False))
    assert neck_only.leaf_count == 13
    assert seg.leaf_count == 14
    young, older = (np.bincount(seg.labels[truth == k + 1]).argmax() for k in (13, 8))
    assert young != older and min(young, older) >= 2
    assert np.mean(seg.labels[truth == 14] == young) > 0.8
    # beyond the crown zone (where the petioles are recovered inward) the young leaf holds next to
    # nothing of the petiole it rested on
    axis = np.median(pts[truth == LABEL_STEM][:, :2], axis=0)
    out = np.hypot(*(pts[:, :2] - axis).T) > OrganParams().crown_clear_m
    stray = np.sum((seg.labels == young) & (truth == 9) & out)
    assert stray < 0.05 * np.sum((seg.labels == young) & (truth == 14) & out)


def _strand_pair(blade_from_m: float, blade_width_m: float = 0.03) -> tuple[np.ndarray, np.ndarray]:
    """A 3 mm petiole along x from the crown zone (x = 0) and, 8 mm above it, a blade
    ``blade_width_m`` wide from ``blade_from_m`` to 8 cm beyond (4 mm wide: a second petiole);
    bins of 5 mm along x stand in for the geodesic ones."""
    rng = np.random.default_rng(0)
    x = rng.uniform(0.0, 0.16, 6000)
    a = rng.uniform(0.0, 2 * np.pi, 6000)
    tube = np.c_[x, 0.003 * np.cos(a), 0.003 * np.sin(a)]
    xb = rng.uniform(blade_from_m, blade_from_m + 0.08, 12000)
    blade = np.c_[xb, rng.uniform(-blade_width_m / 2, blade_width_m / 2, 12000), np.full(12000, 0.008)]
    p = np.vstack([tube, blade])
    return p, (p[:, 0] / 0.005).astype(np.int64)


def test_petiole_strand_starts_at_the_crown() -> None:
    # a young blade lies on the older petiole from the crown out: the strand runs from there
    p, bins = _strand_pair(0.0)
    strand = _petiole_strand(p, bins, OrganParams(species="sugar_beet"))
    assert strand is not None
    track, last = strand
    assert last >= 15  # the blade ends at 8 cm: bin 16
    assert np.abs(track[:, 1:]).max() < 0.003  # the course is the petiole's axis, not the blade's
    # the same two pieces beginning 10 cm out are a blade parting in two far from the crown (D435i
    # B203 leaf 2, a cupped blade), not a young leaf resting on a petiole
    p, bins = _strand_pair(0.1)
    assert _petiole_strand(p, bins, OrganParams(species="sugar_beet")) is None
    # two petioles side by side: no blade beside either
    p, bins = _strand_pair(0.0, blade_width_m=0.004)
    assert _petiole_strand(p, bins, OrganParams(species="sugar_beet")) is None


@pytest.mark.parametrize("seed", [1, 14])
def test_sugar_beet_strand_split_leaves_every_leaf_whole(seed: int) -> None:
    # 14-leaf simulator rosettes where the neck split leaves a young leaf on its older petiole (13
    # leaves) and a strand split without its checks cut a curled young blade along itself (15)
    model = plant("sugar_beet", 14, seed)
    pts, truth = model.sample_surface(150_000, 0.0015, np.random.default_rng(seed))
    seg = segment_organs(pts, OrganParams(species="sugar_beet"))
    assert segment_organs(pts, OrganParams(species="sugar_beet", petiole_strands=False)).leaf_count == 13
    assert seg.leaf_count == 14
    owners = [np.bincount(seg.labels[truth == k + 1]).argmax() for k in range(1, 15)]
    assert len(set(owners)) == 14 and min(owners) >= 2


def test_sugar_beet_blade_parted_along_its_midrib_stays_one_leaf() -> None:
    # a 5 mm strip beside leaf 3's midrib is missing over the outer half of the leaf (mixed returns
    # down a crease, Kinect B203): the half-blade beyond it is connected to nothing, lies beside
    # the other half over its whole length and has no point in the petiole ring
    from phenorig.analysis.traits.leaf import develop

    model = plant("sugar_beet", 6, 1)
    pts, truth = sample(model, 80_000, 0.001, 1)
    mid = model.leaves[3].midrib
    m = np.flatnonzero(truth == 5)
    s, off, seg = develop(pts[m], mid)
    lat = np.cross([0.0, 0.0, 1.0], mid[seg + 1] - mid[seg])
    side = (off * lat).sum(axis=1) / np.linalg.norm(lat, axis=1)
    outer = s > 0.45 * np.linalg.norm(np.diff(mid, axis=0), axis=1).sum()
    keep = np.ones(len(pts), bool)
    keep[m[outer & (side > -0.001) & (side < 0.004)]] = False
    half = np.zeros(len(pts), bool)
    half[m[outer & (side >= 0.004)]] = True
    seg_on = segment_organs(pts[keep], OrganParams(species="sugar_beet"))
    seg_off = segment_organs(pts[keep], OrganParams(species="sugar_beet", split_blade_contact=0.0))
    assert seg_off.leaf_count == 7  # the half-blade as a leaf of its own
    assert seg_on.leaf_count == 6
    owner = np.bincount(seg_on.labels[((truth == 5) & ~half)[keep]]).argmax()
    assert np.mean(seg_on.labels[half[keep]] == owner) > 0.95


@pytest.mark.parametrize("leaf", [0, 1, 2])
def test_sugar_beet_petiole_stub_joins_its_blade(leaf: int) -> None:
    # the blade's first 1.5 cm is missing (the depth edge erosion took it): the petiole comes out
    # as a tube of its own and the blade as a detached cluster; the stub is no leaf
    model = plant("sugar_beet", 6, 1)
    pts, truth = sample(model, 80_000, 0.001, 1)
    keep = np.linalg.norm(pts - model.leaves[leaf].midrib[0], axis=1) >= 0.015
    seg = segment_organs(pts[keep], OrganParams(species="sugar_beet"))
    stubs_kept = segment_organs(pts[keep], OrganParams(species="sugar_beet", stub_max_aspect=0.0))
    assert seg.leaf_count == 6
    assert stubs_kept.leaf_count == 7
    mine = seg.labels[truth[keep] == leaf + 2]
    assert np.mean(mine == np.bincount(mine).argmax()) > 0.9  # the petiole is a third of the leaf: apart, ~0.65


@pytest.mark.parametrize(("leaves", "seed"), [(9, 0), (8, 1)])
def test_maize_apex_above_a_whorl_is_stem_not_a_leaf(leaves: int, seed: int) -> None:
    # the stem's points 2-7 cm below the apex pushed out into a sleeve twice as wide (a fused whorl of
    # young leaves): the ring tracker stops there, the apex above comes out with the youngest leaf,
    # and the tip split gives it a piece of its own that never reaches out from the axis
    model = plant("maize", leaves, seed)
    pts, truth = sample(model, 150_000, 0.0015, seed)
    top = model.stem.top_z
    sleeve = (truth == LABEL_STEM) & (pts[:, 2] > top - 0.07) & (pts[:, 2] < top - 0.02)
    centre = np.median(pts[truth == LABEL_STEM, :2], axis=0)
    pts[sleeve, :2] = centre + (pts[sleeve, :2] - centre) * 2.2
    apex = (truth == LABEL_STEM) & (pts[:, 2] >= top - 0.02)
    seg = segment_organs(pts, OrganParams(species="maize"))
    assert seg.stem.top_z < top - 0.05  # the tracker did stop at the sleeve
    assert seg.leaf_count == leaves
    assert np.mean(seg.labels[apex] == LABEL_STEM) > 0.95
    unchecked = segment_organs(pts, OrganParams(species="maize", min_leaf_reach_m=0.0))
    assert unchecked.leaf_count == leaves + 1 and np.mean(unchecked.labels[apex] == LABEL_STEM) < 0.05
