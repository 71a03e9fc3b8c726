"""Free-space consistency (reconstruct/freespace.py): a dropped point goes back into the cloud only
when no frame looked through it, and only with neighbours."""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.deproject import StreamIntrinsics
from phenorig.analysis.reconstruct.freespace import DepthBuffers, FreeSpaceParams, restore_unseen_through

INTR = StreamIntrinsics(width=100, height=100, fx=100.0, fy=100.0, ppx=50.0, ppy=50.0)


def _plane(z: float, half: float = 0.4, step: float = 0.002) -> np.ndarray:
    """A wall of points at depth ``z`` filling the camera's view (camera frame)."""
    g = np.arange(-half, half, step)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)


def _patch(centre, n: int = 12, spread: float = 0.002, seed: int = 0) -> np.ndarray:
    return np.asarray(centre) + np.random.default_rng(seed).uniform(-spread, spread, (n, 3))


def test_votes_tell_seen_through_from_seen_and_hidden():
    # one camera at the origin looking down +z at a wall 1 m away
    buf = DepthBuffers([_plane(1.0)], INTR, cell_px=1.0)
    pts = np.array([[0.0, 0.0, 0.5],    # in front of the wall: the camera saw the wall through it
                    [0.0, 0.0, 1.5],    # behind the wall: hidden
                    [0.01, 0.0, 1.0],   # on the wall: seen
                    [5.0, 0.0, 1.0]])   # outside the image: no vote
    through, seen = buf.votes(pts, [np.eye(4)], FreeSpaceParams())
    assert through.tolist() == [1, 0, 0, 0]
    assert seen.tolist() == [0, 0, 1, 0]


def test_the_depth_tolerance_scales_with_range():
    buf = DepthBuffers([_plane(1.0)], INTR, cell_px=1.0)
    near_wall = np.array([[0.0, 0.0, 0.985]])  # 15 mm in front: within 2 % of 1 m
    assert buf.votes(near_wall, [np.eye(4)], FreeSpaceParams())[0].tolist() == [0]
    assert buf.votes(near_wall, [np.eye(4)], FreeSpaceParams(tolerance_rel=0.005, tolerance_m=0.005))[0].tolist() == [1]


def _screen(z: float, u: float, v: float, half_px: float = 4.0) -> np.ndarray:
    """Camera-frame points at depth ``z`` covering pixels within ``half_px`` of (u, v)."""
    g = np.linspace(-half_px, half_px, 33)
    uu, vv = np.meshgrid(u + g, v + g)
    x = (uu.ravel() - INTR.ppx) / INTR.fx * z
    y = (vv.ravel() - INTR.ppy) / INTR.fy * z
    return np.stack([x, y, np.full(x.size, z)], axis=1)


def test_a_patch_hidden_from_the_other_frame_goes_back_and_noise_it_saw_through_does_not():
    # frame A (the world frame) recorded both patches in front of its wall; frame B, 0.3 m to the
    # side, saw a screen in front of the hidden patch and a wall behind the noise patch
    hidden = _patch([0.0, 0.0, 1.2])
    noise = _patch([0.2, 0.0, 0.6], seed=1)
    cam_a = np.vstack([_plane(1.5), hidden, noise])
    T_b = np.eye(4)
    T_b[0, 3] = -0.3  # world -> camera B: B sits at x = +0.3
    u_h, u_n = 50 + 100 * (-0.3 / 1.2), 50 + 100 * (-0.1 / 0.6)  # where B's rays to the patches fall
    cam_b = np.vstack([_screen(0.6, u_h, 50.0), _screen(1.0, u_n, 50.0)])
    buf = DepthBuffers([cam_a, cam_b], INTR, cell_px=1.0)
    through, _ = buf.votes(np.vstack([hidden, noise]), [np.eye(4), T_b], FreeSpaceParams())
    assert (through[: len(hidden)] == 0).all() and (through[len(hidden):] == 1).all()
    back = restore_unseen_through(np.zeros((0, 3)), np.vstack([hidden, noise]), buf, [np.eye(4), T_b], radius_m=0.005)
    assert back[: len(hidden)].all()
    assert not back[len(hidden):].any()
    # allowing one frame to have seen through a point puts the noise back too
    loose = restore_unseen_through(np.zeros((0, 3)), np.vstack([hidden, noise]), buf, [np.eye(4), T_b], radius_m=0.005,
                                   params=FreeSpaceParams(max_violations=1))
    assert loose.all()


def test_a_lone_point_needs_neighbours():
    buf = DepthBuffers([_plane(1.0)], INTR, cell_px=1.0)
    lone = np.array([[0.0, 0.0, 1.2]])  # behind the wall the frame saw: not seen through, but alone
    assert not restore_unseen_through(np.zeros((0, 3)), lone, buf, [np.eye(4)], radius_m=0.005).any()
    # next to four kept points it goes back
    kept = lone + np.array([[0.001, 0, 0], [-0.001, 0, 0], [0, 0.001, 0], [0, -0.001, 0]])
    assert restore_unseen_through(kept, lone, buf, [np.eye(4)], radius_m=0.005).all()


def test_nothing_dropped_nothing_restored():
    buf = DepthBuffers([_plane(1.0)], INTR, cell_px=1.0)
    assert restore_unseen_through(np.zeros((5, 3)), np.zeros((0, 3)), buf, [np.eye(4)], radius_m=0.005).shape == (0,)


def test_unknown_views_setting_is_refused_by_name():
    with pytest.raises(ValueError, match="top_down, all"):
        FreeSpaceParams(views="sideways")
