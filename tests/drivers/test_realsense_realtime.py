"""Real-time playback of a written recording runs at the frames' device timestamps, not writing speed.

librealsense's recorder stamps messages with the host time of writing; ``write_recording`` rewrites
them to the frames' device times (drivers/realsense_record.py, ``_retime``), so a 30-frame, 1 s
recording at 30 fps replays in about 1 s with ``real_time=1`` (and as fast as it can with 0).
"""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest

from phenorig.drivers.camera import MotionSample
from phenorig.drivers.errors import EndOfRecordingError
from phenorig.drivers.realsense_record import write_recording
from phenorig.drivers.registry import open_device

W, H = 64, 48
PERIOD_NS = 33_333_333


def _calibration():
    from test_realsense_record import calibration

    return calibration(W, H)


@pytest.fixture(scope="module")
def second(tmp_path_factory: pytest.TempPathFactory) -> dict:
    path = tmp_path_factory.mktemp("rt") / "one_second.db3"
    rng = np.random.default_rng(3)
    t0 = 5_000_000_000
    frames = [
        (t0 + i * PERIOD_NS, rng.integers(0, 256, (H, W, 3), dtype=np.uint8), rng.integers(0, 6000, (H, W), dtype=np.uint16))
        for i in range(30)
    ]
    motion = [MotionSample("accel", 0, t0 + k * 4_000_000, k + 1, (0.0, -9.8, 0.0)) for k in range(250)]
    t_write = time.monotonic()
    write_recording(path, calibration=_calibration(), frames=frames, motion=motion, fps=30)
    return {"path": path, "frames": frames, "write_s": time.monotonic() - t_write}


def test_message_times_are_device_times(second: dict) -> None:
    con = sqlite3.connect(second["path"])
    try:
        stamps = [
            r[0]
            for r in con.execute(
                "SELECT m.timestamp FROM messages m JOIN topics t ON t.id = m.topic_id "
                "WHERE t.name LIKE '/device_0/sensor_1/Color_0/image/data%' ORDER BY m.id"
            )
        ]
    finally:
        con.close()
    assert len(stamps) == 30
    np.testing.assert_array_equal(np.diff(stamps), np.diff([f[0] for f in second["frames"]]))


def _play(path: Path, real_time: int) -> tuple[float, list]:
    with open_device(f"realsense+file://{path}?real_time={real_time}&motion=0") as cam:
        cam.start()
        got = []
        t0 = time.monotonic()
        while True:
            try:
                got.append(cam.wait_frames(3.0))
            except EndOfRecordingError:
                break
        return time.monotonic() - t0, got


def test_real_time_playback_runs_at_the_recorded_rate(second: dict) -> None:
    elapsed, got = _play(second["path"], 1)
    assert len(got) >= 25  # real-time playback may drop a frame or two on a loaded machine (librealsense #4538)
    span = (got[-1].t_host_ns - got[0].t_host_ns) / 1e9
    want = (got[-1].t_device_ns - got[0].t_device_ns) / 1e9
    assert want > 0.8
    assert span == pytest.approx(want, abs=0.25), f"{len(got)} frames over {span:.3f} s host time for {want:.3f} s of device time"
    assert 0.7 < elapsed < 4.0
    assert [fs.t_device_ns for fs in got] == sorted(fs.t_device_ns for fs in got)


def test_non_real_time_playback_is_not_paced(second: dict) -> None:
    elapsed, got = _play(second["path"], 0)
    assert [fs.frame_number for fs in got] == list(range(1, 31))
    span = (got[-1].t_host_ns - got[0].t_host_ns) / 1e9
    assert span < 0.6
