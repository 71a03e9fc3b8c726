"""Device-format fixtures read back through the real libraries and the drivers' own parsers."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

FIX = Path(__file__).resolve().parents[2] / "fixtures" / "sim"


def _need(name: str) -> Path:
    p = FIX / name
    if not p.exists():
        pytest.skip(f"fixture {p} missing; run `make fixtures`")
    return p


def _play(path: Path, seconds: float = 20.0) -> tuple[dict[str, list], dict[str, object]]:
    """Every frame librealsense plays from ``path`` (sensor API, not real time)."""
    import pyrealsense2 as rs

    ctx = rs.context()
    dev = ctx.load_device(str(path))
    dev.set_real_time(False)
    got: dict[str, list] = {}
    intr: dict[str, object] = {}

    def on_frame(f: rs.frame) -> None:
        name = f.profile.stream_type().name
        got.setdefault(name, []).append((f.frame_number, f.timestamp))
        if f.is_video_frame():
            intr[name] = f.profile.as_video_stream_profile().get_intrinsics()

    sensors = dev.query_sensors()
    units = None
    dev.pause()
    for s in sensors:
        if s.supports(rs.option.depth_units):
            units = s.get_option(rs.option.depth_units)
        s.open(s.get_stream_profiles())
        s.start(on_frame)
    dev.resume()
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and dev.current_status() != rs.playback_status.stopped:
        time.sleep(0.02)
    time.sleep(0.1)
    for s in sensors:
        s.stop()
        s.close()
    ctx.unload_device(str(path))
    intr["depth_units"] = units
    return got, intr


def test_db3_plays_back_with_its_intrinsics_and_frame_count():
    path = _need("d435i_turntable_640x480.db3")
    expected = json.loads((FIX / "d435i_turntable_640x480.json").read_text())
    got, intr = _play(path)
    assert [n for n, _ in got["depth"]] == expected["frame_numbers"]
    assert [n for n, _ in got["color"]] == expected["frame_numbers"]
    for stream, key in (("depth", "depth_intrinsics"), ("color", "color_intrinsics")):
        want = expected["calibration"][key]
        i = intr[stream]
        assert (i.width, i.height) == (want["width"], want["height"]) == (640, 480)
        assert [i.fx, i.fy, i.ppx, i.ppy] == pytest.approx([want["fx"], want["fy"], want["ppx"], want["ppy"]], abs=1e-3)
    assert intr["depth_units"] == pytest.approx(expected["calibration"]["depth_scale"], rel=1e-5)
    t_ms = [t for _, t in got["depth"]]
    assert t_ms == pytest.approx([t / 1e6 for t in expected["t_device_ns"]], abs=0.01)
    assert len(got["accel"]) == expected["accel_samples"] and len(got["gyro"]) == expected["gyro_samples"]


def test_serial_transcripts_decode_with_the_drivers_parsers():
    from phenorig.drivers.decoding import DecodeSummary, decode_file

    s = DecodeSummary()
    vn = [r for r in decode_file("vectornav", _need("vn100_row.transcript"), summary=s)]
    want = json.loads((FIX / "vn100_row.json").read_text())["records"]
    assert s.checksum_errors == 0 and s.parse_errors == 0 and len(vn) == len(want)
    assert [vn[0].t_host_ns] == [want[0]["t_host_ns"]]
    s = DecodeSummary()
    ts = [r for r in decode_file("nmea-ts", _need("totalstation_row.transcript"), summary=s)]
    want_ts = json.loads((FIX / "totalstation_row.json").read_text())["records"]
    assert s.checksum_errors == 0 and s.parse_errors == 0
    assert len(ts) >= len(want_ts)  # PJK and GGA per epoch
    s = DecodeSummary()
    zb = [r for r in decode_file("zaber", _need("zaber_turntable.transcript"), summary=s)]
    stops = json.loads((FIX / "zaber_turntable.json").read_text())["stops"]
    assert s.parse_errors == 0 and len(zb) == 3 * len(stops)  # BUSY ack + 2 position replies per stop


def test_can_log_decodes_with_its_dbc():
    import can
    import cantools

    path = _need("can_imu_row.log")
    db = cantools.database.load_file(str(FIX / "can_imu.dbc"))
    want = json.loads((FIX / "can_imu_row.json").read_text())
    msgs = list(can.LogReader(str(path)))
    assert len(msgs) == want["messages"]
    first = next(m for m in msgs if db.get_message_by_frame_id(m.arbitration_id).name == "IMU_Orientation")
    d = db.decode_message(first.arbitration_id, first.data)
    assert [d["Yaw"], d["Pitch"], d["Roll"]] == pytest.approx(want["first_ypr_deg"], abs=0.05)


def test_small_store_fixture_is_a_valid_session():
    from phenorig.store import SessionReader, check_store

    root = _need("turntable_small")
    store = root / "S1" / "session.zarr"
    assert check_store(store).ok
    r = SessionReader(store)
    cam = r.stream("cameras/d435i")
    assert len(cam) == 8 and cam["depth"][0].shape == (480, 640)
    assert np.all(np.diff(cam["angle_deg"][:]) > 0)
    truth = json.loads((root / "S1" / "truth.json").read_text())
    assert truth["leaf_count"] == 6 and len(truth["leaves"]) == 6


def test_db3_through_the_realsense_driver():
    from phenorig.drivers.registry import open_device

    path = _need("d435i_turntable_640x480.db3")
    expected = json.loads((FIX / "d435i_turntable_640x480.json").read_text())
    with open_device(f"realsense+file://{path}") as cam:
        cal = cam.calibration
        cam.start()
        framesets = list(cam.iter_frames(5.0))
    assert [fs.frame_number for fs in framesets] == expected["frame_numbers"]
    assert [fs.t_device_ns for fs in framesets] == expected["t_device_ns"]
    assert cal.depth_scale == pytest.approx(expected["calibration"]["depth_scale"])
    assert cal.depth.fx == pytest.approx(expected["calibration"]["depth_intrinsics"]["fx"], rel=1e-6)
    assert framesets[0].depth.shape == (480, 640) and (framesets[0].depth > 0).mean() > 0.3
