"""Sessions on a rig of a real Zaber driver (its pty fake) and far-end camera/IMU doubles, read back."""

from __future__ import annotations

import time

import numpy as np
import pytest

from phenorig.daemon.config import Config, from_dict
from phenorig.daemon.errors import DiskSpaceError, InvalidNameError, SessionError
from phenorig.daemon.session import Session, SessionRequest, store_path, validate_name
from phenorig.daemon.supervisor import Rig
from phenorig.store import SessionReader, check_store

SUP = {"backoff_initial_s": 0.05, "backoff_max_s": 0.3, "stuck_timeout_s": 2.0, "read_timeout_s": 0.1, "silence_s": 1.0}


def _config(tmp_path, devices, **sections) -> Config:
    base = {
        "daemon": {"data_root": str(tmp_path / "data"), "min_free_gb": 0.0},
        "turntable": {"settle_s": 0.0, "capture_timeout_s": 3.0},
        "supervisor": SUP,
        "recorder": {"flush_interval_s": 0.2},
        "devices": devices,
    }
    for k, v in sections.items():
        base.setdefault(k, {}).update(v)
    return from_dict(base)


def _rig(cfg, opener):
    rig = Rig(dict(cfg.devices), config=cfg.supervisor, opener=opener, kind_of=opener.kind_of).start()
    assert rig.wait_ready(10), rig.status()
    return rig


@pytest.mark.parametrize(
    "bad", ["", "a/b", "..", "a..b", ".hidden", "a\\b", "x" * 65, "sp ace"]
)
def test_names_are_validated(bad):
    with pytest.raises(InvalidNameError):
        validate_name("plant id", bad)


def test_store_path_layout(tmp_path):
    from datetime import UTC, datetime

    p = store_path(tmp_path, "camp-1", "A1", datetime(2026, 5, 1, 12, 0, 3, tzinfo=UTC))
    assert p == tmp_path / "camp-1" / "20260501T120003Z_A1.zarr"


def test_turntable_session_end_to_end(tmp_path, opener):
    opener.add("synth+cam://d435i", "camera")
    opener.add("synth+imu://vn", "imu")
    board = {"charuco_squares": [8, 6], "charuco_square_m": 0.05, "charuco_marker_m": 0.037, "charuco_dictionary": "DICT_4X4_50"}
    cfg = _config(tmp_path, {"tt": "fake+zaber://?max_speed=720&max_accel=2880&require_homing=1", "d435i": "synth+cam://d435i", "vn100": "synth+imu://vn"},
                  turntable=board)
    rig = _rig(cfg, opener)
    progress = []
    try:
        req = SessionRequest(kind="turntable", plant_id="A1", campaign="c1", genotype="B73", stops=6, step_deg=20.0, frames_per_stop=2)
        res = Session(rig, cfg, req, on_progress=progress.append).run()
    finally:
        rig.close()
    assert res.status == "complete", res.reason
    r = SessionReader(res.path)
    assert r.status == "complete" and r.kind == "turntable"
    assert r.metadata["plant_id"] == "A1" and r.metadata["genotype"] == "B73"
    assert r.config["session_plan"]["stops"] == 6 and r.config["devices"]["tt"].startswith("fake+zaber")
    # the plate's board is where the analysis looks for it (analysis/reconstruct/pipeline.py)
    assert r.config["charuco"] == {"squares_x": 8, "squares_y": 6, "square_length_m": 0.05, "marker_length_m": 0.037,
                                   "dictionary": "DICT_4X4_50"}
    cam = r.stream("cameras/d435i")
    assert len(cam) == 12
    assert np.array_equal(cam["stop_index"][:], np.repeat(np.arange(6), 2))
    assert np.allclose(cam["commanded_deg"][:], np.repeat(np.arange(6) * 20.0, 2))
    assert np.allclose(cam["angle_deg"][:], cam["commanded_deg"][:], atol=0.01)
    assert np.all(np.diff(cam["t_host_ns"][:]) > 0)
    assert cam["depth"][0].shape == (24, 32) and cam["color"][3].shape == (24, 32, 3)
    assert cam.attrs["calibration"]["depth_scale"] == 0.001
    assert cam.attrs["clock_fit"]["segments"]
    tt = r.stream("turntable")
    assert len(tt) >= 6 and set(np.unique(tt["stop_index"][:])) >= set(range(6))
    assert "imu/vn100" in r.streams and len(r.stream("imu/vn100")) > 10
    assert "cameras/d435i/accel" in r.streams
    kinds = [e["kind"] for e in r.events()]
    assert kinds[0] == "session_start" and "home" in kinds and kinds[-1] == "session_end"
    assert sum(r.stream(s).dropped.get("queue full", 0) for s in r.streams) == 0
    assert check_store(res.path).ok
    assert progress[-1]["status"] == "complete" and max(p.get("stop", 0) for p in progress) == 5


def test_continuous_session_by_frame_count(tmp_path, opener):
    opener.add("synth+cam://k", "camera")
    cfg = _config(tmp_path, {"tt": "fake+zaber://?max_speed=720&max_accel=2880", "kinect": "synth+cam://k"})
    rig = _rig(cfg, opener)
    try:
        res = Session(rig, cfg, SessionRequest(kind="continuous", plant_id="B2", campaign="c1", frames=20, speed_deg_s=30.0, duration_s=0)).run()
    finally:
        rig.close()
    assert res.status == "complete", res.reason
    r = SessionReader(res.path)
    assert r.kind == "continuous" and len(r.stream("cameras/kinect")) == 20
    angles = r.stream("turntable")["angle_deg"][:]
    assert len(angles) > 3 and angles[-1] > angles[0]  # it rotated while recording
    assert "stop_index" not in r.stream("cameras/kinect").fields


def test_camera_unplug_mid_session_is_an_event_and_the_session_goes_on(tmp_path, opener):
    plug = opener.add("synth+cam://u", "camera")
    cfg = _config(tmp_path, {"tt": "fake+zaber://?max_speed=720&max_accel=2880", "cam": "synth+cam://u"})
    rig = _rig(cfg, opener)
    try:
        s = Session(rig, cfg, SessionRequest(kind="continuous", plant_id="C3", campaign="c1", duration_s=2.5, speed_deg_s=0))

        def unplug():
            time.sleep(0.6)
            plug.plugged.clear()
            time.sleep(0.5)
            plug.plugged.set()

        import threading

        threading.Thread(target=unplug, daemon=True).start()
        res = s.run()
    finally:
        rig.close()
    assert res.status == "complete"
    r = SessionReader(res.path)
    ev = [e for e in r.events() if e["kind"] in ("disconnect", "reconnect")]
    assert [e["kind"] for e in ev] == ["disconnect", "reconnect"]
    t = r.stream("cameras/cam")["t_host_ns"][:]
    assert np.max(np.diff(t)) > 0.4e9  # the gap is in the data, and frames continue after it
    assert t[-1] - ev[1]["t_host_ns"] > 0.5e9


def test_turntable_stall_aborts_with_the_reason(tmp_path, opener):
    opener.add("synth+cam://s", "camera")
    cfg = _config(tmp_path, {"tt": "fake+zaber://?max_speed=720&max_accel=2880&stall_at_deg=100", "cam": "synth+cam://s"})
    rig = _rig(cfg, opener)
    try:
        res = Session(rig, cfg, SessionRequest(kind="turntable", plant_id="D4", campaign="c1", stops=6, step_deg=60.0)).run()
        tt = rig.turntable
        assert not tt.call("position").busy  # the turntable was stopped
    finally:
        rig.close()
    assert res.status == "interrupted" and "stall" in res.reason
    r = SessionReader(res.path)
    assert r.status == "interrupted" and "stall" in r.attrs["reason"]
    assert 1 <= len(r.stream("cameras/cam")) <= 2  # stops at 0 and 60 deg were recorded
    assert check_store(res.path).ok


def test_refuses_without_turntable_or_disk(tmp_path, opener):
    opener.add("synth+cam://x", "camera")
    cfg = _config(tmp_path, {"cam": "synth+cam://x"})
    rig = _rig(cfg, opener)
    try:
        with pytest.raises(SessionError, match="turntable"):
            Session(rig, cfg, SessionRequest(kind="turntable", plant_id="E5")).run()
        cfg2 = cfg.replace(daemon={"min_free_gb": 1.0})
        with pytest.raises(DiskSpaceError):
            Session(rig, cfg2, SessionRequest(kind="continuous", plant_id="E5"), usage=lambda p: 10**8).run()
    finally:
        rig.close()
    assert not (tmp_path / "data").exists() or not any((tmp_path / "data").rglob("*.zarr"))


def test_disk_falling_low_stops_cleanly(tmp_path, opener):
    opener.add("synth+cam://y", "camera")
    cfg = _config(tmp_path, {"cam": "synth+cam://y"}, daemon={"min_free_gb": 1.0, "disk_check_interval_s": 0.1})
    free = [10**10]
    rig = _rig(cfg, opener)
    try:
        s = Session(rig, cfg, SessionRequest(kind="continuous", plant_id="F6", duration_s=10), usage=lambda p: free[0])
        import threading

        threading.Timer(0.8, lambda: free.__setitem__(0, 10**6)).start()
        res = s.run()
    finally:
        rig.close()
    assert res.status == "interrupted" and "disk space low" in res.reason and res.elapsed_s < 5
    assert SessionReader(res.path).stream("cameras/cam").__len__() > 5
