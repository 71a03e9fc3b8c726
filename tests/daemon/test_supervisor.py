"""Supervised readers: health states, reconnect with back-off, restart of a stuck reader."""

from __future__ import annotations

import time

from phenorig.daemon.config import SupervisorSection
from phenorig.daemon.supervisor import DEGRADED, OK, RECONNECTING, CameraReader, Rig, StreamReader

FAST = SupervisorSection(backoff_initial_s=0.05, backoff_max_s=0.2, stuck_timeout_s=0.6, read_timeout_s=0.1, silence_s=0.5, max_attempts=3)


def _until(pred, timeout=5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.02)
    return False


def test_stream_reader_reconnects_after_unplug_and_logs_the_gap(opener):
    plug = opener.add("synth+imu://a", "imu")
    rig = Rig({"imu": "synth+imu://a"}, config=FAST, opener=opener, kind_of=opener.kind_of).start()
    got = []
    try:
        r = rig.readers["imu"]
        assert isinstance(r, StreamReader)
        assert _until(lambda: r.state == OK)
        r.consumer = got.extend
        assert _until(lambda: len(got) > 20)
        plug.plugged.clear()
        assert _until(lambda: r.state == RECONNECTING)
        time.sleep(0.3)
        plug.plugged.set()
        assert _until(lambda: r.state == OK and r.reconnects == 1)
        n = len(got)
        assert _until(lambda: len(got) > n + 10)
        kinds = [e["kind"] for e in rig.log]
        assert kinds[-2:] == ["disconnect", "reconnect"]
        assert rig.log[-1]["gap_s"] >= 0.3
    finally:
        rig.close()


def test_garbage_marks_degraded_then_ok(opener):
    opener.add("synth+imu://g", "imu")
    rig = Rig({"imu": "synth+imu://g"}, config=FAST, opener=opener, kind_of=opener.kind_of).start()
    try:
        r = rig.readers["imu"]
        assert _until(lambda: r.state == OK)
        r.device.garbage = 40
        assert _until(lambda: r.state == DEGRADED and "garbage" in r.last_error)
        assert _until(lambda: r.state == OK, timeout=3)  # quiet again for silence_s
        assert r.status()["counters"]["checksum_errors"] == 40
    finally:
        rig.close()


def test_stuck_reader_is_restarted(opener):
    plug = opener.add("synth+cam://s", "camera")
    rig = Rig({"cam": "synth+cam://s"}, config=FAST, opener=opener, kind_of=opener.kind_of).start()
    try:
        cam = rig.readers["cam"]
        assert isinstance(cam, CameraReader)
        assert _until(lambda: cam.state == OK and cam.frames > 3)
        wedged = cam.device
        wedged.wedged.set()  # the SDK call never returns
        assert _until(lambda: cam.stuck_for() > 0)
        assert _until(lambda: cam.restarts > 0, timeout=4)  # the rig's monitor restarts it
        assert _until(lambda: plug.opens == 2) and cam.restarts == 1  # reopened by the new reader thread
        assert _until(lambda: cam.state == OK)
        frames = cam.frames
        assert _until(lambda: cam.frames > frames + 3)
        assert any(e["kind"] == "restart" for e in rig.log)
    finally:
        wedged.release.set()
        rig.close()


def test_device_absent_at_start_is_retried_with_backoff(opener):
    plug = opener.add("synth+cam://late", "camera")
    plug.plugged.clear()
    rig = Rig({"cam": "synth+cam://late"}, config=FAST, opener=opener, kind_of=opener.kind_of).start()
    try:
        cam = rig.readers["cam"]
        assert _until(lambda: cam.state == "failed", timeout=3)  # max_attempts=3 in a row
        opens = plug.opens
        time.sleep(0.5)
        assert 1 <= plug.opens - opens <= 4  # backed off to backoff_max_s, still retrying
        plug.plugged.set()
        assert _until(lambda: cam.state == OK)
    finally:
        rig.close()


def test_capture_on_demand_only_frames_after_the_request(opener):
    opener.add("synth+cam://c", "camera")
    rig = Rig({"cam": "synth+cam://c"}, config=FAST, opener=opener, kind_of=opener.kind_of).start()
    try:
        cam = rig.readers["cam"]
        assert _until(lambda: cam.state == OK)
        cam.mode = "on_demand"
        t0 = time.monotonic_ns()
        frames = cam.capture(3, timeout=2.0)
        assert len(frames) == 3 and all(f.t_host_ns >= t0 for f in frames)
        assert [f.frame_number for f in frames] == sorted(f.frame_number for f in frames)
    finally:
        rig.close()
