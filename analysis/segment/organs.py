"""Stem vs leaves and individual leaves, bottom-up by insertion height (maize and sugar beet).

Why not region growing alone: seeds 001/002 grow regions on normals, which splits curved maize
leaves into many regions and, worse, merges a leaf's base with the stem it hugs. What separates the
leaves of a maize seedling is the stem: once the stem tube is taken out, the blades are (almost
always) separate Euclidean clusters. So the default ``method="stem_cylinder"``:

1. voxel grid (seed 001 / seed 003 voxel filter) for speed; soil below ``soil_tolerance_m`` dropped;
2. the stem is tracked upward slab by slab as a ring around the axis found at its foot: leaves only
   ever lie outside the stem, so the innermost points of every azimuth sector are stem surface; it
   ends where the ring is seen in too few sectors or grows (a whorl of leaves, not a tapering stem)
   and is not seen again within ``max_gap_m`` above (a leaf base wrapping the stem at a node hides
   it over 2-3 cm; the simulator's stem, like a real one, goes on to the apex above the last node),
   or where the points about the axis turn one-sided: above the apex the youngest blade, rising
   steeply from the top node, still passes within the ring's reach and fits a ring, but a stem
   seen from all round the turntable has points on every side while a blade beside the axis
   leaves an empty arc (``onesided_sectors`` of 16 sectors holding under 5 % of the slab's points,
   in ``onesided_slabs`` slabs in a row; on the accuracy benchmark's fused stems the empty arc is
   1-4 sectors below the apex, 5-8 above it on 640x480 D435i seedlings, whose stems otherwise ran
   on 3-5 cm into the youngest leaf), unless the ring is seen all round again within ``max_gap_m``
   above (``round_again_slabs`` among ``round_again_window``, :func:`_round_again`: a leaf base hid
   one side); a round ring under half the tracked radius restarts it (:func:`_thinner_ring`: a first
   leaf's base wrapping the foot made the first rings wider than the stem)
   — sugar beet has a ``crown`` instead: the dome of the beet top at the rosette centre;
3. points on the stem surface (within ``surface_tolerance_m``; maize: the rings' noise-fitted
   shell, :func:`_refine_rings`) or inside it are stem;
4. the rest, beyond a small margin around the noisy stem surface (``Stem.zone_shell_m``), is
   clustered (Euclidean, seed 001 / seed 002); a cluster that still holds several leaves is split by its leaf tips (``split="persistence"``):
   the geodesic distance over the surface from where the cluster leaves the stem zone grows along
   every leaf to its tip, so each leaf is one maximum that persists (0-dim persistence, ToMATo rule)
   by at least ``tip_persistence_m`` and starts within ``base_reach_m`` of the stem (or, a leaf lying
   along a longer one from the stem out, within ``base_fraction`` of its tip's distance); its basin is
   the leaf. This splits leaves merged in the noisy shell of a fused stem (a leaf and the one two
   nodes up on the same side), which have one attachment only. A maize cluster with a single tip
   that leaves the stem at two heights is two leaves the other way round (the upper one's tip
   resting on the lower one's blade) and is parted at the narrowest band between the two
   attachments (:func:`_two_bases`, a minimum cut). ``split="geodesic"`` (separate
   attachments near the stem, geodesic assignment) and ``split="region_growing"`` (seeds 001/002's
   region growing on normals and curvature with Euclidean recovery) are kept for comparison; the
   margin's points go back to the leaves they touch;
   — sugar beet: a young leaf resting on the petiole of the leaf five older (2/5 phyllotaxis) is
   split off at the neck of the pair's width profile (:func:`_split_neck`), a tube-shaped
   petiole stub cut off its blade joins that blade (:func:`_join_petiole_stubs`), and a half-blade
   parted from its other half down the midrib joins it (:func:`_join_split_blades`);
5. clusters too small to be a leaf (or, maize, reaching less than ``min_leaf_reach_m`` out beyond the
   stem zone: a leaf base cut off by a gap of a sparse ToF cloud, a piece of the whorl) go to the
   nearest leaf when touching one (seed 002 recovery); so do the pieces of the tip split that reach
   no farther out, except above the tracked stem top: there such a piece is the stem's apex, which
   the youngest leaf carried into its cluster, and is stem (the tracker stops in the whorl of a
   fused 10-leaf maize up to 6 cm below the apex, and the apex counted as a leaf); a leaf-sized
   such cluster above the stem top that touches no leaf is the plant's top too, and is stem rather
   than scene (``apex_stem``: a top-down view of a seedling whose stem the tracker lost near the
   foot, the upright youngest leaf cut off from the rest by the hidden stem);
6. leaves are numbered bottom-up by insertion height: the lowest height at which the blade leaves
   the stem zone (maize), the z of the leaf point nearest the axis (sugar beet).

``method="region_growing"`` runs seed 002's pipeline unchanged (region growing + recovery on the
whole plant, the stem being the region nearest the axis) for comparison on the benchmark.
Labels follow the simulator's contract (docs/sim.md): 0 scene/unassigned, 1 stem (or crown),
``leaf_index + 1`` for leaf ``leaf_index``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from phenorig.analysis.errors import SegmentationError
from phenorig.analysis.segment.geometry import (
    Voxelised,
    azimuth_sectors,
    geodesic_assign,
    geodesic_distance,
    min_cut_side,
    noisy_circle,
    normals_and_curvature,
    persistent_maxima,
    radius_components,
    radius_graph,
    voxel_down,
)
from phenorig.analysis.segment.region_growing import RegionGrowingParams, recover, region_growing

if TYPE_CHECKING:
    from scipy.sparse import coo_matrix

LABEL_SCENE = 0
LABEL_STEM = 1
SPECIES = ("maize", "sugar_beet")


def leaf_label(leaf_index: int) -> int:
    """Label of leaf ``leaf_index`` (1-based, bottom-up), as in the simulator."""
    return leaf_index + 1


@dataclass(frozen=True)
class OrganParams:
    species: str = "maize"
    method: str = "stem_cylinder"  # or "region_growing" (seed 002 as published)
    voxel_m: float = 0.002
    soil_tolerance_m: float = 0.003
    slab_m: float = 0.004  # stem tracking slab height
    foot_height_m: float = 0.006  # slab above the soil where the stem foot is found
    surface_tolerance_m: float = 0.0018  # |distance to axis - radius| below this is stem surface
    ring_radius: str = "noisy_circle"  # maize: the rings' radius from a Rice + clutter fit (_refine_rings); or "median"
    shell_sigmas: float = 2.5  # ... and the stem shell this many of its fitted sigma
    ring_fit_min_points: int = 50
    ring_fit_max_points: int = 1500
    ring_fit_max_clutter: float = 0.9  # ... a fit calling more of the slabs' points clutter keeps the medians
    coverage: float = 0.55  # fraction of 16 azimuth sectors the stem ring must be seen in
    max_gap_slabs: int = 2  # the stem ends after this many slabs without a ring ...
    max_gap_m: float = 0.032  # ... unless a ring is seen again within this height: a node's leaf base hides the stem
    onesided_sectors: int = 5  # ... or ends where this many adjacent sectors (of 16) hold < 5 % of a slab's points ...
    onesided_slabs: int = 3  # ... in this many slabs in a row (module doc step 2); 0: off
    round_again_slabs: int = 2  # ... unless the ring is seen all round again in this many slabs within max_gap_m above (_round_again); 0: off
    round_again_window: int = 3  # ... of this many in a row
    thin_ring_coverage: float = 0.8  # a ring under half the tracked radius, seen in this share of sectors and round, is the stem (_thinner_ring); 0: off
    thin_ring_taper: float = 1.6  # ... and the slabs below it keep at most this x its radius (the simulated stem tapers 1.6x from foot to apex)
    cluster_radius_m: float = 0.0035  # Euclidean clustering of the leaf points
    min_leaf_points: int = 40  # on the voxel grid
    min_leaf_extent_m: float = 0.015
    min_leaf_reach_m: float = 0.015  # maize: a leaf reaches at least this far out beyond the stem zone (leaf 1 ~4 cm)
    crown_radius_m: float = 0.03  # sugar beet: the crown (beet top) is a dome of ~3 cm radius
    crown_height_m: float = 0.022
    crown_clear_m: float = 0.05  # ... and petioles are only apart beyond this radius; they are recovered inward
    petiole_ring_m: float = 0.015  # width of the ring outside crown_clear_m where petioles anchor leaves
    min_petiole_points: int = 8
    foot_search_m: float = 0.025  # maize: the stem foot is looked for this close to the plant's xy median
    soil_residue_height_m: float = 0.02  # maize: flat (|n_z| > 0.9) points below this, off the stem, are soil
    stem_margin_m: float = 0.003  # maize: leaves are clustered beyond the stem shell + this margin
    attach_max_m: float = 0.03  # a leaf reaches within this of the stem surface (else: a neighbour's leaf, noise)
    detached_join_m: float = 0.04  # sugar beet: an unattached leaf-sized cluster this close to the plant's organs is a blade on an unresolved petiole; 0: off
    # a plant split off a row (segment.row gave this plant its clusters by their lowest end): a
    # leaf-sized cluster that does not reach the stem is one of its leaves whose base the upper leaves
    # hide from the top-down camera, not a neighbour's leaf; phenorig analyze sets it on rows
    detached_leaves: bool = False
    # maize: a leaf-sized cluster above the tracked stem reaching less than min_leaf_reach_m out, and
    # touching no leaf, is the plant's top (stem label), not scene; False: scene (_labels_stem_cylinder)
    apex_stem: bool = True
    split: str = "persistence"  # how a cluster holding several leaves is split; or "geodesic", "region_growing"
    tip_persistence_m: float = 0.012  # a leaf tip stands this far (geodesically) above where it meets another leaf
    source_band_m: float = 0.003  # geodesic sources: cluster points this close to the stem zone
    persistence_voxel_m: float = 0.003  # grid of the tip persistence graph
    base_reach_m: float = 0.02  # a leaf's basin reaches within this (geodesically) of the stem zone ...
    base_fraction: float = 0.6  # ... or within this share of its own tip's distance (a leaf lying along another)
    attach_reach_m: float = 0.006  # a cluster's points this far beyond the stem shell are its attachments
    min_attachment_points: int = 5
    # maize, split="persistence": a cluster with one tip but two attachments at least this far apart
    # in height holds two leaves, the upper one's tip resting on the lower one's blade, and is parted
    # by the minimum cut between them (_two_bases); 0: off
    attachment_split_dz_m: float = 0.02
    split_min_fraction: float = 0.2  # a region-growing split keeps regions at least this share of the cluster
    neck_ratio: float = 0.4  # sugar beet: a leaf whose width profile narrows to this share of both sides holds a second leaf (_split_neck); 0: off
    neck_min_m: float = 0.015  # ... over at least this geodesic length (a petiole seen alone) ...
    neck_bin_m: float = 0.005  # ... profile bins along the geodesic distance from the crown zone
    petiole_tube_m: float = 0.006  # ... the older leaf's petiole continues within this of the neck's line (or of its strand)
    petiole_strands: bool = True  # ... found first by its strand beside the young blade (_petiole_strand); False: by the neck alone
    strand_young_max: float = 0.67  # ... the young leaf split off along a strand holds at most this share of the older leaf's points
    neck_min_aspect: float = 0.33  # ... and the part split off is broad, a blade (width / length at least this), not a petiole's base
    split_blade_contact: float = 0.5  # sugar beet: a leaf off the petiole ring touching another along this share of its length is that leaf's other half (_join_split_blades); 0: off
    stub_max_aspect: float = 0.2  # sugar beet: a "leaf" thinner than this (width / length) is a petiole piece cut off its blade (_join_petiole_stubs); 0: off
    insertion_band_m: float = 0.002  # maize: a leaf's insertion is its lowest voxel this close to the stem zone edge
    region_growing: RegionGrowingParams = field(default_factory=RegionGrowingParams)


@dataclass(frozen=True)
class Stem:
    centre_xy: np.ndarray  # axis at the foot
    top_z: float
    radius_m: float  # median radius of the tracked rings
    slabs: np.ndarray  # (S, 4): z_mid, cx, cy, r of every tracked slab
    surface_tolerance_m: float = 0.0018
    # the stem-diameter fit takes the points up to this far beyond the labelled shell (_refine_rings)
    fit_band_m: float = 0.0

    @property
    def zone_shell_m(self) -> float:
        """How far beyond the rings the noisy stem surface reaches: the labels' shell plus the fit
        band, i.e. the shell before the rings' noise correction (:func:`_refine_rings`). Leaves are
        clustered, and their insertions read, beyond it: the blade bases it holds keep the leaves
        apart (cut at the narrower shell, the held-out two-sided row R321_8 lost its leaf 2 to the
        leaf beside it); the stem label ends at the narrower shell and the rest of it goes back to
        the leaves with the margin's points."""
        return self.surface_tolerance_m + self.fit_band_m


@dataclass(frozen=True)
class OrganSegmentation:
    labels: np.ndarray  # (N,) per input point
    stem: Stem
    insertions_z: tuple[float, ...]  # per leaf, bottom-up
    leaf_count: int
    method: str
    params: dict

    def leaf_mask(self, leaf_index: int) -> np.ndarray:
        return self.labels == leaf_label(leaf_index)

    @property
    def stem_mask(self) -> np.ndarray:
        return self.labels == LABEL_STEM


def join_leaves(seg: OrganSegmentation, keep: int, drop: int) -> OrganSegmentation:
    """``seg`` with leaf ``drop`` (1-based, bottom-up) made part of leaf ``keep``; the leaves above
    ``drop`` move down one index. For pieces of one leaf that the segmentation could not join
    (a top-down view's hidden middle: segment.row.stray_leaves)."""
    if keep == drop or not (1 <= keep <= seg.leaf_count and 1 <= drop <= seg.leaf_count):
        msg = f"cannot join leaf {drop} into leaf {keep} of a segmentation with {seg.leaf_count} leaves"
        raise ValueError(msg)
    lab = seg.labels.copy()
    lab[lab == leaf_label(drop)] = leaf_label(keep)
    lab[lab > leaf_label(drop)] -= 1
    z = tuple(v for i, v in enumerate(seg.insertions_z, start=1) if i != drop)
    return replace(seg, labels=lab, insertions_z=z, leaf_count=seg.leaf_count - 1)


def _circle(xy: np.ndarray) -> tuple[np.ndarray, float] | None:
    a = np.c_[2 * xy, np.ones(len(xy))]
    b = (xy**2).sum(axis=1)
    try:
        sol, *_ = np.linalg.lstsq(a, b, rcond=None)
    except np.linalg.LinAlgError:
        return None
    r2 = sol[2] + sol[0] ** 2 + sol[1] ** 2
    return (sol[:2], float(np.sqrt(r2))) if r2 > 0 else None


def _inner_ring(xy: np.ndarray, centre: np.ndarray, r_max: float, sectors: int = 16) -> tuple[np.ndarray, float, float] | None:
    """Stem ring in one slab: leaves only ever lie *outside* the stem, so in every azimuth sector the
    innermost points are stem surface. Returns (centre, radius, azimuth coverage) from a circle fitted
    to the per-sector inner points (30 % distance quantile)."""
    rel = xy - centre
    d = np.hypot(rel[:, 0], rel[:, 1])
    sel = d < r_max
    if sel.sum() < 6:
        return None
    rel, d, xy = rel[sel], d[sel], xy[sel]
    sec = azimuth_sectors(rel, sectors)
    inner = []
    for k in range(sectors):
        m = sec == k
        if m.sum() >= 1:
            q = np.quantile(d[m], 0.3)
            inner.append(xy[m][d[m] <= q + 1e-9])
    if len(inner) < 3:
        return None
    ring = np.vstack(inner)
    c = _circle(ring)
    if c is None:
        return None
    cov = len(inner) / sectors
    return c[0], c[1], cov


def _empty_arc(rel: np.ndarray, sectors: int = 16, frac: float = 0.05) -> int:
    """Longest run of adjacent azimuth sectors (about the origin of ``rel``) holding under ``frac``
    of the points together: 0-4 for a stem seen all round, most of a half-turn beside a blade."""
    sec = azimuth_sectors(rel, sectors)
    cnt = np.bincount(sec, minlength=sectors)
    run = np.concatenate([cnt, cnt])
    best = 0
    for s0 in range(sectors):
        acc = np.cumsum(run[s0 : s0 + sectors])
        best = max(best, int(np.searchsorted(acc, frac * len(rel), side="right")))
    return best


def _arc_about_axis(xy: np.ndarray, centre: np.ndarray, reach: float) -> int | None:
    """The empty arc (:func:`_empty_arc`) of a slab's points within ``reach`` of the axis, or None
    when fewer than 16 lie there (too few to tell one-sided from round)."""
    rel = xy - centre
    rel = rel[np.hypot(rel[:, 0], rel[:, 1]) < reach]
    return _empty_arc(rel) if len(rel) >= 16 else None


def _stem_ring(ring: tuple[np.ndarray, float, float] | None, centre: np.ndarray, r_cur: float, params: OrganParams) -> bool:
    """Whether a slab's inner ring continues the stem tracked so far (centre, radius ``r_cur``)."""
    return (
        ring is not None
        and ring[2] >= params.coverage
        and 0.5 * r_cur <= ring[1] <= 1.15 * r_cur + 0.0005  # stems taper upward; a growing ring is a whorl of leaves
        and bool(np.linalg.norm(ring[0] - centre) < 0.5 * r_cur + 0.001)
    )


def _thinner_ring(ring: tuple[np.ndarray, float, float] | None, arc: int | None, centre: np.ndarray, r_cur: float, params: OrganParams) -> bool:
    """Whether a slab's ring, under half the radius tracked so far, is the stem itself: seen in at
    least ``thin_ring_coverage`` of the sectors, round about the axis (no empty arc of
    ``onesided_sectors``) and centred within the tracked radius.

    Why: the first rings can be wider than the stem. A first leaf whose node lies a few mm above the
    soil wraps the foot, and from the two sides of a row little else of the lower stem shows
    (held-out two-sided row R341_6: foot ring 10 mm on a 2.5 mm stem, 23 points). Every ring of the
    true stem above then failed the taper bound (0.5 x the tracked radius), the stem ended at 7 mm,
    and the youngest leaf took the stem above (length +21 %)."""
    return (
        params.thin_ring_coverage > 0
        and ring is not None
        and ring[2] >= params.thin_ring_coverage
        and 0.0008 <= ring[1] < 0.5 * r_cur
        and bool(np.linalg.norm(ring[0] - centre) < r_cur)
        and arc is not None
        and arc < params.onesided_sectors
    )


def _ring_step(points: np.ndarray, sel: np.ndarray, centre: np.ndarray, r_cur: float, params: OrganParams) -> tuple[tuple[np.ndarray, float, float] | None, bool, bool, int | None]:
    """One slab's ring about the tracked axis: (ring, continues the stem, is a thinner stem
    (:func:`_thinner_ring`), empty arc about the axis or None without a ring or too few points)."""
    reach = 1.6 * r_cur + 0.003
    xy = points[sel, :2]
    ring = _inner_ring(xy, centre, reach)
    ok = _stem_ring(ring, centre, r_cur, params)
    arc = _arc_about_axis(xy, centre, reach) if ring is not None else None
    thin = not ok and _thinner_ring(ring, arc, centre, r_cur, params)
    return ring, ok, thin, arc


def _round_again(points: np.ndarray, z0: float, centre: np.ndarray, r_cur: float, params: OrganParams) -> float | None:
    """Bottom of the first of ``params.round_again_slabs`` slabs, among ``round_again_window`` in a
    row within ``max_gap_m`` above ``z0``, whose ring is seen all round the axis again (as
    ``track_stem`` accepts a ring, or a thinner stem's, with no empty arc of ``onesided_sectors``);
    None when there is none.

    Why: a one-sided run is the youngest blade beside the axis above the apex only if the stem is
    not seen round again above it. Seen from two sides of a row, a leaf base can hide one side of a
    seedling's stem over 1-2 cm below a node (held-out two-sided row R321_9: empty arcs of 6-8
    sectors at 15-31 mm, 1-4 at 31-47 mm, round its apex at 41 mm and the youngest leaf's sheath;
    the stem ended at 19 mm and its 2nd leaf's base went to the 3rd, length +22 %; it now ends at
    51 mm: +0.6 %). Above that the blade stays one-sided (8-11 sectors). The round slabs need not
    be adjacent: on R341_3 (offset 40) the stem above 23 mm alternated round (3-4 sectors) and
    one-sided (5-7) slabs for 3 cm; the stem ended at 19 mm of 50 and the youngest leaf read +23 %."""
    if params.round_again_slabs <= 0:
        return None
    z = points[:, 2]
    window = max(params.round_again_window, params.round_again_slabs)
    rounds: list[float] = []  # bottoms of the round slabs among the last ``window``
    zb = z0
    while zb < z0 + params.max_gap_m:
        sel = (z >= zb) & (z < zb + params.slab_m)
        _, ok, thin, arc = _ring_step(points, sel, centre, r_cur, params)
        rounds = [b for b in rounds if b > zb - window * params.slab_m + 1e-9]
        if thin or (ok and arc is not None and arc < params.onesided_sectors):
            rounds.append(zb)
            if len(rounds) >= params.round_again_slabs:
                return rounds[0]
        zb += params.slab_m
    return None


def track_stem(points: np.ndarray, params: OrganParams) -> Stem:
    """Find the stem foot above the soil and follow the stem ring upward (module doc step 2)."""
    z = points[:, 2]
    lo = params.soil_tolerance_m
    foot_sel = (z >= lo) & (z < lo + params.foot_height_m)
    if params.species == "maize" and foot_sel.sum() >= 20:
        # soil the reconstruction left above the tolerance is flat (vertical normals); a stem's side is not
        low = np.flatnonzero(z < lo + params.foot_height_m + 0.01)
        nrm, _ = normals_and_curvature(points[low], 12)
        upright = np.zeros(len(points), dtype=bool)
        upright[low] = np.abs(nrm[:, 2]) < 0.6
        if (foot_sel & upright).sum() >= 6:
            foot_sel &= upright
        # the leaves converge on the stem: the foot lies under the plant, not under a soil or rim remnant
        band = points[(z > lo + 0.012) & (z < np.quantile(z, 0.5))]
        if len(band) >= 20:
            guess = np.median(band[:, :2], axis=0)
            near = np.linalg.norm(points[:, :2] - guess, axis=1) < params.foot_search_m
            if (foot_sel & near).sum() >= 6:
                foot_sel &= near
    foot = points[foot_sel]
    if len(foot) < 6:
        foot = points[z <= np.quantile(z, 0.02)]
    if len(foot) < 3:
        msg = f"no stem foot found: {len(foot)} points just above the soil; is the cloud levelled with the soil at z = 0 (--up)?"
        raise SegmentationError(msg)
    centre = np.median(foot[:, :2], axis=0)
    r0 = float(np.clip(np.median(np.linalg.norm(foot[:, :2] - centre, axis=1)), 0.001, 0.03))
    if params.species == "sugar_beet":
        top = lo + params.crown_height_m
        return Stem(centre, float(top), params.crown_radius_m, np.array([[top / 2, centre[0], centre[1], params.crown_radius_m]]))
    ring = _inner_ring(foot[:, :2], centre, 2.5 * r0 + 0.003)
    if ring is not None and ring[1] < 0.03:
        centre, r0 = ring[0], ring[1]
    slabs = []
    r_cur, gap, onesided = r0, 0, []  # onesided: slabs kept before each one-sided ring of the current run
    restarts: list[int] = []  # slabs where a thinner ring restarted the radius (only slabs above the last are ever dropped)
    zb = lo
    zmax = float(z.max())
    top = lo + params.slab_m
    while zb < zmax:
        sel = (z >= zb) & (z < zb + params.slab_m)
        ring, ok, thin, arc = _ring_step(points, sel, centre, r_cur, params)
        if thin:  # the stem is thinner than the rings below said (_thinner_ring): restart its radius
            centre, r_cur, onesided, gap = np.asarray(ring[0]), float(ring[1]), [], 0
            for s_ in slabs:  # ... and theirs: the leaf bases that widened them are no stem
                s_[3] = min(s_[3], params.thin_ring_taper * r_cur)
            restarts.append(len(slabs))
            slabs.append([zb + params.slab_m / 2, centre[0], centre[1], r_cur])
            top = zb + params.slab_m
            zb += params.slab_m
            continue
        if ok and params.onesided_slabs > 0:
            # a ring beside the axis, not round it: the youngest blade above the apex (module doc
            # step 2); slabs without a ring (a node's leaf base) neither extend nor break the run
            if arc is not None and arc >= params.onesided_sectors:
                onesided.append(len(slabs))
                if len(onesided) >= params.onesided_slabs:
                    del slabs[onesided[0]:]
                    resume = _round_again(points, zb + params.slab_m, centre, r_cur, params)
                    if resume is None:  # the stem ended below the run
                        top = slabs[-1][0] + params.slab_m / 2 if slabs else lo + params.slab_m
                        break
                    # one side hidden (a leaf base), not a blade beside the axis: the stem goes on
                    onesided, zb = [], resume
                    continue
            else:
                onesided = []
        if ok:
            centre = 0.7 * centre + 0.3 * ring[0]
            r_cur = 0.7 * r_cur + 0.3 * ring[1]
            slabs.append([zb + params.slab_m / 2, centre[0], centre[1], r_cur])
            top = zb + params.slab_m
            gap = 0
        else:
            gap += 1
            if gap > max(params.max_gap_slabs, int(round(params.max_gap_m / params.slab_m))):
                break
        zb += params.slab_m
    sl = np.array(slabs) if slabs else np.array([[lo, centre[0], centre[1], r0]])
    sl, tol, fit_band = _refine_rings(points, sl, params)
    for j in restarts:  # the refit may widen a narrowed slab again on the leaf base's near tail
        sl[:j, 3] = np.minimum(sl[:j, 3], params.thin_ring_taper * sl[j, 3])
    return Stem(np.asarray(sl[0, 1:3]), float(top), float(np.median(sl[:, 3])), sl, tol, fit_band)


def _refine_rings(points: np.ndarray, sl: np.ndarray, params: OrganParams) -> tuple[np.ndarray, float, float]:
    """Re-centre each slab's radius on the median residual of the points near its ring (the 30 %
    quantile rings sit inside the noisy surface) and size the surface tolerance from the residual
    spread (2.5 sigma, MAD estimate) so a noisier sensor gets a wider stem shell.

    Maize, ``ring_radius="noisy_circle"``: the median residual is still the noisy surface's radius,
    not the stem's. A point of a stem of radius R blurred by depth noise sigma lies at a
    Rice-distributed distance, E ~ R + sigma^2 / 2R (traits.stem's module doc), and the leaf bases
    around a seedling's stem push the median further out: on the two-sided Kinect row the rings of
    R301_1/5/9 read 5.2/5.7/5.1 mm against true radii of 3.5/4.9/2.6 mm, and the shell reached 10 mm
    from the axis, taking 3-25 % of the lowest and youngest blades. So the slabs' points are pooled
    in their rings' frame and fitted by the Rice + clutter likelihood (``noisy_circle``); the radii
    move by ``R - median`` and the shell is ``shell_sigmas`` of the fitted sigma: the stem label. The
    shell before this correction is returned third, as the distance beyond the new one
    (``Stem.fit_band_m``): the stem-diameter fit takes it (that fit models the clutter itself, and
    cut at the narrower shell it loses the Rice tail it needs: turntable D435i maize stem diameter
    MAPE 7.4 -> 12.2 %), and the leaves are clustered beyond it (``Stem.zone_shell_m``)."""
    sl = sl.copy()
    band = 2.0 * params.surface_tolerance_m
    all_res = []
    z = points[:, 2]
    # each slab's points relative to its ring centre (only the radii change below)
    rel = [points[np.abs(z - sl[i, 0]) <= params.slab_m / 2, :2] - sl[i, 1:3] for i in range(len(sl))]
    for i in range(len(sl)):
        res = np.hypot(rel[i][:, 0], rel[i][:, 1]) - sl[i, 3]
        res = res[np.abs(res) < band]
        if len(res) >= 6:
            sl[i, 3] += float(np.median(res))
            all_res.append(res - np.median(res))
    if not all_res:
        return sl, params.surface_tolerance_m, 0.0
    r = np.concatenate(all_res)
    sigma = 1.4826 * float(np.median(np.abs(r)))
    tol = float(np.clip(2.5 * sigma, params.surface_tolerance_m, 3 * params.surface_tolerance_m))
    if params.species != "maize" or params.ring_radius == "median":
        return sl, tol, 0.0
    if params.ring_radius != "noisy_circle":
        msg = f"OrganParams.ring_radius {params.ring_radius!r} is unknown; use 'noisy_circle' or 'median'"
        raise SegmentationError(msg)
    xy = np.vstack([d[np.hypot(d[:, 0], d[:, 1]) < sl[i, 3] + tol] for i, d in enumerate(rel)])
    if len(xy) < params.ring_fit_min_points:
        return sl, tol, 0.0
    if len(xy) > params.ring_fit_max_points:  # four parameters: a few hundred points determine them
        xy = xy[np.random.default_rng(0).choice(len(xy), params.ring_fit_max_points, replace=False)]
    r_med = float(np.median(sl[:, 3]))
    _, r_ml, sigma_ml, eps = noisy_circle(xy, np.zeros(2), r_med, r_max=r_med + tol)
    if not (np.isfinite(r_ml) and np.isfinite(sigma_ml)) or r_ml < sigma_ml or eps > params.ring_fit_max_clutter:
        # no ring resolved under the noise (or the fit took the slabs for clutter): keep the medians
        return sl, tol, 0.0
    shift = r_ml - r_med
    sl[:, 3] = np.maximum(sl[:, 3] + shift, 0.5 * params.voxel_m)
    tol_ml = float(np.clip(params.shell_sigmas * sigma_ml, params.surface_tolerance_m, 3 * params.surface_tolerance_m))
    return sl, tol_ml, max(0.0, (r_med + tol) - (r_ml + tol_ml))


def _stem_frame(points: np.ndarray, stem: Stem) -> tuple[np.ndarray, np.ndarray]:
    """Distance of every point to the stem axis and the stem radius at its height (interpolated)."""
    sl = stem.slabs
    zq = np.clip(points[:, 2], sl[0, 0], sl[-1, 0])
    cx = np.interp(zq, sl[:, 0], sl[:, 1])
    cy = np.interp(zq, sl[:, 0], sl[:, 2])
    r = np.interp(zq, sl[:, 0], sl[:, 3])
    return np.hypot(points[:, 0] - cx, points[:, 1] - cy), r


def stem_fit_mask(points: np.ndarray, seg: OrganSegmentation, soil_tolerance_m: float) -> np.ndarray:
    """The points the stem-diameter fit takes: the stem label and, below the tracked top, every
    point within the stem shell plus ``Stem.fit_band_m`` (:func:`_refine_rings`: the labels' shell
    is narrower than the fit's clutter model needs)."""
    pts = np.asarray(points, dtype=np.float64)
    mask = seg.labels == LABEL_STEM
    if seg.stem.fit_band_m <= 0:
        return mask
    dist, r = _stem_frame(pts, seg.stem)
    band = (dist < r + seg.stem.zone_shell_m) & (pts[:, 2] <= seg.stem.top_z) & (pts[:, 2] >= soil_tolerance_m)
    return mask | band


def segment_organs(points: np.ndarray, params: OrganParams = OrganParams()) -> OrganSegmentation:
    """Organ labels for a single-plant cloud (levelled, z up, soil at z = 0, metres)."""
    if params.species not in SPECIES:
        msg = f"unknown species {params.species!r}; use one of {', '.join(SPECIES)}"
        raise SegmentationError(msg)
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < params.min_leaf_points:
        msg = f"plant cloud has {len(pts)} points, fewer than {params.min_leaf_points}; nothing to segment"
        raise SegmentationError(msg)
    vx = voxel_down(pts, params.voxel_m)
    v = vx.points
    above = v[:, 2] >= params.soil_tolerance_m
    if above.sum() < params.min_leaf_points:
        msg = f"only {int(above.sum())} voxels above the soil tolerance {params.soil_tolerance_m} m; the cloud holds no plant"
        raise SegmentationError(msg)
    stem = track_stem(v[above], params)
    if params.method == "region_growing":
        vlab = _labels_region_growing(v, above, stem, params)
    elif params.method == "stem_cylinder":
        vlab = _labels_stem_cylinder(v, above, stem, params)
    else:
        msg = f"unknown organ segmentation method {params.method!r}; use 'stem_cylinder' or 'region_growing'"
        raise SegmentationError(msg)
    vlab, insertions = _order_leaves(v, vlab, stem, params.species, params)
    labels = vlab[vx.inverse]
    return OrganSegmentation(
        labels=labels,
        stem=stem,
        insertions_z=tuple(insertions),
        leaf_count=len(insertions),
        method=params.method,
        params={
            "species": params.species,
            "voxel_m": params.voxel_m,
            "surface_tolerance_m": params.surface_tolerance_m,
            **({"ring_radius": params.ring_radius, "shell_sigmas": params.shell_sigmas} if params.species == "maize" else {}),
            "stem_shell_m": round(stem.surface_tolerance_m, 6),
            "stem_fit_band_m": round(stem.fit_band_m, 6),
            "cluster_radius_m": params.cluster_radius_m,
            "min_leaf_points": params.min_leaf_points,
            "split": params.split,
            "tip_persistence_m": params.tip_persistence_m,
            "base_reach_m": params.base_reach_m,
            "base_fraction": params.base_fraction,
            "min_leaf_reach_m": params.min_leaf_reach_m,
            **({"neck_ratio": params.neck_ratio, "neck_min_m": params.neck_min_m, "neck_min_aspect": params.neck_min_aspect,
                "petiole_tube_m": params.petiole_tube_m, "petiole_strands": params.petiole_strands, "strand_young_max": params.strand_young_max,
                "stub_max_aspect": params.stub_max_aspect, "split_blade_contact": params.split_blade_contact} if params.species == "sugar_beet" else {}),
            "region_growing_angle_deg": params.region_growing.angle_deg,
            "region_growing_curvature": params.region_growing.curvature,
        },
    )


def _labels_stem_cylinder(v: np.ndarray, above: np.ndarray, stem: Stem, params: OrganParams) -> np.ndarray:
    """Module doc steps 3-5 on the voxel grid; returns provisional labels (leaves 2.. unordered)."""
    lab = np.full(len(v), LABEL_SCENE, dtype=np.int64)
    dist, r = _stem_frame(v, stem)
    in_stem_z = v[:, 2] <= stem.top_z
    if params.species == "maize":  # flat soil residue near the ground, away from the stem: scene
        low = np.flatnonzero(above & (v[:, 2] < params.soil_residue_height_m) & (dist > r + 0.01))
        if len(low) >= 20:
            nrm, _ = normals_and_curvature(v[low], 12)
            above = above.copy()
            above[low[np.abs(nrm[:, 2]) > 0.9]] = False
    on_stem = above & in_stem_z & (dist < r + stem.surface_tolerance_m)
    # leaf bases leave the stem side by side: cluster only beyond a margin around the stem shell and
    # give the points in the margin back to the leaves afterwards (below)
    zone = above & (v[:, 2] <= stem.top_z + params.stem_margin_m) & (dist < r + stem.zone_shell_m + params.stem_margin_m)
    if params.species == "sugar_beet":
        on_stem = above & in_stem_z & (dist < stem.radius_m)
        zone = above & (dist < params.crown_clear_m) & (v[:, 2] < stem.top_z + params.crown_clear_m)
    lab[on_stem] = LABEL_STEM
    rest = above & ~zone
    if params.species == "sugar_beet":
        comp = _petiole_components(v, rest, dist, params)
    else:
        comp = radius_components(v, params.cluster_radius_m, rest)
    next_label = LABEL_STEM + 1
    small: list[np.ndarray] = []
    apex: list[np.ndarray] = []
    detached: list[np.ndarray] = []
    young: list[tuple[int, int]] = []  # (label, parent label)

    def short_reach(idx: np.ndarray) -> bool:
        return params.species == "maize" and float(np.max(dist[idx] - r[idx])) - stem.zone_shell_m - params.stem_margin_m < params.min_leaf_reach_m

    for c in np.unique(comp[comp >= 0]):
        idx = np.flatnonzero(comp == c)
        sized = _leaf_sized(v[idx], params)
        if not sized or short_reach(idx):
            # a fragment (a leaf base cut off by a gap in a sparse cloud, a piece of the whorl): recovered below
            small.append(idx)
            if params.apex_stem and sized and float(np.median(v[idx, 2])) > stem.top_z:
                apex.append(idx)  # hugging the axis above the tracked stem: the apex, if it joins no leaf
            continue
        if float(np.min(dist[idx] - r[idx])) > params.attach_max_m + (params.crown_clear_m if params.species == "sugar_beet" else 0.0):
            detached.append(idx)  # not attached to this plant's stem: stays scene, unless (below)
            continue
        for part in _split_cluster(v, idx, stem, params):
            if short_reach(part):
                # a tip the split found on a piece hugging the axis is no leaf: above the tracked stem
                # it is the stem's apex, which the youngest leaf carried into its cluster (module doc
                # step 5); below it, a fragment recovered like the others
                if float(np.median(v[part, 2])) > stem.top_z:
                    lab[part] = LABEL_STEM
                else:
                    small.append(part)
                continue
            pieces = _split_neck(v, part, stem, params) if params.species == "sugar_beet" and params.neck_ratio > 0 else [part]
            for k, piece in enumerate(pieces):
                lab[piece] = next_label
                if k:  # a young leaf split off its parent's petiole (_split_neck), checked below
                    young.append((next_label, next_label - k))
                next_label += 1
    for label, parent in young:
        # the neck split cut off the part of a young leaf that lay along an older petiole while the
        # rest of it came out as a leaf of its own: the piece touches that leaf and joins it. The
        # rest of a young blade lies beside the piece, within its reach from the axis; an older
        # leaf whose petiole passes under the young blade starts beyond it (B203: leaf 12 touched
        # leaf 2 only at leaf 2's inner end, 7.8 vs 6.8 cm from the axis) and keeps its own label
        other = _touching_label(v, lab, label, exclude=(parent,), radius=params.cluster_radius_m, min_contacts=params.min_attachment_points)
        if other is not None and np.quantile(dist[lab == other], 0.05) < dist[lab == label].max():
            lab[lab == label] = other
    if params.detached_leaves:
        for idx in detached:
            lab[idx] = next_label
            next_label += 1
        detached = []
    if params.species == "sugar_beet" and params.detached_join_m > 0 and detached and (lab >= LABEL_STEM).any():
        # a beet petiole thinner than the camera resolves (a 640x480 D435i at 0.8 m: 2 mm per pixel,
        # the 1-px edge erosion takes a 4 mm petiole) leaves its blade unattached beside its
        # neighbours; a neighbour plant's leaf or noise is farther from this plant's organs
        tree = cKDTree(v[lab >= LABEL_STEM])
        for idx in detached:
            if np.isfinite(tree.query(v[idx], distance_upper_bound=params.detached_join_m)[0]).any():
                lab[idx] = next_label
                next_label += 1
    if params.species == "sugar_beet" and params.stub_max_aspect > 0:
        _join_petiole_stubs(v, lab, dist, params)
    if params.species == "sugar_beet" and params.split_blade_contact > 0:
        _join_split_blades(v, lab, dist, params)
    # seed 002 recovery: fragments touching a leaf join it; the others are stem when on the stem, else noise
    if small:
        cand = np.concatenate(small)
        leaf_idx = np.flatnonzero(lab >= 2)
        sub = np.concatenate([leaf_idx, cand])
        sub_lab = np.concatenate([lab[leaf_idx], np.full(len(cand), -1)])
        rec = recover(v[sub], sub_lab, params.cluster_radius_m)[len(leaf_idx):]
        lab[cand] = np.where(rec >= 2, rec, LABEL_SCENE)
        for idx in apex:
            # a leaf-sized piece above the stem that reaches no farther out than the stem zone and
            # touches no leaf is the plant's top (a top-down view of a seedling whose stem it lost at
            # the foot: R301_3's upright youngest leaf); as scene it took 17 % off the height
            lab[idx[lab[idx] == LABEL_SCENE]] = LABEL_STEM
    if len(np.flatnonzero(zone & ~on_stem)):  # margin points (and beet petiole pieces) go back to the leaves they touch
        gap = np.flatnonzero(zone & ~on_stem)
        leaf_idx = np.flatnonzero(lab >= 2)
        if len(gap) and len(leaf_idx):
            sub = np.concatenate([leaf_idx, gap])
            sub_lab = np.concatenate([lab[leaf_idx], np.full(len(gap), -1)])
            rec = recover(v[sub], sub_lab, params.cluster_radius_m, max_rounds=200)[len(leaf_idx):]
            lab[gap] = np.where(rec >= 2, rec, LABEL_STEM if params.species == "sugar_beet" else LABEL_SCENE)
    return lab


def _petiole_components(v: np.ndarray, rest: np.ndarray, dist: np.ndarray, params: OrganParams) -> np.ndarray:
    """Sugar beet: blades of a rosette overlap, but each leaf's petiole crosses the ring just outside
    the crown on its own. Petiole pieces in that ring anchor one leaf each; every other point goes to
    the petiole it is geodesically nearest to over the plant surface."""
    ring = rest & (dist < params.crown_clear_m + params.petiole_ring_m)
    anchors = _pieces(v, ring, params)
    out = np.full(len(v), -1, dtype=np.int64)
    if not anchors:
        return radius_components(v, params.cluster_radius_m, rest)
    idx = np.flatnonzero(rest)
    pos = np.full(len(v), -1, dtype=np.int64)
    pos[idx] = np.arange(len(idx))
    lab = geodesic_assign(v[idx], [pos[a] for a in anchors], params.cluster_radius_m)
    out[idx] = lab
    # points not connected to any petiole (stray blade fragments): their own Euclidean clusters
    loose = rest & (out < 0)
    if loose.any():
        extra = radius_components(v, params.cluster_radius_m, loose)
        out[loose] = extra[loose] + len(anchors)
    return out


def _leaf_sized(p: np.ndarray, params: OrganParams) -> bool:
    if len(p) < params.min_leaf_points:
        return False
    ext = np.linalg.norm(p.max(axis=0) - p.min(axis=0))
    return bool(ext >= params.min_leaf_extent_m)


def _split_cluster(v: np.ndarray, idx: np.ndarray, stem: Stem, params: OrganParams) -> list[np.ndarray]:
    """Split one Euclidean cluster that holds several leaves.

    Leaves touching each other (a leaf and the one two nodes up on the same side of a distichous
    maize, tips crossing) still start at separate places on the stem. The cluster's points close to
    the stem fall into separate attachments then; each becomes a seed and every point of the cluster
    goes to the attachment it is geodesically nearest to over the surface. ``split="region_growing"``
    instead keeps seed 001/002's region growing (split when >= 2 large regions reach the stem).
    """
    if len(idx) < 2 * params.min_leaf_points:
        return [idx]
    if params.split == "persistence":
        return _split_persistence(v, idx, stem, params)
    near_stem, groups = _attachments(v, idx, stem, params)
    if len(groups) < 2:
        return [idx]
    if params.split == "geodesic":
        return _split_attachments(v, idx, groups, params)
    reg = region_growing(v[idx], params.region_growing)
    if reg.max() < 1:
        return [idx]
    sizes = np.bincount(reg[reg >= 0])
    big = [k for k in range(len(sizes)) if sizes[k] >= params.split_min_fraction * len(idx) and near_stem[reg == k].any()]
    if len(big) < 2:
        return [idx]
    keep = np.where(np.isin(reg, big), reg, -1)
    keep = recover(v[idx], keep, params.cluster_radius_m * 2, max_rounds=200)
    parts = [idx[keep == k] for k in big]
    rest = idx[keep < 0]
    if len(rest):
        parts[0] = np.concatenate([parts[0], rest])
    return parts


def _attachments(v: np.ndarray, idx: np.ndarray, stem: Stem, params: OrganParams) -> tuple[np.ndarray, list[np.ndarray]]:
    """(which of the cluster ``idx``'s points are near the stem, the connected groups of them with at
    least ``min_attachment_points``, as indices into ``idx``): where the cluster's leaves start."""
    dist, r = _stem_frame(v[idx], stem)
    if params.species == "sugar_beet":
        near_stem = dist < params.crown_clear_m + 0.02
    else:
        reach = stem.zone_shell_m + params.stem_margin_m + params.attach_reach_m
        near_stem = (dist < r + reach) & (v[idx, 2] <= stem.top_z + reach)
    att = radius_components(v[idx], params.cluster_radius_m, near_stem)
    groups = [np.flatnonzero(att == c) for c in np.unique(att[att >= 0])]
    return near_stem, [g for g in groups if len(g) >= params.min_attachment_points]


def _split_attachments(v: np.ndarray, idx: np.ndarray, groups: list[np.ndarray], params: OrganParams) -> list[np.ndarray]:
    """The cluster ``idx`` parted by the attachment ``groups`` (indices into ``idx``) each point is
    geodesically nearest to over the surface; parts under ``min_leaf_points`` go to the first."""
    owner = geodesic_assign(v[idx], groups, 1.5 * params.cluster_radius_m)
    parts = [idx[owner == k] for k in range(len(groups))]
    parts = [p for p in parts if len(p) >= params.min_leaf_points]
    if len(parts) < 2:
        return [idx]
    rest = idx[~np.isin(idx, np.concatenate(parts))]
    if len(rest):
        parts[0] = np.concatenate([parts[0], rest])
    return parts


def _zone_distance(p: np.ndarray, stem: Stem, params: OrganParams) -> np.ndarray:
    """Distance of points outside the stem zone (the stem shell + margin, or the beet crown region)
    to that zone, in the axial plane: where a leaf cluster starts."""
    dist, r = _stem_frame(p, stem)
    if params.species == "sugar_beet":
        out_r, out_z = dist - params.crown_clear_m, p[:, 2] - (stem.top_z + params.crown_clear_m)
    else:
        out_r = dist - (r + stem.zone_shell_m + params.stem_margin_m)
        out_z = p[:, 2] - (stem.top_z + params.stem_margin_m)
    return np.hypot(np.maximum(out_r, 0.0), np.maximum(out_z, 0.0))


def _zone_geodesic(p: np.ndarray, stem: Stem, params: OrganParams) -> tuple[Voxelised, coo_matrix, np.ndarray]:
    """A cluster on the ``persistence_voxel_m`` grid (tips and necks are cm-scale features: the
    coarse grid is for speed, labels come back by voxel), its radius graph, and every coarse voxel's
    geodesic distance from where the cluster leaves the stem zone (voxels within ``source_band_m``
    of its point nearest the zone)."""
    coarse = voxel_down(p, params.persistence_voxel_m)
    q = coarse.points
    s = _zone_distance(q, stem, params)
    src = np.flatnonzero(s <= s.min() + params.source_band_m)
    g = radius_graph(q, max(params.cluster_radius_m, 1.8 * params.persistence_voxel_m))
    return coarse, g, geodesic_distance(g, src)


def _split_persistence(v: np.ndarray, idx: np.ndarray, stem: Stem, params: OrganParams) -> list[np.ndarray]:
    """Split a cluster by the tips of its leaves: the geodesic distance from where the cluster leaves
    the stem zone grows along every leaf to that leaf's tip, so each leaf is one persistent maximum
    (:func:`persistent_maxima`) and its basin. Leaves touching each other, or merged in the noisy
    shell around the stem (a leaf and the one two nodes up on the same side), still have separate
    tips; bumps of a wavy margin have little persistence and are absorbed. Basins too small to be a
    leaf go to the neighbouring basin."""
    p = v[idx]
    coarse, g, geo = _zone_geodesic(p, stem, params)
    lab_q, peaks, _ = persistent_maxima(g, geo, params.tip_persistence_m)
    # a leaf starts at the stem (crown): a basin that begins far out along the surface is a lobe of
    # a leaf with holes in it (sparse ToF clouds), not a leaf of its own
    # — except a leaf lying along its neighbour from the stem out (maize leaf 1 along leaf 3 on the same
    # side): the contact strip goes to the longer leaf, so the short leaf's basin starts only where
    # the two part, still within the inner half of its own length
    starts = {
        int(k): bool(np.min(geo[lab_q == k]) <= max(params.base_reach_m, params.base_fraction * float(geo[peaks[k]])))
        for k in np.unique(lab_q[lab_q >= 0])
    }
    lab = lab_q[coarse.inverse]
    ids = [k for k in np.unique(lab) if k >= 0]
    if len(ids) < 2:
        return _two_bases(v, idx, stem, params, coarse, g)
    keep = lab.copy()
    for k in ids:
        m = lab == k
        if not starts.get(int(k), False) or not _leaf_sized(p[m], params):
            keep[m] = -1
    big = [k for k in ids if (keep == k).any()]
    if len(big) < 2:
        return _two_bases(v, idx, stem, params, coarse, g)
    keep = recover(p, keep, 1.5 * params.cluster_radius_m, max_rounds=500)
    parts = [idx[keep == k] for k in big]
    rest = idx[keep < 0]
    if len(rest):
        parts[int(np.argmax([len(q) for q in parts]))] = np.concatenate([parts[int(np.argmax([len(q) for q in parts]))], rest])
    return parts


def _two_bases(v: np.ndarray, idx: np.ndarray, stem: Stem, params: OrganParams, coarse: Voxelised, g: coo_matrix) -> list[np.ndarray]:
    """A maize cluster with a single tip that still leaves the stem at two heights
    ``attachment_split_dz_m`` or more apart: two leaves on the same side, the upper one's tip
    resting on the lower one's blade, so that the geodesic distance from the stem runs up one and
    on over the other and the upper tip is no maximum (Kinect v2 turntable M113: leaves 6 and 8,
    based 7 cm apart, came out as one leaf 0.69 m long). The cluster is parted between its lowest
    and its highest attachment by the minimum cut of its surface graph (:func:`min_cut_side`,
    each side seeded with what lies within ``base_reach_m`` of its attachment): the narrowest band
    between them is where the tip touches down. Each point going to its geodesically nearest
    attachment instead gave the upper leaf the lower one's whole outer part (M113: lengths 0.35 and
    0.46 m for 0.49 and 0.32; the cut: 0.49 and 0.32). Otherwise the cluster stays whole.
    ``coarse``, ``g``: the cluster's persistence grid and its radius graph (:func:`_zone_geodesic`)."""
    if params.species != "maize" or params.attachment_split_dz_m <= 0:
        return [idx]
    _, groups = _attachments(v, idx, stem, params)
    if len(groups) < 2:
        return [idx]
    z = [float(np.median(v[idx[g], 2])) for g in groups]
    lo, hi = int(np.argmin(z)), int(np.argmax(z))
    if z[hi] - z[lo] < params.attachment_split_dz_m:
        return [idx]
    da = geodesic_distance(g, np.unique(coarse.inverse[groups[lo]]))
    db = geodesic_distance(g, np.unique(coarse.inverse[groups[hi]]))
    near_a, near_b = (da <= params.base_reach_m) & (da < db), (db <= params.base_reach_m) & (db < da)
    if not (near_a.any() and near_b.any()):
        return [idx]
    side = min_cut_side(g, np.flatnonzero(near_a), np.flatnonzero(near_b))[coarse.inverse]
    parts = [idx[side], idx[~side]]
    if not all(_leaf_sized(v[q], params) for q in parts):
        return [idx]
    return parts


def _spreads(p: np.ndarray) -> tuple[float, float]:
    """5-95 % ranges of a point set along and across its main direction."""
    if len(p) < 3:
        return 0.0, 0.0
    y = p - p.mean(axis=0)
    axes = np.linalg.svd(y[:: max(1, len(y) // 5000)], full_matrices=False)[2]
    along, across = (float(np.subtract(*np.quantile(y @ axes[k], [0.95, 0.05]))) for k in (0, 1))
    return along, across


def _aspect(p: np.ndarray) -> float:
    """Spread across / along the main direction of a point set (:func:`_spreads`): a tube several
    times longer than thick is well below 0.2, a beet blade (ovate, width ~0.7 length) above 0.3."""
    along, across = _spreads(p)
    return across / along if along > 0 else 1.0


def _join_petiole_stubs(v: np.ndarray, lab: np.ndarray, dist: np.ndarray, params: OrganParams) -> None:
    """Sugar beet: a petiole whose blade lost its attachment (the depth edge erosion took the
    petiole's end, see ``detached_join_m``) comes out as a tube-shaped "leaf" of its own. Its blade
    lies beyond its outer end: the stub joins the leaf nearest to that end, within
    ``detached_join_m``; a stub with no leaf there stays a leaf."""
    for label in [k for k in np.unique(lab) if k >= 2]:
        mine = np.flatnonzero(lab == label)
        if len(mine) < 3 or _aspect(v[mine]) >= params.stub_max_aspect:
            continue
        end = v[mine[np.argmax(dist[mine])]]
        others = np.flatnonzero((lab >= 2) & (lab != label))
        if not len(others):
            return
        d, j = cKDTree(v[others]).query(end, distance_upper_bound=params.detached_join_m)
        if np.isfinite(d):
            lab[mine] = lab[others[j]]


def _join_split_blades(v: np.ndarray, lab: np.ndarray, dist: np.ndarray, params: OrganParams) -> None:
    """Sugar beet: a blade whose cloud parts along its midrib (Kinect B203, over 12 cm) comes out
    as two leaves, one with the petiole and one half-blade that reaches nowhere near the crown.
    The half-blade lies beside the other half along most of its length; a blade on an unresolved
    petiole (``detached_join_m``) or a young leaf resting on an older one touches its neighbour
    over a petiole's width or two (1.6-2.2 cm on the benchmark). A leaf with no point inside the
    petiole ring whose contact with another leaf runs along at least ``split_blade_contact`` of
    its own length joins that leaf."""
    radius = 2.0 * params.cluster_radius_m
    ring_out = params.crown_clear_m + params.petiole_ring_m
    for label in [k for k in np.unique(lab) if k >= 2]:
        mine = np.flatnonzero(lab == label)
        if not len(mine) or float(dist[mine].min()) <= ring_out:
            continue
        others = np.flatnonzero((lab >= 2) & (lab != label))
        if not len(others):
            return
        d, j = cKDTree(v[others]).query(v[mine], distance_upper_bound=radius)
        hit = np.isfinite(d)
        if not hit.any():
            continue
        partner = int(np.bincount(lab[others[j[hit]]]).argmax())
        contact = mine[hit][lab[others[j[hit]]] == partner]
        if _spreads(v[contact])[0] >= params.split_blade_contact * _spreads(v[mine])[0]:
            lab[mine] = partner


def _touching_label(v: np.ndarray, lab: np.ndarray, label: int, exclude: tuple[int, ...], radius: float, min_contacts: int) -> int | None:
    """The leaf label (>= 2, not ``label`` nor in ``exclude``) with the most points within ``radius``
    of the points labelled ``label``, when it has at least ``min_contacts`` of them."""
    mine = lab == label
    others = np.flatnonzero((lab >= 2) & ~mine & ~np.isin(lab, exclude))
    if not len(others) or not mine.any():
        return None
    d, _ = cKDTree(v[mine]).query(v[others], distance_upper_bound=radius)
    cnt = np.bincount(lab[others[np.isfinite(d)]], minlength=int(lab.max()) + 1)
    best = int(np.argmax(cnt))
    return best if cnt[best] >= min_contacts else None


def _neck(profile: np.ndarray, ratio: float, run: int) -> tuple[int, int] | None:
    """First run of at least ``run`` bins of ``profile`` (bin 0, the source band, excluded) whose
    largest value is at most ``ratio`` times the largest value both before and after the run:
    ``(first bin, last bin)`` of the longest such run starting at the first place it occurs."""
    n = len(profile)
    for k in range(2, n - run):
        m = float(profile[k : k + run].max())
        before, after = float(profile[1:k].max()), float(profile[k + run :].max())
        if m <= ratio * before and m <= ratio * after:
            end = k + run
            while end < n - 1 and profile[end] <= ratio * before and profile[end] <= ratio * float(profile[end + 1 :].max()):
                end += 1
            return k, end - 1
    return None


def _split_neck(v: np.ndarray, idx: np.ndarray, stem: Stem, params: OrganParams) -> list[np.ndarray]:
    """Sugar beet: split off a young leaf lying on an older leaf's petiole.

    With a 2/5 phyllotaxis (divergence 144 deg) leaf n + 5 rises above leaf n's petiole, steeper
    and shorter; its blade rests on that petiole from the crown out, so the two touch along its
    whole length, leave the crown zone together and the young blade's tip is no geodesic maximum
    (it runs on into the petiole): the tip persistence cannot see it. Two things show instead,
    along the geodesic distance from the crown zone (bins of ``neck_bin_m``):

    - the strands: in cross-section the pair is two pieces, the blade's wide section and the
      petiole's narrow one beside it, parted by a few mm where they do not touch
      (:func:`_petiole_strand`). The older petiole is the curve through the narrow pieces'
      centres; the young leaf is what lies off it (beyond ``petiole_tube_m``) up to where the
      strands end, and on from there its tip (:func:`_young_tip`). This holds however long the
      young blade is: on B204 leaf 13 (7.5 cm) reaches the blade of leaf 8, so the petiole is
      never seen alone, and a straight line through a neck left a third of leaf 8's petiole in it.
      The split stands when the older leaf goes on beyond the young tip, is the larger (the young
      one at most ``strand_young_max`` of it) and the young leaf is wider than a petiole's section;
      else (and when a neck lies beyond the strand's reach) it is a curled blade's own pieces;
    - the neck, where no strands are found (the blade lies on the petiole along its length): the
      pair is wide (the young blade), narrow (the older petiole alone, at least ``neck_min_m``),
      wide again (the older blade). The wide part before the neck is the young leaf, except the
      older petiole's continuation through it (within ``petiole_tube_m`` of the neck's line).

    On 48 simulator rosettes (10, 12, 14 leaves; 150k points, 1.5 mm noise) the strands take the
    leaves separated from 555 to 562 of 576 (the neck alone) with no more over-split rosettes."""
    p = v[idx]
    coarse, _, geo = _zone_geodesic(p, stem, params)
    q = coarse.points
    ok = np.isfinite(geo)
    if ok.sum() < 2 * params.min_leaf_points:
        return [idx]
    b = np.full(len(q), -1, dtype=np.int64)
    b[ok] = (geo[ok] / params.neck_bin_m).astype(np.int64)
    bins = b[coarse.inverse]
    prof = np.convolve(np.bincount(b[ok]), np.ones(3) / 3, mode="same")
    neck = _neck(prof, params.neck_ratio, _neck_bins(params))
    strand = _petiole_strand(p, bins, params) if params.petiole_strands else None
    if strand is not None and neck is not None and strand[1] + 2 * _neck_bins(params) < neck[0]:
        # the petiole runs beside the young blade, and its tip (_young_tip) on, up to where the
        # petiole is alone: a chain ending farther before the neck is the young blade's own narrow
        # pieces (a curled blade)
        strand = None
    if strand is not None:
        track, last = strand
        off_track = cKDTree(track).query(p)[0] > params.petiole_tube_m
        young = (bins >= 0) & (bins <= last) & off_track
        young |= _young_tip(p, bins, young & (bins == last), off_track & (bins > last), params)
        # the older leaf's blade lies beyond the young tip, the older leaf is the larger and the
        # young one a blade wider than any petiole's section (a 2 petiole_tube_m ball): a strip
        # cut along one curled blade is no petiole of another
        if (not (bins[~young] >= last + _neck_bins(params)).any() or young.sum() > params.strand_young_max * (~young).sum()
                or _spreads(p[young])[1] <= 4 * params.petiole_tube_m):
            return [idx]
    elif neck is not None:
        in_neck = (b >= neck[0]) & (b <= neck[1])
        before = ok & (b < neck[0])
        c = q[in_neck].mean(axis=0)
        axis = np.linalg.svd(q[in_neck] - c, full_matrices=False)[2][0]
        rel = q - c
        off_q = np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1)
        young = (before & (off_q > params.petiole_tube_m))[coarse.inverse]
    else:
        return [idx]
    if not _leaf_sized(p[young], params) or not _leaf_sized(p[~young], params):
        return [idx]
    # a blade, not the wider base of a tapering petiole (a tube several times longer than thick)
    if _aspect(p[young]) < params.neck_min_aspect:
        return [idx]
    return [idx[~young], idx[young]]


def _neck_bins(params: OrganParams) -> int:
    """``neck_min_m`` in profile bins: the shortest neck, strand, or young tip's reach unit."""
    return int(np.ceil(params.neck_min_m / params.neck_bin_m))


def _section_centre(q: np.ndarray, params: OrganParams) -> np.ndarray | None:
    """The centre of a bin's piece when it is narrow enough to be a petiole's section: all of it
    within ``2 petiole_tube_m`` of its centre (a blade's section is wider); else None."""
    c = q.mean(axis=0)
    return c if float(np.linalg.norm(q - c, axis=1).max()) <= 2 * params.petiole_tube_m else None


def _pieces(p: np.ndarray, mask: np.ndarray, params: OrganParams) -> list[np.ndarray]:
    """The Euclidean pieces (``cluster_radius_m``) of ``p[mask]`` with at least ``min_petiole_points``
    (petiole sections: in the ring outside the crown, in a geodesic bin)."""
    comp = radius_components(p, params.cluster_radius_m, mask)
    ids, counts = np.unique(comp[mask], return_counts=True)
    return [np.flatnonzero(comp == i) for i in ids[counts >= params.min_petiole_points]]


def _petiole_strand(p: np.ndarray, bins: np.ndarray, params: OrganParams) -> tuple[np.ndarray, int] | None:
    """The older petiole beside a young blade (:func:`_split_neck`), followed bin by bin.

    In a bin of two or more pieces (:func:`_pieces`; bin ``k`` of ``bins``) every narrow one
    (:func:`_section_centre`) may be a petiole's section. Narrow pieces chain from bin to bin while
    each centre lies within ``neck_bin_m + petiole_tube_m`` per bin of the one before, bridging up
    to 2 bins where the two touch (one piece); near the crown both leaves' petioles are narrow, so
    which is which shows only farther out (a simulator rosette's young leaf 10 has the narrower
    petiole up to 4 cm, then its blade widens beside leaf 5's). A strand is a chain that starts
    within ``2 neck_min_m`` of the crown zone (the young blade lies on the petiole from the crown
    out; the two halves of a cupped blade part only far out, B203 leaf 2 at 10 cm), spans at least
    ``neck_min_m`` and has a wide piece (a blade's section) beside it in at least half its bins
    (two petioles side by side have none); the longest one is taken.

    From its clearest bin (blade largest against the petiole) the petiole is followed both ways
    (:func:`_follow_strand`): near the crown the young leaf's own petiole may be the narrower piece
    (B204 leaf 13), and where the two touch, or the young tip meets the older blade, there is one
    piece only. Returns the course sampled every mm, carried on to the crown zone and beyond its
    end by ``2 neck_min_m`` along its end directions (for a distance query), and the last bin where
    the petiole was a piece of its own; or None."""
    run_min = _neck_bins(params)
    step = params.neck_bin_m + params.petiole_tube_m
    pieces = {k: _pieces(p, bins == k, params) for k in range(1, int(bins.max()) + 1 if len(bins) else 0)}
    narrow = {k: [_section_centre(p[ix], params) for ix in ps] for k, ps in pieces.items()}  # None: wide
    # chains of narrow pieces through bins of two or more pieces (bin 0, the source band, is one)
    chains: list[list[tuple[int, np.ndarray, float, bool]]] = []  # (bin, centre, widest piece / this piece, a blade beside)
    for k, ps in pieces.items():
        if len(ps) < 2:
            continue
        widest = max(map(len, ps))
        centres = narrow[k]
        blade = any(c is None for c in centres)
        for ix, c in zip(ps, centres):
            if c is None:
                continue
            near = [ch for ch in chains if 0 < k - ch[-1][0] <= 3 and np.linalg.norm(c - ch[-1][1]) <= step * (k - ch[-1][0])]
            if near:
                min(near, key=lambda ch: float(np.linalg.norm(c - ch[-1][1]))).append((k, c, widest / len(ix), blade))
            else:
                chains.append([(k, c, widest / len(ix), blade)])
    # two petioles side by side have no blade beside them (the young blade beside the petiole along half the chain at least)
    chains = [ch for ch in chains if ch[0][0] <= 2 * run_min and ch[-1][0] - ch[0][0] + 1 >= run_min and 2 * sum(e[3] for e in ch) >= len(ch)]
    if not chains:
        return None
    anchor, centre, _, _ = max(max(chains, key=lambda ch: ch[-1][0] - ch[0][0]), key=lambda e: e[2])
    back = _follow_strand(p, bins, narrow, centre, anchor, -1, params)
    ahead = _follow_strand(p, bins, narrow, centre, anchor, +1, params)
    course = np.array([c for _, c, _ in back[::-1]] + [centre] + [c for _, c, _ in ahead])
    last = max([anchor] + [k for k, _, own in ahead if own])

    def ray(start: np.ndarray, towards: np.ndarray, length: float) -> np.ndarray:
        d = start - towards
        return start + np.outer(np.arange(0.0, length, 0.001), d / max(float(np.linalg.norm(d)), 1e-9))

    first = back[-1][0] if back else anchor
    lead = ray(course[0], course[min(run_min, len(course) - 1)], (first + 1) * params.neck_bin_m)
    trail = ray(course[-1], course[max(0, len(course) - 1 - run_min)], 2 * params.neck_min_m)
    seg = [np.linspace(a, b, max(2, int(np.linalg.norm(b - a) / 0.001) + 1)) for a, b in zip(course[:-1], course[1:])]
    return np.vstack([lead, *seg, trail]), last


def _follow_strand(p: np.ndarray, bins: np.ndarray, narrow: dict[int, list[np.ndarray | None]], start: np.ndarray, k0: int, way: int,
                   params: OrganParams) -> list[tuple[int, np.ndarray, bool]]:
    """Follow the petiole's centre from bin ``k0`` (centre ``start``) bin by bin in direction
    ``way`` (:func:`_petiole_strand`; ``narrow``: per bin, each piece's centre or None when it is
    wide): where its last two centres point, the nearest narrow piece within
    ``neck_bin_m + petiole_tube_m``; where there is none
    (the two touch: one piece), the mean of the bin's points within ``petiole_tube_m``. Stops at
    bin 1, at a bin without such points, or after ``2 neck_min_m`` of bins without a piece of its
    own. Returns (bin, centre, a piece of its own) per bin followed."""
    out: list[tuple[int, np.ndarray, bool]] = []
    prev = [start]
    merged, max_merged = 0, 2 * _neck_bins(params)
    k = k0 + way
    while 1 <= k <= max(narrow, default=0) and merged < max_merged:
        guess = 2 * prev[-1] - prev[-2] if len(prev) > 1 else prev[-1]
        cands = [(float(np.linalg.norm(c - guess)), c) for c in narrow.get(k, []) if c is not None]
        cands = [dc for dc in cands if dc[0] <= params.neck_bin_m + params.petiole_tube_m]
        best, own = (min(cands, key=lambda dc: dc[0])[1], len(narrow[k]) > 1) if cands else (None, False)
        if best is None:
            near = (bins == k) & (np.linalg.norm(p - guess, axis=1) <= params.petiole_tube_m)
            if near.sum() < params.min_petiole_points:
                break
            best = p[near].mean(axis=0)
        merged = 0 if own else merged + 1
        out.append((k, best, own))
        prev.append(best)
        k += way
    return out


def _young_tip(p: np.ndarray, bins: np.ndarray, edge: np.ndarray, free: np.ndarray, params: OrganParams) -> np.ndarray:
    """The young blade's tip beyond the strands' end (:func:`_split_neck`), where it touches the
    older blade's base: from the young blade's section in the last strand bin (``edge``), bin by
    bin, the pieces of the points off the petiole (``free``) that touch the section before, while
    they narrow (a tip does; the older blade widens from its base). Up to ``2 neck_min_m`` on."""
    tip = np.zeros(len(p), dtype=bool)
    prev = np.flatnonzero(edge)
    if not len(prev):
        return tip
    k0 = int(bins[prev[0]])
    for k in range(k0 + 1, k0 + 1 + 2 * _neck_bins(params)):
        tree = cKDTree(p[prev])
        touching = [s for s in _pieces(p, free & (bins == k), params) if np.isfinite(tree.query(p[s], distance_upper_bound=params.cluster_radius_m)[0]).any()]
        if not touching:
            break
        section = np.concatenate(touching)
        if len(section) >= len(prev):
            break
        tip[section] = True
        prev = section
    return tip


def _labels_region_growing(v: np.ndarray, above: np.ndarray, stem: Stem, params: OrganParams) -> np.ndarray:
    """seed 002 as published: region growing + Euclidean recovery on the whole plant; the region
    holding most points on the stem ring is the stem; regions too small to be leaves are recovered."""
    lab = np.full(len(v), LABEL_SCENE, dtype=np.int64)
    idx = np.flatnonzero(above)
    reg = region_growing(v[idx], params.region_growing)
    if not (reg >= 0).any():
        rg = params.region_growing
        msg = (f"seed 002 region growing grew no region of {rg.min_region} points from {len(idx)} plant points: "
               f"neighbouring normals differ by more than {rg.angle_deg} deg or curvature is above {rg.curvature} nearly "
               "everywhere (the cloud is too noisy for it: at 1 mm of noise it seeds none, at 0.3 mm it works); "
               "use OrganParams(method='stem_cylinder'), the default")
        raise SegmentationError(msg)
    dist, r = _stem_frame(v[idx], stem)
    ring = (dist < r + params.surface_tolerance_m) & (v[idx, 2] <= stem.top_z)
    if params.species == "maize" and ring.any() and (reg[ring] >= 0).any():
        stem_reg = np.bincount(reg[ring][reg[ring] >= 0]).argmax()
        lab[idx[reg == stem_reg]] = LABEL_STEM
        reg = np.where(reg == stem_reg, -1, reg)
    nl = LABEL_STEM + 1
    for k in np.unique(reg[reg >= 0]):
        sel = idx[reg == k]
        if _leaf_sized(v[sel], params):
            lab[sel] = nl
            nl += 1
    return lab


def _insertion_z(p: np.ndarray, dist: np.ndarray, r: np.ndarray, species: str, edge_m: float = 0.0, band_m: float = 0.002,
                 inner_m: float = -np.inf) -> float:
    """Height where a leaf meets the stem: maize, the lowest height at which the blade leaves the stem
    zone (the shell of radius ``r + edge_m`` around the axis); sugar beet, the z of the leaf point
    nearest the axis.

    A maize blade leaves its node tangent to the stem and rising 18-45 deg from vertical (sim/plants/
    maize.py; the sheath wraps the stem), so within the depth noise it runs along the stem shell for
    1-2 cm above the node before it leaves it. The voxel nearest the axis then lies anywhere on that
    strip (most often high on it, where the stem tapers), 5-16 mm above the node; the youngest leaf,
    rising from the whorl almost vertically, the most. The node is where the strip starts: the lowest
    leaf voxel within ``band_m`` of the zone edge (the cluster was cut at that edge, so its points
    there are where the blade crosses it). Leaf voxels carry the cloud's noise but no stray points of
    the stem (those are inside the zone), so the lowest is a robust low end, not an outlier.

    ``inner_m``: leaf voxels closer to the stem than this are not used. The stem's own noisy
    fringe beyond a narrow shell (``Stem.fit_band_m`` > 0, :func:`_refine_rings`) goes back to the
    leaf it touches with the margin's points and runs down the stem below the node: counted, it
    read the D435i turntable insertions 5-14 mm low (median |error| 1.4 -> 2.2 mm; skipped, 1.8 mm)."""
    j = int(np.argmin(dist))
    z_near = float(p[j, 2])
    if species != "maize":
        return z_near
    near = (dist - r < edge_m + band_m) & (dist - r >= inner_m)
    if near.sum() < 3:
        return z_near
    return float(np.min(p[near, 2]))


def _order_leaves(v: np.ndarray, lab: np.ndarray, stem: Stem, species: str = "maize", params: OrganParams = OrganParams()) -> tuple[np.ndarray, list[float]]:
    """Renumber leaves bottom-up by insertion height (:func:`_insertion_z`)."""
    ids = [k for k in np.unique(lab) if k >= 2]
    ins = []
    dist, r = _stem_frame(v, stem)
    # insertions are read beyond the noisy surface (Stem.zone_shell_m; _insertion_z, inner_m)
    inner = stem.zone_shell_m if stem.fit_band_m > 0 else -np.inf
    edge = stem.zone_shell_m + params.stem_margin_m
    for k in ids:
        sel = np.flatnonzero(lab == k)
        ins.append(_insertion_z(v[sel], dist[sel], r[sel], species, edge, params.insertion_band_m, inner))
    order = np.argsort(ins, kind="stable")
    out = lab.copy()
    for rank, j in enumerate(order):
        out[lab == ids[j]] = leaf_label(rank + 1)
    return out, [ins[j] for j in order]


def nearest_label_transfer(src_points: np.ndarray, src_labels: np.ndarray, dst_points: np.ndarray) -> np.ndarray:
    """Labels for ``dst_points`` from their nearest ``src_points`` (coarse-to-fine transfer)."""
    _, j = cKDTree(src_points).query(dst_points)
    return src_labels[j]
