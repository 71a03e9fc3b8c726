"""One-sided surface area of a thin sheet (a leaf blade) from a noisy point cloud: MLS + marching cubes.

seed 002 §2.2.4 (a)-(c): smooth the leaf cloud with Moving Least Squares, mesh it with marching
cubes, area = sum of the triangles' areas (Heron, eq. 8). seed 002 names the steps, not the
implicit function; ours is built for what a fused RGB-D cloud of a leaf looks like (issue 8):

1. **MLS projection** (:func:`mls_project`): every point is moved onto a weighted local polynomial
   (order 2 by default, PCL's MLS) fitted to its neighbours within ``radius_m``. This takes out the
   sensor noise *normal* to the blade and merges the two or three slightly offset layers that the
   views of a fused cloud leave (a "thickened sheet") into one surface. Normals come from the fit
   and are oriented consistently over the leaf (:func:`orient_normals`, Hoppe's MST propagation).
2. **Signed implicit function, open surface**: at each lattice point near the data, the mean of
   ``n(x) . (x - c(x))`` (``c``, ``n`` the Gaussian-weighted centroid and mean oriented normal of
   the nearest projected points; Hoppe et al. 1992) and the weighted distance to those points'
   tangent planes (implicit MLS), whose curvature biases cancel (:func:`_implicit`). Its zero set is the
   blade itself, a single open sheet; marching cubes (scikit-image, Lewiner) runs only on lattice
   points within ``band`` of the data (``mask=``), so the mesh has one side. The alternative — an
   iso-surface of the *unsigned* distance at level r — is closed and wraps the blade in a slab,
   area ~ 2 A + perimeter x pi r; halving it still leaves the rim term and a noise-dependent r, so
   we do not use it.
3. **Boundary from the density, not from the outermost points**: the marching-cubes sheet
   overshoots the leaf by ``band``. In-plane noise and edge (flying) pixels spread the last points
   beyond the true margin, so "mesh up to the last point" overestimates narrow blades by several
   per cent. The areal point density convolved with a symmetric kernel is exactly half its interior
   value on a straight margin, whatever the noise (a step blurred by symmetric kernels): every
   triangle is clipped along the iso-line ``density / interior density = edge_ratio`` (0.5),
   linearly inside the triangle, so the boundary is sub-voxel. The interior density is the
   largest median point density among the neighbouring coarse cells, so uneven view coverage
   does not move the edge, and holes smaller than the kernel (a missed view) are bridged.
4. **Curved margins**: half density marks a *straight* margin exactly; on a margin curving with
   curvature k the blurred step crosses one half k sigma^2 / 2 inside the true edge (sigma: the
   kernel and the in-plane noise together). Integrated along a blade's outline, whose curvature
   sums to 2 pi whatever its shape (Gauss-Bonnet), the area lost is pi sigma^2 per blade. sigma is
   read off the data, from the slope of the density ratio across the margin (1 / (sigma sqrt(2 pi))
   for a blurred step), and the loss added back (``curved_margin``): a 1.5 cm disc with 1 mm
   noise reads -4.8 % without it, -1.3 % with it.

Area = sum of the clipped triangles' areas (+ the curved-margin term), one side of the blade.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components, minimum_spanning_tree
from scipy.spatial import cKDTree

from phenorig.analysis.errors import TraitError


@dataclass(frozen=True)
class MLSParams:
    radius_m: float = 0.005  # MLS neighbourhood (Gaussian weight exp(-d^2 / r^2)); > fused-cloud layer offset
    order: int = 2  # local polynomial order (PCL MLS default 2; 1 = plane)
    k_min: int = 20  # neighbours of the MLS fit: as many as fall within radius_m (from the cloud's
    k_max: int = 48  # areal density), clamped to [k_min, k_max]; denser clouds are thinned to k_max
    grid_m: float = 0.002  # marching-cubes lattice; MC on a locally linear f is exact for planes
    band_cells: float = 2.5  # lattice points within this many cells of a projected point are evaluated
    kernel_m: float = 0.0025  # sigma of the in-plane density kernel that places the margin
    edge_ratio: float = 0.5  # margin where density / interior density falls to this (0.5: straight edge)
    reference_cell_m: float = 0.003  # coarse cells of the interior-density reference
    reference_sigma_m: float = 0.005  # smoothing of the interior density (normalised convolution)
    interior_ratio: float = 0.8  # points above this x the provisional reference count as interior
    curved_margin: bool = True  # add back pi sigma^2 per blade, the half-density line's inset on curved margins
    max_points: int = 6000  # random subset (keeps the density unbiased, unlike a voxel grid)
    orient_k: int = 10  # neighbours of the normal-orientation graph
    lattice_k: int = 64  # projected points behind each lattice value f(x) (fewer: a wrinkled sheet, +3 % area)
    seed: int = 0


@dataclass(frozen=True)
class SurfaceMesh:
    vertices: np.ndarray  # (V, 3)
    triangles: np.ndarray  # (T, 3)
    keep: np.ndarray  # (T,) fraction of each triangle inside the density margin
    area_m2: float
    margin_sigma_m: float = float("nan")  # blur of the margin read from the density ratio's slope
    blades: int = 0  # pieces of the kept sheet larger than a disc of radius 2 margin_sigma_m


def triangle_areas(v: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Triangle areas (half the cross product's norm: Heron's formula, seed 002 eq. 8, in vector form)."""
    return 0.5 * np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1)


def mls_project(points: np.ndarray, params: MLSParams = MLSParams()) -> tuple[np.ndarray, np.ndarray]:
    """seed 002 §2.2.4 (a): MLS smoothing — project each point onto its weighted local polynomial.

    Returns (projected points, unit normals oriented consistently over the cloud)."""
    n = len(points)
    if n < 6:
        msg = f"MLS needs at least 6 points, got {n}; the leaf is too small to mesh"
        raise TraitError(msg)
    tree = cKDTree(points)
    k = min(neighbours_within(points, tree, params), n)
    d, idx = tree.query(points, k=k)
    nb = points[idx]  # (N, k, 3)
    w = np.exp(-((d / params.radius_m) ** 2))
    w /= w.sum(axis=1, keepdims=True)
    c = np.einsum("nk,nkd->nd", w, nb)
    r = nb - c[:, None, :]
    cov = np.einsum("nk,nki,nkj->nij", w, r, r)
    _, vec = np.linalg.eigh(cov)  # ascending: vec[..., 0] is the normal
    u, v, nrm = vec[:, :, 2], vec[:, :, 1], vec[:, :, 0]
    x, y, z = (np.einsum("nkd,nd->nk", r, a) for a in (u, v, nrm))
    p_rel = points - c
    xp, yp = np.einsum("nd,nd->n", p_rel, u), np.einsum("nd,nd->n", p_rel, v)
    if params.order >= 2:
        cols = [np.ones_like(x), x, y, x * x, x * y, y * y]
    else:
        cols = [np.ones_like(x), x, y]
    a_mat = np.stack(cols, axis=2)  # (N, k, m)
    m = a_mat.shape[2]
    ata = np.einsum("nk,nki,nkj->nij", w, a_mat, a_mat) + 1e-12 * np.eye(m)[None]
    atb = np.einsum("nk,nki,nk->ni", w, a_mat, z)
    coef = np.linalg.solve(ata, atb[..., None])[..., 0]
    if params.order >= 2:
        zp = coef[:, 0] + coef[:, 1] * xp + coef[:, 2] * yp + coef[:, 3] * xp**2 + coef[:, 4] * xp * yp + coef[:, 5] * yp**2
        dzx = coef[:, 1] + 2 * coef[:, 3] * xp + coef[:, 4] * yp
        dzy = coef[:, 2] + coef[:, 4] * xp + 2 * coef[:, 5] * yp
    else:
        zp = coef[:, 0] + coef[:, 1] * xp + coef[:, 2] * yp
        dzx, dzy = coef[:, 1], coef[:, 2]
    # the fit may wander where the neighbourhood is thin (an edge); keep the projection near the plane fit
    zp = np.clip(zp, -params.radius_m, params.radius_m)
    proj = c + xp[:, None] * u + yp[:, None] * v + zp[:, None] * nrm
    normals = nrm - dzx[:, None] * u - dzy[:, None] * v
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return proj, orient_normals(proj, normals, params.orient_k)


def orient_normals(points: np.ndarray, normals: np.ndarray, k: int) -> np.ndarray:
    """Consistent normal signs over a sheet (Hoppe et al. 1992): propagate along the minimum spanning
    tree of a k-neighbour graph weighted 1 - |n_i . n_j|, so the sign crosses smooth parts first.
    A detached piece takes the sign of its nearest oriented neighbour (an independently oriented
    island would flip the implicit function and grow a spurious sheet)."""
    n = len(points)
    k = min(k, n - 1)
    _, j = cKDTree(points).query(points, k=k + 1)
    i = np.repeat(np.arange(n), k)
    j = j[:, 1:].ravel()
    wgt = 1.0 - np.abs(np.einsum("nd,nd->n", normals[i], normals[j])) + 1e-6
    g = coo_matrix((wgt, (i, j)), shape=(n, n)).tocsr()
    mst = minimum_spanning_tree(g + g.T)
    ncomp, comp = connected_components(mst, directed=False)
    sign = np.zeros(n)
    for c in np.argsort(-np.bincount(comp, minlength=ncomp)):  # largest piece first
        members = np.flatnonzero(comp == c)
        root, root_sign = int(members[0]), 1.0
        done = np.flatnonzero(sign != 0)
        if len(done):  # a detached piece: agree with the nearest oriented point of the others
            d, q = cKDTree(points[done]).query(points[members])
            m = int(np.argmin(d))
            root, nb = int(members[m]), int(done[q[m]])
            root_sign = 1.0 if normals[root] @ (normals[nb] * sign[nb]) >= 0 else -1.0
        order, pred = breadth_first_order(mst, root, directed=False, return_predecessors=True)
        sign[root] = root_sign
        kids = order[1:]
        flip = (np.einsum("nd,nd->n", normals[kids], normals[pred[kids]]) < 0).tolist()
        for v, p, f in zip(kids.tolist(), pred[kids].tolist(), flip):
            sign[v] = -sign[p] if f else sign[p]
    return normals * sign[:, None]


def neighbours_within(points: np.ndarray, tree: cKDTree, params: MLSParams) -> int:
    """How many neighbours fall within ``radius_m`` on a sheet of this cloud's areal density
    (median 10th-neighbour distance), clamped to ``[k_min, k_max]``."""
    sub = points[:: max(len(points) // 2000, 1)]
    d10 = float(np.median(tree.query(sub, k=min(11, len(points)))[0][:, -1]))
    k = 10.0 * (params.radius_m / max(d10, 1e-9)) ** 2
    return int(np.clip(round(k), params.k_min, params.k_max))


def _interior_reference(proj: np.ndarray, rho: np.ndarray, query: np.ndarray, params: MLSParams) -> np.ndarray:
    """Interior point density near each query point: the Gaussian-weighted mean density of the
    *interior* samples, by normalised convolution on a coarse lattice. Interior = where the smoothed
    density is above ``interior_ratio`` x its largest value nearby. A mean over interior samples is
    unbiased; a maximum of noisy estimates, or a threshold on each noisy value, would move every
    margin inwards."""
    cell = params.reference_cell_m
    clo = proj.min(axis=0) - 4 * params.reference_sigma_m
    cidx = np.floor((proj - clo) / cell).astype(int)
    cshape = np.floor((proj.max(axis=0) + 4 * params.reference_sigma_m - clo) / cell).astype(int) + 1
    sg = params.reference_sigma_m / cell

    def smooth(sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        sm, cn = np.zeros(cshape), np.zeros(cshape)
        np.add.at(sm, tuple(cidx[sel].T), rho[sel])
        np.add.at(cn, tuple(cidx[sel].T), 1.0)
        return ndimage.gaussian_filter(sm, sg, mode="constant"), ndimage.gaussian_filter(cn, sg, mode="constant")

    # classify on the smoothed field (a noisy value against a threshold would bias the mean upwards)
    sm, cn = smooth(np.ones(len(rho), dtype=bool))
    field = np.where(cn > 1e-6, sm / np.maximum(cn, 1e-12), 0.0)
    size = 2 * int(np.ceil(params.reference_sigma_m / cell)) + 1
    prov = ndimage.maximum_filter(field, size=size, mode="constant")
    at = tuple(cidx.T)
    interior = field[at] >= params.interior_ratio * prov[at]
    s, cnt = smooth(interior)
    qidx = np.clip(np.floor((query - clo) / cell).astype(int), 0, cshape - 1)
    num, den = s[tuple(qidx.T)], cnt[tuple(qidx.T)]
    return np.where(den > 1e-6, num / np.maximum(den, 1e-12), 0.0)


def _clip_fraction(r: np.ndarray) -> np.ndarray:
    """Fraction of each triangle's area where the linear interpolation of its vertex values ``r``
    (T, 3) is >= 0 (the part inside the margin)."""
    pos = r >= 0
    npos = pos.sum(axis=1)
    frac = np.where(npos == 3, 1.0, 0.0)
    for want, sign in ((1, 1.0), (2, -1.0)):  # one vertex alone on its side: a corner triangle t1 * t2
        sel = npos == want
        if not sel.any():
            continue
        rr = r[sel]
        lone = np.argmax(pos[sel] if want == 1 else ~pos[sel], axis=1)
        a = rr[np.arange(len(rr)), lone]
        others = np.stack([rr[np.arange(len(rr)), (lone + 1) % 3], rr[np.arange(len(rr)), (lone + 2) % 3]], axis=1)
        t = a[:, None] / (a[:, None] - others)  # where the edges from the lone vertex cross zero
        corner = np.clip(t[:, 0] * t[:, 1], 0.0, 1.0)
        frac[sel] = corner if sign > 0 else 1.0 - corner
    return frac


def _gauss_density(query: np.ndarray, tree: cKDTree, sigma: float) -> np.ndarray:
    """Sum over data points of exp(-d^2 / 2 sigma^2) within 3 sigma, at each query point."""
    qt = cKDTree(query)
    sdm = qt.sparse_distance_matrix(tree, 3.0 * sigma, output_type="ndarray")
    dens = np.zeros(len(query))
    np.add.at(dens, sdm["i"], np.exp(-0.5 * (sdm["v"] / sigma) ** 2))
    return dens


def mls_mesh(points: np.ndarray, params: MLSParams = MLSParams()) -> SurfaceMesh:
    """MLS projection, signed implicit sheet, masked marching cubes, density-margin clipping (module doc)."""
    from skimage.measure import marching_cubes

    pts = np.asarray(points, dtype=np.float64)
    pts = pts[np.isfinite(pts).all(axis=1)]
    rng = np.random.default_rng(params.seed)
    if len(pts) > params.max_points:
        pts = pts[rng.choice(len(pts), params.max_points, replace=False)]
    if len(pts) >= 12:  # denser than k_max neighbours within radius_m: thin at random (density stays unbiased)
        d10 = float(np.median(cKDTree(pts).query(pts[:: max(len(pts) // 2000, 1)], k=11)[0][:, -1]))
        k_exp = 10.0 * (params.radius_m / max(d10, 1e-9)) ** 2
        if k_exp > params.k_max:
            pts = pts[rng.random(len(pts)) < params.k_max / k_exp]
    proj, normals = mls_project(pts, params)
    g = params.grid_m
    band = params.band_cells * g
    lo = proj.min(axis=0) - band - 2 * g
    shape = np.ceil((proj.max(axis=0) + band + 2 * g - lo) / g).astype(int) + 1
    if int(np.prod(shape)) > 60_000_000:
        msg = f"MLS lattice of {shape.tolist()} cells at {g} m is too big; is the leaf cloud in metres?"
        raise TraitError(msg)
    # lattice points within `band` of a projected point
    occ = np.zeros(shape, dtype=bool)
    ijk = np.round((proj - lo) / g).astype(int)
    occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = True
    mask = ndimage.distance_transform_edt(~occ) <= params.band_cells  # dilation by a ball, in cells
    cand = np.argwhere(mask)
    xyz = lo + cand * g
    tree = cKDTree(proj)
    f = _implicit(xyz, proj, normals, tree, params)
    vol = np.full(shape, 1.0, dtype=np.float32)
    vol[cand[:, 0], cand[:, 1], cand[:, 2]] = f
    try:
        # keep only cubes whose 8 corners were all evaluated (skimage reads the mask at a cube's far
        # corner: a cube spanning lattice points i-1..i is marched when mask[i] is set)
        mc_mask = np.zeros_like(mask)
        core = mask[:-1, :-1, :-1].copy()
        for dx in (0, 1):
            for dy in (0, 1):
                for dz in (0, 1):
                    core &= mask[dx : dx + shape[0] - 1, dy : dy + shape[1] - 1, dz : dz + shape[2] - 1]
        mc_mask[1:, 1:, 1:] = core
        verts, faces, _, _ = marching_cubes(vol, level=0.0, spacing=(g, g, g), mask=mc_mask, allow_degenerate=False)
    except (ValueError, RuntimeError) as e:
        msg = f"marching cubes found no surface in the leaf cloud ({e}); the leaf is too sparse"
        raise TraitError(msg) from None
    verts = verts + lo
    # drop spurious pieces far from the data (normal-orientation seams)
    dv, _ = tree.query(verts)
    tri_ok = (dv[faces] <= band).all(axis=1)
    faces = faces[tri_ok]
    if len(faces) == 0:
        msg = "marching cubes left no triangle near the leaf points; the leaf is too sparse"
        raise TraitError(msg)
    # density margin
    sig = params.kernel_m
    rho_v = _gauss_density(verts, tree, sig)
    # the reference is the same estimator at the same kind of places (mesh vertices on the sheet),
    # so the residual scatter of the projected points off the sheet cancels in the ratio
    used = np.unique(faces)
    ref_v = _interior_reference(verts[used], rho_v[used], verts, params)
    ratio = np.where(ref_v > 0, rho_v / np.maximum(ref_v, 1e-300), 0.0) - params.edge_ratio
    keep = _clip_fraction(ratio[faces])
    area = float(np.sum(triangle_areas(verts, faces) * keep))
    sigma, blades = _margin_blur(verts, faces, ratio, keep, params)
    if params.curved_margin and np.isfinite(sigma):
        area += np.pi * sigma**2 * blades
    return SurfaceMesh(verts, faces, keep, area, sigma, blades)


def _implicit(x: np.ndarray, proj: np.ndarray, normals: np.ndarray, tree: cKDTree, params: MLSParams) -> np.ndarray:
    """The signed distance ``f(x)`` to the sheet of the projected points, from the ``lattice_k``
    nearest (Gaussian weights; module doc, step 2).

    Two estimates, biased oppositely on a curved sheet: the distance to the weighted centroid along
    the mean normal (the centroid lies inside a bend by k <d^2> / 2: crests sink, troughs rise) and
    the weighted mean distance to the neighbours' tangent planes (which pass outside a bend by the
    same k <d^2> / 2). Their mean cancels the first-order term: on a sheet waving 4 mm over 40 mm
    the interior area reads -1.2 % by the centroid alone, +1.0 % by the planes, -0.1 % by the mean."""
    d, idx = tree.query(x, k=min(params.lattice_k, len(proj)), workers=-1)
    w = np.exp(-((d / params.radius_m) ** 2)) + 1e-300
    w /= w.sum(axis=1, keepdims=True)
    c = np.einsum("nk,nkd->nd", w, proj[idx])
    nsum = np.einsum("nk,nkd->nd", w, normals[idx])
    nv = nsum / np.maximum(np.linalg.norm(nsum, axis=1, keepdims=True), 1e-12)
    to_centroid = np.einsum("nd,nd->n", x - c, nv)
    offsets = np.einsum("nd,nd->n", normals, proj)  # each tangent plane: n_i . y = n_i . p_i
    to_planes = np.einsum("nd,nd->n", x, nsum) - np.einsum("nk,nk->n", w, offsets[idx])
    return 0.5 * (to_centroid + to_planes)


def _margin_blur(v: np.ndarray, t: np.ndarray, ratio: np.ndarray, keep: np.ndarray, params: MLSParams) -> tuple[float, int]:
    """The margin's blur sigma and the number of blades in the kept sheet (module doc, step 4).

    sigma: across a blurred straight margin the density ratio falls as a Gaussian step, slope
    1 / (sigma sqrt(2 pi)) at the half-way line; we take the median slope of the linear
    interpolation over the triangles the margin crosses, held within [1, 3] x ``kernel_m`` (the
    kernel alone blurs by ``kernel_m``; a nearly flat ratio must not add a huge term). Blades:
    connected pieces of the triangles mostly inside (keep >= 0.5) larger than a disc of radius
    2 sigma (a speck of noise past the margin is not a blade). Holes are not counted: the sheet's
    Euler characteristic on benchmark beet leaves ran from -5 to 2 at a 2 mm lattice (-112 at
    1 mm), from pinholes in the noisy density, each of which would take pi sigma^2 off; an occluded
    patch loses its area anyway."""
    cross = (keep > 0) & (keep < 1)
    e = np.stack([v[t[cross, 1]] - v[t[cross, 0]], v[t[cross, 2]] - v[t[cross, 0]]], axis=1)  # (T, 2, 3)
    r = ratio[t[cross]]
    dr = np.stack([r[:, 1] - r[:, 0], r[:, 2] - r[:, 0]], axis=1)
    gram = np.einsum("tid,tjd->tij", e, e)
    ok = np.linalg.det(gram) > 1e-24
    if ok.sum() < 8:
        return float("nan"), 0
    coef = np.linalg.solve(gram[ok], dr[ok][..., None])[..., 0]  # in-plane gradient = coef . edges
    slope = float(np.median(np.linalg.norm(np.einsum("ti,tid->td", coef, e[ok]), axis=1)))
    sigma = float(np.clip(1.0 / (np.sqrt(2 * np.pi) * max(slope, 1e-9)), params.kernel_m, 3 * params.kernel_m))
    inside = t[keep >= 0.5]
    if len(inside) == 0:
        return sigma, 0
    n = len(v)
    edges = np.concatenate([inside[:, [0, 1]], inside[:, [1, 2]]])
    _, comp = connected_components(coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n)), directed=False)
    piece_area = np.bincount(comp[inside[:, 0]], weights=triangle_areas(v, inside), minlength=comp.max() + 1)
    return sigma, int((piece_area >= np.pi * (2 * sigma) ** 2).sum())


def mls_area(points: np.ndarray, params: MLSParams = MLSParams()) -> float:
    """seed 002: one-sided leaf area by MLS + marching cubes (see :func:`mls_mesh`)."""
    return mls_mesh(points, params).area_m2


def provenance(params: MLSParams) -> dict:
    """The method and parameters for ``traits.provenance.json``."""
    return {
        "method": "mls_marching_cubes",
        "source": "seed 002 §2.2.4 (MLS + marching cubes + Heron eq. 8)",
        "surface": "open: zero set of the signed MLS distance (mean of centroid and tangent-plane distances), masked marching cubes (one side)",
        "margin": "clipped where point density / interior density = edge_ratio",
        "radius_m": params.radius_m,
        "order": params.order,
        "grid_m": params.grid_m,
        "band_cells": params.band_cells,
        "kernel_m": params.kernel_m,
        "edge_ratio": params.edge_ratio,
        "curved_margin": "+ pi sigma^2 per blade (Gauss-Bonnet; sigma from the density ratio's slope)" if params.curved_margin else "off",
        "reference_sigma_m": params.reference_sigma_m,
        "interior_ratio": params.interior_ratio,
        "max_points": params.max_points,
        "lattice_k": params.lattice_k,
    }
