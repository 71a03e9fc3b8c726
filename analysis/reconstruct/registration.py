"""Pairwise colored ICP (Park, Zhou & Koltun 2017, as seed 003 §2.2 uses it) and a pose graph over
neighbouring and loop-closing views (Open3D's multiway registration: odometry edges certain,
loop closures uncertain, Levenberg-Marquardt with line-process edge pruning).

Convention (Open3D's): a view's ``pose`` maps its points into the common frame
(p_common = pose @ p_view); an edge (s, t) carries T with p_t = T @ p_s.
"""

from __future__ import annotations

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
    within ``agree_m`` (centroid displacement) and ``agree_deg`` confirms it and enters the graph
    with the prior's transform; only disagreeing edges (a slipped stop, a bumped pot, a pose-stream
    glitch) carry their ICP transform, and the graph redistributes them.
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
    agree_m: float = 0.008
    agree_deg: float = 2.0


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
        if e.ok:
            dev, ang = _correction(init, e.transformation, np.asarray(clouds[s].points).mean(axis=0))
            e.deviation_m = dev
            if dev <= params.agree_m and ang <= params.agree_deg:
                e.agrees = True
                e.transformation = init
        edges.append(e)
    if all(e.agrees or not e.ok for e in edges):
        return [np.asarray(p) for p in init_poses], edges  # the prior is confirmed everywhere
    return optimise_pose_graph(init_poses, edges, params), edges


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
