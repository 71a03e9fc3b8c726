"""Point-cloud helpers shared by row splitting, organ segmentation and the leaf traits.

Why here: segmentation and traits need the same few primitives (voxel grid with a map back to the
full-resolution points, normals + curvature, Euclidean connected components, RANSAC line); they
are kept small and pure over numpy arrays so every stage can be tested without files.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.optimize import minimize
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree
from scipy.special import i0e


@dataclass(frozen=True)
class Voxelised:
    """Voxel-grid centroids (seed 001 / seed 003 voxel filter) and, for every input point, its voxel."""

    points: np.ndarray  # (M, 3) centroid of the input points of each occupied voxel
    inverse: np.ndarray  # (N,) voxel index of every input point


def voxel_down(points: np.ndarray, voxel_m: float) -> Voxelised:
    """Average the points in each ``voxel_m`` cube (seed 003 §2.3: 1 mm voxel grid, points averaged).

    The inverse index carries labels found on the coarse cloud back to every original point.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) == 0:
        return Voxelised(np.empty((0, 3)), np.empty(0, dtype=np.int64))
    keys = np.floor((pts - pts.min(axis=0)) / voxel_m).astype(np.int64)
    dims = keys.max(axis=0) + 1
    flat = np.ravel_multi_index(keys.T, dims)  # one int64 per voxel: a 1-D unique is ~10x faster than axis=0
    _, inverse, counts = np.unique(flat, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    sums = np.zeros((len(counts), 3))
    np.add.at(sums, inverse, pts)
    return Voxelised(sums / counts[:, None], inverse)


def azimuth_sectors(xy: np.ndarray, sectors: int) -> np.ndarray:
    """Index in [0, sectors) of each 2-D offset's azimuth about the origin (sector 0 starts at -pi)."""
    return ((np.arctan2(xy[:, 1], xy[:, 0]) + np.pi) / (2 * np.pi) * sectors).astype(int) % sectors


def normals_and_curvature(points: np.ndarray, k: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals and surface variation ``l0 / (l0 + l1 + l2)`` from the k-neighbour covariance.

    Surface variation is the curvature used by PCL's region growing (seeds 001 and 002 grow from
    the point of least curvature).
    """
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(knn=k))
    normals = np.asarray(pc.normals).copy()
    covs = np.asarray(o3d.geometry.PointCloud.estimate_point_covariances(pc, o3d.geometry.KDTreeSearchParamKNN(knn=k)))
    eig = np.linalg.eigvalsh(covs)  # ascending
    curvature = eig[:, 0] / np.maximum(eig.sum(axis=1), 1e-18)
    return normals, curvature


def radius_components(points: np.ndarray, radius_m: float, mask: np.ndarray | None = None) -> np.ndarray:
    """Euclidean clustering (seed 001 background removal, seed 002 recovery): connected components of
    the graph linking points closer than ``radius_m``. Returns a label per point (-1 where masked out).
    """
    n = len(points)
    labels = np.full(n, -1, dtype=np.int64)
    idx = np.arange(n) if mask is None else np.flatnonzero(mask)
    if len(idx) == 0:
        return labels
    pairs = cKDTree(points[idx]).query_pairs(radius_m, output_type="ndarray")
    m = len(idx)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(m, m)) if len(pairs) else coo_matrix((m, m))
    _, comp = connected_components(graph, directed=False)
    labels[idx] = comp
    return labels


def ransac_line(
    points: np.ndarray, threshold_m: float, iterations: int = 200, rng: np.random.Generator | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Fit a 3-D line by RANSAC with 2-point samples (seed 001 eq. 4), refined by PCA on the inliers.

    Returns ``(point_on_line, unit_direction, inlier_mask)``.
    """
    rng = rng or np.random.default_rng(0)
    all_pts = np.asarray(points, dtype=np.float64)
    # hypotheses are scored on a subset (the consensus of 4000 points ranks lines as well as of all)
    pts = all_pts if len(all_pts) <= 4000 else all_pts[rng.choice(len(all_pts), 4000, replace=False)]
    best = np.zeros(len(pts), dtype=bool)
    best_line = None
    for _ in range(iterations):
        i, j = rng.choice(len(pts), size=2, replace=False)
        d = pts[j] - pts[i]
        norm = np.linalg.norm(d)
        if norm < 1e-9:
            continue
        d /= norm
        rel = pts - pts[i]
        dist = np.linalg.norm(rel - np.outer(rel @ d, d), axis=1)
        inl = dist < threshold_m
        if inl.sum() > best.sum():
            best, best_line = inl, (pts[i], d)
    if best_line is None:
        best = np.ones(len(all_pts), dtype=bool)
    else:
        rel = all_pts - best_line[0]
        best = np.linalg.norm(rel - np.outer(rel @ best_line[1], best_line[1]), axis=1) < threshold_m
        if best.sum() < 2:
            best = np.ones(len(all_pts), dtype=bool)
    centre = all_pts[best].mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((all_pts[best] - centre).T))  # principal axis of the inliers
    direction = evecs[:, -1] / np.linalg.norm(evecs[:, -1])
    return centre, direction, best


def fit_plane_lsq(points: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares plane ``n . x + d = 0`` with ``n`` pointing to +z."""
    centre = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - centre, full_matrices=False)
    n = vt[2]
    if n[2] < 0:
        n = -n
    return n, float(-n @ centre)


def geodesic_assign(points: np.ndarray, sources: list[np.ndarray], radius_m: float) -> np.ndarray:
    """Index of the geodesically nearest source group for every point (-1 when not connected).

    Multi-source Dijkstra on the graph of point pairs closer than ``radius_m``: a point belongs to the
    source (stem foot, petiole) it is connected to by the shortest path over the plant surface.
    """
    from scipy.sparse.csgraph import dijkstra

    n = len(points)
    pr = cKDTree(points).query_pairs(radius_m, output_type="ndarray")
    if len(pr):
        w = np.linalg.norm(points[pr[:, 0]] - points[pr[:, 1]], axis=1) + 1e-9
        g = coo_matrix((w, (pr[:, 0], pr[:, 1])), shape=(n, n))
    else:
        g = coo_matrix((n, n))
    src = np.concatenate(sources)
    owner = np.full(n, -1, dtype=np.int64)
    owner[np.concatenate(sources)] = np.concatenate([np.full(len(s), i) for i, s in enumerate(sources)])
    dist, _, origin = dijkstra(g, directed=False, indices=src, min_only=True, return_predecessors=True)
    lab = np.full(n, -1, dtype=np.int64)
    ok = np.isfinite(dist) & (origin >= 0)
    lab[ok] = owner[origin[ok]]
    lab[src] = owner[src]
    return lab


def radius_graph(points: np.ndarray, radius_m: float) -> "coo_matrix":
    """Symmetric sparse graph of point pairs closer than ``radius_m`` weighted by their distance."""
    n = len(points)
    pr = cKDTree(points).query_pairs(radius_m, output_type="ndarray")
    if len(pr) == 0:
        return coo_matrix((n, n))
    w = np.linalg.norm(points[pr[:, 0]] - points[pr[:, 1]], axis=1) + 1e-9
    return coo_matrix((np.r_[w, w], (np.r_[pr[:, 0], pr[:, 1]], np.r_[pr[:, 1], pr[:, 0]])), shape=(n, n))


def geodesic_distance(graph: "coo_matrix", sources: np.ndarray) -> np.ndarray:
    """Shortest-path length over ``graph`` from the nearest of ``sources`` (inf when not connected)."""
    from scipy.sparse.csgraph import dijkstra

    if len(sources) == 0:
        return np.full(graph.shape[0], np.inf)
    return dijkstra(graph.tocsr(), directed=False, indices=np.asarray(sources), min_only=True)


def persistent_maxima(graph: "coo_matrix", height: np.ndarray, min_persistence: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Basins of the significant maxima of ``height`` over a graph (0-dim persistence, the ToMATo
    rule of Chazal et al. 2013): vertices are added in decreasing height; a vertex with no higher
    neighbour starts a component (a maximum); where components meet, the one with the lower maximum
    is absorbed when its persistence (its maximum minus the meeting height) is below
    ``min_persistence``, otherwise both are kept.

    With ``height`` the geodesic distance from the stem (or crown) over the plant surface, every
    leaf is one significant maximum — its tip — and its basin is the leaf: leaves touching each other
    along the way still have a tip each. Returns ``(label per vertex (-1 where height is not
    finite), vertex index of each label's maximum, persistence of each label (inf for the highest of
    its connected component))``.
    """
    csr = graph.tocsr()
    n = len(height)
    hgt = np.where(np.isfinite(height), height, -np.inf)
    order = np.argsort(-hgt, kind="stable")
    order = order[np.isfinite(hgt[order])].tolist()
    hl = hgt.tolist()
    indptr, indices = csr.indptr.tolist(), csr.indices.tolist()
    parent = [-1] * n  # plain lists: this loop runs once per vertex, numpy scalars would be slow
    peak: dict[int, int] = {}  # root -> vertex of its maximum
    pers: dict[int, float] = {}  # root of a kept component -> its persistence

    def find(a: int) -> int:
        root = a
        while parent[root] != root:
            root = parent[root]
        while parent[a] != root:
            parent[a], a = root, parent[a]
        return root

    for v in order:
        roots = set()
        for u in indices[indptr[v]:indptr[v + 1]]:
            if parent[u] >= 0:
                roots.add(find(u))
        if not roots:
            parent[v] = v
            peak[v] = v
            continue
        if len(roots) == 1:
            parent[v] = roots.pop()
            continue
        best = max(roots, key=lambda r: hl[peak[r]])
        parent[v] = best
        hv = hl[v]
        for r in roots:
            if r == best:
                continue
            p = hl[peak[r]] - hv
            if p < min_persistence:
                parent[r] = best  # absorbed: its maximum was a bump of the higher one
            else:
                pers.setdefault(r, p)  # a separate maximum (a leaf tip): kept apart for good
    roots = np.array([find(v) if parent[v] >= 0 else -1 for v in range(n)], dtype=np.int64)
    uniq = [int(r) for r in np.unique(roots) if r >= 0]
    remap = np.full(n, -1, dtype=np.int64)
    remap[uniq] = np.arange(len(uniq))
    lab = np.where(roots >= 0, remap[np.maximum(roots, 0)], -1)
    peaks = np.array([peak[r] for r in uniq], dtype=np.int64)
    persistence = np.array([pers.get(r, np.inf) for r in uniq])
    return lab, peaks, persistence


def noisy_circle(xy: np.ndarray, centre: np.ndarray, radius: float, sigma0: float = 0.0015,
                 r_max: float | None = None) -> tuple[np.ndarray, float, float, float]:
    """Maximum-likelihood circle under isotropic Gaussian noise with uniform clutter.

    Why: the least-squares circle on noisy points is biased outward (Chernov 2010, "Circular and
    linear regression" ch. 6); traits.stem's module doc gives the model. Used by the stem diameter
    fit and by the stem tracker's ring radius (segment.organs).

    Density of a 2-D point x: (1 - eps) Rice(|x - c|; R, sigma) / (2 pi |x - c|) + eps / (pi r_max^2),
    i.e. exp(-(rho^2 + R^2) / 2 sigma^2) I0(rho R / sigma^2) / (2 pi sigma^2) for the noisy circle.
    Returns ``(centre, R, sigma, eps)``; starts from the LSQ ``centre``/``radius``.
    """
    xy = np.asarray(xy, dtype=np.float64)
    c0 = np.asarray(centre, dtype=np.float64)
    rmax = float(r_max if r_max is not None else np.linalg.norm(xy - c0, axis=1).max() + 1e-4)
    log_area = np.log(np.pi * rmax**2)

    def nll(x: np.ndarray) -> float:
        cx, cy, lr, ls, le = x
        r, sg = np.exp(lr), np.exp(ls)
        # eps = 1 / (1 + e^-le) in logs: log eps and log(1 - eps) without rounding eps to 0 or 1
        # (the simplex explores large |le|; log1p(-1) warned "divide by zero" on row stems)
        log_eps, log_1m_eps = -np.logaddexp(0.0, -le), -np.logaddexp(0.0, le)
        rho = np.hypot(xy[:, 0] - cx, xy[:, 1] - cy)
        # log of the Rice density per unit area; i0e(a) = I0(a) exp(-a) keeps it finite
        logp = -np.log(2 * np.pi * sg * sg) - (rho - r) ** 2 / (2 * sg * sg) + np.log(i0e(rho * r / (sg * sg)) + 1e-300)
        return -float(np.logaddexp(log_1m_eps + logp, log_eps - log_area).sum())

    best = None
    for r_init in (radius, 0.6 * radius):  # the LSQ radius is biased outward: also start inside
        x0 = np.array([c0[0], c0[1], np.log(max(r_init, 1e-4)), np.log(sigma0), -2.0])
        res = minimize(nll, x0, method="Nelder-Mead", options={"maxiter": 3000, "xatol": 1e-7, "fatol": 1e-7})
        if best is None or res.fun < best.fun:
            best = res
    cx, cy, lr, ls, le = best.x
    return np.array([cx, cy]), float(np.exp(lr)), float(np.exp(ls)), float(1.0 / (1.0 + np.exp(-le)))


def min_cut_side(graph: "coo_matrix", sources: np.ndarray, sinks: np.ndarray) -> np.ndarray:
    """(N,) bool: the ``sources`` side of the minimum cut between the vertex sets ``sources`` and
    ``sinks`` of ``graph``, every edge of capacity 1 (so the cut is the narrowest band of surface
    that parts them). Max flow by Dinic's algorithm; the side is what the residual graph still
    reaches from the sources."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import breadth_first_order, maximum_flow

    n = graph.shape[0]
    g = graph.tocoo()
    keep = g.row != g.col
    r, c = g.row[keep], g.col[keep]
    big = len(r) + 1
    s, t = n, n + 1
    src, snk = np.asarray(sources, dtype=np.int64), np.asarray(sinks, dtype=np.int64)
    rows = np.concatenate([r, np.full(len(src), s), snk])
    cols = np.concatenate([c, src, np.full(len(snk), t)])
    cap = np.concatenate([np.ones(len(r), dtype=np.int32), np.full(len(src) + len(snk), big, dtype=np.int32)])
    m = csr_matrix((cap, (rows, cols)), shape=(n + 2, n + 2), dtype=np.int32)
    m.sum_duplicates()
    flow = maximum_flow(m, s, t, method="dinic").flow
    residual = (m - flow).tocsr()
    residual.data = np.where(residual.data > 0, 1, 0).astype(np.int32)
    residual.eliminate_zeros()
    reached = breadth_first_order(residual, s, directed=True, return_predecessors=False)
    side = np.zeros(n + 2, dtype=bool)
    side[reached] = True
    return side[:n]
