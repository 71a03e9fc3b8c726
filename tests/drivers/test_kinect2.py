"""Kinect2Camera (the pylibfreenect2 adapter) against the fake module fed from frame archives.

The fake has pylibfreenect2's classes and methods, so these tests run the adapter's own code:
pipeline choice, listener polling, BGRX/float conversions, sequence gaps, hang restarts, unplug.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from phenorig.drivers.errors import (
    CameraNotFoundError,
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceNotAvailableError,
    NotARecordingError,
    UnknownDeviceError,
)
from phenorig.drivers.fakes import pylibfreenect2_fake as fake
from phenorig.drivers.kinect2 import Kinect2Camera, depth_to_uint16_mm
from phenorig.drivers.kinect_archive import TICK_NS, ColorParams, IrParams, write_archive
from phenorig.drivers.registry import open_device, parse_url

H, W = 1080, 1920
IR_PARAMS = IrParams(fx=366.1, fy=366.2, cx=256.5, cy=207.25, k1=0.09, k2=-0.27, k3=0.094, p1=0.001, p2=-0.002)
COLOR_PARAMS = ColorParams(fx=1060.5, fy=1060.5, cx=955.0, cy=541.5, shift_d=863.0, shift_m=52.0, mx_x1y0=0.65, my_x0y1=0.65)


@pytest.fixture(autouse=True)
def _unplug_all():
    yield
    fake.reset()


def _frames(n: int, ir: bool = True, seed: int = 3) -> list[tuple]:
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
        depth = rng.uniform(500, 4500, (424, 512)).astype(np.float32)
        depth[0, :4] = [0.0, np.nan, np.inf, 70000.0]  # invalid values as libfreenect2 gives them
        item = (1_000_000_000 + i * 33_375_000, rgb, depth)
        if ir:
            item += (rng.uniform(0, 65535, (424, 512)).astype(np.float32),)
        out.append(item)
    return out


@pytest.fixture(scope="module")
def archive(tmp_path_factory: pytest.TempPathFactory) -> dict:
    path = tmp_path_factory.mktemp("k2") / "plant"
    frames = _frames(4)
    write_archive(path, frames, IR_PARAMS, COLOR_PARAMS, serial="012345344247", sequences=[7, 8, 10, 11])
    return {"path": path, "frames": frames, "sequences": [7, 8, 10, 11]}


def test_every_frame_timestamp_and_parameter_comes_back(archive: dict) -> None:
    with open_device(f"fake+kinect2://{archive['path']}?ir=1&pipeline=cpu") as cam:
        assert isinstance(cam, Kinect2Camera) and cam.pipeline_name == "cpu"
        cam.start()
        framesets = list(cam.iter_frames(2.0))
        cal, info = cam.calibration, cam.info
    assert info.serial == "012345344247" and info.model == "Kinect v2"
    assert [fs.frame_number for fs in framesets] == archive["sequences"]
    for fs, (t_ns, rgb, depth, ir) in zip(framesets, archive["frames"], strict=True):
        assert fs.t_device_ns == (t_ns // TICK_NS) * TICK_NS and fs.time_domain == "kinect2_ticks"
        np.testing.assert_array_equal(fs.color, rgb)  # BGRX came back as RGB, copied before release
        assert fs.depth.dtype == np.uint16 and list(fs.depth[0, :4]) == [0, 0, 0, 0]
        np.testing.assert_array_equal(fs.depth[1:], np.rint(depth[1:]).astype(np.uint16))
        np.testing.assert_array_equal(fs.ir, np.clip(ir, 0, 65535).astype(np.uint16))
        assert fs.metadata["color_frame_number"] == fs.frame_number
    assert cal.depth_scale == 0.001
    assert (cal.depth.width, cal.depth.height, cal.color.width, cal.color.height) == (512, 424, 1920, 1080)
    assert cal.depth.fx == pytest.approx(366.1) and cal.depth.coeffs == pytest.approx((0.09, -0.27, 0.001, -0.002, 0.094))
    assert cal.vendor_params["ir_params"] == pytest.approx(IR_PARAMS.to_dict())
    assert cal.vendor_params["color_params"] == pytest.approx(COLOR_PARAMS.to_dict())
    assert cal.ir is not None


def test_sequence_gaps_are_drops(archive: dict) -> None:
    with open_device(f"fake+kinect2://{archive['path']}") as cam:
        cam.start()
        framesets = list(cam.iter_frames(2.0))
        stats = cam.stats()
    assert stats["drops"] == 1 and stats["drops_color"] == 1
    assert [fs.metadata["drops"] for fs in framesets] == [0, 0, 1, 0]
    assert all(fs.ir is None for fs in framesets)


def test_hang_is_cured_by_a_counted_restart(archive: dict) -> None:
    with open_device(f"fake+kinect2://{archive['path']}?hang_after=2&hang_timeout=0.1") as cam:
        cam.start()
        framesets = list(cam.iter_frames(2.0))
        assert cam.stats()["restarts"] == 1
    assert [fs.frame_number for fs in framesets] == archive["sequences"]


def test_unplug_raises_and_reconnect_resumes(archive: dict) -> None:
    cam = open_device(f"fake+kinect2://{archive['path']}?hang_timeout=0.1")
    try:
        cam.start()
        first = cam.wait_frames(2.0)
        fake.detach(cam.serial)
        with pytest.raises(DeviceDisconnectedError, match="unplugged"):
            cam.wait_frames(2.0)
        fake.attach(archive["path"])  # plugged in again
        cam.reconnect(attempts=2, backoff_s=0.01)
        again = cam.wait_frames(2.0)
        assert cam.stats()["reconnects"] == 1
    finally:
        cam.close()
    assert first.frame_number == 7 and again.frame_number in archive["sequences"]


def test_pipeline_choice(archive: dict, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(DeviceInitError, match="needs an X display"):
        open_device(f"fake+kinect2://{archive['path']}?pipeline=opengl")
    with open_device(f"fake+kinect2://{archive['path']}") as cam:
        assert cam.pipeline_name == "opencl"  # auto: OpenCL first, never OpenGL
    fake.reset(pipelines=("CpuPacketPipeline", "OpenGLPacketPipeline"))
    with open_device(f"fake+kinect2://{archive['path']}") as cam:
        assert cam.pipeline_name == "cpu"
    fake.reset(pipelines=())
    with pytest.raises(DeviceInitError, match="no usable packet pipeline"):
        open_device(f"fake+kinect2://{archive['path']}")
    with pytest.raises(UnknownDeviceError, match="unknown Kinect packet pipeline 'vulkan'"):
        open_device(f"fake+kinect2://{archive['path']}?pipeline=vulkan")


def test_missing_pylibfreenect2_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "pylibfreenect2", None)  # import fails, as on this machine
    with pytest.raises(DeviceNotAvailableError, match=r"libfreenect2.*cmake.*pip install pylibfreenect2"):
        open_device("kinect2://012345344247")


def test_bad_input_names_the_thing(archive: dict, tmp_path: Path) -> None:
    with pytest.raises(CameraNotFoundError, match="serial 999 is not connected; connected: none"):
        Kinect2Camera.from_url(parse_url("kinect2://999"), module=fake)
    with pytest.raises(NotARecordingError, match="nowhere.*no manifest.json"):
        open_device(f"fake+kinect2://{tmp_path / 'nowhere'}")
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "manifest.json").write_text("{not json")
    with pytest.raises(NotARecordingError, match="bad/manifest.json"):
        open_device(f"fake+kinect2://{bad}")
    with pytest.raises(UnknownDeviceError, match="fps"):
        open_device(f"fake+kinect2://{archive['path']}?fps=30")


def test_depth_conversion() -> None:
    d = np.array([[0.0, np.nan, np.inf, -np.inf], [-5.0, 499.6, 65535.0, 65536.0]], np.float32)
    np.testing.assert_array_equal(depth_to_uint16_mm(d), [[0, 0, 0, 0], [0, 500, 65535, 0]])


def test_real_time_fake_keeps_the_recorded_pace(archive: dict) -> None:
    import time

    with open_device(f"fake+kinect2://{archive['path']}?real_time=1") as cam:
        cam.start()
        t0 = time.monotonic()
        framesets = list(cam.iter_frames(2.0))
        elapsed = time.monotonic() - t0
    assert len(framesets) == 4
    assert elapsed >= 3 * 0.033  # frames 33.4 ms apart in the archive
    hosts = np.diff([fs.t_host_ns for fs in framesets])
    # paced against the archive's clock: one late frame may be followed by a short gap, the median may not
    assert np.median(hosts) > 25_000_000
