"""The driver tests' claims on a bench camera: ``PHENORIG_HW_REALSENSE=realsense://SERIAL`` and/or
``PHENORIG_HW_KINECT2=kinect2://SERIAL`` (marked ``hardware``; skipped without them)."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from phenorig.drivers.registry import open_device

pytestmark = pytest.mark.hardware

REALSENSE = os.environ.get("PHENORIG_HW_REALSENSE", "")
KINECT2 = os.environ.get("PHENORIG_HW_KINECT2", "")


def _stream(url: str, n: int = 30) -> tuple[list, list, dict]:
    with open_device(url) as cam:
        cam.start()
        framesets, motion = [], []
        for _ in range(n):
            framesets.append(cam.wait_frames(5.0))
            motion += cam.poll_motion()
        return framesets, motion, {"stats": cam.stats(), "cal": cam.calibration, "info": cam.info}


@pytest.mark.skipif(not REALSENSE, reason="set PHENORIG_HW_REALSENSE=realsense://SERIAL to test a bench camera")
@pytest.mark.parametrize("mode", ["width=640&height=480", "width=848&height=480", ""])
def test_live_realsense_streams(mode: str) -> None:
    url = REALSENSE + ("&" if "?" in REALSENSE else "?") + mode if mode else REALSENSE
    framesets, motion, out = _stream(url)
    numbers = [fs.frame_number for fs in framesets if fs.depth is not None]
    assert numbers == sorted(numbers) and len(set(numbers)) == len(numbers)
    assert out["stats"]["drops"] <= 3, out["stats"]
    cal = out["cal"]
    assert framesets[-1].depth.shape == (cal.depth.height, cal.depth.width)
    assert 0.0001 <= cal.depth_scale <= 0.01 and np.count_nonzero(framesets[-1].depth) > 0
    assert {fs.time_domain for fs in framesets} <= {"hardware_clock", "global_time", "system_time"}
    if "D435I" in out["info"].model.upper():
        assert {m.stream for m in motion} == {"accel", "gyro"}


@pytest.mark.skipif(not REALSENSE, reason="set PHENORIG_HW_REALSENSE=realsense://SERIAL to test a bench camera")
def test_live_realsense_hardware_reset_then_stream() -> None:
    url = REALSENSE + ("&" if "?" in REALSENSE else "?") + "hardware_reset=1&width=640&height=480"
    t0 = time.monotonic()
    framesets, _motion, out = _stream(url, n=10)
    assert out["stats"]["hardware_resets"] == 1 and len(framesets) == 10, time.monotonic() - t0


@pytest.mark.skipif(not KINECT2, reason="set PHENORIG_HW_KINECT2=kinect2://SERIAL to test a bench Kinect v2")
def test_live_kinect2_streams() -> None:
    framesets, _motion, out = _stream(KINECT2)
    assert framesets[-1].color.shape == (1080, 1920, 3) and framesets[-1].depth.shape == (424, 512)
    assert out["cal"].vendor_params["sdk"] == "libfreenect2"
    t = [fs.t_device_ns for fs in framesets]
    assert t == sorted(t)
