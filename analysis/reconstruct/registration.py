"""Pairwise colored ICP (Park, Zhou & Koltun 2017, as seed 003 §2.2 uses it) and a pose graph over
neighbouring and loop-closing views (Open3D's multiway registration: odometry edges certain,
loop closures uncertain, Levenberg-Marquardt with line-process edge pruning).

Convention (Open3D's): a view's ``pose`` maps its points into the common frame
(p_common = pose @ p_view); an edge (s, t) carries T with p_t = T @ p_s.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import open3d as o3d

reg = o3d.pipelines.registration


@dataclass(frozen=True)
class RegistrationParams:
    """Colored ICP and pose-graph settings.

    ``voxel_size`` is the registration resolution (views are down-sampled to it; the fused cloud is
    built at full resolution). Park et al. run a coarse-to-fine pyramid (Open3D's example: radii
    4, 2, 1 cm with 50, 30, 14 iterations); with the turntable angles as the initial guess two
    levels (2 voxels, 1 voxel) suffice. ``lambda_geometric`` = 0.968 is Open3D's default weight of
    the geometric term (Park et al. eq. 15 use sigma = 0.968). An edge passes when its fitness (the
    overlapping fraction) is >= ``min_fitness`` and its inlier RMSE <= ``max_rmse_voxels`` voxels and
    it moved the initial guess by less than ``max_correction_m`` / ``max_correction_deg``.

    The initial poses are a prior (turntable: encoder angles, 0.03 deg class; platform: total
    station + IMU). Pairwise ICP on noisy RGB-D views of a thin plant is *less* precise than that
    prior (bench/reconstruct.py measures both), so an edge whose ICP result agrees with the prior
    confirms it and enters the graph with the prior's transform; only disagreeing edges (a slipped
    stop, a bumped pot, a pose-stream glitch) carry their ICP transform, and the graph redistributes
    them. "Agrees" is measured where it matters, on the points: the RMS displacement of the source
    view's points between the prior and ICP is <= ``agree_m``. (A centroid displacement + angle test
    is scale-blind: on a small plant, ~800 points, colored ICP turns the view 4-10 deg about its own
    centroid, i.e. a few mm at the leaf tips, well inside the noise; such edges used to enter the
    graph as "disagreeing" certain odometry and the chain drifted by up to 70 deg, smearing the pot
    over the plate.) ``agree_deg`` still bounds the rotation of an agreeing edge.

    An edge whose ICP result fails a gate still confirms the prior when the prior itself explains
    the data: at the initial transform the pair passes the fitness / RMSE gates. Sparse, noisy views (Kinect v2 of a 13 cm seedling: ~100 points above
    the soil per view) give ICP too little to hold on to; it wanders off by 10-20 deg and, without
    this test, failed the correction gate, so 34 of 36 views were dropped although their encoder
    poses fitted. (An ICP result that passes the gates is never overridden this way: a slipped
    stop still fits "well enough" at the prior on dense flat surfaces, and ICP is what sees it.)

    A slipped stop or a bumped pot is an event at one or two stops. When more than
    ``max_disagree_fraction`` of the passing edges disagree with the prior, the prior has not slipped
    everywhere: ICP is what fails (a seedling's ~800 points per view; half of its edges disagreed
    and the graph doubled its projected leaf area), and the prior poses are kept.

    On a closed turn the disagreeing edges must also close the loop (:func:`loop_residual`): a slipped
    stop disagrees on both of its edges, a bumped pot on its edge and on the loop closure, and either
    way the corrections cancel round the turn. Edges that only wandered do not cancel; when view 0's
    points, carried once round the loop, move by more than ``max_loop_residual_m`` RMS the prior is
    kept. (Kinect v2 sugar beet / maize: 2-3 of 36 edges 10-20 mm off passed the fraction test, and
    the pose graph spread their sum over the turn, up to 6 deg of drift: leaves appeared twice.)

    A single disagreeing edge on a closed turn is never a slip or a bump (those disagree on two
    edges, above) and has nothing to cancel against: the prior is kept. The residual bound alone let
    such an edge through when it was barely over ``agree_m``, since its residual is then about its own
    deviation (an edge of a simulated continuous D435i session, 8.04 mm from the prior where the
    prior was right to 0.3 deg: the graph made it a 5.8 deg jump at that view, spread back over the
    other 35 views, up to 4 mm RMS view error instead of under 1 mm). The price: a slip whose other
    edge failed the gates is not corrected (its prior pose is kept, as without registration).
    """

    voxel_size: float = 0.004
    levels: tuple[float, ...] = (2.0, 1.0)  # correspondence radius per level, in voxels x 1.5
    iterations: tuple[int, ...] = (20, 15)
    lambda_geometric: float = 0.968
    min_fitness: float = 0.3
    max_rmse_voxels: float = 1.0
    max_correction_m: float = 0.03
    max_correction_deg: float = 10.0
    neighbour_span: int = 1
    loop_closure: bool = True
    edge_prune_threshold: float = 0.25
    agree_m: float = 0.008  # RMS point displacement, prior vs ICP
    agree_deg: float = 15.0
    max_disagree_fraction: float = 0.25
    max_loop_residual_m: float = 0.008  # RMS point displacement of view 0 once round the loop


@contextlib.contextmanager
def deterministic_threads(n: int | None) -> Iterator[None]:
    """Limit Open3D's (TBB) threads to ``n`` inside the block, then lift the limit (None: leave as is).

    With several threads Open3D is not reproducible run to run: ICP sums its normal equations in a
    parallel reduction whose order follows the thread scheduling (~1e-15 differences), and RANSAC
    ``segment_plane`` draws its samples from one generator shared by the threads, so the seed fixes
    the draws but not which iteration gets them. Both are amplified downstream: measured on one
    simulated continuous session over 4 processes, the soil height of the first merge moved (dozens
    of points per view more or less above it for registration) and one colored-ICP edge converged
    elsewhere (fitness 0.11 lower), sending the views through the pose graph: 60906 vs 62353 plant
    points, 1.3 vs 1.7 mm median distance to the truth. With one thread every run is bit-identical.
    The limit is process-wide in Open3D, hence lifted on exit.
    """
    if n is None:
        yield
        return
    o3d.utility.set_max_threads(int(n))
    try:
        yield
    finally:
        o3d.utility.set_max_threads(0)


@dataclass
class Edge:
    """One registered pair: s -> t transform, information matrix, quality, pass / fail."""

    source: int
    target: int
    transformation: np.ndarray
    information: np.ndarray
    fitness: float
    inlier_rmse: float
    ok: bool
    reason: str = ""
    deviation_m: float = 0.0
    agrees: bool = False

    def to_dict(self) -> dict[str, object]:
        return {
            "source": self.source,
            "target": self.target,
            "fitness": round(self.fitness, 4),
            "inlier_rmse_m": round(self.inlier_rmse, 6),
            "ok": self.ok,
            "reason": self.reason,
            "deviation_from_prior_m": round(self.deviation_m, 6),
            "agrees_with_prior": self.agrees,
        }


def prepare(cloud: o3d.geometry.PointCloud, voxel: float) -> o3d.geometry.PointCloud:
    """Down-sample to ``voxel`` and estimate normals (colored ICP needs target normals)."""
    down = cloud.voxel_down_sample(voxel)
    down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=voxel * 2.5, max_nn=30))
    return down


def _correction(init: np.ndarray, T: np.ndarray, centroid: np.ndarray) -> tuple[float, float]:
    """How far ICP moved the source from its initial guess: displacement of the source centroid
    (m; a rotation about the far-away camera origin is not a large move of the scene) and angle."""
    D = np.linalg.inv(init) @ T
    ang = float(np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1, 1))))
    c = np.r_[centroid, 1.0]
    return float(np.linalg.norm((T @ c - init @ c)[:3])), ang


def rms_displacement(init: np.ndarray, T: np.ndarray, points: np.ndarray, max_points: int = 4000) -> float:
    """RMS distance (m) each source point moves between the transforms ``init`` and ``T``."""
    p = np.asarray(points, float)
    if len(p) == 0:
        return 0.0
    if len(p) > max_points:
        p = p[:: int(np.ceil(len(p) / max_points))]
    d = p @ (T[:3, :3] - init[:3, :3]).T + (T[:3, 3] - init[:3, 3])
    return float(np.sqrt(np.mean(np.sum(d**2, axis=1))))


def colored_icp(
    source: o3d.geometry.PointCloud,
    target: o3d.geometry.PointCloud,
    init: np.ndarray,
    params: RegistrationParams,
    s: int = 0,
    t: int = 0,
) -> Edge:
    """Multi-scale colored ICP of prepared (down-sampled, with normals) clouds; gated (see params)."""
    T = np.asarray(init, dtype=np.float64)
    v = params.voxel_size
    if len(source.points) < 10 or len(target.points) < 10:
        return Edge(s, t, T, np.eye(6), 0.0, float("inf"), False, "a view has fewer than 10 points after cropping")
    use_color = source.has_colors() and target.has_colors()
    for level, iters in zip(params.levels, params.iterations, strict=True):
        radius = 1.5 * v * level
        criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iters)
        try:
            if use_color:
                est = reg.TransformationEstimationForColoredICP(lambda_geometric=params.lambda_geometric)
                res = reg.registration_colored_icp(source, target, radius, T, est, criteria)
            else:
                res = reg.registration_icp(source, target, radius, T, reg.TransformationEstimationPointToPlane(), criteria)
        except RuntimeError as exc:  # Open3D raises when no correspondences are within the radius
            return Edge(s, t, np.asarray(init), np.eye(6), 0.0, float("inf"), False, f"ICP failed: {str(exc).splitlines()[0][-80:]}")
        T = res.transformation
    radius = 1.5 * v * params.levels[-1]
    info = reg.get_information_matrix_from_point_clouds(source, target, radius, T)
    ev = reg.evaluate_registration(source, target, v * params.max_rmse_voxels * 1.5, T)
    dt, dang = _correction(np.asarray(init), np.asarray(T), np.asarray(source.points).mean(axis=0))
    ok, reason = True, ""
    if ev.fitness < params.min_fitness:
        ok, reason = False, f"fitness {ev.fitness:.2f} < {params.min_fitness}"
    elif ev.inlier_rmse > params.max_rmse_voxels * v:
        ok, reason = False, f"inlier RMSE {ev.inlier_rmse * 1e3:.1f} mm > {params.max_rmse_voxels * v * 1e3:.1f} mm"
    elif dt > params.max_correction_m or dang > params.max_correction_deg:
        ok, reason = False, f"moved the initial pose by {dt * 1e3:.0f} mm / {dang:.1f} deg"
    return Edge(s, t, T, info, float(ev.fitness), float(ev.inlier_rmse), ok, reason)


def graph_pairs(n: int, span: int, loop_closure: bool, closed: bool) -> list[tuple[int, int]]:
    """(source, target) pairs: neighbours up to ``span`` apart and, for a closed loop (turntable), the
    wrap-around pairs last -> first."""
    pairs = []
    for i in range(n):
        for k in range(1, span + 1):
            j = i + k
            if j < n:
                pairs.append((i, j))
            elif closed and loop_closure and n > 2:
                pairs.append((i, j % n))
    return sorted(set(pairs))


def optimise_pose_graph(
    init_poses: list[np.ndarray], edges: list[Edge], params: RegistrationParams, reference: int = 0
) -> list[np.ndarray]:
    """Globally consistent poses from the initial poses and the passing edges (Open3D multiway
    registration). Neighbour edges (|s - t| == 1) are odometry, the others loop closures."""
    graph = reg.PoseGraph()
    for p in init_poses:
        graph.nodes.append(reg.PoseGraphNode(np.asarray(p)))
    for e in edges:
        if not e.ok:
            continue
        uncertain = abs(e.source - e.target) != 1
        graph.edges.append(reg.PoseGraphEdge(e.source, e.target, e.transformation, e.information, uncertain=uncertain))
    if not graph.edges:
        return [np.asarray(p) for p in init_poses]
    option = reg.GlobalOptimizationOption(
        max_correspondence_distance=1.5 * params.voxel_size * params.levels[-1],
        edge_prune_threshold=params.edge_prune_threshold,
        reference_node=reference,
    )
    with o3d.utility.VerbosityContextManager(o3d.utility.VerbosityLevel.Error):
        reg.global_optimization(
            graph, reg.GlobalOptimizationLevenbergMarquardt(), reg.GlobalOptimizationConvergenceCriteria(), option
        )
    return [np.asarray(node.pose) for node in graph.nodes]


def _prior_edge(source: o3d.geometry.PointCloud, target: o3d.geometry.PointCloud, init: np.ndarray,
                params: RegistrationParams, s: int, t: int) -> Edge | None:
    """The edge at the prior transform when it passes the fitness / RMSE gates there, else None."""
    if len(source.points) < 10 or len(target.points) < 10:
        return None
    v = params.voxel_size
    ev = reg.evaluate_registration(source, target, v * params.max_rmse_voxels * 1.5, init)
    if ev.fitness < params.min_fitness or ev.inlier_rmse > params.max_rmse_voxels * v:
        return None
    info = reg.get_information_matrix_from_point_clouds(source, target, 1.5 * v * params.levels[-1], init)
    return Edge(s, t, np.asarray(init), info, float(ev.fitness), float(ev.inlier_rmse), True, "", 0.0, True)


def register_views(
    clouds: list[o3d.geometry.PointCloud],
    init_poses: list[np.ndarray],
    params: RegistrationParams,
    closed: bool,
) -> tuple[list[np.ndarray], list[Edge]]:
    """Colored ICP on every graph pair (initialised from ``init_poses``), then the pose graph.

    ``clouds`` must be prepared (:func:`prepare`). Returns the optimised poses and all edges.
    """
    edges = []
    for s, t in graph_pairs(len(clouds), params.neighbour_span, params.loop_closure, closed):
        init = np.linalg.inv(init_poses[t]) @ init_poses[s]
        e = colored_icp(clouds[s], clouds[t], init, params, s, t)
        prior = None if e.ok else _prior_edge(clouds[s], clouds[t], init, params, s, t)
        if prior is not None:
            prior.reason = f"ICP rejected ({e.reason}); the prior fits"
            e = prior
        elif e.ok:
            pts = np.asarray(clouds[s].points)
            _, ang = _correction(init, e.transformation, pts.mean(axis=0))
            e.deviation_m = rms_displacement(init, np.asarray(e.transformation), pts)
            if e.deviation_m <= params.agree_m and ang <= params.agree_deg:
                e.agrees = True
                e.transformation = init
        edges.append(e)
    if all(e.agrees or not e.ok for e in edges):
        return [np.asarray(p) for p in init_poses], edges  # the prior is confirmed everywhere
    ok = [e for e in edges if e.ok]
    if sum(not e.agrees for e in ok) > params.max_disagree_fraction * len(ok):
        return [np.asarray(p) for p in init_poses], edges  # ICP disagrees everywhere: it, not the prior, fails
    if closed and params.loop_closure and len(clouds) > 2:
        disagree = [e for e in ok if not e.agrees]
        if len(disagree) == 1:
            disagree[0].reason = ("the only edge of the closed turn that disagrees with the prior (a slipped stop or a "
                                  "bumped pot disagrees on two): ICP noise, prior kept")
            return [np.asarray(p) for p in init_poses], edges
        resid = loop_residual(edges, init_poses, np.asarray(clouds[0].points))
        if resid > params.max_loop_residual_m:
            for e in edges:
                if e.ok and not e.agrees:
                    e.reason = f"disagrees with the prior but the loop does not close ({resid * 1e3:.0f} mm): ICP noise, prior kept"
            return [np.asarray(p) for p in init_poses], edges  # the corrections do not close the loop
    return optimise_pose_graph(init_poses, edges, params), edges


def loop_residual(edges: list[Edge], init_poses: list[np.ndarray], points: np.ndarray) -> float:
    """RMS displacement (m) of view 0's ``points`` carried once round the neighbour loop 0 -> 1 -> ...
    -> n-1 -> 0 by the edges' transforms (the prior's where an edge is missing or failed).

    The prior poses close the loop exactly, so the residual is what the disagreeing edges add. A real
    slipped stop is seen on both of its edges with opposite corrections, a bumped pot on its edge and
    on the loop closure: either way the corrections cancel round the loop. Noisy ICP on sparse views
    (Kinect v2 at 512x424: 2-3 of 36 edges off by 10-20 mm) does not cancel; fed to the pose graph
    as certain odometry, such edges made Open3D spread their sum over the whole turn (up to 6 deg of
    drift, maize leaves appearing twice).
    """
    n = len(init_poses)
    by_pair = {(e.source, e.target): e for e in edges}
    L = np.eye(4)
    for s in range(n):
        t = (s + 1) % n
        e = by_pair.get((s, t))
        T = e.transformation if e is not None and e.ok else np.linalg.inv(init_poses[t]) @ init_poses[s]
        L = np.asarray(T) @ L
    return rms_displacement(np.eye(4), L, points)


def icp_chain_reference(
    clouds: list[o3d.geometry.PointCloud], init_poses: list[np.ndarray], voxel: float, iterations: int = 30
) -> list[np.ndarray]:
    """The reference of the ISSUE 7 speed target: Open3D's plain pairwise point-to-plane ICP, chained
    view to view (pose_i = pose_{i-1} @ T_{i -> i-1}), initialised with the recorded angles."""
    poses = [np.asarray(init_poses[0])]
    for i in range(1, len(clouds)):
        init = np.linalg.inv(init_poses[i - 1]) @ init_poses[i]
        res = reg.registration_icp(
            clouds[i], clouds[i - 1], 1.5 * voxel, init, reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(max_iteration=iterations),
        )
        poses.append(poses[-1] @ res.transformation)
    return poses
