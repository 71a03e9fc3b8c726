"""kill -9 of a writer at random moments: the store opens, passes check, and holds every committed sample."""

from __future__ import annotations

import os
import random
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from crash_writer import frame

from phenorig.store import SessionReader, check_store

TRIALS = 20
HERE = Path(__file__).parent


def _run_and_kill(path: Path, delay: float) -> tuple[int, int]:
    proc = subprocess.Popen([sys.executable, str(HERE / "crash_writer.py"), str(path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    last = (0, 0)
    deadline = time.monotonic() + delay
    while (left := deadline - time.monotonic()) > 0:
        ready, _, _ = select.select([proc.stdout], [], [], left)
        if ready:
            line = proc.stdout.readline()
            if line.startswith("committed"):
                _, cam, imu = line.split()
                last = (int(cam), int(imu))
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    return last


def test_sigkill_at_random_moments(tmp_path):
    rng = random.Random(1234)
    survived = []
    for trial in range(TRIALS):
        path = tmp_path / f"s{trial}.zarr"
        cam_seen, imu_seen = _run_and_kill(path, rng.uniform(0.05, 0.6))
        report = check_store(path)
        assert report.ok, f"trial {trial}: {[str(p) for p in report.problems]}"
        r = SessionReader(path)
        assert r.status == "open"
        cam, imu = r.stream("cameras/d"), r.stream("imu/x")
        assert len(cam) >= cam_seen and len(imu) >= imu_seen  # nothing once committed is lost
        for i in range(len(cam)):
            color, depth = frame(i)
            np.testing.assert_array_equal(cam["depth"][i], depth)
            np.testing.assert_array_equal(cam["color"][i], color)
        np.testing.assert_array_equal(cam["frame_number"][:], np.arange(len(cam)))
        j = np.arange(len(imu))
        np.testing.assert_array_equal(imu["seq"][:], j)
        np.testing.assert_array_equal(imu["v"][:], np.stack([j * 0.5, -j, j / 3.0], -1))
        survived.append(len(cam))
    print(f"{TRIALS} SIGKILL trials, committed frames per trial: {survived}")
    assert sum(1 for n in survived if n > 0) >= TRIALS // 2  # the kills landed mid-recording, not before it
