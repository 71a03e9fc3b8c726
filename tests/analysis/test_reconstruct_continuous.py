"""Continuous-rotation turntable sessions end to end (ISSUE 7): the simulator's ``turntable-continuous``
store and a store laid out as the daemon's continuous session writes it (daemon/session.py: no
per-frame angle on the camera, a ``turntable`` stream polled at 10 Hz, frames stamped on arrival with
a device->host ``clock_fit``) reconstruct, and the fused cloud lies on the truth mesh; the bad inputs
(no turntable stream, angles not covering the frames) raise typed errors saying which and what to do.

Small on purpose: 640x480, 4 fps at 40 deg/s = 36 frames per turn, 12 views.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from phenorig.analysis.errors import TooFewViewsError, TurntableStreamError
from phenorig.analysis.reconstruct import ReconstructParams, reconstruct_session
from phenorig.analysis.reconstruct.continuous import (
    ContinuousParams,
    FrameAngles,
    interpolate_angles,
    select_views,
)
from phenorig.analysis.store_io import open_session
from phenorig.cli import main
from phenorig.store import SessionReader, SessionWriter
from phenorig.store.clockfit import fitted_host_times

SPEED = 40.0  # deg/s
FPS = 4
VIEWS = 12
#: fused plant vs the noise-free mesh, 640x480 D435i, 12 views (measured 1.34 mm / p90 3.5 mm on the
#: simulator's store, ChArUco axis; 1.56 / 4.0 mm on the daemon layout, axis from the data; the
#: issue's 2 mm target is for 1280x720 and 36 views, bench/reconstruct.py --kind turntable-continuous)
MEDIAN_BOUND_MM = 2.0
P90_BOUND_MM = 6.0


def _spec():
    from phenorig.sim.spec import parse_spec

    return parse_spec({"rig": {"kind": "turntable-continuous", "sensor": "d435i", "resolution": [640, 480], "fps": FPS,
                               "rotation_deg_s": SPEED, "imu": False},
                       "plants": [{"id": "P1", "species": "maize", "leaves": 6}]})


@pytest.fixture(scope="module")
def sim_store(tmp_path_factory):
    from phenorig.sim.writers import write_session_store

    out = tmp_path_factory.mktemp("cont")
    return write_session_store(_spec(), out / "sim")[0]


def _truth_score(store, result, frame_index_of_pose0):
    """Median / p90 distance (mm) from the plant points to the simulator's plant mesh, mapped into
    the truth frame through the first used view's true camera pose (sim_truth, scoring only)."""
    from phenorig.sim.scoring import analysis_to_sim, score, truth_scene

    T = analysis_to_sim(store, frame_index_of_pose0, result.view_poses[0])
    s = score(np.asarray(result.cloud.points), T, truth_scene(store.parent))
    return s["median_mm"], s["p90_mm"], s["points"]


PARAMS = ReconstructParams(continuous=ContinuousParams(views=VIEWS))


def _check_fusion(store, result, source):
    rep = result.report
    assert rep["rig"] == "turntable" and rep["kind"] == "continuous"
    assert rep["continuous"]["angle_source"] == source
    assert len(rep["views_used"]) >= VIEWS - 1, rep["views_rejected"]
    fi = rep["views"][rep["views_used"][0]]["frame_index"]
    med, p90, n = _truth_score(store, result, fi)
    assert n > 5000
    assert med <= MEDIAN_BOUND_MM and p90 <= P90_BOUND_MM, (med, p90)
    return med


def test_simulated_continuous_session_fuses_onto_the_truth_mesh(sim_store):
    sess = open_session(sim_store, continuous=ContinuousParams(views=VIEWS))
    assert sess.kind == "continuous" and len(sess) == VIEWS
    # evenly spaced by angle: one view per 30 deg, each within half a frame step of its target
    rel = sess.angles_deg - sess.angles_deg[0]
    assert np.max(np.abs(rel - np.arange(VIEWS) * 360.0 / VIEWS)) <= 0.5 * SPEED / FPS + 0.1
    result = reconstruct_session(sim_store, PARAMS)
    _check_fusion(sim_store, result, "camera")


def test_continuous_turntable_session_is_analysed_as_one_plant(sim_store, tmp_path):
    """A continuous session on a turning turntable holds one plant (the session's plant_id), not a
    row to be split into plants."""
    from phenorig.analysis.session import analyze_session

    res = analyze_session(sim_store, tmp_path / "out")
    assert [p.plant_id for p in res.plants] == ["P1"], res.status
    assert res.plants[0].leaf_count >= 4 and res.plants[0].height_m > 0.1


def _daemon_like(sim_store, path, *, turntable=True, tt_window=None, plan_speed=SPEED, still=False, images=True, seed=1):
    """Re-record the simulated frames the way the daemon's continuous session stores them
    (``images=False``: blank frames, for the cases that fail before any frame is read)."""
    from phenorig.daemon.timebase import ClockFit

    rng = np.random.default_rng(seed)
    src = SessionReader(sim_store)
    cam = src.stream("cameras/d435i")
    st = cam.attrs["sim_truth"]
    t_true = cam["t_host_ns"][:]
    true_deg = np.asarray(st["true_angle_deg"])
    n = len(t_true)
    # arrival on the host: USB transfer + queueing, 25 ms + up to 30 ms of jitter
    t_arrive = t_true + 25_000_000 + rng.integers(0, 30_000_000, n)
    t_dev = cam["t_device_ns"][:]
    fit = ClockFit()
    for td, th in zip(t_dev, t_arrive, strict=True):
        fit.add(int(td), int(th))
    blank_c = np.zeros(cam.fields["color"][1], np.uint8)
    blank_d = np.zeros(cam.fields["depth"][1], np.uint16)
    config = {"session_plan": {"kind": "continuous", "speed_deg_s": plan_speed, "turntable_poll_hz": 10.0},
              "devices": {"turntable": "fake+zaber://", "d435i": "fake+realsense://"}}
    with SessionWriter(path, kind="continuous", metadata={"plant_id": "P1"}, config=config) as w:
        c = w.add_camera("d435i", color_shape=cam.fields["color"][1], depth_shape=cam.fields["depth"][1],
                         calibration=cam.attrs["calibration"], info=cam.attrs.get("info") or {}, color_codec="lossless",
                         attrs={"url": "fake+realsense://"})
        if turntable:
            tt = w.add_stream("turntable", {"angle_deg": ("f8", ()), "commanded_deg": ("f8", ()), "busy": ("bool", ()),
                                            "stop_index": ("i4", ())}, attrs={"url": "fake+zaber://", "device": "turntable"})
            t_poll = np.arange(t_true[0] - 300_000_000, t_true[-1] + 2_000_000_000, 100_000_000)
            if tt_window is not None:
                t_poll = t_poll[(t_poll >= t_true[0] + tt_window[0] * 1e9) & (t_poll <= t_true[0] + tt_window[1] * 1e9)]
            ang = np.interp(t_poll, t_true, true_deg) % 360.0 if not still else np.full(len(t_poll), 12.5)  # 0..360 as reported
            tt.extend(t_host_ns=t_poll + 2_000_000, angle_deg=ang, commanded_deg=np.full(len(t_poll), np.nan),
                      busy=np.ones(len(t_poll), bool), stop_index=np.full(len(t_poll), -1, np.int32))
        for i in range(n):
            color, depth = (cam["color"][i], cam["depth"][i]) if images else (blank_c, blank_d)
            c.append(t_host_ns=int(t_arrive[i]), t_device_ns=int(t_dev[i]), frame_number=i + 1, color=color, depth=depth)
        c.set_attrs(clock_fit=fit.to_dict())
    return t_true, true_deg


def test_daemon_layout_continuous_store_uses_the_turntable_stream_and_clock_fit(sim_store, tmp_path):
    path = tmp_path / "daemon.zarr"
    t_true, true_deg = _daemon_like(sim_store, path)
    cp = ContinuousParams(views=VIEWS)
    sess = open_session(path, continuous=cp)
    info = sess.info["continuous"]
    assert info["angle_source"] == "turntable" and info["time_source"] == "clock_fit"
    assert info["frames_without_angle"] == 0 and len(sess) == VIEWS
    # the fit removes the arrival jitter (30 ms = 1.2 deg at 40 deg/s): what is left of the angle
    # error is a constant (the latency: turns the whole cloud, costs nothing) and the fit's slow drift
    def jitter(sess):
        err = sess.angles_deg - true_deg[sess.selected]
        t = sess.frame_t_ns[sess.selected].astype(float)
        return float(np.std(err - np.polyval(np.polyfit(t - t[0], err, 1), t - t[0])))

    raw = open_session(path, continuous=dataclasses.replace(cp, use_clock_fit=False))
    assert raw.info["continuous"]["time_source"] == "t_host_ns"
    assert jitter(sess) < 0.05 < 0.2 < jitter(raw), (jitter(sess), jitter(raw))
    result = reconstruct_session(path, PARAMS)
    # scoring maps through the sim's camera poses of the same frame indices
    rep = result.report
    fi = rep["views"][rep["views_used"][0]]["frame_index"]
    assert rep["continuous"]["angle_source"] == "turntable"
    med, p90, _ = _truth_score(sim_store, result, fi)  # same frames, so the sim's poses score it
    assert med <= MEDIAN_BOUND_MM and p90 <= P90_BOUND_MM, (med, p90)


def test_continuous_bad_input_is_a_typed_error_saying_what_to_do(sim_store, tmp_path, capsys):
    no_tt = tmp_path / "no_tt.zarr"
    _daemon_like(sim_store, no_tt, turntable=False, images=False)
    with pytest.raises(TurntableStreamError, match="without a turntable stream.*record it with the turntable"):
        open_session(no_tt)
    rc = main(["reconstruct", str(no_tt), "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc != 0 and "error:" in err and "turntable stream" in err
    # the turntable was polled only after the recording: no frame has an angle
    late = tmp_path / "late.zarr"
    _daemon_like(sim_store, late, tt_window=(9.0, 30.0), images=False)
    with pytest.raises(TurntableStreamError, match="does not cover any of the 36 camera frames"):
        open_session(late)
    # polled for the first second only: 5 frames covered, 40 deg turned: 2 views, too few
    short = tmp_path / "short.zarr"
    _daemon_like(sim_store, short, tt_window=(-1.0, 1.15), images=False)
    sess = open_session(short, continuous=ContinuousParams(views=VIEWS))
    assert sess.info["continuous"]["frames_without_angle"] == 36 - 5 and len(sess) == 2
    with pytest.raises(TooFewViewsError, match=r"turned \d+\.\d deg over the 5 frames.*31 of 36 outside"):
        reconstruct_session(short, PARAMS)
    # a continuous session whose turntable stood still (a platform run that polled it) is not a turntable session
    still = tmp_path / "still.zarr"
    _daemon_like(sim_store, still, plan_speed=0.0, still=True, images=False)
    assert open_session(still).angles_deg is None


def test_clock_fit_mapping_with_a_wrap_and_a_jump():
    """``fitted_host_times`` follows daemon/timebase.py ClockFit.to_dict (wraps, segments)."""
    from phenorig.daemon.timebase import ClockFit

    rng = np.random.default_rng(0)
    period = 2**32 * 1_000  # a 32-bit microsecond counter
    t_host_true = 10**12 + np.arange(400) * 33_333_333
    dev = (t_host_true - 10**12 + period - 2_000_000_000) % period  # wraps after ~2 s
    dev = dev.astype(np.int64)
    dev[300:] += 5_000_000_000  # a device clock jump (reset)
    arrive = t_host_true + 20_000_000 + rng.integers(0, 15_000_000, 400)
    fit = ClockFit()
    unwrapped = np.array([fit.add(int(d), int(h)) for d, h in zip(dev, arrive, strict=True)])
    fd = fit.to_dict()
    assert fd["wraps"] and fd["jumps"] == 1
    host = fitted_host_times(arrive, dev, fd)
    assert host is not None
    # the same mapping as the daemon's own ClockFit.device_to_host, sample by sample (1 ns rounding)
    expect = np.array([fit.device_to_host(int(u), i) for i, u in enumerate(unwrapped)])
    assert np.max(np.abs(host[5:] - expect[5:])) <= 2
    resid = host - t_host_true
    assert np.ptp(resid[5:295]) < 3_000_000 and np.ptp(resid[305:]) < 3_000_000  # 15 ms arrival jitter gone
    assert fitted_host_times(arrive, dev + 10**13, fd) is None  # a fit of another clock is ignored


def test_interpolation_gaps_and_selection_by_angle():
    t = np.array([0, 1, 2, 5, 6], np.int64) * 10**8  # a 0.3 s gap between 2 and 5
    a = np.array([0.0, 1.0, 2.0, 5.0, 6.0])
    ft = np.array([-1, 0, 15, 30, 55, 61], np.int64) * 10**7
    ang, spd = interpolate_angles(ft, t, a, max_gap_ns=200_000_000)
    assert np.isnan(ang[0]) and ang[1] == 0.0 and ang[2] == pytest.approx(1.5) and np.isnan(ang[3])
    assert ang[4] == pytest.approx(5.5) and np.isnan(ang[5]) and spd[2] == pytest.approx(10.0)
    # selection: 3 views per turn from a 1.5-turn recording at 7 deg per frame, reversing direction
    n = 80
    angles = -7.0 * np.arange(n) + 3.0
    fa = FrameAngles(np.arange(n, dtype=np.int64) * 10**8, angles, np.full(n, -70.0), "camera", "t_host_ns")
    sel = select_views(fa, ContinuousParams(views=3))
    assert list(sel) == [0, 17, 34]  # 0, -119, -238 deg: nearest frames on the first turn
    assert len(select_views(fa, ContinuousParams(views=3, max_speed_deg_s=50.0))) == 0


def test_the_config_says_turntable_or_platform():
    from phenorig.analysis.reconstruct.continuous import expects_turntable

    daemon = {"session": {"kind": "turntable"}, "devices": {"turntable": "zaber:///dev/ttyUSB0", "d435i": "realsense://"}}
    assert expects_turntable({**daemon, "session_plan": {"kind": "continuous", "speed_deg_s": 10.0}}) is True
    # a row pass: speed 0 (and the config's default session kind "turntable" says nothing)
    assert expects_turntable({**daemon, "session_plan": {"kind": "continuous", "speed_deg_s": 0.0}}) is False
    assert expects_turntable({"session_plan": {"kind": "continuous", "speed_deg_s": 10.0}, "devices": {}}) is False
    assert expects_turntable({"sim": {"rig": {"kind": "turntable-continuous"}}}) is True
    assert expects_turntable({"sim": {"rig": {"kind": "row"}}, **daemon}) is False
    assert expects_turntable({"session": {"kind": "turntable"}}) is None
