"""Filters (ISSUE 7 deliverable 5): each pure function on small synthetic clouds with known answers."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from phenorig.analysis import filters as F
from phenorig.analysis.filters.color import Table1Thresholds


def cloud(pts, colors=None):
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(pts, float)))
    if colors is not None:
        pc.colors = o3d.utility.Vector3dVector(np.asarray(colors, float))
    return pc


def grid_plane(n=60, spacing=0.002, z=0.0):
    g = np.arange(n) * spacing
    x, y = np.meshgrid(g, g)
    return np.c_[x.ravel(), y.ravel(), np.full(x.size, z)]


def test_statistical_outlier_removal_drops_far_points_and_does_not_mutate():
    rng = np.random.default_rng(0)
    pts = np.vstack([grid_plane(), rng.uniform(0.5, 1.0, (20, 3))])
    pc = cloud(pts)
    out = F.statistical_outlier_removal(pc)
    kept = np.asarray(out.points)
    assert len(pc.points) == len(pts)  # input untouched
    assert kept.max() < 0.2  # every far point gone
    assert len(kept) > 0.8 * 3600


def test_radius_outlier_removal_defaults_are_seed_003():
    # 1 mm grid: a 2 mm ball holds 12 neighbours inside the plane, fewer at the border
    pts = np.vstack([grid_plane(40, 0.0008), [[0.5, 0.5, 0.5]]])
    out = np.asarray(F.radius_outlier_removal(cloud(pts)).points)
    assert not np.any(np.all(out == 0.5, axis=1))
    assert len(out) > 0.8 * 1600


def test_voxel_down_sample_averages_and_rejects_bad_size():
    pts = np.array([[0.0001, 0, 0], [0.0003, 0, 0], [0.0051, 0, 0]])
    out = np.asarray(F.voxel_down_sample(cloud(pts), 0.001).points)
    assert len(out) == 2
    assert np.isclose(out[:, 0].min(), 0.0002)
    with pytest.raises(ValueError, match="voxel_size"):
        F.voxel_down_sample(cloud(pts), 0.0)


def test_voxel_means_are_open3d_voxel_centroids_in_another_order():
    """The NumPy voxel grid (moving-platform merges) gives Open3D's voxel centroids and mean
    colours exactly, on the same grid (half a voxel below the minimum), only sorted differently."""
    from phenorig.analysis.filters.voxel import voxel_means
    from phenorig.analysis.reconstruct.turntable import merge

    rng = np.random.default_rng(4)
    pts = rng.uniform([0, -0.1, 0], [0.3, 0.1, 0.05], (20000, 3))
    pts = np.vstack([pts, pts[:5000] + 1e-4])  # some voxels with several points
    cols = rng.uniform(0, 1, (len(pts), 3))
    c = cloud(pts, cols)
    ref = c.voxel_down_sample(0.002)
    vp, vc = voxel_means(pts, cols, 0.002)
    a, b = np.asarray(ref.points), vp
    oa, ob = np.lexsort(a.T[::-1]), np.lexsort(b.T[::-1])
    assert len(a) == len(b) and np.allclose(a[oa], b[ob], atol=1e-12)
    assert np.allclose(np.asarray(ref.colors)[oa], vc[ob], atol=1e-12)
    m = np.asarray(merge([c], [np.eye(4)], 0.002, backend="numpy").points)
    assert np.allclose(m[np.lexsort(m.T[::-1])], a[oa], atol=1e-12)
    with pytest.raises(ValueError, match="backend"):
        merge([c], [np.eye(4)], 0.002, backend="pcl")


def test_curvature_flat_vs_sphere():
    plane = grid_plane(30, 0.002)
    sphere = np.asarray(o3d.geometry.TriangleMesh.create_sphere(0.01, 30).vertices) + [0.2, 0.2, 0.0]
    curv = F.point_curvature(cloud(np.vstack([plane, sphere])), k=16)
    assert curv[: len(plane)].mean() < 1e-6
    assert curv[len(plane):].mean() > 1e-3


def test_curvature_adaptive_simplify_keeps_detail_denser_than_flat_regions():
    rng = np.random.default_rng(1)
    plane = np.c_[rng.uniform(0, 0.2, (20000, 2)), np.zeros(20000)]
    u = rng.normal(size=(6000, 3))
    ball = 0.02 * u / np.linalg.norm(u, axis=1, keepdims=True) + [0.1, 0.1, 0.03]
    pts = np.vstack([plane, ball])
    out = np.asarray(F.curvature_adaptive_simplify(cloud(pts)).points)
    rate = 1 - len(out) / len(pts)
    assert 0.01 < rate < 0.95
    # every kept point is an original point (no invented coordinates)
    assert np.isin(out.view([("", out.dtype)] * 3), pts.view([("", pts.dtype)] * 3)).all()
    kept_ball = (np.linalg.norm(out - [0.1, 0.1, 0.03], axis=1) < 0.021).sum() / len(ball)
    kept_plane = (np.abs(out[:, 2]) < 1e-9).sum() / len(plane)
    assert kept_ball > kept_plane  # seed 000 §2.4.1: detail cells keep a finer grid
    with pytest.raises(ValueError):
        F.curvature_adaptive_simplify(cloud(pts), beta_flat=0)


def _stem_and_leaf(rng, sigma=0.0005):
    """A 6 mm stem and a curved 4 cm leaf strip at 1.5 mm spacing, noise along the normals."""
    th, zz = np.meshgrid(np.linspace(0, 2 * np.pi, 25, endpoint=False), np.arange(0, 0.1, 0.0015))
    cyl = np.c_[0.006 * np.cos(th.ravel()), 0.006 * np.sin(th.ravel()), zz.ravel()]
    cn = np.c_[np.cos(th.ravel()), np.sin(th.ravel()), np.zeros(th.size)]
    x, y = np.meshgrid(np.arange(0.02, 0.12, 0.0015), np.arange(-0.02, 0.02, 0.0015))
    leaf = np.c_[x.ravel(), y.ravel(), 0.05 + (x.ravel() - 0.02) ** 2]
    ln = np.c_[-2 * (x.ravel() - 0.02), np.zeros(x.size), np.ones(x.size)]
    ln /= np.linalg.norm(ln, axis=1, keepdims=True)
    clean, normals = np.vstack([cyl, leaf]), np.vstack([cn, ln])
    return clean, clean + normals * rng.normal(0, sigma, (len(clean), 1))


def test_bilateral_denoise_beats_laplacian_seed_000_table_2():
    # Table 2's error: how far each point ends from where it should be (max and mean)
    rng = np.random.default_rng(2)
    clean, noisy = _stem_and_leaf(rng)

    def err(pc):
        e = np.linalg.norm(np.asarray(pc.points) - clean, axis=1)
        return e.max(), e.mean()

    e_noisy = err(cloud(noisy))
    e_bil = err(F.bilateral_denoise(cloud(noisy)))
    e_lap = err(F.laplacian_smooth(cloud(noisy)))
    assert e_bil[1] < 0.7 * e_noisy[1]
    assert e_bil[0] < e_lap[0] and e_bil[1] < e_lap[1]
    # the paper's region split (eq. 9) moves only the feature-rich points
    part = np.asarray(F.bilateral_denoise(cloud(noisy), rich_region_only=True, iterations=1).points)
    moved = np.linalg.norm(part - noisy, axis=1) > 0
    assert 0 < moved.mean() < 1


def test_color_masks_follow_the_papers_thresholds():
    rgb = np.array([[60, 160, 50], [120, 100, 80], [250, 250, 250], [100, 105, 90]]) / 255.0
    pc = cloud(np.zeros((4, 3)), rgb)
    assert F.table1_color_mask(pc).tolist() == [True, False, False, False]  # seed 001 Table 1, g>r, g>b
    assert F.g_minus_r_mask(pc).tolist() == [True, False, False, False]  # seed 002: 105-100 = 5 <= 7
    assert F.g_minus_r_mask(pc, threshold=4).tolist() == [True, False, False, True]
    assert Table1Thresholds().s_rgb == (165.0, 642.0)
    with pytest.raises(ValueError, match="colours"):
        F.g_minus_r_mask(cloud(np.zeros((2, 3))))


def test_exg_otsu_separates_plant_from_soil():
    rng = np.random.default_rng(3)
    green = np.clip(rng.normal([70, 150, 60], 10, (300, 3)), 0, 255)
    soil = np.clip(rng.normal([120, 95, 70], 10, (500, 3)), 0, 255)
    pc = cloud(np.zeros((800, 3)), np.vstack([green, soil]) / 255)
    m = F.exg_otsu_mask(pc)
    assert m[:300].mean() > 0.98 and m[300:].mean() < 0.02
    assert F.apply_mask(pc, m).has_colors()
    with pytest.raises(ValueError, match="mask"):
        F.apply_mask(pc, m[:10])


def test_euclidean_clusters_and_background_removal():
    a = grid_plane(20, 0.002)
    b = grid_plane(10, 0.002) + [0.5, 0, 0]
    c = grid_plane(5, 0.002) + [0.0, 0.2, 0]
    pc = cloud(np.vstack([a, b, c]))
    labels = F.euclidean_clusters(pc, tolerance=0.005)
    assert len(np.unique(labels)) == 3
    only = np.asarray(F.remove_background(pc, tolerance=0.005, min_points=10).points)
    assert len(only) == len(a)
    with_anchor = F.remove_background(pc, tolerance=0.005, min_points=10, anchor=np.array([0.004, 0.204, 0]))
    assert len(with_anchor.points) == len(a) + len(c)


def test_background_removal_reattaches_blades_on_unresolved_petioles():
    plant = grid_plane(20, 0.002)  # 4 cm square: the crown and its leaves
    blade = grid_plane(10, 0.002) + [0.038 + 0.02, 0, 0]  # 2 cm beyond it: its petiole was not resolved
    tip = grid_plane(10, 0.002) + [0.058 + 0.018 + 0.025, 0, 0]  # 2.5 cm beyond the blade: joins through it
    wall = grid_plane(10, 0.002) + [0.3, 0, 0]  # a petiole's length away from everything: background
    pc = cloud(np.vstack([plant, blade, tip, wall]))
    seed001 = F.remove_background(pc, tolerance=0.005, min_points=10)
    assert len(seed001.points) == len(plant)
    kept = np.asarray(F.remove_background(pc, tolerance=0.005, min_points=10, reattach_m=0.03).points)
    assert len(kept) == len(plant) + len(blade) + len(tip)
    assert kept[:, 0].max() < 0.2
    assert len(F.density_clusters(pc)) == len(pc.points)


def test_rodrigues_rotation_seed_002():
    rng = np.random.default_rng(4)
    for _ in range(20):
        m = rng.normal(size=3)
        R = F.rodrigues_rotation(m)
        assert np.allclose(R @ (m / np.linalg.norm(m)), [0, 0, 1], atol=1e-9)
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(F.rodrigues_rotation([0, 0, -1.0]) @ [0, 0, -1.0], [0, 0, 1])
    assert np.allclose(F.rodrigues_rotation([0, 0, 2.0]), np.eye(3))


def test_fit_plane_and_level_to_plane():
    rng = np.random.default_rng(5)
    soil = grid_plane(50, 0.004) - [0.1, 0.1, 0]
    plate = grid_plane(60, 0.006) - [0.18, 0.18, 0.08]  # a larger plane 8 cm lower
    stem = np.c_[np.zeros(200), np.zeros(200), np.linspace(0, 0.3, 200)]
    pts = np.vstack([soil, plate, stem]) + rng.normal(0, 0.0005, (len(soil) + len(plate) + 200, 3))
    R = F.rodrigues_rotation([0.2, -0.1, 1.0]).T  # tilt the scene
    tilted = cloud(pts @ R.T + [0.3, 0.1, 0.5])
    plane, inliers = F.fit_plane_ransac(tilted, normal_hint=np.array([0.2, -0.1, 1.0]))
    assert inliers.sum() >= len(plate) * 0.9  # largest = the plate
    high, _ = F.fit_plane_ransac(tilted, normal_hint=np.array([0.2, -0.1, 1.0]), prefer="highest")
    lev, T = F.level_to_plane(tilted, high, origin=np.array([0.3, 0.1, 0.5]))
    z = np.asarray(lev.points)[:, 2]
    assert abs(np.median(z[: len(soil)])) < 0.001  # soil at z = 0
    assert np.isclose(np.median(z[-200:]), 0.15, atol=0.005)  # stem stands up
    stem_xy = np.asarray(lev.points)[-200:, :2]
    assert np.abs(stem_xy).max() < 0.003  # origin lands at x = y = 0
    lp = high.transformed(T)
    assert np.allclose(lp.normal, [0, 0, 1], atol=1e-9) and abs(lp.d) < 1e-9
    with pytest.raises(ValueError, match="no plane"):
        F.fit_plane_ransac(cloud(stem[:, [2, 0, 1]].repeat(2, 0)), normal_hint=np.array([0, 0, 1.0]), min_inliers=50)


def test_remove_pot_keeps_the_stem_and_drops_soil_and_rim():
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    rim = np.concatenate([np.c_[0.07 * np.cos(t), 0.07 * np.sin(t), np.full(400, z)] for z in (0.01, 0.015, 0.02)])
    soil = grid_plane(30, 0.004) - [0.06, 0.06, 0]
    stem = np.c_[np.full(300, 0.001), np.zeros(300), np.linspace(0.0, 0.3, 300)]
    out = np.asarray(F.remove_pot(cloud(np.vstack([rim, soil, stem]))).points)
    assert len(out) >= 290
    assert np.hypot(out[:, 0], out[:, 1]).max() < 0.01


def test_remove_pot_keeps_a_low_blade_lying_out_over_the_rim():
    """A sugar-beet blade drooping out over a 2 cm rim at 2.5-3.5 cm (inside the 4 cm slab) is plant;
    the plate edge outside the rim below the rim's top is not."""
    t = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    rim = np.concatenate([np.c_[0.07 * np.cos(t), 0.07 * np.sin(t), np.full(400, z)] for z in (0.01, 0.015, 0.02)])
    g = np.stack(np.meshgrid(np.linspace(0.08, 0.14, 30), np.linspace(-0.02, 0.02, 12)), -1).reshape(-1, 2)
    blade = np.c_[g, 0.025 + 0.15 * (g[:, 0] - 0.08)]  # sloping from 2.5 to 3.4 cm
    plate = np.c_[0.09 * np.cos(t[:100]), 0.09 * np.sin(t[:100]), np.full(100, 0.012)]
    stem = np.c_[np.full(300, 0.001), np.zeros(300), np.linspace(0.0, 0.3, 300)]
    out = np.asarray(F.remove_pot(cloud(np.vstack([rim, blade, plate, stem]))).points)
    r = np.hypot(out[:, 0], out[:, 1])
    assert ((r > 0.075) & (out[:, 2] > 0.024)).sum() == len(blade)  # every blade point kept
    assert ((r > 0.075) & (out[:, 2] < 0.02)).sum() == 0  # the plate edge is cut
    assert ((np.abs(r - 0.07) < 0.003) & (out[:, 2] < 0.021)).sum() == 0  # so is the rim
