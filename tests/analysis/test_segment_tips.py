"""Leaf splitting by persistent geodesic maxima (analysis.segment.geometry.persistent_maxima and
organs' ``split="persistence"``): touching leaves come out as separate leaves."""

from __future__ import annotations

import numpy as np

from phenorig.analysis.segment.geometry import geodesic_distance, persistent_maxima, radius_graph
from phenorig.analysis.segment.organs import OrganParams, segment_organs

RNG = np.random.default_rng(3)


def strip(p0: np.ndarray, p1: np.ndarray, width: float, n: int, side: np.ndarray) -> np.ndarray:
    """A flat ribbon from p0 to p1 (a leaf blade), ``width`` wide along ``side``."""
    side = side / np.linalg.norm(side)
    t = RNG.uniform(0, 1, n)[:, None]
    s = RNG.uniform(-0.5, 0.5, n)[:, None] * width
    return p0 + t * (p1 - p0) + s * side


def test_two_branches_of_a_y_are_two_maxima_and_a_bump_is_not() -> None:
    stemp = strip(np.array([0, 0, 0.0]), np.array([0, 0, 0.04]), 0.01, 1500, np.array([0, 1.0, 0]))
    a = strip(np.array([0, 0, 0.04]), np.array([0.06, 0, 0.09]), 0.01, 2500, np.array([0, 1.0, 0]))
    b = strip(np.array([0, 0, 0.04]), np.array([-0.05, 0, 0.1]), 0.01, 2500, np.array([0, 1.0, 0]))
    bump = strip(np.array([0.03, 0.0, 0.065]), np.array([0.03, 0.008, 0.069]), 0.006, 80, np.array([0, 0, 1.0]))
    pts = np.vstack([stemp, a, b, bump])
    g = radius_graph(pts, 0.004)
    geo = geodesic_distance(g, np.flatnonzero(pts[:, 2] < 0.002))
    lab, peaks, pers = persistent_maxima(g, geo, 0.015)
    assert len(peaks) == 2  # the two branch tips; the 8 mm bump is absorbed
    tips = pts[peaks]
    assert {int(np.sign(x)) for x in tips[:, 0]} == {-1, 1}
    la, lb = lab[len(stemp):len(stemp) + len(a)], lab[len(stemp) + len(a):len(stemp) + len(a) + len(b)]
    assert np.mean(la == np.bincount(la).argmax()) > 0.85 and np.mean(lb == np.bincount(lb).argmax()) > 0.85
    assert np.bincount(la).argmax() != np.bincount(lb).argmax()
    assert np.isinf(pers).sum() == 1 and np.nanmin(pers) > 0.04


def stem_with_leaves(leaves: list[tuple[float, float, float, float]], noise: float, bridge: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A 5 mm stem and straight 12 mm wide leaves (insertion z, azimuth rad, length, angle from the
    vertical): points and labels. ``bridge``: a blob of points joins the bases at azimuth 0 (the
    noisy shell of a fused stem, where a leaf and the one two nodes up touch)."""
    n_stem = 6000
    a = RNG.uniform(0, 2 * np.pi, n_stem)
    z = RNG.uniform(0.0, 0.1, n_stem)
    parts, labels = [np.c_[0.005 * np.cos(a), 0.005 * np.sin(a), z]], [np.ones(n_stem, int)]
    for k, (z0, az, length, angle) in enumerate(leaves):
        out = np.array([np.cos(az), np.sin(az), 0.0])
        p0 = 0.005 * out + [0, 0, z0]
        p1 = p0 + length * (np.sin(angle) * out + np.cos(angle) * np.array([0, 0, 1.0]))
        parts.append(strip(p0, p1, 0.012, int(40000 * length), np.array([-out[1], out[0], 0.0])))  # blade flat across
        labels.append(np.full(len(parts[-1]), k + 2))
    if bridge:
        n = 1500
        parts.append(np.c_[RNG.uniform(0.009, 0.03, n), RNG.uniform(-0.005, 0.005, n), RNG.uniform(0.012, 0.035, n)])
        labels.append(np.full(n, 2))
    pts = np.vstack(parts)
    return pts + RNG.normal(0, noise, pts.shape), np.concatenate(labels)


# leaf 1 and leaf 3 of a distichous maize on the same side, joined near the stem; leaf 2 opposite
SAME_SIDE = [(0.01, 0.0, 0.08, np.radians(55)), (0.018, np.pi, 0.1, np.radians(40)), (0.026, 0.0, 0.12, np.radians(25))]


def test_two_leaves_on_the_same_side_touching_near_the_stem_are_two() -> None:
    # in the noisy shell around the stem the two same-side leaves form one Euclidean cluster with a
    # single attachment; their tips are apart
    pts, truth = stem_with_leaves(SAME_SIDE, 0.0008, bridge=True)
    seg = segment_organs(pts, OrganParams(split="persistence"))
    assert seg.leaf_count == 3
    for i in range(1, 4):
        lab = truth[seg.leaf_mask(i)]
        assert np.mean(lab == np.bincount(lab).argmax()) > 0.85
    found = {int(np.bincount(truth[seg.leaf_mask(i)]).argmax()) for i in range(1, 4)}
    assert found == {2, 3, 4}


def test_persistence_split_beats_attachment_split_on_merged_bases() -> None:
    pts, _ = stem_with_leaves(SAME_SIDE, 0.0008, bridge=True)
    assert segment_organs(pts, OrganParams(split="persistence")).leaf_count == 3
    assert segment_organs(pts, OrganParams(split="geodesic")).leaf_count == 2


def test_short_leaf_lying_along_a_longer_one_from_the_stem_is_its_own_leaf() -> None:
    # maize leaf 1 lying on leaf 3 (same side) from the stem out and parting from it half-way: the
    # contact strip goes to leaf 3's basin, so leaf 1's basin only starts ~3 cm out, beyond
    # base_reach_m; it is still a leaf, because it starts within the inner half of its own length
    pts, truth = stem_with_leaves([(0.018, np.pi, 0.1, np.radians(40)), (0.03, 0.0, 0.15, np.radians(45))], 0.0006)
    out = np.array([1.0, 0, 0])
    d3 = np.sin(np.radians(45)) * out + np.cos(np.radians(45)) * np.array([0, 0, 1.0])
    p0 = 0.005 * out + [0, 0, 0.03 - 0.0025]  # 2.5 mm under leaf 3: one Euclidean cluster with it
    bend = p0 + 0.04 * d3
    tip = bend + 0.04 * np.array([np.cos(np.radians(10)), 0, -np.sin(np.radians(10))])  # parts, nearly flat
    side = np.array([0, 1.0, 0])
    leaf1 = np.vstack([strip(p0, bend, 0.01, 1200, side), strip(bend, tip, 0.01, 1400, side)])
    pts = np.vstack([pts, leaf1 + RNG.normal(0, 0.0006, leaf1.shape)])
    truth = np.concatenate([truth, np.full(len(leaf1), 9)])
    old = segment_organs(pts, OrganParams(base_fraction=0.0))  # base_reach_m alone, as before
    seg = segment_organs(pts, OrganParams())
    assert old.leaf_count == 2
    assert seg.leaf_count == 3
    found = [np.bincount(truth[seg.leaf_mask(i)], minlength=10) for i in range(1, 4)]
    own = [int(f.argmax()) for f in found]
    assert sorted(own) == [2, 3, 9]
    leaf1_found = found[own.index(9)]
    # the part beyond the contact (its far half) is found; the contact strip stays with leaf 3
    assert leaf1_found[9] >= 0.4 * len(leaf1) and leaf1_found[9] >= 0.85 * leaf1_found.sum()


def tapered(p0: np.ndarray, p1: np.ndarray, width: float, n: int, side: np.ndarray) -> np.ndarray:
    """A ribbon from p0 to p1 narrowing from ``width`` to a point (a maize blade's tip half)."""
    side = side / np.linalg.norm(side)
    t = np.sqrt(RNG.uniform(0, 1, n))[:, None]  # uniform over the triangle: denser where it is wide
    t = 1.0 - t
    s = RNG.uniform(-0.5, 0.5, n)[:, None] * width * (1.0 - t)
    return p0 + t * (p1 - p0) + s * side


def test_min_cut_parts_two_blobs_at_their_bridge() -> None:
    from phenorig.analysis.segment.geometry import min_cut_side

    a = RNG.uniform(0, 0.02, (1500, 3)) * [1, 1, 0.1]
    b = a + [0.05, 0, 0]
    bridge = np.c_[np.linspace(0.02, 0.05, 40), np.full(40, 0.01), np.full(40, 0.001)]
    pts = np.vstack([a, b, bridge])
    side = min_cut_side(radius_graph(pts, 0.0025), np.flatnonzero(pts[:, 0] < 0.002), np.flatnonzero(pts[:, 0] > 0.068))
    assert side[: len(a)].all() and not side[len(a) : 2 * len(a)].any()


def test_upper_leaf_whose_tip_rests_on_the_lower_one_is_its_own_leaf() -> None:
    # Kinect v2 M113: leaves 6 and 8 (same side, based 7 cm apart) came out as one 0.69 m leaf: the
    # upper one's tip lies on the lower one's blade, so the geodesic distance from the stem runs on
    # over it and it has no tip of its own. Two attachments 3.5 cm apart: the minimum cut parts
    # them at the narrow tip, where a nearest-base split gave the upper leaf 29 % of the lower one
    out, up, side = np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, 1.0, 0])
    d1 = np.sin(np.radians(55)) * out + np.cos(np.radians(55)) * up
    p0 = 0.005 * out + [0, 0, 0.01]
    lower = strip(p0, p0 + 0.17 * d1, 0.014, 7000, side)
    q0 = 0.005 * out + [0, 0, 0.045]
    bend = q0 + 0.06 * (np.sin(np.radians(20)) * out + np.cos(np.radians(20)) * up)
    rest = p0 + 0.12 * d1 + 0.002 * np.cross(side, d1)  # 2 mm above the lower blade: on it in the cloud
    upper = np.vstack([strip(q0, bend, 0.012, 1800, side), tapered(bend, rest, 0.012, 1200, side)])
    n_stem = 6000
    a, z = RNG.uniform(0, 2 * np.pi, n_stem), RNG.uniform(0.0, 0.1, n_stem)
    stem = np.c_[0.005 * np.cos(a), 0.005 * np.sin(a), z]
    pts = np.vstack([stem, lower, upper])
    pts = pts + RNG.normal(0, 0.0006, pts.shape)
    truth = np.concatenate([np.ones(n_stem, int), np.full(len(lower), 2), np.full(len(upper), 3)])
    off = segment_organs(pts, OrganParams(attachment_split_dz_m=0.0))
    seg = segment_organs(pts, OrganParams())
    assert off.leaf_count == 1
    assert seg.leaf_count == 2
    for i, own in ((1, 2), (2, 3)):
        lab = truth[seg.leaf_mask(i)]
        assert np.bincount(lab).argmax() == own and np.mean(lab == own) > 0.9
        assert np.mean(seg.leaf_mask(i)[truth == own]) > 0.85
