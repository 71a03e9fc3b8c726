"""Stem tracking through a node whose leaf base hides the stem (analysis.segment.organs.track_stem)."""

from __future__ import annotations

import numpy as np

from phenorig.analysis.segment.organs import OrganParams, track_stem


def cylinder(r: float, z0: float, z1: float, n: int, rng: np.random.Generator, noise: float = 0.0005) -> np.ndarray:
    a = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(z0, z1, n)
    rr = r + rng.normal(0, noise, n)
    return np.c_[rr * np.cos(a), rr * np.sin(a), z]


def cupped_blade(z0: float, rho0: float, n: int, rng: np.random.Generator) -> np.ndarray:
    """The youngest blade leaving the top node at ``z0``: cupped round the axis over 200 deg, on one
    side of it, slowly leaving it (2 cm out per 10 cm up)."""
    z, phi = rng.uniform(z0, z0 + 0.06, n), rng.uniform(-np.radians(100), np.radians(100), n)
    rho = rho0 + 0.02 * (z - z0) + rng.normal(0, 0.0005, n)
    return np.c_[rho * np.cos(phi), rho * np.sin(phi), z]


def test_stem_is_followed_above_a_sheath_that_hides_it() -> None:
    # stem r = 8 mm up to 25 cm; from 15 to 17.5 cm a leaf base wraps it (a sleeve of r = 14 mm, the
    # stem itself not seen there): the ring "grows" over 6 slabs, then the stem is seen again
    rng = np.random.default_rng(0)
    stem_lo = cylinder(0.008, 0.0, 0.15, 30_000, rng)
    sleeve = cylinder(0.014, 0.15, 0.175, 6_000, rng)
    stem_hi = cylinder(0.0075, 0.175, 0.25, 15_000, rng)
    st = track_stem(np.vstack([stem_lo, sleeve, stem_hi]), OrganParams(species="maize"))
    assert st.top_z > 0.24
    assert abs(st.radius_m - 0.008) < 0.0015
    # the slabs resume on the stem above the sleeve, not on the sleeve
    hi = st.slabs[st.slabs[:, 0] > 0.18]
    assert len(hi) > 5 and np.all(hi[:, 3] < 0.0095)


def test_stem_ends_where_no_ring_is_seen_again() -> None:
    # the same stem ending at 15 cm under a wide whorl (r = 25 mm) with nothing stem-like above
    rng = np.random.default_rng(1)
    stem = cylinder(0.008, 0.0, 0.15, 30_000, rng)
    whorl = cylinder(0.025, 0.15, 0.22, 10_000, rng)
    st = track_stem(np.vstack([stem, whorl]), OrganParams(species="maize"))
    assert 0.14 <= st.top_z <= 0.16



def test_stem_ends_at_the_apex_not_up_the_youngest_blade() -> None:
    # a stem (r = 5 mm) ending at 4.3 cm, and the youngest blade leaving the top node at 3.5 cm
    # cupped round the axis over 200 deg and slowly leaving it: within the ring's reach the blade
    # fits a ring too (radius and centre pass), but every point lies on one side of the axis
    rng = np.random.default_rng(2)
    stem = cylinder(0.005, 0.0, 0.043, 8_000, rng)
    pts = np.vstack([stem, cupped_blade(0.035, 0.0055, 8_000, rng)])
    without = track_stem(pts, OrganParams(species="maize", onesided_slabs=0))
    st = track_stem(pts, OrganParams(species="maize"))
    assert without.top_z > 0.08  # the ring test alone follows the blade
    assert 0.039 <= st.top_z <= 0.05


def test_a_stem_hidden_on_one_side_below_a_node_goes_on_to_its_apex() -> None:
    """A 4 mm stem up to 4.4 cm with a 130 deg arc not seen from 1.5 to 3.1 cm (a leaf base hiding
    it from a two-sided row's views; held-out row R321_9: rings seen in 56-62 % of the sectors, with
    empty arcs of 6-8 sectors) and whose youngest blade leaves the apex cupped on one side: the
    one-sided run below the node is not the apex, because the stem is seen all round again above
    it; the blade above the apex still ends it."""
    rng = np.random.default_rng(4)
    stem = cylinder(0.004, 0.0, 0.044, 12_000, rng)
    off_axis = np.abs(np.angle(np.exp(1j * (np.arctan2(stem[:, 1], stem[:, 0]) - np.pi))))
    hidden = (stem[:, 2] > 0.015) & (stem[:, 2] < 0.031) & (off_axis < np.radians(65))
    pts = np.vstack([stem[~hidden], cupped_blade(0.04, 0.0045, 8_000, rng)])
    before = track_stem(pts, OrganParams(species="maize", round_again_slabs=0))
    st = track_stem(pts, OrganParams(species="maize"))
    assert before.top_z < 0.025  # ended in the hidden stretch
    assert 0.040 <= st.top_z <= 0.052


def _hide_arc(stem: np.ndarray, bands: list[tuple[float, float]]) -> np.ndarray:
    """Drop the points of a 130 deg arc of ``stem`` (facing -x) within each (z0, z1) band."""
    off_axis = np.abs(np.angle(np.exp(1j * (np.arctan2(stem[:, 1], stem[:, 0]) - np.pi))))
    hidden = np.zeros(len(stem), dtype=bool)
    for z0, z1 in bands:
        hidden |= (stem[:, 2] >= z0) & (stem[:, 2] < z1) & (off_axis < np.radians(65))
    return stem[~hidden]


def test_round_slabs_between_one_sided_ones_still_resume_the_stem() -> None:
    """A 3 mm stem up to 5 cm hidden on one side over three 4 mm slabs from 1.5 cm, then on every
    other slab up to the apex (held-out two-sided row R341_3: empty arcs of 3-4 and 5-7 sectors
    alternating for 3 cm; its stem ended at 19 mm of 50): two round slabs among three in a row
    resume the stem; requiring them adjacent ends it in the first hidden stretch."""
    rng = np.random.default_rng(5)
    stem = cylinder(0.003, 0.0, 0.05, 12_000, rng)
    # tracking slabs start at the soil tolerance (3 mm) and are 4 mm high
    bands = [(0.015, 0.027)] + [(z, z + 0.004) for z in (0.031, 0.039, 0.047)]
    pts = np.vstack([_hide_arc(stem, bands), cupped_blade(0.046, 0.0035, 8_000, rng)])
    adjacent = track_stem(pts, OrganParams(species="maize", round_again_window=2))
    st = track_stem(pts, OrganParams(species="maize"))
    assert adjacent.top_z < 0.02
    assert 0.045 <= st.top_z <= 0.06


def test_a_foot_wrapped_by_a_leaf_base_does_not_end_a_thinner_stem() -> None:
    """A 3 mm stem up to 5 cm whose foot, to 1.2 cm, is wrapped by the first leaf's base (a sleeve
    of 9 mm radius hiding it; held-out two-sided row R341_6: foot ring 10 mm on a 2.5 mm stem): the
    stem's rings above fail the taper bound against the foot's radius and the stem ended at the
    foot; a ring under half that radius, seen all round, restarts the radius, and the foot's slabs
    are narrowed to 1.6 x it."""
    rng = np.random.default_rng(6)
    sleeve = cylinder(0.009, 0.0, 0.012, 4_000, rng)
    stem = cylinder(0.003, 0.012, 0.05, 12_000, rng)
    pts = np.vstack([sleeve, stem, cupped_blade(0.046, 0.0035, 8_000, rng)])
    before = track_stem(pts, OrganParams(species="maize", thin_ring_coverage=0.0))
    st = track_stem(pts, OrganParams(species="maize"))
    assert before.top_z < 0.02
    assert 0.045 <= st.top_z <= 0.06
    assert np.all(st.slabs[:, 3] < 1.6 * 0.003 + 0.0015)
    assert abs(st.radius_m - 0.003) < 0.001


def test_an_upright_top_cut_off_from_a_short_stem_is_kept_as_stem() -> None:
    # a top-down view of a seedling: its stem (r = 3 mm) seen only up to 2 cm, a leaf leaving it at
    # 1.5 cm and running 10 cm out, and the youngest leaf standing upright beside the axis from 5 to
    # 11 cm, cut off from the rest by the hidden stem: it reaches too little out to be a leaf and
    # touches none, so it was scene and the plant's top (its height) was lost
    from phenorig.analysis.segment.organs import LABEL_SCENE, LABEL_STEM, segment_organs

    rng = np.random.default_rng(5)
    stem = cylinder(0.003, 0.0, 0.02, 3_000, rng)
    s = rng.uniform(0.0, 0.10, 6_000)
    leaf = np.c_[0.004 + s, rng.uniform(-0.008, 0.008, 6_000), 0.015 + 0.3 * s]
    z = rng.uniform(0.05, 0.11, 3_000)
    top = np.c_[rng.uniform(-0.004, 0.004, 3_000), 0.004 + 0.02 * (z - 0.05) + rng.normal(0, 0.0005, 3_000), z]
    pts = np.vstack([stem, leaf, top])
    is_top = np.arange(len(pts)) >= len(stem) + len(leaf)
    params = OrganParams(species="maize", detached_leaves=True)
    seg = segment_organs(pts, params)
    assert seg.leaf_count == 1
    assert np.mean(seg.labels[is_top] == LABEL_STEM) > 0.9
    assert pts[seg.labels != LABEL_SCENE, 2].max() > 0.105  # the height keeps the top
    off = segment_organs(pts, OrganParams(species="maize", detached_leaves=True, apex_stem=False))
    assert np.mean(off.labels[is_top] == LABEL_SCENE) > 0.9
