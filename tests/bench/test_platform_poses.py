"""The pose benchmark's relative error measures what blurs a fused row: a rigid offset of the
whole track costs nothing, a pose wrong in one frame costs its displacement of the ground."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np

_bench = Path(__file__).resolve().parents[2] / "bench"
sys.path.insert(0, str(_bench))  # platform_poses imports accuracy from its own directory
_spec = importlib.util.spec_from_file_location("bench_platform_poses", _bench / "platform_poses.py")
platform_poses = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(platform_poses)


def _track(n: int) -> np.ndarray:
    """Cameras looking straight down from 1.1 m, 1 cm apart along x."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, :3, :3] = np.diag([1.0, -1.0, -1.0])
    poses[:, 0, 3] = 0.01 * np.arange(n)
    poses[:, 2, 3] = 1.1
    return poses


def test_a_rigid_offset_of_the_whole_track_is_no_error():
    true = _track(60)
    shift = np.eye(4)
    shift[:3, 3] = [0.3, -0.2, 0.05]
    est = {k: shift @ p for k, p in enumerate(true)}
    assert np.allclose(platform_poses.relative_errors(est, true, 20, 1.1), 0.0, atol=1e-12)


def test_one_frame_off_by_3_mm_shows_in_the_pairs_it_is_part_of():
    true = _track(60)
    est = {k: p.copy() for k, p in enumerate(true)}
    est[30][1, 3] += 0.003  # frame 30 placed 3 mm off sideways
    e = platform_poses.relative_errors(est, true, 20, 1.1)
    assert len(e) == 40
    assert np.isclose(e[10], 0.003) and np.isclose(e[30], 0.003)  # pairs (10, 30) and (30, 50)
    assert np.count_nonzero(e > 1e-9) == 2
    # a frame with no pose (a gap) drops its pairs instead of counting as error
    del est[30]
    assert len(platform_poses.relative_errors(est, true, 20, 1.1)) == 38
