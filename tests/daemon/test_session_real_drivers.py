"""Sessions through the real drivers only: RealSense playback unplugged mid-session, garbage on the VN-100 line."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from phenorig.daemon.config import from_dict
from phenorig.daemon.session import Session, SessionRequest
from phenorig.daemon.supervisor import Rig
from phenorig.store import SessionReader, check_store

SUP = {"backoff_initial_s": 0.05, "backoff_max_s": 0.3, "stuck_timeout_s": 3.0, "read_timeout_s": 0.2, "silence_s": 1.0}


def _cfg(tmp_path, devices):
    return from_dict(
        {
            "daemon": {"data_root": str(tmp_path / "data"), "min_free_gb": 0.0},
            "turntable": {"settle_s": 0.0, "capture_timeout_s": 15.0},
            "supervisor": SUP,
            "recorder": {"flush_interval_s": 0.3},
            "devices": devices,
        }
    )


def test_realsense_unplug_mid_turntable_session_reconnects_and_records_the_gap(tmp_path, recording):
    cfg = _cfg(tmp_path, {"tt": "fake+zaber://?max_speed=720&max_accel=2880", "cam": f"realsense+file://{recording}?real_time=0"})
    rig = Rig(dict(cfg.devices), config=cfg.supervisor).start()
    unplugged = []

    def progress(p):
        if p.get("captured") == 2 and not unplugged:  # after two stops: pull the cable
            reader = rig.readers["cam"]
            # between two driver calls (librealsense can deadlock unloading a device mid-wait;
            # a real unplug arrives on librealsense's own thread)
            with reader._lock:
                reader.device.context.unload_device(str(recording))
            unplugged.append(True)

    try:
        assert rig.wait_ready(15), rig.status()
        req = SessionRequest(kind="turntable", plant_id="U1", campaign="c", stops=5, step_deg=15.0)
        res = Session(rig, cfg, req, on_progress=progress).run()
    finally:
        rig.close()
    assert unplugged and res.status == "complete", res.reason
    r = SessionReader(res.path)
    kinds = [e["kind"] for e in r.events()]
    assert "disconnect" in kinds and "reconnect" in kinds
    cam = r.stream("cameras/cam")
    assert list(cam["stop_index"][:]) == [0, 1, 2, 3, 4]  # every stop captured despite the unplug
    assert list(cam["missing"][:]) == [0] * 5  # the recording delivered colour and depth in every frameset
    numbers = cam["frame_number"][:]
    assert np.all(np.diff(numbers) > 0)  # the resumed recording does not repeat frames
    assert cam.attrs["device_counters"]["reconnects"] == 1


def test_garbage_on_the_imu_line_is_counted_and_the_session_goes_on(tmp_path):
    cfg = _cfg(tmp_path, {"imu": "fake+vectornav://?garbage=30&fake_rate=100"})
    rig = Rig(dict(cfg.devices), config=cfg.supervisor).start()
    try:
        assert rig.wait_ready(15), rig.status()
        res = Session(rig, cfg, SessionRequest(kind="continuous", plant_id="G1", campaign="c", duration_s=1.5, speed_deg_s=0)).run()
        state = rig.readers["imu"].state
    finally:
        rig.close()
    assert res.status == "complete"
    r = SessionReader(res.path)
    imu = r.stream("imu/vn100" if "imu/vn100" in r.streams else "imu/imu")
    assert len(imu) > 80  # ~100 Hz for 1.5 s: garbage between lines costs no valid record
    counters = imu.attrs["device_counters"]
    assert counters.get("bytes_skipped", 0) + counters.get("checksum_errors", 0) + counters.get("parse_errors", 0) > 0
    assert state == "degraded"
    assert np.all(np.diff(imu["t_host_ns"][:]) >= 0)
    assert check_store(res.path).ok


REALDATA = Path(__file__).parents[3] / "shared" / "realdata" / "vn100_ymr_log.bin"


@pytest.mark.skipif(not REALDATA.exists(), reason="../shared/realdata/vn100_ymr_log.bin is not present")
def test_continuous_session_on_a_real_vn100_capture_ends_with_the_replay(tmp_path):
    cfg = _cfg(tmp_path, {"vn100": f"replay+vectornav://{REALDATA}"})
    rig = Rig(dict(cfg.devices), config=cfg.supervisor).start()
    try:
        assert rig.wait_ready(15), rig.status()
        time.sleep(0.5)  # idle: a replay is not consumed while no session records
        res = Session(rig, cfg, SessionRequest(kind="continuous", plant_id="V1", campaign="c", duration_s=0, speed_deg_s=0)).run()
    finally:
        rig.close()
    assert res.status == "complete"
    r = SessionReader(res.path)
    imu = r.stream("imu/vn100")
    assert len(imu) == 975  # every $VNYMR line of the capture (README: 975, all checksums valid)
    assert sum(imu.dropped.values()) == 0
    assert "recording_end" in [e["kind"] for e in r.events()]
