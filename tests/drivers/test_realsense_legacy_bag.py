"""A ROS1 ``.bag`` written by librealsense 2.55 plays through the same driver (librealsense 2.59 reads it).

The recording and its expected output come from ``data/make_legacy_bag.py`` (run once with
pyrealsense2 2.55, which could still write ROS1 bags).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from phenorig.drivers.errors import EndOfRecordingError, NotARecordingError
from phenorig.drivers.registry import open_device

DATA = Path(__file__).parent / "data"
BAG = DATA / "legacy_d435i_v2.55.bag"


@pytest.mark.skipif(not BAG.exists(), reason="legacy bag fixture missing; regenerate with data/make_legacy_bag.py")
def test_legacy_ros1_bag_plays_every_frame() -> None:
    want = json.loads((DATA / "legacy_d435i_v2.55.json").read_text())
    with open_device(f"realsense+file://{BAG}") as cam:
        assert (cam.info.serial, cam.info.firmware) == (want["serial"], want["firmware"])
        cal = cam.calibration
        assert (cal.color.width, cal.color.height, cal.color.model) == (want["width"], want["height"], want["color_model"])
        assert cal.color.fx == pytest.approx(want["color_fx"]) and cal.depth.fx == pytest.approx(want["depth_fx"])
        np.testing.assert_allclose(cal.depth_to_color.translation, want["translation"], atol=1e-6)
        cam.start()
        got = []
        with pytest.raises(EndOfRecordingError):
            while True:
                got.append(cam.wait_frames(3.0))
        motion = cam.drain_motion(5.0)
        stats = cam.stats()
    assert [fs.frame_number for fs in got] == [f["frame_number"] for f in want["frames"]]
    for fs, f in zip(got, want["frames"], strict=True):
        assert fs.t_device_ns == f["t_device_ns"]
        np.testing.assert_array_equal(fs.depth, np.array(f["depth"], np.uint16))
        np.testing.assert_array_equal(fs.color, np.array(f["color"], np.uint8))
    assert stats["drops"] == 1  # frame 3 was never recorded
    assert len(motion) == want["motion_samples"]


def test_a_bag_that_is_not_one_names_the_file(tmp_path: Path) -> None:
    junk = tmp_path / "field.bag"
    junk.write_bytes(b"#ROSBAG V1.2 nothing else\n")
    with pytest.raises(NotARecordingError, match="field.bag is not a readable librealsense recording"):
        open_device(f"realsense+file://{junk}")
