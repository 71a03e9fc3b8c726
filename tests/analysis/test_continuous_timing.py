"""Continuous-rotation timing and refinement (reconstruct/continuous.py ``fit_track``,
registration.py's lone-edge rule), on synthetic tracks and views: fast, no simulator.

The turntable's position samples are stamped when the controller's reply arrives; on a busy host
some arrive ~11 ms late (measured on a demo session: every ~13th sample 0.4 deg behind the line at
40 deg/s). Interpolating neighbours passes that into the frames; the robust local line fit must not.
"""

from __future__ import annotations

import numpy as np
import pytest

from phenorig.analysis.reconstruct import registration
from phenorig.analysis.reconstruct.axis import axis_rotation
from phenorig.analysis.reconstruct.continuous import ContinuousParams, fit_track, interpolate_angles
from phenorig.analysis.reconstruct.registration import RegistrationParams, register_views

from registration_scenes import fake_icp, turning_views  # tests/analysis/registration_scenes.py

SPEED = 40.0  # deg/s
POLL_NS = 50_000_000  # 20 Hz, the demo's turntable_poll_hz


def _track(seed=0, late_every=13, late_ns=11_000_000, jitter_ns=500_000, t_end_s=9.0):
    """(sample host times, angles) of a plate at SPEED: each angle read at the true time, stamped
    2 ms later (a constant round trip) plus jitter, every ``late_every``-th sample ``late_ns`` later."""
    rng = np.random.default_rng(seed)
    t_true = np.arange(0, int(t_end_s * 1e9), POLL_NS, dtype=np.int64)
    a = SPEED * t_true * 1e-9
    lat = 2_000_000 + np.abs(rng.normal(0, jitter_ns, len(t_true))).astype(np.int64)
    lat[::late_every] += late_ns
    return t_true + lat, a


def _frames(t0_s=0.5, t1_s=8.5, fps=6.0):
    t = np.arange(int(t0_s * 1e9), int(t1_s * 1e9), int(1e9 / fps), dtype=np.int64)
    return t, SPEED * t * 1e-9


def _relative_error(ang, true):
    err = (ang - ang[0]) - (true - true[0])
    return float(np.max(np.abs(err)))


def test_late_stamped_turntable_samples_do_not_move_the_views():
    tt, ta = _track()
    ft, truth = _frames()
    interp, spd = interpolate_angles(ft, tt, ta, max_gap_ns=1_000_000_000)
    assert _relative_error(interp, truth) > 0.2  # the late stamps reach the frames: ~0.4 deg

    fitted, fspd, rejected = fit_track(ft, tt, ta, interp, spd, ContinuousParams())
    assert _relative_error(fitted, truth) < 0.03
    assert np.allclose(fspd, SPEED, atol=0.1)
    assert rejected >= 0.8 * len(tt[(tt >= ft[0]) & (tt <= ft[-1])][::13])  # the late samples are found
    # the constant round trip is left in: every frame is the same ~0.08 deg behind (turns the cloud only)
    off = fitted - truth
    assert np.ptp(off) < 0.03 and off.mean() == pytest.approx(-SPEED * 2.4e-3, abs=0.04)
    # window 0: the neighbours interpolated as before
    same, _, n = fit_track(ft, tt, ta, interp, spd, ContinuousParams(track_window_s=0.0))
    assert n == 0 and np.array_equal(same, interp)


def test_spin_up_and_stop_outside_the_frames_do_not_bend_the_end_views():
    """The session spins the plate up before the first frame and stops it after the last: samples
    outside the frames' span are not fitted (a line through the ramp bent the last view 0.18 deg)."""
    t = np.arange(0, 10_000_000_000, POLL_NS, dtype=np.int64)
    ts = t * 1e-9
    # 0..1 s ramp up, constant 1..8.5 s, ramp down to a stop at 8.75 s
    v = np.clip(ts, 0, 1) * SPEED
    v = np.where(ts > 8.5, np.clip(SPEED * (1 - (ts - 8.5) / 0.25), 0, SPEED), v)
    a = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(ts))])
    ft = np.arange(1_000_000_000, 8_500_000_001, 166_666_667, dtype=np.int64)
    truth = np.interp(ft, t, a)
    interp, spd = interpolate_angles(ft, t, a, max_gap_ns=1_000_000_000)
    fitted, _, _ = fit_track(ft, t, a, interp, spd, ContinuousParams())
    assert np.max(np.abs(fitted - truth)) < 0.01


def test_frames_without_angle_stay_without_and_sparse_windows_interpolate():
    tt, ta = _track(late_every=10**9)
    # a 1.5 s gap in the polling: frames in it get no angle, before and after they do
    keep = (tt < 3_000_000_000) | (tt > 4_500_000_000)
    tt, ta = tt[keep], ta[keep]
    ft, truth = _frames()
    interp, spd = interpolate_angles(ft, tt, ta, max_gap_ns=1_000_000_000)
    fitted, _, _ = fit_track(ft, tt, ta, interp, spd, ContinuousParams())
    before, after = tt[tt < 3_000_000_000][-1], tt[tt > 4_500_000_000][0]
    gap = (ft > before) & (ft < after)
    assert gap.any() and np.all(np.isnan(fitted[gap])) and np.all(np.isfinite(fitted[~gap]))
    # too few samples in the window (a 2 Hz poll, 0.2 s window): the interpolation is kept
    slow = slice(None, None, 10)
    interp2, spd2 = interpolate_angles(ft, tt[slow], ta[slow], max_gap_ns=1_000_000_000)
    same, _, _ = fit_track(ft, tt[slow], ta[slow], interp2, spd2, ContinuousParams(track_window_s=0.2))
    assert np.array_equal(same, interp2, equal_nan=True)
    with pytest.raises(ValueError, match="track_window_s"):
        ContinuousParams(track_window_s=-1.0)


def test_a_lone_disagreeing_edge_on_a_closed_turn_keeps_the_prior(monkeypatch):
    """One edge over agree_m whose loop residual (its own deviation) is under the residual bound
    (a D435i continuous session: 8.04 mm vs the 8 mm bounds, here 10 mm vs a 20 mm bound): the
    graph used to turn it into a jump at that view spread over the turn."""
    views, truth = turning_views()
    off = axis_rotation(np.zeros(3), np.array([0.0, 0.0, 1.0]), 2.0)
    off[0, 3] += 0.010
    monkeypatch.setattr(registration, "colored_icp", fake_icp(truth, {(4, 5): off}))
    params = RegistrationParams(max_loop_residual_m=0.02)
    poses, edges = register_views(views, truth, params, closed=True)
    by_pair = {(e.source, e.target): e for e in edges}
    e = by_pair[(4, 5)]
    assert e.ok and not e.agrees and e.deviation_m > params.agree_m
    assert sum(not x.agrees for x in edges) == 1
    assert registration.loop_residual(edges, truth, np.asarray(views[0].points)) < params.max_loop_residual_m
    assert "only edge" in e.reason
    for a, b in zip(poses, truth, strict=True):
        assert np.allclose(a, b)
    # an open sequence (a platform) has no loop to check: the edge still reaches the graph
    open_poses, _ = register_views(views, truth, params, closed=False)
    assert max(registration.rms_displacement(truth[i], open_poses[i], np.asarray(views[6].points)) for i in range(12)) > 0.001
