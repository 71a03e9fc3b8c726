"""RealSenseCamera against real librealsense recordings (CONVENTIONS.md 3: the recording is the far end).

Recordings are written with pyrealsense2's ``software_device`` + ``recorder``
(:func:`phenorig.drivers.realsense_record.write_recording`) and played back through the driver's
``rs.pipeline`` code path — the same code that runs against a live D435i.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pyrealsense2 as rs
import pytest

from phenorig.drivers.camera import MotionSample
from phenorig.drivers.errors import (
    DeviceDisconnectedError,
    DeviceInitError,
    NotARecordingError,
    StreamModeError,
    UnknownDeviceError,
)
from phenorig.drivers.errors import CameraNotFoundError
from phenorig.drivers.realsense import RealSenseCamera
from phenorig.drivers.realsense_record import write_recording
from phenorig.drivers.registry import open_device, parse_url

W, H = 640, 480
NUMBERS = [1, 2, 3, 5, 6, 7, 10, 11]  # two gaps: 4 (one lost), 8-9 (two lost)


def _calibration():
    # imported here so the test module's names stay few; same calibration as the writer's tests
    from test_realsense_record import calibration

    return calibration()


def _frames(n: int, seed: int = 1):
    from test_realsense_record import frames

    return frames(n, seed=seed)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> dict:
    path = tmp_path_factory.mktemp("rs") / "plant.db3"
    fr = _frames(len(NUMBERS))
    motion = [
        MotionSample("accel" if i % 2 else "gyro", 0, fr[0][0] + i * 2_500_000, i // 2 + 1, (0.01 * i, 9.81, 0.0))
        for i in range(60)
    ]
    write_recording(path, calibration=_calibration(), frames=fr, motion=motion, frame_numbers=NUMBERS, serial="838212073161")
    return {"path": path, "frames": fr, "motion": motion}


def test_playback_returns_every_frame_timestamp_and_intrinsic(recording: dict) -> None:
    cal = _calibration()
    with open_device(f"realsense+file://{recording['path']}") as cam:
        assert isinstance(cam, RealSenseCamera) and cam.kind == "camera"
        assert cam.info.serial == "838212073161" and cam.info.model == "Intel RealSense D435I"
        got_cal = cam.calibration
        for ours, theirs in ((got_cal.color, cal.color), (got_cal.depth, cal.depth)):
            assert (ours.width, ours.height, ours.model) == (theirs.width, theirs.height, theirs.model)
            pinhole = [theirs.fx, theirs.fy, theirs.ppx, theirs.ppy]
            np.testing.assert_allclose([ours.fx, ours.fy, ours.ppx, ours.ppy], pinhole, rtol=1e-6)
            np.testing.assert_allclose(ours.coeffs, theirs.coeffs, rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(got_cal.depth_to_color.matrix, cal.depth_to_color.matrix, atol=1e-6)
        assert got_cal.depth_scale == pytest.approx(0.001)
        cam.start()
        framesets = list(cam.iter_frames(3.0))
        motion = cam.drain_motion()
    assert [fs.frame_number for fs in framesets] == NUMBERS
    for fs, (t_ns, color, depth) in zip(framesets, recording["frames"], strict=True):
        assert fs.t_device_ns == t_ns and fs.time_domain == "hardware_clock"
        assert fs.metadata["color_frame_number"] == fs.frame_number and fs.metadata["color_t_device_ns"] == t_ns
        assert fs.metadata["depth_metadata"]["frame_counter"] == fs.frame_number
        assert fs.color.dtype == np.uint8 and fs.depth.dtype == np.uint16
        np.testing.assert_array_equal(fs.color, color)
        np.testing.assert_array_equal(fs.depth, depth)
    hosts = [fs.t_host_ns for fs in framesets]
    assert hosts == sorted(hosts)
    want = sorted((m.stream, m.frame_number, m.t_device_ns) for m in recording["motion"])
    assert sorted((m.stream, m.frame_number, m.t_device_ns) for m in motion) == want
    accel = next(m for m in motion if m.stream == "accel" and m.frame_number == 3)
    assert accel.xyz == pytest.approx((0.05, 9.81, 0.0), rel=1e-6)


def test_frame_number_gaps_are_drops(recording: dict) -> None:
    with open_device(f"realsense+file://{recording['path']}?motion=0") as cam:
        cam.start()
        framesets = list(cam.iter_frames(3.0))
        stats = cam.stats()
    assert stats["drops"] == 3 and stats["drops_depth"] == 3 and stats["drops_color"] == 3
    assert [fs.metadata["drops"] for fs in framesets] == [0, 0, 0, 1, 0, 0, 2, 0]
    assert stats["framesets"] == len(NUMBERS)


def test_unplug_raises_and_reconnect_resumes(recording: dict) -> None:
    ctx = rs.context()
    url = parse_url(f"realsense+file://{recording['path']}?motion=0")
    cam = RealSenseCamera.from_url(url, context=ctx)
    try:
        cam.start()
        first = [cam.wait_frames(3.0) for _ in range(3)]
        ctx.unload_device(str(recording["path"]))  # closing the playback device = unplugging the camera
        with pytest.raises(DeviceDisconnectedError, match="reconnect"):
            for _ in range(len(NUMBERS)):
                cam.wait_frames(3.0)
        assert not cam.streaming
        cam.reconnect(attempts=2, backoff_s=0.05)
        rest = list(cam.iter_frames(3.0))
        assert cam.stats()["reconnects"] == 1
    finally:
        cam.close()
    numbers = [fs.frame_number for fs in first + rest]
    assert numbers[:3] == NUMBERS[:3]
    assert len(numbers) == len(set(numbers)), "a frame came twice after reconnect"
    # frames read between the unplug and the error may be lost, as on a real camera; none after
    assert numbers[-1] == NUMBERS[-1] and set(numbers) <= set(NUMBERS)
    by_number = {n: f for n, f in zip(NUMBERS, recording["frames"], strict=True)}
    for fs in rest:
        np.testing.assert_array_equal(fs.depth, by_number[fs.frame_number][2])


def test_real_time_replay_is_selectable(recording: dict) -> None:
    with open_device(f"realsense+file://{recording['path']}?real_time=1&motion=0") as cam:
        assert cam._device.as_playback().is_real_time()
        cam.start()
        fs = cam.wait_frames(3.0)
    assert fs.frame_number in NUMBERS


def test_not_a_recording_names_the_file(tmp_path: Path) -> None:
    junk = tmp_path / "notes.db3"
    junk.write_text("this is not a rosbag\n")
    with pytest.raises(NotARecordingError, match="notes.db3"):
        open_device(f"realsense+file://{junk}")
    with pytest.raises(NotARecordingError, match="missing.db3 does not exist"):
        open_device(f"realsense+file://{tmp_path / 'missing.db3'}")
    text = tmp_path / "plant.txt"
    text.write_text("x")
    with pytest.raises(NotARecordingError, match=r"plant.txt is not a librealsense recording"):
        open_device(f"realsense+file://{text}")


def test_serial_not_connected_names_the_serial() -> None:
    with pytest.raises(CameraNotFoundError, match="serial 000000000042 is not connected"):
        open_device("realsense://000000000042")


def test_missing_mode_lists_the_modes(recording: dict) -> None:
    with pytest.raises(StreamModeError, match=r"1280x720.*modes it has: .*depth 640x480 @ 30 Hz z16"):
        open_device(f"realsense+file://{recording['path']}?width=1280&height=720")
    with pytest.raises(StreamModeError, match="infrared"):
        open_device(f"realsense+file://{recording['path']}?ir=1")
    with pytest.raises(UnknownDeviceError, match="exposure"):
        open_device(f"realsense+file://{recording['path']}?exposure=5")


def test_wait_before_start_is_an_error(recording: dict) -> None:
    with open_device(f"realsense+file://{recording['path']}?motion=0") as cam:
        with pytest.raises(DeviceInitError, match="call start"):
            cam.wait_frames(0.1)
        assert cam.poll_motion() == []


def test_infrared_stream_when_enabled(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    fr = [(t, c, d, rng.integers(0, 256, (H, W), dtype=np.uint8)) for t, c, d in _frames(3, seed=2)]
    path = tmp_path / "ir.db3"
    write_recording(path, calibration=_calibration(), frames=fr)
    with open_device(f"realsense+file://{path}?ir=1&motion=0") as cam:
        assert cam.calibration.ir is not None and cam.calibration.ir.fx == pytest.approx(cam.calibration.depth.fx)
        cam.start()
        got = list(cam.iter_frames(3.0))
    assert [fs.frame_number for fs in got] == [1, 2, 3]
    for fs, (_t, color, depth, ir) in zip(got, fr, strict=True):
        assert fs.ir.dtype == np.uint16
        np.testing.assert_array_equal(fs.ir, ir.astype(np.uint16))
        np.testing.assert_array_equal(fs.depth, depth)
        np.testing.assert_array_equal(fs.color, color)


def test_time_domain_is_noted_per_frame(tmp_path: Path) -> None:
    path = tmp_path / "global.db3"
    write_recording(path, calibration=_calibration(), frames=_frames(2), time_domain="global_time")
    with open_device(f"realsense+file://{path}?motion=0") as cam:
        cam.start()
        got = list(cam.iter_frames(3.0))
    assert [fs.time_domain for fs in got] == ["global_time", "global_time"]
    assert all(fs.metadata["color_time_domain"] == "global_time" for fs in got)


def test_unplug_of_one_camera_on_a_shared_context(recording: dict, tmp_path: Path) -> None:
    import shutil

    other = tmp_path / "other.db3"
    shutil.copy(recording["path"], other)
    ctx = rs.context()
    first = RealSenseCamera.from_url(parse_url(f"realsense+file://{recording['path']}?motion=0"), context=ctx)
    second = RealSenseCamera.from_url(parse_url(f"realsense+file://{other}?motion=0"), context=ctx)
    try:
        first.start()
        second.start()
        first.wait_frames(3.0)
        ctx.unload_device(str(recording["path"]))
        with pytest.raises(DeviceDisconnectedError):
            for _ in range(len(NUMBERS)):
                first.wait_frames(3.0)
        assert [fs.frame_number for fs in list(second.iter_frames(3.0))] == NUMBERS  # the other camera never noticed
    finally:
        first.close()
        second.close()
