"""Per-leaf traits: midrib length, max width, one-sided area, inclination and azimuth.

Midrib. seed 002 §2.2.4 defines the base point as the leaf point closest to the main stem and the
tip as the point farthest from the vertical through the base, then fits a polynomial midrib in the
vertical plane through both (eq. 9 rotation, "polynomial regression"). That breaks on maize leaves
that arch over and hang down (the midrib is no function of the horizontal distance), so the default
here is the geodesic variant the issue allows: geodesic distance from the base on a k-neighbour
graph orders the points, the centroids of geodesic bins give the midrib polyline, the tip is the
geodesically farthest point. seed 002's polynomial midrib is kept as ``midrib="polynomial"``.

Width and area. Every leaf point gets developed coordinates: ``s`` (arc length along the midrib)
and its offset in the leaf's cross-section. Each ``s``-slice's width comes from the spread of the
lateral coordinate (:func:`_spread_width`: the variance W^2/12 less the noise variance; or the 4th
cumulant of points uniform across a blade, -W^4/120, which Gaussian noise leaves alone), so
sensor noise is taken out instead of widening every edge. The chord across gives ``max_width_m`` (margin to margin, as the
truth measures it); the width along the parabola (cupped or V-folded blades) integrated over ``s``
gives the one-sided area. seed 004's Poisson reconstruction with density
trimming is kept as ``area="poisson"``; the reference formulas L x W (seed 001) and 0.75 L x W
(seed 004 eq. 1) are reported beside it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import open3d as o3d
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from phenorig.analysis.errors import TraitError
from phenorig.analysis.segment.geometry import voxel_down
from phenorig.analysis.traits import surface
from phenorig.analysis.traits.surface import MLSParams


@dataclass(frozen=True)
class LeafParams:
    voxel_m: float = 0.002  # graph/midrib resolution (the leaf cloud is thinned to this first)
    k: int = 10  # neighbours in the geodesic graph
    bin_m: float = 0.01  # midrib bin length along the geodesic
    slice_m: float = 0.005  # width slices along the midrib
    quantile: float = 0.05  # lateral extent = (q95 - q05) / 0.9
    min_points: int = 30
    width_window: int = 7  # running median over this many slices (35 mm) before the max width
    width_estimator: str = "variance"  # or "cumulant" or "edge"; see _spread_width (fused clouds have in-plane noise)
    # the across-blade (in-plane) noise variance as a multiple of the blade-normal noise variance each
    # cross-section measures. 1: isotropic, right for fused turntable clouds (views from every azimuth:
    # maize width bias -1.2 % on the benchmark; 2 would read -7.5 %). Row plants take 0: their
    # blurred fringe is stripped by the outlier filters (segment.row.row_plant_params)
    lateral_noise_ratio: float = 1.0
    # points of a cross-section farther from its centre than half its width plus this many of its
    # normal scatters are not on the blade (:func:`_trim_strays`); 0: keep them all (turntable
    # clouds, whose widths take the noise variance off and so need its tails). Row plants seen from
    # the side take 1.5 (segment.row.row_plant_params)
    stray_trim_sigmas: float = 0.0
    max_profile_points: int = 12000  # widths are variances: a random subset of a dense leaf measures the same
    midrib: str = "geodesic"  # or "polynomial" (seed 002)
    polynomial_degree: int = 3
    # "auto": strip for strap leaves (maize), mls for petiolate blades (sugar beet, petiole=True);
    # or "strip", "poisson" (seed 004), "mls" (seed 002 MLS + marching cubes, surface.py) — see area_method
    area: str = "auto"
    poisson_depth: int = 9  # seed 004 used 11 on whole rows; a single leaf needs less
    poisson_density_quantile: float = 0.1  # trim vertices below this density quantile (seed 004 §2.4)
    poisson_trim_m: float = 0.0015  # ... and vertices farther than this from every leaf point (the watertight closure)
    inclination_fraction: float = 0.25  # inclination of the midrib chord from base to this fraction of its length
    petiole: bool = False  # sugar beet: measure the blade only (seed 002 §2.2.4 "leaf blade without petiole")
    petiole_factor: float = 1.8  # the blade starts where the width exceeds this x the petiole's width
    max_petiole_m: float = 0.025  # a leaf start wider than this is a blade (a sugar beet petiole is ~1 cm)
    # a round blade's width changes within 35 mm: its running median is shorter (D435i stores, sugar
    # beet: max width MAPE 5.8 % with 7 slices, 3.1 % with 5; maize straps keep 7: 4.9 % vs 5.8 %)
    petiole_width_window: int = 5
    mls: MLSParams = field(default_factory=MLSParams)  # area="mls"
    # Known outward bias of each blade margin in the cloud, taken off widths, outlines and areas.
    # 0 for a generic cloud, and 0 for clouds from reconstruct_session: the sensors' margin artefacts
    # are removed per view there, where they arise (deproject.stereo_fattening: a D435i's edge
    # fattening, which had maize widths +4 % and the hull +12 %; deproject.snap_mixed_pixels: a
    # Kinect v2's mixed margin pixels, whose loss had widths -10 %). Left for clouds from elsewhere
    # with a measured bias (bench/accuracy.py --mode clouds --margin-offset-mm).
    margin_offset_m: float = 0.0
    # maize: a leaf based within this of the tracked stem top and more than this above its insertion
    # height is prolonged down the stem to it (extend_down_stem: the youngest leaf's sheath); 0: off
    sheath_tolerance_m: float = 0.005
    # ... and the strip of blade that prolongation covers counts in the area at this share of the
    # blade's max width (:func:`leaf_traits`: the youngest leaf's area read -18 % on 3-leaf seedlings); 0: length only
    sheath_width_fraction: float = 0.5
    # a midrib is prolonged to the stem from its base point and from its first vertex this far along
    # it, whichever reaches lower (:func:`extend_to_stem`: the base point is often on a margin); 0: base point only
    stem_extension_start_m: float = 0.005
    # a leaf in pieces (a top-down view's hidden middle) is measured across gaps up to this long
    # (:func:`_bridges`); 0: its largest piece only. Set for the leaves segment.row.stray_leaves joins
    bridge_gap_m: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.lateral_noise_ratio) and self.lateral_noise_ratio >= 0):
            msg = f"lateral_noise_ratio must be a finite number >= 0 (1 = isotropic noise), got {self.lateral_noise_ratio}"
            raise ValueError(msg)
        if not (np.isfinite(self.stray_trim_sigmas) and self.stray_trim_sigmas >= 0):
            msg = f"stray_trim_sigmas must be a finite number >= 0 (0 = keep every point), got {self.stray_trim_sigmas}"
            raise ValueError(msg)
        if not 0.0 <= self.sheath_width_fraction <= 1.0:
            msg = f"sheath_width_fraction must be within 0..1 (a share of the blade's max width), got {self.sheath_width_fraction}"
            raise ValueError(msg)


@dataclass(frozen=True)
class Midrib:
    polyline: np.ndarray  # (M, 3) from base to tip
    length_m: float
    method: str


@dataclass(frozen=True)
class LeafTraits:
    length_m: float
    max_width_m: float
    area_m2: float
    area_lxw_m2: float  # seed 001 relative leaf area L x W
    area_075lxw_m2: float  # seed 004 eq. 1 LA = 0.75 L W
    inclination_deg: float
    azimuth_deg: float
    insertion_height_m: float
    base: np.ndarray
    tip: np.ndarray
    midrib: np.ndarray
    outline: np.ndarray  # (S, 2, 3) left/right chord ends per slice, NaN rows for empty slices
    provenance: dict = field(default_factory=dict)
    segment_label: int = 0  # the organ label of its points in PlantTraits.labels (0: not from a segmentation)
    status: str = "ok"  # or "partial: <why>" (its base hidden: segment.row.hidden_base_leaves)


def _graph(points: np.ndarray, k: int, bridge_m: float = 0.0) -> coo_matrix:
    """The ``k``-nearest-neighbour graph of ``points``; with ``bridge_m`` its components are joined
    by their shortest links up to that long (:func:`_bridges`)."""
    k = min(k, len(points) - 1)
    d, j = cKDTree(points).query(points, k=k + 1)
    i = np.repeat(np.arange(len(points)), k)
    w, a, b = d[:, 1:].ravel() + 1e-12, i, j[:, 1:].ravel()
    if bridge_m > 0:
        bw, ba, bb = _bridges(points, coo_matrix((w, (a, b)), shape=(len(points), len(points))), bridge_m)
        w, a, b = np.r_[w, bw], np.r_[a, ba], np.r_[b, bb]
    return coo_matrix((w, (a, b)), shape=(len(points), len(points)))


def _bridges(points: np.ndarray, g: coo_matrix, bridge_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(lengths, from, to) of the links that join the components of graph ``g`` into one, shortest
    first, each at most ``bridge_m`` long (Kruskal over the components' nearest pairs): a leaf
    whose middle a top-down camera did not see comes in two pieces, and its midrib and strips run
    across the gap (``LeafParams.bridge_gap_m``)."""
    n, comp = connected_components(g, directed=False)

    def nearest(c: int) -> tuple[float, int, int] | None:
        """Component ``c``'s shortest link to another, within ``bridge_m``."""
        inside, rest = np.flatnonzero(comp == c), np.flatnonzero(comp != c)
        d, j = cKDTree(points[rest]).query(points[inside], distance_upper_bound=bridge_m)
        if not np.isfinite(d).any():
            return None
        m = int(np.argmin(d))
        return float(d[m]), int(inside[m]), int(rest[j[m]])

    # a component's shortest link stays its shortest while two others merge: only the merged one's is new
    links = {c: nearest(c) for c in range(n)} if n > 1 else {}
    out_w: list[float] = []
    out_a: list[int] = []
    out_b: list[int] = []
    while len(links) > 1:
        found = [(lk, c) for c, lk in links.items() if lk is not None]
        if not found:
            break
        (w, a, b), _ = min(found, key=lambda t: t[0][0])
        out_w.append(w + 1e-12)
        out_a.append(a)
        out_b.append(b)
        keep, gone = int(comp[a]), int(comp[b])
        comp[comp == gone] = keep
        del links[gone]
        links[keep] = nearest(keep) if len(links) > 1 else None
    return np.asarray(out_w), np.asarray(out_a, dtype=np.int64), np.asarray(out_b, dtype=np.int64)


def _main_component(points: np.ndarray, k: int, bridge_m: float = 0.0) -> np.ndarray:
    g = _graph(points, k, bridge_m)
    _, comp = connected_components(g, directed=False)
    return comp == np.bincount(comp).argmax()


def base_point(points: np.ndarray, stem_xy: np.ndarray) -> int:
    """seed 002: the leaf base is the leaf point closest to the main stem (a vertical through ``stem_xy``)."""
    return int(np.argmin(np.linalg.norm(points[:, :2] - stem_xy[None, :], axis=1)))


def geodesic_distances(points: np.ndarray, index: int, k: int, bridge_m: float = 0.0) -> np.ndarray:
    """Shortest-path distance over the ``k``-nearest-neighbour graph of ``points`` from point
    ``index`` to every point (inf where not connected; ``bridge_m``: :func:`_graph`)."""
    return dijkstra(_graph(points, k, bridge_m), directed=False, indices=index)


def geodesic_midrib(points: np.ndarray, base_idx: int, params: LeafParams, distances: np.ndarray | None = None) -> Midrib:
    """Midrib as the polyline of geodesic-bin centroids from the base to the geodesically farthest point.
    ``distances``: :func:`geodesic_distances` from ``base_idx``, when the caller has them already."""
    g = geodesic_distances(points, base_idx, params.k, params.bridge_gap_m) if distances is None else distances
    ok = np.isfinite(g)
    g = np.where(ok, g, -1.0)
    tip_idx = int(np.argmax(g))
    gmax = g[tip_idx]
    nb = max(int(np.ceil(gmax / params.bin_m)), 2)
    bins = np.minimum((g[ok] / gmax * nb).astype(int), nb - 1)
    pts = points[ok]
    counts = np.bincount(bins, minlength=nb)
    sums = np.zeros((nb, 3))
    np.add.at(sums, bins, pts)
    cents = sums[counts > 0] / counts[counts > 0, None]
    if len(cents) >= 5:  # light smoothing; keep the ends where they are
        sm = cents.copy()
        sm[1:-1] = (cents[:-2] + cents[1:-1] + cents[2:]) / 3.0
        cents = sm
    poly = np.vstack([points[base_idx], cents[1:-1] if len(cents) > 2 else cents, points[tip_idx]])
    length = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
    return Midrib(poly, length, "geodesic")


def polynomial_midrib(points: np.ndarray, base_idx: int, params: LeafParams) -> Midrib:
    """seed 002 §2.2.4 eq. 9: tip = farthest from the vertical through the base; rotate about z so the
    tip lies on +y; fit ``z = poly(y)`` and integrate its arc length from the base to the tip."""
    base = points[base_idx]
    rel = points - base
    horiz = np.linalg.norm(rel[:, :2], axis=1)
    tip_idx = int(np.argmax(horiz))
    x, y = rel[tip_idx, 0], rel[tip_idx, 1]
    alpha = np.arctan2(x, y)  # rotation that puts the tip on +y (eq. 9 written with atan2)
    c, s = np.cos(alpha), np.sin(alpha)
    yy = s * rel[:, 0] + c * rel[:, 1]
    coef = np.polyfit(yy, rel[:, 2], min(params.polynomial_degree, max(len(points) - 1, 1)))
    ys = np.linspace(0.0, yy[tip_idx], 200)
    zs = np.polyval(coef, ys)
    d_dir = np.array([s, c, 0.0])
    poly = base + ys[:, None] * d_dir + zs[:, None] * np.array([0.0, 0.0, 1.0])
    poly[0], poly[-1] = base, points[tip_idx]
    length = float(np.linalg.norm(np.diff(poly, axis=0), axis=1).sum())
    return Midrib(poly, length, "polynomial")


def develop(points: np.ndarray, midrib: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Arc length ``s`` along the midrib and the offset vector from the midrib, for every point."""
    a, b = midrib[:-1], midrib[1:]
    ab = b - a
    seg_len = np.linalg.norm(ab, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    ab2 = np.maximum(seg_len**2, 1e-18)
    best_d = np.full(len(points), np.inf)
    s = np.zeros(len(points))
    off = np.zeros_like(points)
    seg = np.zeros(len(points), dtype=int)
    for i in range(len(ab)):  # segments are few (~50), points many
        u = np.clip(((points - a[i]) @ ab[i]) / ab2[i], 0.0, 1.0)
        proj = a[i] + u[:, None] * ab[i]
        d = np.linalg.norm(points - proj, axis=1)
        better = d < best_d
        best_d[better] = d[better]
        s[better] = cum[i] + u[better] * seg_len[i]
        off[better] = points[better] - proj[better]
        seg[better] = i
    return s, off, seg


@dataclass(frozen=True)
class Profile:
    """Per-slice cross-sections of a leaf along its midrib."""

    centres: np.ndarray  # (S,) slice centre arc length s
    widths: np.ndarray  # (S,) developed width along the blade surface
    chords: np.ndarray  # (S,) width straight across (margin to margin)
    tilts: np.ndarray  # (S,) mean angle of the blade surface to the horizontal, deg
    edges: np.ndarray  # (S, 2, 3) chord end points (NaN for empty slices)


def width_profile(points: np.ndarray, mid: Midrib, params: LeafParams) -> Profile:
    """Cross-sections of each ``slice_m`` slice along the midrib (see :class:`Profile`).

    Widths come from the spread of the points, ``W = sqrt(12 (var - noise var))`` (points uniform
    across a blade of width W), the noise variance being the scatter about a parabola fitted to the
    cross-section (normal to the blade) times ``params.lateral_noise_ratio`` (the across-blade noise
    relative to that); the developed width measures the lateral coordinate along that parabola, the
    chord straight across. The tilt averages the parabola's surface normal across the blade, so a V-folded
    blade counts both halves as the truth's per-triangle normals do. Tiny slices use the quantile range.
    """
    s, off, seg = develop(points, mid.polyline)
    tang = np.diff(mid.polyline, axis=0)
    tang /= np.maximum(np.linalg.norm(tang, axis=1, keepdims=True), 1e-12)
    n_sl = max(int(np.ceil(mid.length_m / params.slice_m)), 1)
    bounds = np.linspace(0.0, mid.length_m, n_sl + 1)
    idx = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, n_sl - 1)
    widths, chords, tilts = np.zeros(n_sl), np.zeros(n_sl), np.full(n_sl, np.nan)
    edges = np.full((n_sl, 2, 3), np.nan)
    q = params.quantile
    for k in np.unique(idx):
        sel = idx == k
        if sel.sum() < 4:
            continue
        t_dir = tang[np.bincount(seg[sel]).argmax()]
        o = off[sel] - np.outer(off[sel] @ t_dir, t_dir)  # offsets in the cross-section plane
        _, _, vt = np.linalg.svd(o - o.mean(axis=0), full_matrices=False)
        ref = np.cross(t_dir, [0.0, 0.0, 1.0])  # SVD signs are arbitrary: keep "left" on one side
        if np.linalg.norm(ref) < 1e-6:
            ref = np.array([1.0, 0.0, 0.0])
        if vt[0] @ ref < 0:
            vt = -vt
        lat, nor = o @ vt[0], o @ vt[1]
        c2 = np.zeros(3)
        if sel.sum() >= 12:
            # developed lateral coordinate: arc length along the cross-section parabola (cupped blades)
            c2 = np.polyfit(lat, nor, 2)
            if params.stray_trim_sigmas > 0:
                lat, nor, c2 = _trim_strays(lat, nor, c2, params.stray_trim_sigmas)
            tt = np.linspace(lat.min(), lat.max(), 33)
            arc = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(tt), np.diff(np.polyval(c2, tt))))])
            a = np.interp(lat, tt, arc)
            noise_var = float(np.var(nor - np.polyval(c2, lat))) * params.lateral_noise_ratio
            widths[k] = _spread_width(a, noise_var, params.width_estimator)
            chords[k] = _spread_width(lat, noise_var, params.width_estimator)
        else:
            lo, hi = np.quantile(lat, [q, 1.0 - q])
            widths[k] = chords[k] = float(hi - lo) / (1.0 - 2.0 * q)
        lm = float(lat.mean())
        xs = lm + np.linspace(-0.5, 0.5, 9) * chords[k]
        across = vt[0][None, :] + (2 * c2[0] * xs + c2[1])[:, None] * vt[1][None, :]
        nrm = np.cross(t_dir[None, :], across)
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
        tilts[k] = float(np.degrees(np.arccos(np.clip(np.abs(nrm[:, 2]), 0.0, 1.0))).mean())
        centre = points[sel].mean(axis=0) + (lm - lat.mean()) * vt[0]
        for e, side in ((0, -0.5), (1, 0.5)):
            # the margin sits on the cross-section parabola: a cupped blade's margins stand above the
            # chord line, and the plant's hull and silhouette reach them (truth: mesh vertices)
            x_e = lm + side * chords[k]
            lift = float(np.polyval(c2, x_e) - nor.mean()) if c2.any() else 0.0
            edges[k, e] = centre + side * chords[k] * vt[0] + lift * vt[1]
    # the outline (hull, silhouette) takes each chord no wider than the running median of its
    # neighbours: a single over-wide slice (stem points at the leaf base, a stray cluster) would
    # otherwise stick out of the plant's hull
    med = _running_median(chords, 5)
    ok = np.isfinite(edges).all(axis=(1, 2)) & (chords > 0)
    scale = np.ones(n_sl)
    scale[ok] = np.minimum(med[ok] / chords[ok], 1.0)
    mid = 0.5 * (edges[:, 0] + edges[:, 1])
    half = 0.5 * (edges[:, 1] - edges[:, 0]) * scale[:, None]
    edges = np.stack([mid - half, mid + half], axis=1)
    return Profile(0.5 * (bounds[:-1] + bounds[1:]), widths, chords, tilts, edges)


def _trim_strays(lat: np.ndarray, nor: np.ndarray, c2: np.ndarray, sigmas: float, rounds: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop a cross-section's points beyond ``W / 2 + sigmas x s`` of its median lateral position
    (W the width of its spread, s the scatter about its parabola ``c2``) and refit the parabola.

    Why: a row blade's width takes no noise off its spread (``lateral_noise_ratio`` 0), so a stray
    point beside the blade widens it by its squared distance. On the two-sided benchmark row
    (clouds mode), 7-14 % of a lowest leaf's points lie more than 4 mm from every true surface,
    against 3-5 % of a grown leaf's; the 9 leaves under 10 cm2 read +6 to +28 % in area (7 above
    +10 %) with their max widths -4 to +18 %. They lie in the blade's plane beside it: dropping the
    points off the parabola (3 MADs along the normal) moved area per leaf 6.67 -> 6.68 % MAPE, this
    trim at 1.5 scatters 6.67 -> 5.85 % (projected area 2.27 -> 2.82 %; at 2: 6.04 %, 2.5: 6.29 %,
    3: 6.35 %). Under Gaussian noise a blade's own point lies beyond W / 2 + 1.5 s only in a
    margin's tail (6.7 % of the points within s of that margin), so the trim takes little of the
    blade; a turntable's widths take the noise variance off, which needs those tails (D435i maize
    area per leaf 4.14 -> 4.80 % with the trim at 2), so it is for rows only."""
    for _ in range(rounds):
        s = float(np.std(nor - np.polyval(c2, lat)))
        keep = np.abs(lat - np.median(lat)) <= 0.5 * _spread_width(lat, 0.0, "variance") + sigmas * s
        if keep.all() or keep.sum() < 12:
            break
        lat, nor = lat[keep], nor[keep]
        c2 = np.polyfit(lat, nor, 2)
    return lat, nor, c2


def _inset_margins(prof: Profile, offset_m: float) -> Profile:
    """Move both margins of every cross-section ``offset_m`` inwards (see ``LeafParams.margin_offset_m``)."""
    d2 = 2.0 * offset_m
    chords = np.maximum(prof.chords - d2, 0.0)
    widths = np.maximum(prof.widths - d2, 0.0)
    scale = np.where(prof.chords > 0, chords / np.maximum(prof.chords, 1e-12), 1.0)
    mid = 0.5 * (prof.edges[:, 0] + prof.edges[:, 1])
    half = 0.5 * (prof.edges[:, 1] - prof.edges[:, 0]) * scale[:, None]
    return Profile(prof.centres, widths, chords, prof.tilts, np.stack([mid - half, mid + half], axis=1))


def _running_median(w: np.ndarray, window: int) -> np.ndarray:
    """Running median over ``window`` values, the window shrinking at the ends (never padded)."""
    h = window // 2
    if len(w) < 3 or h == 0:
        return w.copy()
    return np.array([np.median(w[max(i - h, 0) : i + h + 1]) for i in range(len(w))])


def _spread_width(x: np.ndarray, noise_var: float, estimator: str) -> float:
    """Width W of a uniform distribution blurred by noise, from the points' spread.

    ``variance``: var = W^2 / 12 + noise var, with the noise variance measured normal to the blade.
    ``cumulant``: the 4th cumulant of a uniform distribution is -W^4 / 120 and Gaussian noise adds
    none, so W = (-120 k4)^(1/4) whatever the (unknown, in-plane) noise; noisier with few points, so
    it falls back to the variance estimate when k4 is not negative.
    """
    if estimator == "edge" and len(x) >= 12:
        # mass conservation at each margin: a symmetric blur moves as many points out past the edge
        # b as it moves in, so b = c + N(x > c) / rho, with rho the density just inside (between the
        # 60 % and 80 % quantiles) and c the 80 % quantile: b_hi = 2 q80 - q60 (likewise b_lo).
        # Uses only the density near each margin (sampling across the blade need not be uniform)
        # and a few stray edge points move it by 1 / rho each.
        q20, q40, q60, q80 = np.quantile(x, [0.2, 0.4, 0.6, 0.8])
        return float(max((2 * q80 - q60) - (2 * q20 - q40), 0.0))
    xc = x - x.mean()
    m2 = float(np.mean(xc**2))
    if estimator == "cumulant" and len(x) >= 30:
        k4 = float(np.mean(xc**4)) - 3.0 * m2 * m2
        if k4 < 0:
            return float((-120.0 * k4) ** 0.25)
    return float(np.sqrt(max(12.0 * (m2 - noise_var), 0.0)))


def blade_start(chords: np.ndarray, factor: float, max_petiole_m: float = float("inf")) -> int:
    """Index of the first slice of the blade.

    The petiole is the narrow start of the leaf (its width the median over the first fifth of the
    slices). The blade begins after the last slice, before the widest one, that is no wider than
    ``factor`` x that and a quarter of the leaf's largest width, in a run of two or more (a lone
    narrow slice is a hole in the blade): a bump where another petiole crosses close to the crown
    does not start the blade (beet B201: 2 cm in instead of 11 cm).
    A start already wider than ``max_petiole_m`` is no petiole: the segment begins at the blade
    (its petiole went to a neighbouring leaf, beet B204), which starts at slice 0."""
    n = len(chords)
    if n < 6:
        return 0
    head = chords[: max(n // 5, 2)]
    head = head[head > 0]
    pw = float(np.median(head)) if len(head) else 0.0
    if pw > max_petiole_m:
        return 0
    thr = max(factor * pw, 0.25 * float(chords.max()))
    widest = int(np.argmax(_running_median(chords, 3)))
    narrow = np.r_[chords[:widest] <= thr, False]
    # ends of runs of at least two narrow slices: a lone narrow slice is a hole in the blade
    ends = np.flatnonzero(narrow[:-1] & ~narrow[1:])
    ends = [e for e in ends if e >= 1 and narrow[e - 1]]
    return int(ends[-1]) + 1 if ends else 0


def _smooth_max(w: np.ndarray, window: int = 3) -> float:
    """Maximum of the running median (``window`` slices) of a width profile: the maximum of the raw,
    noisy per-slice estimates is biased upward. The window shrinks at the ends (never padded with
    the end value: the first slice at the leaf base often holds stem points and is far too wide,
    and a padded median would return it)."""
    n = len(w)
    if n == 0:
        return 0.0
    h = window // 2
    if n >= 3 and h > 0:
        w = _running_median(w, window)
        if n > 2 * h:  # ends: the truncated windows are one-sided; trust only full windows
            w = w[h : n - h]
    return float(w.max())


def poisson_area(points: np.ndarray, params: LeafParams) -> float:
    """seed 004 §2.4: Poisson reconstruction (octree ``poisson_depth``) of the leaf, vertices of the lowest
    ``poisson_density_quantile`` densities trimmed, area = sum of triangle areas (one-sided)."""
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=params.k * 2))
    pc.orient_normals_consistent_tangent_plane(params.k)
    mesh, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pc, depth=params.poisson_depth)
    dens = np.asarray(dens)
    mesh.remove_vertices_by_mask(dens < np.quantile(dens, params.poisson_density_quantile))
    # also drop surface far from the points (the watertight closure seed 004 trims)
    v = np.asarray(mesh.vertices)
    if len(v):
        d, _ = cKDTree(points).query(v)
        mesh.remove_vertices_by_mask(d > params.poisson_trim_m)
    return float(mesh.get_surface_area())


def _on_stem_surface(xy: np.ndarray, stem_xy: np.ndarray, stem_radius_m: float, z: float) -> np.ndarray:
    """The point of the stem surface at height ``z`` radially towards ``xy`` (+x when on the axis)."""
    sxy = np.asarray(stem_xy, dtype=np.float64)
    rel = np.asarray(xy, dtype=np.float64) - sxy
    n = float(np.linalg.norm(rel))
    u = rel / n if n > 1e-9 else np.array([1.0, 0.0])
    return np.array([*(sxy + stem_radius_m * u), z])


def _extension(poly: np.ndarray, stem_xy: np.ndarray, stem_radius_m: float, lookahead_m: float) -> np.ndarray | None:
    """Where the polyline, continued backwards from its first vertex along its direction over the
    first ``lookahead_m``, meets the stem cylinder (radially at the first vertex's height when that
    direction misses it); None when the first vertex is on the stem already or the meeting is behind
    it or more than 8 cm away."""
    base = poly[0]
    rel0 = base[:2] - stem_xy
    if np.linalg.norm(rel0) <= stem_radius_m + 1e-3 or len(poly) < 2:
        return None
    seg = np.linalg.norm(np.diff(poly, axis=0), axis=1)
    j = int(np.clip(np.searchsorted(np.cumsum(seg), lookahead_m), 0, len(poly) - 2)) + 1
    back = base - poly[j]
    back /= max(np.linalg.norm(back), 1e-12)
    # |rel0 + lam * back_xy| = r  ->  a lam^2 + b lam + c = 0
    bxy = back[:2]
    a, b, c = bxy @ bxy, 2 * rel0 @ bxy, rel0 @ rel0 - stem_radius_m**2
    disc = b * b - 4 * a * c
    if a < 1e-9 or disc < 0:  # the direction misses the stem: go radially
        return _on_stem_surface(base[:2], stem_xy, stem_radius_m, base[2])
    lam = float((-b - np.sqrt(disc)) / (2 * a))
    if lam <= 0 or lam > 0.08:
        return None
    new_base = base + lam * back
    new_base[2] = max(new_base[2], 0.0)
    return new_base


def extend_to_stem(mid: Midrib, stem_xy: np.ndarray, stem_radius_m: float, lookahead_m: float = 0.015,
                   start_m: float = 0.005) -> tuple[Midrib, float]:
    """Prolong the midrib backwards from its base to the stem surface.

    The segmentation gives the stem every point on its surface, and with it the first millimetres of
    each leaf that hug the stem (most for the youngest leaves leaving the whorl). The leaf's midrib
    is continued along its initial direction until it meets the stem cylinder (radius at the base).

    Two starts are tried. The base point (:func:`base_point`, the leaf point nearest the axis) is often
    on a margin: the blade's edges wrap the stem, so the nearest point lies up to 10 mm off the
    midline, on the stem's far side or above the blade's lowest reach, and the first midrib segment
    runs across the blade, nearly level (D435i turntable M104's lowest leaf: its extension ran level
    at 23 mm while the blade rises from its node at 8 mm). The other start is the first midrib
    vertex ``start_m`` or more along it (a geodesic bin's centroid, on the midline), continued along
    the midline's own slope. The lower of the two ends is kept: a blade rises from its node, so the
    node is below the leaf's points, and the higher end is the one that stopped short. Leaf length
    MAPE, base point only -> lower end (bench/accuracy.py --mode clouds on the benchmark's stores):
    D435i turntable maize 3.28 -> 2.92 %, Kinect v2 2.12 -> 1.95 %, two-sided row 3.83 -> 3.32 %,
    overlapping row 11.63 -> 11.64 %, top-down seedling row 7.12 -> 7.54 %; the held-out two-sided
    rows (seed offsets 20 / 40 / 60) 5.75 -> 5.30, 5.10 -> 5.37, 6.72 -> 6.53 %. Always from the
    midline start was worse on the rows (top-down 7.65 %, held-out 6.39 and 7.40 %): a midline
    direction that misses the stem goes radially at its own height, above the base point.
    ``start_m=0``: the base point only. :func:`leaf_traits` takes the area's strips from the base
    point's prolongation (see there).

    Returns the new midrib and the length it gained.
    """
    poly = mid.polyline
    e0 = _extension(poly, stem_xy, stem_radius_m, lookahead_m)
    best = (poly[0] if e0 is None else e0, 0.0, poly, e0)  # (end, arc dropped, kept polyline, added point)
    if start_m > 0 and len(poly) >= 4:
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(poly, axis=0), axis=1))])
        i0 = int(np.searchsorted(cum, start_m))
        e1 = _extension(poly[i0:], stem_xy, stem_radius_m, lookahead_m) if 0 < i0 < len(poly) - 2 else None
        if e1 is not None and e1[2] < best[0][2]:  # the lower end (docstring)
            best = (e1, float(cum[i0]), poly[i0:], e1)
    _, dropped, kept, added = best
    if added is None:
        return mid, 0.0
    length = mid.length_m - dropped + float(np.linalg.norm(added - kept[0]))
    return Midrib(np.vstack([added, kept]), length, mid.method + "+stem_extension"), length - mid.length_m


def extend_down_stem(mid: Midrib, stem_xy: np.ndarray, stem_radius_m: float, insertion_z: float, stem_top_z: float,
                     tolerance_m: float) -> tuple[Midrib, float]:
    """Prolong the midrib of a leaf based at the stem top down the stem surface to its insertion
    height; returns the new midrib and the added length.

    The youngest maize leaf rises from its node 18 deg from vertical and wraps the stem as its
    sheath up to the stem top. Its points reach down to the node outside the stem zone, but the
    point nearest the axis, the midrib's base, is where it wraps the stem closest: at the tracked stem
    top, 13-25 mm above the node on the D435i benchmark clouds (its length -5 % on average, -24 % on
    the smallest), while the segmentation's insertion height (where the blade first leaves the stem
    zone) lay within a few mm of the true node on 18 of 20 plants. Only a base within ``tolerance_m``
    of the stem top and more than that above the insertion is moved: the older leaves' bases lie on
    their nodes already (prolonged to every leaf, the rule read their lengths up to +24 %).

    A midrib that first runs down from the stem top (the geodesic path down the outside of the
    sheath before it turns up the blade: 4.4 cm on D435i M115) starts at the bottom of that descent
    instead; counting the descent and the prolongation both read M115's youngest leaf +35 %."""
    base = mid.polyline[0]
    if base[2] < stem_top_z - tolerance_m:
        return mid, 0.0
    z = mid.polyline[:, 2]
    low = 0
    for k in range(1, len(z)):
        if z[k] > z[low] + tolerance_m:  # the blade turns up
            break
        if z[k] < z[low]:
            low = k
    else:  # it never turns up: a blade drooping from the stem top, no descent to cut
        low = 0
    poly = mid.polyline[low:]
    cut = float(np.linalg.norm(np.diff(mid.polyline[: low + 1], axis=0), axis=1).sum())
    base = poly[0]
    if base[2] - insertion_z <= tolerance_m:  # on the node already (or the descent reached it)
        return (mid, 0.0) if low == 0 else (Midrib(poly, mid.length_m - cut, mid.method), -cut)
    foot = _on_stem_surface(base[:2], stem_xy, stem_radius_m, insertion_z)
    ext = float(np.linalg.norm(base - foot))
    return Midrib(np.vstack([foot, poly]), mid.length_m - cut + ext, mid.method + "+sheath"), ext - cut


def leaf_traits(
    points: np.ndarray, stem_xy: np.ndarray, params: LeafParams = LeafParams(), stem_radius_m: float | None = None,
    sheath: tuple[float, float] | None = None,
) -> LeafTraits:
    """All per-leaf traits of one leaf cloud (metres, levelled z-up). With ``stem_radius_m`` the midrib
    is prolonged to the stem surface (:func:`extend_to_stem`) and the missing strip's area added;
    with ``sheath`` (maize: the segmentation's insertion height and the tracked stem top) a base at
    the stem top goes down the stem to the insertion (:func:`extend_down_stem`).

    The blade that prolongation covers, between the node and the stem top, lay inside the stem shell
    and was labelled stem: without it the youngest leaf's area read low on every benchmark group
    (clouds mode: -18 % on the D435i turntable's 3-leaf seedlings, -15 % on the Kinect's, -13 % on
    the two-sided row's, against -1 % for the older leaves) while its length was right. Its width is
    not measurable there (the blade wraps the stem; the first measured widths, at the stem top, are
    the wrapped blade's and over-counted the strip: two-sided row total leaf area 2.1 -> 4.1 %), so
    the strip takes ``sheath_width_fraction`` of the blade's max width: a maize blade widens from
    about 0.45 of its max width at the base (Dornbusch et al. 2011's profile, sim/plants/maize.py).
    Measured on the clouds of the accuracy benchmark, 0.4, 0.5 and 0.6 all gave area per leaf MAPE
    within 0.15 point of each other on every turntable and two-sided group.

    The area's strips (to the stem surface at the first measured width, down the sheath) follow the
    base point's prolongation even where the length follows the midline's lower one
    (``stem_extension_start_m``): the blade the lower end adds, between the base point's reach and
    the node, wraps the stem. Counted at the first width, area per leaf read 4.07 -> 4.23 % on the
    D435i turntable; at the sheath's share of the max width, 4.07 -> 4.13 % there and 5.85 -> 6.44 %
    on the two-sided row."""
    if len(points) < params.min_points:
        msg = f"leaf has {len(points)} points, fewer than {params.min_points}; it is too small to measure"
        raise TraitError(msg)
    vox = voxel_down(points, params.voxel_m)
    if len(vox.points) < 8:
        msg = f"leaf has only {len(vox.points)} cells of {params.voxel_m} m; it is too small to measure"
        raise TraitError(msg)
    main = _main_component(vox.points, params.k, params.bridge_gap_m)
    thin = vox.points[main]
    b = base_point(thin, np.asarray(stem_xy, dtype=np.float64))
    if params.midrib == "polynomial":
        mid = polynomial_midrib(thin, b, params)
    elif params.midrib == "geodesic":
        mid = geodesic_midrib(thin, b, params)
    else:
        msg = f"unknown midrib method {params.midrib!r}; use 'geodesic' or 'polynomial'"
        raise TraitError(msg)
    # widths along the midrib from the points it runs through: a piece apart from the leaf's main
    # component (another leaf's petiole the segmentation gave it, beet B204) projects onto the
    # midrib from the side and widens the profile (the blade start went from 0 to 10 cm)
    prof_pts = points[main[vox.inverse]]
    if len(prof_pts) > params.max_profile_points:
        prof_pts = prof_pts[np.random.default_rng(0).choice(len(prof_pts), params.max_profile_points, replace=False)]
    prof = width_profile(prof_pts, mid, params)
    if params.margin_offset_m > 0:
        prof = _inset_margins(prof, params.margin_offset_m)
    centres, widths, chords, tilts = prof.centres, prof.widths, prof.chords, prof.tilts
    width = _smooth_max(chords, params.width_window)
    ext = sheath_ext = 0.0
    unextended = mid.length_m
    if stem_radius_m is not None:
        sxy = np.asarray(stem_xy, dtype=np.float64)
        # the area's strips (to the stem surface, down the sheath) from the base point's prolongation;
        # the length from the lower end's (extend_to_stem; docstring)
        strips, ext = extend_to_stem(mid, sxy, stem_radius_m, start_m=0.0)
        mid, _ = extend_to_stem(mid, sxy, stem_radius_m, start_m=params.stem_extension_start_m)
        if sheath is not None and params.sheath_tolerance_m > 0:
            _, sheath_ext = extend_down_stem(strips, sxy, stem_radius_m, *sheath, params.sheath_tolerance_m)
            mid, _ = extend_down_stem(mid, sxy, stem_radius_m, *sheath, params.sheath_tolerance_m)
    # the blade strip down the stem to the node (docstring); a descent cut off the midrib adds none
    sheath_area = max(sheath_ext, 0.0) * params.sheath_width_fraction * width
    lead = mid.length_m - unextended  # the midrib's prolongations before the leaf's own points
    blade_from = 0.0
    full_poly = mid.polyline
    full_edges = prof.edges  # the petiole too: it is part of the plant's silhouette and hull
    if params.petiole:
        j = blade_start(chords, params.petiole_factor, params.max_petiole_m)
        blade_from = float(centres[j] - 0.5 * (centres[1] - centres[0] if len(centres) > 1 else params.slice_m))
        keep = np.arange(len(centres)) >= j
        centres, widths, chords, tilts = centres[keep], widths[keep], chords[keep], tilts[keep]
        prof = Profile(centres, widths, chords, tilts, prof.edges[keep])
        width = _smooth_max(chords, params.petiole_width_window)
        mid = Midrib(mid.polyline, mid.length_m - blade_from, mid.method + "+blade_only")
        # the blade midrib starts at the petiole junction
        seg_l = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(mid.polyline, axis=0), axis=1))])
        start = np.interp(blade_from, seg_l, np.arange(len(seg_l)))
        i0 = int(np.floor(start))
        p0 = mid.polyline[i0] + (start - i0) * (mid.polyline[min(i0 + 1, len(mid.polyline) - 1)] - mid.polyline[i0])
        mid = Midrib(np.vstack([p0, mid.polyline[i0 + 1 :]]), mid.length_m, mid.method)
    method = area_method(params)
    first = widths[widths > 0][:2].mean() if (widths > 0).any() else 0.0  # the stem extension's strip width
    if method == "strip":
        area = float(np.sum(widths) * (centres[1] - centres[0] if len(centres) > 1 else params.slice_m)) + ext * first + sheath_area
    elif method == "poisson":
        area = poisson_area(thin, params)
    elif method == "mls":
        blade_pts = points
        if len(blade_pts) > params.mls.max_points:  # the same random subset mls_mesh would take
            blade_pts = blade_pts[np.random.default_rng(params.mls.seed).choice(len(blade_pts), params.mls.max_points, replace=False)]
        if blade_from > 0:  # sugar beet: the blade without its petiole, as the truth measures it
            s_all, _, _ = develop(blade_pts, full_poly)
            blade_pts = blade_pts[s_all - lead >= blade_from]
        area = surface.mls_area(blade_pts, params.mls) + ext * first + sheath_area
        area = max(area - 2.0 * params.margin_offset_m * mid.length_m, 0.0)  # both margins of the blade
    else:
        msg = f"unknown leaf area method {params.area!r}; use 'auto', 'strip', 'poisson' or 'mls'"
        raise TraitError(msg)
    base, tip = mid.polyline[0], mid.polyline[-1]
    ok_t = np.isfinite(tilts) & (widths > 0)
    incl = float(np.sum(tilts[ok_t] * widths[ok_t]) / np.sum(widths[ok_t])) if ok_t.any() else float("nan")
    _, azim = inclination_azimuth(mid.polyline, params.inclination_fraction)
    return LeafTraits(
        length_m=mid.length_m,
        max_width_m=width,
        area_m2=area,
        area_lxw_m2=mid.length_m * width,
        area_075lxw_m2=0.75 * mid.length_m * width,
        inclination_deg=incl,
        azimuth_deg=azim,
        insertion_height_m=float(base[2]),
        base=base,
        tip=tip,
        midrib=mid.polyline,
        outline=np.vstack([full_edges, np.repeat(tip[None, None, :], 2, axis=1)]),
        provenance={
            "length_m": {"method": f"midrib_{mid.method}", "source": "seed 002 §2.2.4", "voxel_m": params.voxel_m, "k": params.k, "bin_m": params.bin_m,
                         "stem_extension_start_m": params.stem_extension_start_m,
                         **({"blade_from_m": round(blade_from, 4), "petiole_factor": params.petiole_factor, "max_petiole_m": params.max_petiole_m} if params.petiole else {})},
            "max_width_m": {"method": "max_running_median_chord", "slice_m": params.slice_m, "width_estimator": params.width_estimator, "lateral_noise_ratio": params.lateral_noise_ratio, "stray_trim_sigmas": params.stray_trim_sigmas, "window_slices": params.petiole_width_window if params.petiole else params.width_window, "margin_offset_m": params.margin_offset_m},
            "area_m2": {**_area_provenance(params, ext), **({"sheath_strip_m2": round(sheath_area, 8), "sheath_width_fraction": params.sheath_width_fraction} if sheath_area > 0 else {})},
            "area_lxw_m2": {"method": "L_x_W", "source": "seed 001"},
            "area_075lxw_m2": {"method": "0.75_L_x_W", "source": "seed 004 eq. 1"},
            "inclination_deg": {"method": "area_weighted_slice_plane_tilt", "slice_m": params.slice_m},
            "azimuth_deg": {"method": "base_to_tip_bearing"},
        },
    )


def area_method(params: LeafParams) -> str:
    """The leaf area method ``params.area`` resolves to.

    ``auto`` (the default) picks by leaf shape, from the accuracy benchmark (bench/accuracy.py, D435i
    turntable, clouds through the stores): the strip integral of noise-corrected
    widths along the midrib is best on maize's strap leaves (TLA MAPE 3.2 % vs 6.1 % for MLS, whose
    mesh takes the sensor's edge-fattened margins at face value), MLS + marching cubes on sugar
    beet's round blades (2.7 % vs 5.7 %: a midrib-and-width model of a disc-like blade misses its
    lobes). Poisson (seed 004) over-counts a thin open leaf (+84 %: the watertight surface closes
    around the blade) and is kept for comparison only."""
    if params.area == "auto":
        return "mls" if params.petiole else "strip"
    return params.area


def _area_provenance(params: LeafParams, ext: float) -> dict:
    method = area_method(params)
    auto = {"selected_by": "auto (strip for strap leaves, mls for petiolate blades)"} if params.area == "auto" else {}
    if method == "strip":
        return {"method": "strip_integral", "slice_m": params.slice_m, "width_estimator": params.width_estimator,
                "lateral_noise_ratio": params.lateral_noise_ratio, "stray_trim_sigmas": params.stray_trim_sigmas, **auto}
    if method == "poisson":
        return {"method": "poisson_trimmed", "source": "seed 004 §2.4", "depth": params.poisson_depth, "density_quantile": params.poisson_density_quantile, "trim_m": params.poisson_trim_m, **auto}
    return {**surface.provenance(params.mls), "stem_extension_m": round(ext, 5), **auto}


def inclination_azimuth(midrib: np.ndarray, fraction: float) -> tuple[float, float]:
    """Inclination: angle above the horizontal of the midrib chord from the base to ``fraction`` of the
    midrib length; azimuth: bearing of the base-to-tip vector, degrees counter-clockwise from +x in [0, 360)."""
    seg = np.linalg.norm(np.diff(midrib, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    target = fraction * cum[-1]
    i = int(np.clip(np.searchsorted(cum, target), 1, len(midrib) - 1))
    u = (target - cum[i - 1]) / max(seg[i - 1], 1e-12)
    p = midrib[i - 1] + u * (midrib[i] - midrib[i - 1])
    v = p - midrib[0]
    incl = float(np.degrees(np.arctan2(v[2], np.linalg.norm(v[:2]))))
    d = midrib[-1] - midrib[0]
    azim = float(np.degrees(np.arctan2(d[1], d[0])) % 360.0)
    return incl, azim
