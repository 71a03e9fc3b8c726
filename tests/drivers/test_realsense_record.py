"""write_recording makes real librealsense recordings: read them back with pyrealsense2 itself.

These tests read the file through librealsense's sensor API (not through our driver), so a bug in
the writer cannot hide behind a matching bug in the reader.
"""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

import numpy as np
import pyrealsense2 as rs
import pytest

from phenorig.drivers.camera import CameraCalibration, Extrinsics, Intrinsics, MotionSample
from phenorig.drivers.errors import RecordingWriteError
from phenorig.drivers.realsense_record import (
    from_rs_extrinsics,
    from_rs_intrinsics,
    to_rs_extrinsics,
    to_rs_intrinsics,
    write_recording,
)

W, H = 640, 480


def _rotation(yaw: float, pitch: float) -> np.ndarray:
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, cp, -sp], [0, sp, cp]])
    return rz @ rx


def calibration(w: int = W, h: int = H) -> CameraCalibration:
    return CameraCalibration(
        color=Intrinsics(
            w, h, 610.25, 611.5, w / 2 + 3.25, h / 2 - 1.5, "inverse_brown_conrady", (0.1, -0.2, 0.001, 0.002, 0.03)
        ),
        depth=Intrinsics(w, h, 380.5, 380.75, w / 2 - 0.5, h / 2 + 0.25, "brown_conrady", (0.0, 0.0, 0.0, 0.0, 0.0)),
        depth_to_color=Extrinsics(tuple(_rotation(0.01, -0.02).reshape(-1)), (0.015, 0.0002, -0.0003)),
        depth_scale=0.001,
    )


def frames(n: int, seed: int = 0, w: int = W, h: int = H) -> list[tuple[int, np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    t0 = 1_234_567_890_123_457
    return [
        (t0 + i * 33_333_333, rng.integers(0, 256, (h, w, 3), dtype=np.uint8), rng.integers(0, 6000, (h, w), dtype=np.uint16))
        for i in range(n)
    ]


def read_with_sensors(path: Path, seconds: float = 1.5) -> list[tuple]:
    """Every frame librealsense plays from ``path`` (sensor API, real_time off)."""
    ctx = rs.context()
    dev = ctx.load_device(str(path))
    dev.set_real_time(False)
    got: list[tuple] = []

    def on_frame(f: rs.frame) -> None:
        if f.is_video_frame():
            data = np.asanyarray(f.get_data()).copy()
        else:
            m = f.as_motion_frame().get_motion_data()
            data = (m.x, m.y, m.z)
        got.append((f.profile.stream_type().name, f.frame_number, f.timestamp, f.frame_timestamp_domain.name, data))

    sensors = dev.query_sensors()
    dev.pause()  # start every sensor before the first frame is read, or the first frames go nowhere
    for s in sensors:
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
    return got


def test_conversions_round_trip() -> None:
    cal = calibration()
    assert from_rs_intrinsics(to_rs_intrinsics(cal.color)).model == "inverse_brown_conrady"
    back = from_rs_extrinsics(to_rs_extrinsics(cal.depth_to_color))
    np.testing.assert_allclose(back.matrix, cal.depth_to_color.matrix, atol=1e-7)
    # librealsense's rotation is column-major: element [1] is R[1, 0]
    r = to_rs_extrinsics(cal.depth_to_color).rotation
    assert r[1] == pytest.approx(cal.depth_to_color.matrix[1, 0], abs=1e-7)


def test_every_frame_and_motion_sample_is_in_the_file(tmp_path: Path) -> None:
    fr = frames(4)
    motion = [
        MotionSample("accel" if i % 2 else "gyro", 0, fr[0][0] - 5_000_000 + i * 2_500_000, i // 2 + 1, (0.5 * i, 9.81, -0.25))
        for i in range(40)
    ]
    path = tmp_path / "rec.db3"
    write_recording(path, calibration=calibration(), frames=fr, motion=motion, frame_numbers=[10, 11, 13, 14])
    got = read_with_sensors(path)
    video = {(s, n): (t, dom, d) for s, n, t, dom, d in got if s in ("depth", "color")}
    assert sorted(video) == sorted((s, n) for s in ("depth", "color") for n in (10, 11, 13, 14))
    for (t_ns, color, depth), n in zip(fr, (10, 11, 13, 14), strict=True):
        t_ms, dom, d = video[("depth", n)]
        assert round(t_ms * 1e6) == t_ns and dom == "hardware_clock"
        np.testing.assert_array_equal(d, depth)
        np.testing.assert_array_equal(video[("color", n)][2], color)
    imu = sorted((s, n, round(t * 1e6), d) for s, n, t, _dom, d in got if s in ("accel", "gyro"))
    want = sorted((m.stream, m.frame_number, m.t_device_ns, m.xyz) for m in motion)
    assert [(s, n, t) for s, n, t, _ in imu] == [(s, n, t) for s, n, t, _ in want]
    np.testing.assert_allclose([d for *_, d in imu], [d for *_, d in want], rtol=1e-6)


def test_calibration_and_device_info_are_in_the_file(tmp_path: Path) -> None:
    path = tmp_path / "rec.db3"
    cal = calibration()
    write_recording(path, calibration=cal, frames=frames(1), serial="913522070157", firmware="5.15.1.55")
    ctx = rs.context()
    dev = ctx.load_device(str(path))
    try:
        assert dev.get_info(rs.camera_info.serial_number) == "913522070157"
        assert dev.get_info(rs.camera_info.firmware_version) == "5.15.1.55"
        assert dev.get_info(rs.camera_info.name) == "Intel RealSense D435I"
        profiles = {p.stream_type().name: p for s in dev.query_sensors() for p in s.get_stream_profiles()}
        assert {"depth", "color", "accel", "gyro"} <= set(profiles)
        color_i = from_rs_intrinsics(profiles["color"].as_video_stream_profile().get_intrinsics())
        assert color_i.model == cal.color.model
        np.testing.assert_allclose(color_i.coeffs, cal.color.coeffs, rtol=1e-6)
        np.testing.assert_allclose([color_i.fx, color_i.ppx], [cal.color.fx, cal.color.ppx])
        ext = from_rs_extrinsics(profiles["depth"].get_extrinsics_to(profiles["color"]))
        np.testing.assert_allclose(ext.matrix, cal.depth_to_color.matrix, atol=1e-6)
        assert dev.first_depth_sensor().get_depth_scale() == pytest.approx(0.001)
    finally:
        ctx.unload_device(str(path))


def test_writer_refuses_bad_input(tmp_path: Path) -> None:
    cal = calibration()
    with pytest.raises(RecordingWriteError, match=r"\.db3"):
        write_recording(tmp_path / "rec.bag", calibration=cal, frames=frames(1))
    existing = tmp_path / "there.db3"
    existing.write_bytes(b"")
    with pytest.raises(RecordingWriteError, match="already exists"):
        write_recording(existing, calibration=cal, frames=frames(1))
    with pytest.raises(RecordingWriteError, match=r"colour of frame 0 is uint8\[240, 320, 3\]"):
        write_recording(tmp_path / "small.db3", calibration=cal, frames=frames(1, w=320, h=240))
    backwards = frames(2)[::-1]
    with pytest.raises(RecordingWriteError, match="goes back"):
        write_recording(tmp_path / "back.db3", calibration=cal, frames=backwards)
    with pytest.raises(RecordingWriteError, match="frame_numbers ran out"):
        write_recording(tmp_path / "nums.db3", calibration=cal, frames=frames(2), frame_numbers=[1])


def test_file_is_complete_rosbag2(tmp_path: Path) -> None:
    path = tmp_path / "rec.db3"
    write_recording(path, calibration=calibration(), frames=frames(3))
    con = sqlite3.connect(path)
    try:
        topics = dict(con.execute("SELECT name, type FROM topics").fetchall())
    finally:
        con.close()
    assert topics["/device_0/sensor_0/Depth_0/image/data/compressedDepth"] == "sensor_msgs/msg/CompressedImage"
    assert "/file_version" in topics
