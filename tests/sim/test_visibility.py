"""sim.visibility: the share of each blade a camera could see (the bench's occlusion ceiling)."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from phenorig.drivers.camera import Intrinsics
from phenorig.sim.errors import SpecError
from phenorig.sim.plants import build_plant, plant_rng
from phenorig.sim.rigs import look_pose
from phenorig.sim.spec import PlantSpec, parse_spec
from phenorig.sim.visibility import VisibilityParams, blade_samples, row_visibility, visibility

INTR = Intrinsics(width=640, height=480, fx=390.0, fy=390.0, ppx=320.0, ppy=240.0)
DOWN = look_pose(np.array([0.0, 0.0, 1.0]), 0.0, np.pi / 2)  # 1 m above the plant, looking straight down


def _raycasting(*meshes: tuple[np.ndarray, np.ndarray]) -> o3d.t.geometry.RaycastingScene:
    s = o3d.t.geometry.RaycastingScene()
    for v, t in meshes:
        s.add_triangles(o3d.core.Tensor(v.astype(np.float32)), o3d.core.Tensor(t.astype(np.uint32)))
    return s


def _square(half: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


@pytest.fixture(scope="module")
def plant():
    return build_plant(PlantSpec(id="V", leaves=4), plant_rng(5, 0))


def test_blade_samples_are_area_uniform(plant):
    pts, idx, areas = blade_samples(plant, 40.0, np.random.default_rng(0))
    counts = np.array([(idx == lf.leaf_index).sum() for lf in plant.leaves])
    np.testing.assert_allclose(counts, np.round(areas * 1e4 * 40.0), atol=1)
    assert pts.shape == (len(idx), 3)


def test_open_view_sees_most_and_an_occluder_hides_all(plant):
    """From straight above nothing but the plant itself hides a blade; a board between camera and
    plant hides every sample, and a camera looking away sees none."""
    eye = np.eye(4)
    alone = visibility([plant], [eye], _raycasting((plant.vertices, plant.triangles)), DOWN[None], INTR, (0.1, 5.0))[0]
    frac = alone.seen_leaf_area_m2 / alone.total_leaf_area_m2
    assert 0.6 < frac <= 1.0
    assert all(0.0 <= lf.seen_fraction <= 1.0 for lf in alone.leaves)
    board = _raycasting((plant.vertices, plant.triangles), _square(0.5, 0.6))
    hidden = visibility([plant], [eye], board, DOWN[None], INTR, (0.1, 5.0))[0]
    assert hidden.seen_leaf_area_m2 == 0.0
    up = look_pose(np.array([0.0, 0.0, 1.0]), 0.0, -np.pi / 2)
    away = visibility([plant], [eye], _raycasting((plant.vertices, plant.triangles)), up[None], INTR, (0.1, 5.0))[0]
    assert away.seen_leaf_area_m2 == 0.0
    far = visibility([plant], [eye], _raycasting((plant.vertices, plant.triangles)), DOWN[None], INTR, (0.1, 0.5))[0]
    assert far.seen_leaf_area_m2 == 0.0  # the plant lies beyond the working range


def test_more_views_never_see_less(plant):
    rc = _raycasting((plant.vertices, plant.triangles))
    side = look_pose(np.array([-0.8, 0.0, 0.4]), 0.0, np.radians(25))
    one = visibility([plant], [np.eye(4)], rc, DOWN[None], INTR, (0.1, 5.0))[0]
    two = visibility([plant], [np.eye(4)], rc, np.stack([DOWN, side]), INTR, (0.1, 5.0))[0]
    for a, b in zip(one.leaves, two.leaves, strict=True):
        assert b.seen_fraction >= a.seen_fraction


def test_row_visibility_of_a_short_row():
    spec = parse_spec({"rig": {"kind": "row", "sensor": "kinect_v2", "seed": 3, "height_m": 0.94, "tilt_deg": 45.0,
                               "distance_m": 0.6, "passes": 2},
                       "plants": [{"id": f"P{k}", "leaves": 3 + k} for k in range(3)]})
    vis = row_visibility(spec, VisibilityParams(samples_per_cm2=10.0, frame_step=6))
    assert [v.plant_id for v in vis] == ["P0", "P1", "P2"]
    assert [len(v.leaves) for v in vis] == [3, 4, 5]
    # seen from both sides at 45 deg, the seedlings' blades are nearly all in view
    assert all(v.seen_leaf_area_m2 / v.total_leaf_area_m2 > 0.8 for v in vis)
    d = vis[0].to_dict()
    assert d["plant_id"] == "P0" and len(d["leaves"]) == 3


def test_row_visibility_needs_a_row_spec():
    spec = parse_spec({"rig": {"kind": "turntable", "sensor": "d435i"}, "plants": [{"id": "T", "leaves": 3}]})
    with pytest.raises(SpecError, match="row rig"):
        row_visibility(spec)


def _frame(plant, pose):
    """One depth frame of the plant alone with the sim's per-pixel truth (label, plant index)."""
    from phenorig.sim.render import cast
    from phenorig.sim.scene import _Builder
    from phenorig.sim.sensors.base import pixel_truth

    b = _Builder()
    b.add_plant(plant, np.eye(4), 0)
    scene = b.scene()
    hits = cast(scene, INTR, pose)
    label, plant_idx = pixel_truth(scene, hits.prim)
    return np.where(np.isfinite(hits.depth), hits.depth, 0.0), label, plant_idx


def test_recorded_follows_the_valid_labelled_pixels(plant):
    from phenorig.sim.visibility import recorded

    depth, label, plant_idx = _frame(plant, DOWN)
    full = recorded([(0, depth, label, plant_idx)], [plant], [np.eye(4)], DOWN[None], INTR)[0]
    seen = visibility([plant], [np.eye(4)], _raycasting((plant.vertices, plant.triangles)), DOWN[None], INTR, (0.1, 5.0))[0]
    for (r, _, _), lf in zip(full, seen.leaves, strict=True):
        assert r <= lf.seen_fraction + 0.05  # a pixel records what its centre ray hits, never more
        assert r > 0.5 * lf.seen_fraction
    blank = recorded([(0, np.zeros_like(depth), label, plant_idx)], [plant], [np.eye(4)], DOWN[None], INTR)[0]
    assert [r for r, _, _ in blank] == [0.0] * len(full)
    assert [px for _, _, px in blank] == [0] * len(full)  # no valid depth: no pixel recorded it
    other = recorded([(0, depth, label, plant_idx + 1)], [plant], [np.eye(4)], DOWN[None], INTR)[0]
    assert [r for r, _, _ in other] == [0.0] * len(full)  # the pixels are another plant's
    assert [px for _, _, px in other] == [0] * len(full)
    twice = recorded([(0, depth, label, plant_idx), (0, depth, label, plant_idx)], [plant], [np.eye(4)], DOWN[None], INTR)[0]
    assert [n for _, n, _ in twice] == [2.0 * n for _, n, _ in full]  # each frame that records a sample counts
    # the pixels: exactly the frame's valid ones labelled with each leaf, summed over the frames
    for (_, _, px), (_, _, px2), lf in zip(full, twice, plant.leaves, strict=True):
        assert px == int(((depth > 0) & (label == lf.leaf_index + 1) & (plant_idx == 0)).sum()) > 0
        assert px2 == 2 * px


def test_points_outside_the_field_of_view_do_not_fold_into_the_image():
    """A Brown k2 < 0 polynomial turns negative past the image (1 - 0.05 r^4 < 0 for r > 2.1):
    projected as is, a point at 2.2 x the focal length off-axis lands inside the image; it and a
    grazing point (which overflowed the pixel cast) are outside, a point in view stays in."""
    import warnings

    from phenorig.sim.visibility import _pixels

    intr = Intrinsics(width=640, height=480, fx=390.0, fy=390.0, ppx=320.0, ppy=240.0,
                      model="brown_conrady", coeffs=(0.0, -0.05, 0.0, 0.0, 0.0))
    pc = np.array([[2.21, 0.0, 1.0], [1e6, 1e6, 0.002], [0.2, 0.1, 1.0]])
    import cv2

    folded, _ = cv2.projectPoints(pc[:1].reshape(-1, 1, 3), np.zeros(3), np.zeros(3), np.array(intr.matrix, float), np.array(intr.coeffs))
    assert 0 <= folded.ravel()[0] < intr.width  # the polynomial alone puts it in the image
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        u, v, inside = _pixels(pc, intr)
    assert inside.tolist() == [False, False, True]
    assert u[2] == pytest.approx(320 + 390 * 0.2 * (1 - 0.05 * 0.05**2), abs=1)
