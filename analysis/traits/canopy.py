"""Whole-canopy traits: breadth (seed 000), max canopy area (seed 002), convex hull volume
(quickhull, seed 002) and projected area on a 1 mm grid (seed 003 §3.4.3).

All take the levelled plant cloud (metres, z up) with soil points removed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError, cKDTree

from phenorig.analysis.errors import TraitError


@dataclass(frozen=True)
class CanopyParams:
    grid_m: float = 0.001  # seed 003: 0.001 m x 0.001 m cells
    # a fused depth cloud is sparser than 1 point/mm^2; cells are closed over gaps up to this many
    # median point spacings so that the grid counts leaf surface, not sample points
    close_spacings: float = 2.0
    edge_spacings: float = 0.5  # dilate the closed mask by this many spacings (boundary samples lie inside the true edge)
    # a cell counts when it holds at least this many points (:func:`projected_area`), in a cloud
    # whose median occupied cell holds at least twice that (sparser clouds: every cell counts)
    min_cell_points: int = 2
    slab_m: float = 0.005  # projected_area_outlines: stem / crown footprint as one disc per height slab
    slab_min_points: int = 20
    # maize: hull, breadth and max canopy area take each leaf margin averaged over this many
    # successive cross-sections (:func:`smooth_outline`); 0 or 1 keeps the raw chord ends
    hull_smooth_slices: int = 3
    # projected area with measured leaves: "outlines" (the leaves' noise-free outlines: a fused
    # multi-view cloud's noise widens its silhouette) or "grid" (seed 003's 1 mm grid occupancy of
    # the points, as seed 003 measured its top-down clouds: a top-down camera's depth noise runs
    # along the vertical and leaves the silhouette alone; segment.row.row_plant_params sets it there)
    projected: str = "outlines"
    # projected="grid" with measured leaves: the grid's cells inside the middle this share of each
    # leaf's outline (its chords narrowed about their centres) count too, where a sparse blade left
    # them empty (projected_area); 0: the points alone
    outline_fill: float = 0.7
    # canopy breadth with measured leaves: "points" (the plant points' largest horizontal distance,
    # seed 000) or "outlines" (the leaf outlines + stem, as the hull). The breadth is a maximum over
    # the leaf tips, which the outlines end short of (the last cross-section's chord), while a few mm
    # of noise on a 0.1-0.5 m span is a fraction of a percent (docs/traits.md)
    breadth: str = "points"

    def __post_init__(self) -> None:
        if self.projected not in ("outlines", "grid"):
            msg = f"CanopyParams.projected {self.projected!r} is not one of outlines, grid"
            raise ValueError(msg)
        if self.breadth not in ("points", "outlines"):
            msg = f"CanopyParams.breadth {self.breadth!r} is not one of points, outlines"
            raise ValueError(msg)
        if not 0.0 <= self.outline_fill <= 1.0:
            msg = f"CanopyParams.outline_fill must be a share of the outline's width in [0, 1] (0: off), got {self.outline_fill}"
            raise ValueError(msg)


def _hull2d(xy: np.ndarray) -> np.ndarray:
    try:
        return xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):
        return xy


def _diameter(xy: np.ndarray) -> tuple[float, np.ndarray]:
    h = _hull2d(xy)
    if len(h) > 1500:  # a dense round hull (a stem seen from above): every k-th vertex is within microns
        h = h[:: int(np.ceil(len(h) / 1500))]
    d = np.linalg.norm(h[:, None, :] - h[None, :, :], axis=2)
    i, j = np.unravel_index(np.argmax(d), d.shape)
    direction = h[j] - h[i]
    n = np.linalg.norm(direction)
    return float(d[i, j]), (direction / n if n > 0 else np.array([1.0, 0.0]))


def canopy_breadth(points: np.ndarray) -> tuple[float, dict]:
    """seed 000 §2.5.3: distance from the extreme point on one side to the extreme point on the other,
    taken here as the largest horizontal distance between two canopy points (rotation invariant)."""
    _need(points, 3, "canopy breadth")
    d, _ = _diameter(points[:, :2])
    return d, {"method": "max_horizontal_extent", "source": "seed 000 §2.5.3"}


def max_canopy_area(points: np.ndarray) -> tuple[float, dict]:
    """seed 002 §2.2.4: maximum length x maximum width of the canopy seen from above; the length is
    the largest horizontal extent, the width the extent perpendicular to it."""
    _need(points, 3, "max canopy area")
    xy = points[:, :2]
    length, direction = _diameter(xy)
    perp = np.array([-direction[1], direction[0]])
    w = xy @ perp
    width = float(w.max() - w.min())
    return length * width, {"method": "length_x_width", "source": "seed 002 §2.2.4", "length_m": length, "width_m": width}


def convex_hull_volume(points: np.ndarray) -> tuple[float, dict]:
    """seed 002: quickhull (qhull) convex hull of the plant cloud, its volume."""
    _need(points, 4, "convex hull volume")
    try:
        vol = float(ConvexHull(points).volume)
    except (QhullError, ValueError) as e:
        msg = f"convex hull of {len(points)} points is degenerate ({e.__class__.__name__}); the plant cloud is flat or too small"
        raise TraitError(msg) from None
    return vol, {"method": "quickhull", "source": "seed 002 §2.2.4"}


def median_spacing(points: np.ndarray, sample: int = 5000) -> float:
    """Median nearest-neighbour distance (on a sample), the cloud's resolution."""
    if len(points) < 2:
        return 0.0
    rng = np.random.default_rng(0)
    sub = points if len(points) <= sample else points[rng.choice(len(points), sample, replace=False)]
    d, _ = cKDTree(points).query(sub, k=2)
    return float(np.median(d[:, 1]))


def projected_area(points: np.ndarray, params: CanopyParams = CanopyParams(),
                   outlines: list[np.ndarray] | None = None) -> tuple[float, dict]:
    """seed 003 §3.4.3: drop z, count occupied ``grid_m`` cells.

    A sparse cloud leaves empty cells inside the leaf; seed 003's 1 mm grid assumes at least one point
    per cell. We close the occupancy mask with a disk of ``close_spacings`` x the xy point spacing and
    dilate by ``edge_spacings`` spacings (a boundary sample lies on average half a spacing inside the
    true leaf edge).

    In a dense cloud a lone point in a cell is off the surface: a fused top-down row holds 4-6 points
    in the median occupied cell, and the 0.4-3.5 % of its points more than 1 mm outside the true
    footprint each added a cell, which read the seedling row's well-separated plants +9 to +16 %
    high. Cells need ``min_cell_points`` then, which also drops most boundary cells the blade only
    grazes (a touched cell counts whole, half a cell per unit of outline). Projected area MAPE on
    the benchmark's top-down rows (``bench/accuracy.py --mode clouds``, the same stores), seedling /
    overlapping: seed offset 0 15.3 -> 9.4 / 15.3 -> 8.9 %, 20 17.7 -> 11.6 / 25.5 -> 23.1 %,
    40 13.2 -> 3.7 / 38.2 -> 32.9 %.

    ``outlines`` (the plant's measured leaf outlines, closed to their ends): the cells inside the
    middle ``params.outline_fill`` of each outline's width count as well. A blade the top-down pass
    saw in a few frames only is a sparse sheet whose cells the closing does not join, while its
    outline, from the spread of the same points, spans it; its margins are the least certain part
    of it (a chord's width is a noisy estimate and the outline's quads bridge a bent blade), so only
    its middle fills, and the silhouette's edges stay the points'. On the benchmark's top-down rows
    (clouds mode, seedling + overlapping row, projected area summed APE) the fill of 0.5 / 0.7 /
    0.8 / 1 read 154.9 -> 122.3 / 114.8 / 110.6 / 129.2 points at seed offset 0, 0.7 read
    286.7 -> 262.4 at offset 20 and 359.9 -> 369.3 at offset 40 (the grid there already reads
    within 1.1 % in the mean, and the fill adds 2-3 % to well-seen plants); over the 60 plants of
    the three offsets MAPE 13.4 -> 12.4 %, mean bias -4.3 -> -0.8 %.
    """
    _need(points, 3, "projected area")
    xy = points[:, :2]
    spacing = median_spacing(np.column_stack([xy, np.zeros(len(xy))]))
    g = params.grid_m
    lo = xy.min(axis=0)
    pad = int(np.ceil((params.close_spacings + params.edge_spacings) * spacing / g)) + 2
    ij = np.floor((xy - lo) / g).astype(np.int64) + pad
    shape = ij.max(axis=0) + pad + 1
    if shape[0] * shape[1] > 4e8:
        msg = f"projected area grid of {shape[0]}x{shape[1]} cells is too big; is the cloud in metres?"
        raise TraitError(msg)
    count = np.bincount(ij[:, 0] * shape[1] + ij[:, 1], minlength=int(shape[0] * shape[1])).reshape(shape)
    raw = float((count > 0).sum()) * g * g
    median_count = float(np.median(count[count > 0]))
    need = params.min_cell_points if median_count >= 2 * params.min_cell_points else 1
    mask = count >= need

    def disk(r_cells: int) -> np.ndarray:
        yy, xx = np.mgrid[-r_cells : r_cells + 1, -r_cells : r_cells + 1]
        return xx * xx + yy * yy <= r_cells * r_cells

    rc = int(round(params.close_spacings * spacing / g / 2))
    if rc >= 1:
        mask = ndimage.binary_closing(mask, structure=disk(rc))
    re = int(round(params.edge_spacings * spacing / g))
    if re >= 1:
        mask = ndimage.binary_dilation(mask, structure=disk(re))
    filled = 0.0
    if outlines and params.outline_fill > 0:
        before = int(mask.sum())
        rows_y = mask.T  # _fill's layout (rows y, columns x), a view: filling it fills the mask
        for o in outlines:
            _fill_outline(rows_y, narrowed(o, params.outline_fill), lo - pad * g, g)
        filled = float(int(mask.sum()) - before) * g * g
    area = float(mask.sum()) * g * g
    return area, {
        **({"outline_fill": params.outline_fill, "outline_fill_m2": filled} if outlines and params.outline_fill > 0 else {}),
        "method": "grid_occupancy_closed",
        "source": "seed 003 §3.4.3",
        "grid_m": g,
        "point_spacing_m": round(spacing, 6),
        "close_radius_cells": rc,
        "edge_dilation_cells": re,
        "min_cell_points": need,
        "median_cell_points": median_count,
        "raw_occupancy_m2": raw,
    }


def _need(points: np.ndarray, n: int, what: str) -> None:
    if len(points) < n:
        msg = f"{what} needs at least {n} points, got {len(points)}; check the plant segmentation"
        raise TraitError(msg)


def outline_points(outlines: list[np.ndarray]) -> np.ndarray:
    """All finite chord end points of the leaves' outlines (each (S, 2, 3))."""
    pts = [o.reshape(-1, 3) for o in outlines if len(o)]
    if not pts:
        return np.empty((0, 3))
    allp = np.vstack(pts)
    return allp[np.isfinite(allp).all(axis=1)]


def projected_area_outlines(
    outlines: list[np.ndarray], other_points: np.ndarray, params: CanopyParams = CanopyParams(), grid_m: float = 0.0005,
    ends: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> tuple[float, dict]:
    """Projected area from the leaves' reconstructed outlines (noise-free blade edges, see
    :func:`phenorig.analysis.traits.leaf.width_profile`): the union of the quads between successive
    cross-section chords, filled on a ``grid_m`` raster (a cell counts when its centre is inside:
    unbiased, where cv2.fillPoly also fills every cell the boundary touches, half a cell all round,
    +2.5 % on a 2 cm blade at 0.5 mm), plus the footprint (:func:`slab_discs`) of the
    remaining organ points (stem, crown). Sensor noise widens a point
    cloud's silhouette by a few millimetres all round, which on 1-3 cm wide maize blades is 10-20 %
    of their area; the outline has no such bias.

    ``ends`` (per outline, its midrib's base and tip): each outline is closed to them
    (:func:`_close_ends`). The chords stop a slice or more short of a maize blade's pointed tip and
    of the stem, so the open outlines read low: Kinect v2 maize -2.3 % (bias), the two-sided row
    -2.7 %. Closed (clouds mode): projected area MAPE two-sided row 2.82 -> 2.23 %, Kinect v2 maize
    2.63 -> 2.44 %, D435i maize 1.13 -> 1.09 %, held-out two-sided rows (seed offsets 20 / 40 / 60)
    4.77 -> 4.50, 3.96 -> 3.76, 4.66 -> 4.31 %. Maize only (``PlantParams`` passes them): a beet
    blade is round and its midrib base is the crown, and closed it read 1.69 -> 2.13 % (Kinect v2)."""

    if ends is not None:
        outlines = closed_outlines(outlines, ends)
    pts = outline_points(outlines)
    allxy = np.vstack([pts[:, :2], other_points[:, :2]]) if len(other_points) else pts[:, :2]
    if len(allxy) < 3:
        msg = "projected area from outlines needs leaf outlines; no leaves were measured"
        raise TraitError(msg)
    lo = allxy.min(axis=0) - 0.01
    shape = tuple((np.ceil((allxy.max(axis=0) + 0.01 - lo) / grid_m)).astype(int) + 1)
    mask = np.zeros((shape[1], shape[0]), dtype=np.uint8)
    for o in outlines:
        _fill_outline(mask, o, lo, grid_m)
    if len(other_points):
        for cx, cy, r in slab_discs(other_points, params.slab_m, params.slab_min_points):
            _fill(mask, np.array([cx, cy]), lo, grid_m, radius=r)
    return float(mask.sum()) * grid_m * grid_m, {
        "method": "leaf_outline_raster",
        "ends_closed": ends is not None,
        "grid_m": grid_m,
        "source": "seed 003 §3.4.3 (projection), outlines from the leaf cross-sections",
        "other_organs": {"method": "slab_discs_median_radius", "slab_m": params.slab_m, "min_points": params.slab_min_points},
    }


def closed_outlines(outlines: list[np.ndarray], ends: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Each outline closed to its midrib's base and tip (``ends``, one pair per outline; :func:`_close_ends`)."""
    return [_close_ends(o, base, tip) for o, (base, tip) in zip(outlines, ends, strict=True)]


def narrowed(outline: np.ndarray, share: float) -> np.ndarray:
    """``outline`` (S, 2, 3) with every chord narrowed about its centre to ``share`` of its width."""
    mid = 0.5 * (outline[:, 0] + outline[:, 1])
    half = 0.5 * share * (outline[:, 1] - outline[:, 0])
    return np.stack([mid - half, mid + half], axis=1)


def _fill_outline(mask: np.ndarray, outline: np.ndarray, lo: np.ndarray, g: float) -> None:
    """Set the cells of ``mask`` (:func:`_fill`'s layout) inside the quads between an outline's
    successive finite chords."""
    e = outline[np.isfinite(outline).all(axis=(1, 2))]
    for a, b in zip(e[:-1], e[1:], strict=True):
        _fill(mask, np.array([a[0, :2], a[1, :2], b[1, :2], b[0, :2]]), lo, g)


def _close_ends(outline: np.ndarray, base: np.ndarray, tip: np.ndarray) -> np.ndarray:
    """``outline`` (S, 2, 3) with its empty slices dropped and a degenerate chord at ``base`` before
    the first and at ``tip`` after the last: the quads to them are the triangles the chords leave out."""
    e = outline[np.isfinite(outline).all(axis=(1, 2))]
    if len(e) == 0:
        return outline
    b, t = np.asarray(base, dtype=np.float64), np.asarray(tip, dtype=np.float64)
    return np.concatenate([np.stack([b, b])[None], e, np.stack([t, t])[None]])


def _fill(mask: np.ndarray, shape_xy: np.ndarray, lo: np.ndarray, g: float, radius: float | None = None) -> None:
    """Set the cells of ``mask`` (rows y, columns x; cell (i, j) centred at lo + (i + 0.5, j + 0.5) g)
    whose centre lies inside the polygon ``shape_xy`` (K, 2) or, with ``radius``, the disc around it."""
    from matplotlib.path import Path as MplPath

    pts = np.atleast_2d(shape_xy)
    r = radius or 0.0
    i0 = np.maximum(np.floor((pts.min(axis=0) - r - lo) / g - 0.5).astype(int), 0)
    i1 = np.minimum(np.ceil((pts.max(axis=0) + r - lo) / g - 0.5).astype(int), np.array(mask.shape[::-1]) - 1)
    if (i1 < i0).any():
        return
    xs = lo[0] + (np.arange(i0[0], i1[0] + 1) + 0.5) * g
    ys = lo[1] + (np.arange(i0[1], i1[1] + 1) + 0.5) * g
    gx, gy = np.meshgrid(xs, ys)
    if radius is not None:
        inside = (gx - pts[0, 0]) ** 2 + (gy - pts[0, 1]) ** 2 <= radius * radius
    else:
        inside = MplPath(pts).contains_points(np.c_[gx.ravel(), gy.ravel()]).reshape(gx.shape)
    mask[i0[1] : i1[1] + 1, i0[0] : i1[0] + 1] |= inside.astype(mask.dtype)


def slab_discs(points: np.ndarray, slab_m: float, min_points: int) -> list[tuple[float, float, float]]:
    """Top-view footprint of the non-leaf organs (maize stem, beet crown) as one disc per ``slab_m``
    height slab: centre = median x, y of the slab's points, radius = median distance to it.

    A slab of a stem or a crown dome is a ring of surface points; its median radius is the ring's
    radius whatever the (symmetric) noise, where an occupancy mask of the same points grows by the
    noise all round — on a young maize plant's 4 mm stem, a fused cloud's 2 mm of noise tripled the
    stem's footprint and added 10-15 % to the projected area. Slabs with fewer than
    ``min_points`` points fall back to their occupancy (a disc per point cluster is no better)."""
    out: list[tuple[float, float, float]] = []
    if len(points) == 0:
        return out
    z = points[:, 2]
    k = np.floor((z - z.min()) / slab_m).astype(int)
    for b in np.unique(k):
        sel = points[k == b]
        if len(sel) < min_points:
            out.extend((float(x), float(y), slab_m / 4) for x, y in sel[:, :2])
            continue
        c = np.median(sel[:, :2], axis=0)
        r = float(np.median(np.linalg.norm(sel[:, :2] - c, axis=1)))
        out.append((float(c[0]), float(c[1]), r))
    return out


def smooth_outline(outline: np.ndarray, slices: int) -> np.ndarray:
    """A leaf outline ``(S, 2, 3)`` with both margins averaged over ``slices`` successive
    cross-sections (the window shrinks at the ends; NaN rows and the final tip row are kept).

    Why: the hull and the extents are maxima over the margins, and each cross-section's chord ends
    carry the noise of its own width and centre estimate, so the maximum over a blade's slices is
    biased outward (extreme-value bias). On the maize benchmark (``bench/accuracy.py --mode clouds``,
    20 plants per sensor) the raw chord ends gave a convex hull +3.5 % (D435i) / +4.7 % (Kinect v2)
    too large; three 5 mm slices take it to +0.1 % / +0.1 % (MAPE 5.6 -> 3.6 %, 5.4 -> 2.5 %).
    Sugar-beet blades are broad and round: averaging cuts their corners (hull -4.7 % on the D435i),
    so :func:`phenorig.analysis.traits.plant.measure_plant` applies this to maize only."""
    out = np.array(outline, dtype=np.float64, copy=True)
    h = int(slices) // 2
    if h <= 0 or len(out) < 4:
        return out
    body = out[:-1]  # the last row is the tip point, twice
    ok = np.flatnonzero(np.isfinite(body).all(axis=(1, 2)))
    if len(ok) < 3:
        return out
    v = body[ok]
    body[ok] = np.array([v[max(i - h, 0) : i + h + 1].mean(axis=0) for i in range(len(v))])  # body is a view of out
    return out


def canopy_from_outlines(outlines: list[np.ndarray], other_points: np.ndarray) -> np.ndarray:
    """The points the outline-based canopy traits use: outline chord ends + the other organ points."""
    pts = outline_points(outlines)
    return np.vstack([pts, other_points]) if len(other_points) else pts
