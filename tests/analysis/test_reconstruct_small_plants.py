"""Regressions of the end-to-end accuracy path on small plants and low-resolution depth (issue 8, 5):
the pixel stride follows the depth focal length (Kinect v2 / 640x480 D435i kept every 2nd pixel and
lost the plant), the turntable soil is the lowest dense surface near the axis (noisy plate slices
and a noisy soil's upper tail + pot rim were taken for the soil), and an edge whose prior already
fits the data confirms the prior (ICP on a sparse seedling wandered off and the views were dropped
or the pose chain drifted)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from phenorig.analysis.reconstruct.axis import axis_rotation
from phenorig.analysis.reconstruct.pipeline import ReconstructParams, _soil_plane, auto_stride
from phenorig.analysis.reconstruct.registration import RegistrationParams, register_views, rms_displacement

from registration_scenes import turning_views  # tests/analysis/registration_scenes.py


@pytest.mark.parametrize(
    ("fx", "stride"),
    [(645.3, 2), (427.5, 1), (386.9, 1), (365.46, 1)],  # D435i 1280x720, 848x480, 640x480; Kinect v2 512x424
)
def test_auto_stride_keeps_samples_within_2p5_mm_at_working_distance(fx, stride):
    assert auto_stride(fx) == stride
    assert 0.75 / fx * auto_stride(fx) <= 0.0025


def _disc(rng, n, r, z, sigma):
    rr, a = r * np.sqrt(rng.random(n)), rng.random(n) * 2 * np.pi
    return np.c_[rr * np.cos(a), rr * np.sin(a), z + rng.normal(0, sigma, n)]


def _ring(rng, n, r0, r1, z0, z1):
    a, rr, z = rng.random(n) * 2 * np.pi, rng.uniform(r0, r1, n), rng.uniform(z0, z1, n)
    return np.c_[rr * np.cos(a), rr * np.sin(a), z]


def _turntable_scene(seed=0, soil_sigma=0.004, plate_sigma=0.003):
    """A tt-frame scene as a Kinect sees it: table, a thick (noisy) plate, the pot's outer wall, a
    noisy soil disc at 0.16 m, the pot rim 2 cm above it and a 13 cm seedling."""
    rng = np.random.default_rng(seed)
    soil_z = 0.16
    plate = _disc(rng, 60000, 0.30, 0.0, plate_sigma)
    plate = plate[np.hypot(plate[:, 0], plate[:, 1]) > 0.08]  # the pot stands on it
    table = _ring(rng, 20000, 0.30, 0.35, -0.08, -0.08)
    wall = _ring(rng, 15000, 0.08, 0.10, 0.0, soil_z + 0.02)
    wall[:, :2] *= (0.08 + 0.02 * wall[:, 2:3] / 0.18) / np.hypot(wall[:, 0], wall[:, 1])[:, None]  # tapered pot
    soil = _disc(rng, 20000, 0.094, soil_z, soil_sigma)
    rim = _ring(rng, 4000, 0.094, 0.10, soil_z + 0.018, soil_z + 0.02)
    stem = np.c_[rng.normal(0, 0.002, (800, 2)), soil_z + rng.uniform(0, 0.05, 800)]
    t = rng.uniform(0, 1, 1500)
    leaf = np.c_[0.06 * t, 0.01 * rng.uniform(-1, 1, 1500), soil_z + 0.05 + 0.08 * t]  # one inclined leaf
    pts = np.vstack([plate, table, wall, soil, rim, stem, leaf])
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)), soil_z


@pytest.mark.parametrize(
    ("seed", "soil_sigma", "plate_sigma"),
    # noisy soil: its upper tail + the rim made a "plane" ~6 mm above it; thick plate: its slices used
    # up the plane budget and the plate was taken for the soil (the pot was kept, height +122 %)
    [(1, 0.006, 0.003), (2, 0.006, 0.003), (0, 0.005, 0.008), (2, 0.005, 0.008)],
)
def test_turntable_soil_is_the_pot_soil_not_the_plate_or_the_rim(seed, soil_sigma, plate_sigma):
    scene, soil_z = _turntable_scene(seed, soil_sigma, plate_sigma)
    log: list[dict] = []
    plane = _soil_plane(scene, ReconstructParams(), True, log)
    height = -plane.d / plane.c
    assert abs(height - soil_z) < 0.003, log
    assert plane.c > np.cos(np.radians(4.0))  # level to a few deg (6 mm soil noise on a 6 cm disc)
    assert log[0]["method"] == "near_axis"


def test_platform_soil_is_still_the_largest_plane():
    rng = np.random.default_rng(3)
    ground = np.c_[rng.uniform(-0.5, 0.5, (20000, 2)), rng.normal(0, 0.002, 20000)]
    shelf = np.c_[rng.uniform(-0.1, 0.1, (3000, 2)), 0.2 + rng.normal(0, 0.002, 3000)]
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.vstack([ground, shelf])))
    plane = _soil_plane(pc, ReconstructParams(), False, [])
    assert abs(plane.d / plane.c) < 0.003


def test_platform_ground_plane_does_not_depend_on_where_ransac_lands():
    """Rough ground (uniform +-2 mm bumps + 1 mm noise: flat-topped heights): one refit in the
    4 mm RANSAC band keeps a quarter of a start 2 mm off; the converged refit in a 2.5x band ends at the
    ground's middle from either side."""
    from phenorig.analysis.filters import Plane
    from phenorig.analysis.reconstruct.pipeline import _refit

    rng = np.random.default_rng(8)
    ground = np.c_[rng.uniform(-1, 1, (200000, 2)), rng.uniform(-0.002, 0.002, 200000) + rng.normal(0, 0.001, 200000)]
    once = [_refit(Plane(0.0, 0.0, 1.0, -dz), ground, 0.004) for dz in (0.002, -0.002)]
    conv = [_refit(Plane(0.0, 0.0, 1.0, -dz), ground, 0.004, converge=True) for dz in (0.002, -0.002)]
    assert abs(-once[0].d / once[0].c + once[1].d / once[1].c) > 0.0004  # one refit: 0.58 mm apart
    assert abs(-conv[0].d / conv[0].c + conv[1].d / conv[1].c) < 0.0002 and abs(conv[0].d / conv[0].c) < 0.0002


def test_rms_displacement_measures_the_points_not_the_centroid():
    rng = np.random.default_rng(0)
    pts = rng.normal(0, 0.03, (500, 3)) + [0.0, 0.0, 0.8]  # a seedling-sized cloud
    c = pts.mean(axis=0)
    turn = axis_rotation(c, np.array([0.0, 1.0, 0.0]), 6.0)  # 6 deg about its own centroid
    d = rms_displacement(np.eye(4), turn, pts)
    assert 0.003 < d < 0.008  # a few mm: inside the noise of a D435i / Kinect view
    assert rms_displacement(np.eye(4), np.eye(4), pts) == 0.0


def _seedling_views(n=12, noise=0.0015, seed=0):
    """n views of a sparse thin 'seedling' (two inclined strips + a stem) turning about the z axis."""
    return turning_views(n, seed, lengths=(0.07, 0.05), half_widths=(0.008, 0.006), strip_points=400, stem_points=200, noise=noise)


def test_edges_whose_prior_fits_confirm_the_prior():
    views, poses = _seedling_views()
    out, edges = register_views(views, poses, RegistrationParams(), closed=True)
    assert all(e.ok for e in edges)
    assert all(e.agrees for e in edges)
    for a, b in zip(out, poses, strict=True):
        assert np.allclose(a, b)


def test_a_wrong_prior_is_not_confirmed():
    views, poses = _seedling_views(seed=1)
    bumped = [p.copy() for p in poses]
    bumped[5][:3, 3] += [0.015, 0.0, 0.0]  # the pot was bumped 15 mm before view 5
    _, edges = register_views(views, bumped, RegistrationParams(), closed=True)
    touching = [e for e in edges if 5 in (e.source, e.target)]
    assert touching and not any(e.agrees for e in touching)


def test_when_most_edges_disagree_the_prior_is_kept():
    """ICP that disagrees with the prior on most edges is failing (a seedling), not every stop slipping:
    the graph is not run (it smeared a 3-leaf maize and doubled its projected leaf area)."""
    views, poses = _seedling_views(seed=2)
    jittered = [p.copy() for p in poses]
    for i, p in enumerate(jittered[1:], 1):
        p[:3, 3] += [0.0, 0.001 * (-1) ** i, 0.0]
    out, edges = register_views(views, jittered, RegistrationParams(agree_m=0.0), closed=True)
    ok = [e for e in edges if e.ok]
    assert ok and sum(not e.agrees for e in ok) > 0.25 * len(ok)
    for a, b in zip(out, jittered, strict=True):
        assert np.allclose(a, b)
