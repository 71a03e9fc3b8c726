"""Stem diameter (cylinder fit, seed 000 §2.5.2) and stem height (RANSAC line, seed 001).

The cylinder is fitted on the 3rd internode counted bottom-up (seed 000: "the diameter of the
third internode ... was used"); internodes come from the leaf insertion heights found by the
organ segmentation. The fit is a least-squares minimisation of eq. 17's point-to-axis distance
minus the radius, started from a RANSAC circle on a slab perpendicular to the axis, with a
soft-L1 loss because seed 000 §4 blames its error on "interference of the point cloud data at the
edge of the maize stem" (leaf sheaths and stray points).

Noise model (``radius="noisy_circle"``, the default): a least-squares cylinder on noisy points is
biased outward. A fused RGB-D stem is the true circle of radius R blurred by depth noise that,
seen from all around the turntable, is close to isotropic in the cross-section (sigma ~2 mm per
axis for a D435i at 0.8 m, about the size of a seedling's stem radius). The distance of such a
point from the axis is Rice-distributed, E[r] ~ R + sigma^2 / 2R (Chernov 2010, "Circular and
linear regression" ch. 6: the geometric circle fit's essential bias), so the LSQ radius of a 4 mm
stem comes out ~60 % large. We therefore take the LSQ cylinder's axis and fit, by maximum
likelihood, the cross-section's density: a circle convolved with a 2-D Gaussian (Rice, unknown
R and sigma) mixed with uniform clutter on the disc (stray leaf-base and flying-pixel points).

Sub-window (``narrowest_fraction``): the fused cloud's stem label carries the bases of the leaves
that leave each node steeply (18-45 deg from vertical, sim/plants/maize.py; seed 000 §4's
"interference ... at the edge of the maize stem"): just above a node the blade is within the depth
noise of the stem surface and is fused with it, so on thin stems (3-4 leaves, radius ~ sigma) the
cross-section becomes a blob several times the stem's size. A leaf only ever adds points *outside*
the stem (the same principle as the organ tracker's inner ring), so the part of the internode whose
cross-section is narrowest is the least contaminated one; the stem itself changes little along a
third of an internode (taper 0.6 over the whole stem). We therefore slide a window of
``narrowest_fraction`` of the internode (at least ``narrowest_min_m``) along the LSQ axis, score it by
the median over azimuth sectors of the per-sector median distance to the axis (a window seeing the
stem from one side only is skipped: ``narrowest_coverage`` of ``narrowest_sectors`` sectors must be
seen) and fit the noise-aware radius on the narrowest window, together with every window whose
score is within ``narrowest_tolerance_se`` standard errors of it (the one-standard-error rule of
Breiman et al. 1984, CART §3.4: the minimum of noisy scores is biased low, so on a clean stem the
neighbouring windows join it).

Blade exclusion (``blade_exclusion_sigmas``, when the leaves' points are given): the fused blade
base is the continuation of a leaf the segmentation did label, so stem points within k sigma of a
leaf point cannot be told from that blade at the cloud's noise level and are dropped before the
fit. sigma is measured on the cloud itself, independently of the stem: a blade is a thin sheet,
so the spread of its points along the local normal is the fused depth noise; only near-vertical
patches are used, since the stem wall is vertical and the ring of turntable views gives every
vertical surface the same noise across it (a horizontal blade sees the depth noise
foreshortened). Known limit: on a 4-leaf seedling the 3rd internode is still a
young one, wrapped by the steep young blades over its whole length, and no window is clean:
the benchmark's 4-leaf plants read -10 to +16 % through the 640x480 stores while the youngest
leaf's node sat 13-25 mm high (at the tracked stem top), and +2 to +25 % (clouds) once that node
came down the leaf's sheath to within a few mm of the truth (leaf.extend_down_stem).

The wrapped internode (``wrapped_internode``): on a plant with one leaf more than ``internode``, the
internode asked for ends at the youngest leaf's node, and the bases of the leaves at both its ends
rise beside it. Seen from a row's two sides (two passes at 45 deg) the fit cannot tell them from the
stem: on the two-sided row R301_1's window 88 of the 174 stem-labelled points were its 3rd leaf's
base, 7.5-12 mm from the axis in 3 of 8 sectors, and the fitted centre sat 4 mm off the true axis.
Over four such rows (seed offsets 0, 20, 40, 60; clouds mode) the 4-leaf seedlings read +38, +20,
-7; +25, +6, +21; +73, +62, +22; +55, +31, +30 %, the 5-leaf ones -10 to +17 %. On those rows
(``segment.row.row_plant_params``) the diameter is therefore reported as not observable; seen
from all round a turntable the same internodes read -10 to +16 % and are measured.

The youngest internode (``apex_internode``): on a plant with no more leaves than ``internode``, the
internode asked for has no node above it; it is the apex, wrapped over its whole length by the
youngest leaf, which rises from its node at 13-30 deg from vertical (sim/plants/maize.py). Labelled
with the simulator's truth, 40 % of the "stem" points of that internode on a fused 640x480 D435i
3-leaf seedling were that leaf's, and the stem's own points, blurred by 2 mm of depth noise into
the sheath 1-2 mm off it, still fitted a 45 % wide circle: no estimator separates them. So by
default the diameter is reported as not observable (NaN, the reason in the provenance) instead of
the +25..+52 % the fit gave on the benchmark's 3-leaf seedlings; ``"fit"`` keeps the fit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from phenorig.analysis.errors import NotObservableError, TraitError
from phenorig.analysis.segment.geometry import azimuth_sectors, noisy_circle, ransac_line


@dataclass(frozen=True)
class StemParams:
    internode: int = 3  # seed 000: the 3rd internode counted from the bottom
    trim_fraction: float = 0.2  # keep the middle of the internode, away from the nodes' sheaths
    ransac_iterations: int = 300
    ransac_tolerance_m: float = 0.0015
    min_points: int = 20
    line_threshold_m: float = 0.01  # seed 001 RANSAC line inlier distance
    max_fit_points: int = 1500
    max_lean_deg: float = 30.0
    radius: str = "noisy_circle"  # radius estimator (module doc); or "lsq" (seed 000's plain fit)
    max_circle_points: int = 400
    clutter_margin_m: float = 0.008  # noisy_circle: points up to this beyond the LSQ radius enter the fit
    narrowest_fraction: float = 0.3  # noisy_circle: fit on the narrowest window of this internode fraction (module doc); 0: whole internode
    narrowest_min_m: float = 0.004  # ... at least this tall
    narrowest_step_m: float = 0.002  # ... slid in steps of this
    narrowest_sectors: int = 8
    narrowest_coverage: int = 6  # sectors (of narrowest_sectors) with >= 5 points a window must cover
    narrowest_min_points: int = 40
    blade_exclusion_sigmas: float = 2.0  # drop stem points within this many noise sigmas of a leaf point (module doc); 0: off
    blade_radius_m: float = 0.006  # blade noise: neighbourhood of a blade patch
    blade_samples: int = 1500  # ... patches sampled
    blade_max_nz: float = 0.3  # ... |normal z| below this: a near-vertical patch, as the stem wall
    blade_min_patches: int = 30
    narrowest_tolerance_se: float = 1.0  # windows within this many standard errors of the narrowest are kept too (one-SE rule)
    apex_internode: str = "unobservable"  # the internode asked for is the youngest (no node above it): "unobservable" (module doc) or "fit"
    # the internode asked for ends at the youngest leaf's node (module doc, "wrapped internode"):
    # "fit", or "unobservable" (set for plants in a row seen from its sides, segment.row.row_plant_params)
    wrapped_internode: str = "fit"


@dataclass(frozen=True)
class Cylinder:
    point: np.ndarray  # a point on the axis
    axis: np.ndarray  # unit direction
    radius_m: float
    inliers: int

    @property
    def diameter_m(self) -> float:
        return 2.0 * self.radius_m


def _axis_distance(points: np.ndarray, q0: np.ndarray, a0: np.ndarray) -> np.ndarray:
    # seed 000 eq. 17: d = sqrt(||q0 - p||^2 - (a0 . (q0 - p))^2)
    rel = q0 - points
    along = rel @ a0
    return np.sqrt(np.maximum((rel * rel).sum(axis=1) - along * along, 0.0))


def _circle3(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    a, b, c = p
    ab, ac = b - a, c - a
    cross = ab[0] * ac[1] - ab[1] * ac[0]
    if abs(cross) < 1e-12:
        return None
    d = 2 * cross
    ab2, ac2 = ab @ ab, ac @ ac
    ux = (ac[1] * ab2 - ab[1] * ac2) / d
    uy = (ab[0] * ac2 - ac[0] * ab2) / d
    centre = a + np.array([ux, uy])
    return centre, float(np.hypot(ux, uy))


def fit_cylinder(points: np.ndarray, params: StemParams = StemParams(), axis_hint: np.ndarray | None = None) -> Cylinder:
    """Cylinder through ``points`` (seed 000 eq. 17): RANSAC circle initialisation, then least squares."""
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < params.min_points:
        msg = f"stem cylinder fit needs at least {params.min_points} stem points, got {len(pts)}"
        raise TraitError(msg)
    if len(pts) > params.max_fit_points:  # seven parameters: a few thousand points determine them
        pts = pts[np.random.default_rng(0).choice(len(pts), params.max_fit_points, replace=False)]
    centre = pts.mean(axis=0)
    if axis_hint is None:
        _, _, vt = np.linalg.svd(pts - centre, full_matrices=False)
        axis_hint = vt[0]
    a0 = np.asarray(axis_hint, dtype=np.float64)
    a0 = a0 / np.linalg.norm(a0)
    if a0[2] < 0:
        a0 = -a0
    # orthonormal frame with a0 as third axis: project to the cross-section plane
    u = np.cross(a0, [1.0, 0, 0] if abs(a0[0]) < 0.9 else [0, 1.0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(a0, u)
    uv = np.stack([(pts - centre) @ u, (pts - centre) @ v], axis=1)
    rng = np.random.default_rng(0)
    best_c, best_r, best_n = np.median(uv, axis=0), float(np.median(np.linalg.norm(uv - np.median(uv, 0), axis=1))), -1
    for _ in range(params.ransac_iterations):
        fit = _circle3(uv[rng.choice(len(uv), 3, replace=False)])
        if fit is None:
            continue
        c, r = fit
        if r > 0.05:  # no maize/beet stem is 10 cm thick
            continue
        n = int((np.abs(np.linalg.norm(uv - c, axis=1) - r) < params.ransac_tolerance_m).sum())
        if n > best_n:
            best_c, best_r, best_n = c, r, n
    q0 = centre + best_c[0] * u + best_c[1] * v

    def residual(x: np.ndarray) -> np.ndarray:
        axis = x[3:6] / np.linalg.norm(x[3:6])
        return _axis_distance(pts, x[:3], axis) - x[6]

    x0 = np.concatenate([q0, a0, [best_r]])
    sol = least_squares(residual, x0, loss="soft_l1", f_scale=params.ransac_tolerance_m)
    axis = sol.x[3:6] / np.linalg.norm(sol.x[3:6])
    r = abs(float(sol.x[6]))
    # the LSQ may wander off with a bad start; fall back to the RANSAC circle then
    if not np.isfinite(r) or r > 0.05 or abs(axis @ a0) < 0.8:
        axis, r, sol_pt = a0, best_r, q0
    else:
        sol_pt = sol.x[:3]
    # trimmed refit: leaf sheaths and stray points sit outside the stem surface; drop residuals beyond
    # 2.5 sigma (MAD) and fit again with a plain least-squares loss on the stem surface alone
    for _ in range(2):
        res = _axis_distance(pts, sol_pt, axis) - r
        sigma = 1.4826 * float(np.median(np.abs(res - np.median(res))))
        keep = np.abs(res - np.median(res)) < max(2.5 * sigma, 2e-4)
        if keep.sum() < params.min_points:
            break
        sub = pts[keep]
        sol2 = least_squares(lambda x, sub=sub: _axis_distance(sub, x[:3], x[3:6] / np.linalg.norm(x[3:6])) - x[6],
                             np.concatenate([sol_pt, axis, [r]]))
        ax2 = sol2.x[3:6] / np.linalg.norm(sol2.x[3:6])
        r2 = abs(float(sol2.x[6]))
        if not np.isfinite(r2) or r2 > 0.05 or abs(ax2 @ a0) < 0.8:
            break
        sol_pt, axis, r = sol2.x[:3], ax2, r2
    inl = int((np.abs(_axis_distance(pts, sol_pt, axis) - r) < params.ransac_tolerance_m).sum())
    return Cylinder(sol_pt, axis, r, inl)


def internode_bounds(top_z: float, insertions_z: list[float], params: StemParams = StemParams()) -> tuple[float, float] | None:
    """(node below, node above) of the ``params.internode``-th internode (:func:`internode_points`),
    the highest one when there are fewer; ``None`` without any insertion below ``top_z``."""
    bounds = [b for b in sorted(insertions_z) if b < top_z] + [top_z]
    k = params.internode
    if len(bounds) >= k + 1:
        return bounds[k - 1], bounds[k]
    if len(bounds) >= 2:
        return bounds[-2], bounds[-1]
    return None


def _stem_top(stem_points: np.ndarray) -> float:
    """Top of the internodes: the highest stem point (the youngest internode ends there)."""
    return float(stem_points[:, 2].max()) if len(stem_points) else 0.0


def internode_points(
    stem_points: np.ndarray, insertions_z: list[float], params: StemParams = StemParams()
) -> tuple[np.ndarray, tuple[float, float]]:
    """Points of the ``params.internode``-th internode: the stem between leaf insertion (node) k and
    k + 1, or node k and the stem top for the youngest (the simulator's definition, docs/sim.md; seed
    000 counts internodes "from the bottom to the top").

    A plant with too few leaves falls back to its highest internode, and with no leaf insertions at
    all to the middle of the stem.
    """
    z = stem_points[:, 2]
    lo_hi = internode_bounds(_stem_top(stem_points), insertions_z, params)
    lo, hi = lo_hi if lo_hi is not None else (float(np.quantile(z, 0.25)), float(np.quantile(z, 0.75)))
    pad = (hi - lo) * params.trim_fraction
    sel = (z >= lo + pad) & (z <= hi - pad)
    return stem_points[sel], (lo + pad, hi - pad)


def narrowest_window(h: np.ndarray, uv: np.ndarray, params: StemParams = StemParams()) -> tuple[np.ndarray, tuple[float, float]] | None:
    """Mask of the points in the narrowest window along the axis (module doc, "Sub-window").

    ``h`` is each point's position along the axis, ``uv`` its offset across it. The score of a window
    is the median over azimuth sectors of the per-sector median distance to the axis, so a leaf base
    on one or two sides does not count more than the stem it hugs. Returns ``None`` when no window
    holds enough points seen from enough sides (the caller keeps the whole internode).
    """
    if len(h) == 0 or params.narrowest_fraction <= 0:
        return None
    rho = np.hypot(uv[:, 0], uv[:, 1])
    sec = azimuth_sectors(uv, params.narrowest_sectors)
    z0, z1 = float(h.min()), float(h.max())
    hs = max(params.narrowest_fraction * (z1 - z0), params.narrowest_min_m)
    wins: list[tuple[float, float, float]] = []  # (score, start, standard error of the score)
    for s0 in np.arange(z0, max(z1 - hs, z0) + 1e-9, params.narrowest_step_m):
        m = (h >= s0) & (h < s0 + hs)
        if m.sum() < params.narrowest_min_points:
            continue
        meds = [float(np.median(rho[m][sec[m] == k])) for k in range(params.narrowest_sectors) if (sec[m] == k).sum() >= 5]
        if len(meds) < params.narrowest_coverage:
            continue
        # standard error of a median of n points: 1.2533 sigma / sqrt(n), sigma from the MAD
        spread = 1.4826 * float(np.median(np.abs(rho[m] - np.median(rho[m]))))
        wins.append((float(np.median(meds)), float(s0), 1.2533 * spread / np.sqrt(m.sum())))
    if not wins:
        return None
    # the minimum of noisy scores is biased low: keep every window not significantly wider than the
    # narrowest (narrowest_tolerance_se standard errors; the one-standard-error rule), so a clean stem
    # keeps its whole internode
    score, _, se = min(wins)
    keep = np.zeros(len(h), dtype=bool)
    lo_hi = [np.inf, -np.inf]
    for sc, s0, _ in wins:
        if sc <= score + params.narrowest_tolerance_se * se:
            keep |= (h >= s0) & (h < s0 + hs)
            lo_hi = [min(lo_hi[0], s0), max(lo_hi[1], s0 + hs)]
    return keep, (lo_hi[0], lo_hi[1])


def blade_noise_sigma(leaf_points: np.ndarray, params: StemParams = StemParams()) -> float | None:
    """Fused depth noise across a near-vertical surface, from the blades' thickness (module doc,
    "Blade exclusion"): the standard deviation, over sampled patches with a near-horizontal normal,
    of a patch centre's offset from the plane of its ``blade_radius_m`` neighbourhood (the
    ``blade_min_patches`` most vertical patches when fewer are near-vertical). ``None`` when the
    blades hold fewer than ``blade_min_patches`` patches."""
    pts = np.asarray(leaf_points, dtype=np.float64)
    if len(pts) < 15:
        return None
    tree = cKDTree(pts)
    idx = np.random.default_rng(0).choice(len(pts), min(params.blade_samples, len(pts)), replace=False)
    patches = []  # (|normal z|, offset of the patch centre along the normal)
    for i, nb in zip(idx, tree.query_ball_point(pts[idx], params.blade_radius_m), strict=True):
        if len(nb) < 15:
            continue
        q = pts[nb]
        c = q.mean(axis=0)
        n = np.linalg.svd(q - c, full_matrices=False)[2][2]
        patches.append((abs(float(n[2])), float((pts[i] - c) @ n)))
    if len(patches) < params.blade_min_patches:
        return None
    arr = np.array(patches)
    vertical = arr[arr[:, 0] < params.blade_max_nz]
    if len(vertical) < params.blade_min_patches:  # broad, inclined blades: their most vertical patches
        vertical = arr[np.argsort(arr[:, 0])[: params.blade_min_patches]]
    return float(np.std(vertical[:, 1]))


def stem_diameter(
    stem_points: np.ndarray, insertions_z: list[float], params: StemParams = StemParams(),
    leaf_points: np.ndarray | None = None,
) -> tuple[float, dict]:
    """Diameter of the cylinder fitted to the chosen internode; returns ``(value, provenance)``.

    ``leaf_points`` (the plant's leaf-labelled points), when given, enable the blade exclusion
    (module doc)."""
    if len(stem_points) < params.min_points:
        msg = f"stem diameter needs at least {params.min_points} stem points, got {len(stem_points)}; the organ segmentation found no stem"
        raise TraitError(msg)
    for name in ("apex_internode", "wrapped_internode"):
        if getattr(params, name) not in ("unobservable", "fit"):
            msg = f"StemParams.{name} {getattr(params, name)!r} is unknown; use 'unobservable' or 'fit'"
            raise TraitError(msg)
    if params.apex_internode == "unobservable" and len(insertions_z) < params.internode + 1:
        msg = (f"not observable: internode {params.internode} is the plant's youngest ({len(insertions_z)} leaf insertions found, "
               "no node above it) and its stem lies inside the youngest leaf's sheath, within the depth noise of it; "
               "StemParams(apex_internode='fit') measures it anyway (docs/traits.md)")
        raise NotObservableError(msg)
    if params.wrapped_internode == "unobservable" and len(insertions_z) == params.internode + 1:
        msg = (f"not observable: internode {params.internode} ends at the youngest leaf's node ({len(insertions_z)} leaf insertions found) "
               f"and, seen from the row's sides, its cross-section holds the bases of leaves {params.internode} and {params.internode + 1} "
               "beside the stem; StemParams(wrapped_internode='fit') measures it anyway (docs/traits.md)")
        raise NotObservableError(msg)
    seg, (lo, hi) = internode_points(stem_points, insertions_z, params)
    if len(seg) < params.min_points:
        # the internode is too short (young plant) or occluded: widen to the lower stem half
        z = stem_points[:, 2]
        seg = stem_points[z <= np.quantile(z, 0.5)] if len(stem_points) else seg
        lo, hi = (float(seg[:, 2].min()), float(seg[:, 2].max())) if len(seg) else (lo, hi)
    blade: dict = {}
    if leaf_points is not None and params.blade_exclusion_sigmas > 0 and params.radius == "noisy_circle" and len(leaf_points) >= 15:
        sigma_b = blade_noise_sigma(leaf_points, params)
        if sigma_b is not None and sigma_b > 0:
            reach = params.blade_exclusion_sigmas * sigma_b
            dist, _ = cKDTree(np.asarray(leaf_points, dtype=np.float64)).query(seg, distance_upper_bound=reach)
            kept = seg[~np.isfinite(dist)]
            blade = {"method": "drop stem points near leaf points", "noise_sigma_m": round(sigma_b, 6),
                     "sigmas": params.blade_exclusion_sigmas, "dropped": int(len(seg) - len(kept))}
            if len(kept) >= max(params.min_points, params.narrowest_min_points):
                seg = kept
            else:  # the blades cover the whole internode: keep it, the window and clutter model remain
                blade["dropped"], blade["note"] = 0, f"only {len(kept)} points left; exclusion not applied"
    cyl = fit_cylinder(seg, params, axis_hint=np.array([0.0, 0.0, 1.0]))
    diameter, extra = cyl.diameter_m, {}
    if params.radius == "noisy_circle":
        # the LSQ axis, then the noise-aware radius in the plane across it (module doc)
        a = cyl.axis / np.linalg.norm(cyl.axis)
        u = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        u /= np.linalg.norm(u)
        w = np.cross(a, u)
        rel = seg - cyl.point
        uv = np.stack([rel @ u, rel @ w], axis=1)
        near = np.linalg.norm(uv, axis=1) < cyl.radius_m + params.clutter_margin_m
        win, window = narrowest_window(rel @ a, uv, params), {}
        if win is not None and (near & win[0]).sum() >= params.min_points:
            near &= win[0]
            zs = seg[win[0], 2]  # the window's heights in the plant frame (the axis is near vertical)
            window = {"method": "narrowest_sector_median", "fraction": params.narrowest_fraction, "min_m": params.narrowest_min_m,
                      "sectors": params.narrowest_sectors, "tolerance_se": params.narrowest_tolerance_se,
                      "z_range_m": [round(float(zs.min()), 5), round(float(zs.max()), 5)],
                      "points": int(win[0].sum())}
        if near.sum() >= params.min_points:
            sub = uv[near]
            if len(sub) > params.max_circle_points:  # four parameters: a few hundred points determine them
                sub = sub[np.random.default_rng(0).choice(len(sub), params.max_circle_points, replace=False)]
            _, r_ml, sigma, eps = noisy_circle(sub, np.zeros(2), cyl.radius_m, r_max=cyl.radius_m + params.clutter_margin_m)
            if np.isfinite(r_ml) and np.isfinite(sigma) and r_ml < sigma:
                # a ring narrower than its own noise is no ring: the likelihood cannot tell its radius
                # from 0 (a stem on the overlapping benchmark row, seen from above: radius 2e-8 m at
                # 3.3 mm of noise, reported as a 0 mm stem); the turntable benchmark's stems all read
                # r >= 1.9 sigma. A one-sided arc under such noise still fits a (too wide) ring
                msg = (f"not observable: the stem's cross-section is not resolved (fitted radius {r_ml * 1000:.2f} mm "
                       f"within the points' noise of {sigma * 1000:.2f} mm, {len(sub)} points in the window); "
                       "the stem is seen too noisily or from too few sides")
                raise NotObservableError(msg)
            if np.isfinite(r_ml) and 0 < r_ml < 0.05:
                diameter = 2.0 * r_ml
                extra = {"window": window or "whole internode", "radius": "noisy_circle_ml", "noise_sigma_m": round(sigma, 6), "clutter_fraction": round(eps, 4),
                         "lsq_diameter_m": round(cyl.diameter_m, 6),
                         "radius_source": "Rice (circle + isotropic Gaussian) + uniform clutter MLE; Chernov 2010 ch. 6 bias of the LSQ fit"}
    prov = {
        "method": "cylinder_ransac_lsq",
        "source": "seed 000 §2.5.2 eq. 17",
        "internode": params.internode,
        "z_range_m": [round(lo, 5), round(hi, 5)],
        "points": len(seg),
        "inliers": cyl.inliers,
        "ransac_tolerance_m": params.ransac_tolerance_m,
        **({"blade_exclusion": blade} if blade else {}),
        **extra,
    }
    return diameter, prov


def stem_height(stem_points: np.ndarray, params: StemParams = StemParams()) -> tuple[float, dict]:
    """seed 001: RANSAC line through the stem points; the stem height is the distance between the
    extreme inlier projections, measured from the soil (z = 0) when the line starts above it."""
    if len(stem_points) < 2:
        msg = f"stem height needs stem points, got {len(stem_points)}; the organ segmentation found no stem"
        raise TraitError(msg)
    p, d, inl = ransac_line(stem_points, params.line_threshold_m)
    if d[2] < 0:
        d = -d
    if d[2] < np.cos(np.radians(params.max_lean_deg)):
        # a stem leaning more than this is no stem line (leaf or soil points won the consensus):
        # report the vertical extent of the stem points instead
        return float(stem_points[:, 2].max() - min(0.0, float(stem_points[:, 2].min()))), {
            "method": "stem_z_extent",
            "source": "fallback: RANSAC line leaned more than max_lean_deg",
            "max_lean_deg": params.max_lean_deg,
        }
    t = (stem_points[inl] - p) @ d
    top = p + t.max() * d
    bottom = p + t.min() * d
    if abs(d[2]) > 1e-6:  # extend the line down to the soil: the stem starts at the soil (seed 001 "contact with the soil")
        bottom = p + (-p[2] / d[2]) * d
    return float(np.linalg.norm(top - bottom)), {
        "method": "ransac_line",
        "source": "seed 001 eq. 4",
        "threshold_m": params.line_threshold_m,
        "inliers": int(inl.sum()),
    }
