"""Zaber ASCII: the parser on known lines, and ZaberTurntable against FakeZaber on a pty."""

from __future__ import annotations

import math
import time

import pytest
from drivers_testutil import hw_urls

from phenorig.drivers.errors import (
    ChecksumError,
    DeviceDisconnectedError,
    DeviceRejectedError,
    DeviceTimeoutError,
    HomingRequiredError,
    MotionError,
    NoValidDataError,
    UnknownDeviceError,
)
from phenorig.drivers.parsing import lrc8
from phenorig.drivers.registry import open_device
from phenorig.drivers.zaber import ZaberParser, encode_command, encode_reply

FAST = "max_speed=720&max_accel=7200"


def test_parser_reads_replies_info_alerts_ids_and_checksums():
    p = ZaberParser()
    body = "01 1 OK IDLE -- 0"
    line = f"@{body}:{lrc8(body.encode()):02X}\r\n".encode()
    recs = p.feed(b"\x00\xffjunk" + line + b"@01 1 07 RJ IDLE WR BADDATA\r\n#01 1 07 Info text here\r\n!01 1 IDLE --\r\n")
    assert [r.kind for r in recs] == ["reply", "reply", "info", "alert"]
    assert recs[0].data == "0" and recs[0].msg_id is None
    assert recs[1].reply == "RJ" and recs[1].msg_id == 7 and recs[1].flag == "WR" and recs[1].data == "BADDATA"
    assert recs[2].data == "Info text here"
    assert p.stats.bytes_skipped == 6


@pytest.mark.parametrize("line", [
    b"@01 0 OK IDLE -- 0:8D\r\n",  # published examples (Zaber's MATLAB library, zaber-serial tests)
    b"@01 0 OK IDLE -- 7z:0C\r\n",
    b"@1 3 9 OK IDLE -- 0:61\r\n",
])
def test_published_checksums_verify(line):
    p = ZaberParser()
    (r,) = p.feed(line)
    assert r.kind == "reply" and p.stats.checksum_errors == 0


def test_bad_checksum_is_counted():
    p = ZaberParser(errors="yield")
    out = p.feed(b"@01 1 OK IDLE -- 0:00\r\n@01 1 OK IDLE -- 5\r\n")
    assert isinstance(out[0], ChecksumError) and out[1].data == "5"
    assert p.stats.checksum_errors == 1


def test_encoders_round_trip_with_ids_and_checksums():
    assert encode_command(1, 1, "move abs 100", msg_id=3) == b"/1 1 03 move abs 100\r\n"
    line = encode_reply(2, 1, status="BUSY", flag="NI", data="-42", msg_id=99, checksum=True)
    (r,) = ZaberParser().feed(line)
    assert (r.device, r.axis, r.msg_id, r.status, r.flag, r.data) == (2, 1, 99, "BUSY", "NI", "-42")


@pytest.mark.parametrize("url", hw_urls("zaber", f"fake+zaber://?{FAST}"))
def test_home_move_and_position_samples(url):
    with open_device(url) as tt:
        assert tt.kind == "turntable"
        tt.home(timeout=10)
        assert not tt.needs_homing()
        tt.move_to(90.0)
        s = tt.wait_idle(timeout=10)
        assert s.angle_deg == pytest.approx(90.0, abs=1e-3) and not s.busy
        tt.move_by(-30.0)
        assert tt.wait_idle(10).angle_deg == pytest.approx(60.0, abs=1e-3)
        samples = tt.drain_samples()
        assert len(samples) >= 3
        assert all(b.t_host_ns >= a.t_host_ns for a, b in zip(samples, samples[1:]))
        assert any(s.busy for s in samples), "the move's trace was not sampled"
        assert set(samples[0].to_fields()) == {"t_host_ns", "angle_deg", "commanded_deg", "busy"}
        assert tt.stats()["checksum_errors"] == 0


def test_counts_per_rev_read_from_the_stage_and_speed_written():
    with open_device(f"fake+zaber://?{FAST}&fake_counts_per_rev=12800&speed=180&checksum=1") as tt:
        assert tt.counts_per_rev == 12800
        fake = tt.link.transport.fake
        assert fake.axis.vmax == pytest.approx(180.0, rel=1e-3)
        tt.move_to(45.0)
        assert tt.wait_idle(5).angle_deg == pytest.approx(45.0, abs=0.03)
        assert any(c.startswith("move abs 1600") for c in fake.commands)


def test_require_homing_rejects_moves_until_home():
    with open_device(f"fake+zaber://?require_homing=1&{FAST}") as tt:
        assert tt.needs_homing()
        with pytest.raises(HomingRequiredError, match="home"):
            tt.move_to(10.0)
        tt.home(timeout=10)
        assert not tt.needs_homing()
        tt.move_to(10.0)
        assert tt.wait_idle(5).angle_deg == pytest.approx(10.0, abs=1e-3)


def test_stall_raises_motion_error_with_the_flag():
    with open_device(f"fake+zaber://?stall_at_deg=20&{FAST}") as tt:
        tt.move_to(80.0)
        with pytest.raises(MotionError) as exc:
            tt.wait_idle(5)
        assert exc.value.code == "FS"
        assert exc.value.position_deg == pytest.approx(20.0, abs=0.01)


def test_reject_carries_the_device_reason():
    with open_device(f"fake+zaber://?{FAST}") as tt:
        tt.link.transport.fake.reject_next("move", "BADDATA")
        with pytest.raises(DeviceRejectedError) as exc:
            tt.move_to(10.0)
        assert exc.value.code == "BADDATA" and "out of range" in exc.value.meaning


def test_swallowed_reply_is_retried_and_a_late_reply_never_confused():
    with open_device(f"fake+zaber://?{FAST}&reply_timeout=0.2") as tt:
        fake = tt.link.transport.fake
        fake.swallow_next(1)
        s = tt.position()  # idempotent query: re-sent once after the timeout
        assert s.angle_deg == 0.0
        assert tt.stats()["timeouts"] == 1
        fake.swallow_next(5)
        with pytest.raises(DeviceTimeoutError, match="no reply"):
            tt.position()


def test_rotate_then_stop_keeps_position():
    with open_device(f"fake+zaber://?{FAST}") as tt:
        tt.rotate(90.0)
        time.sleep(0.3)
        moving = tt.position()
        assert moving.busy and moving.angle_deg > 5
        s = tt.stop()
        assert not s.busy and s.angle_deg > moving.angle_deg
        assert tt.position().angle_deg == pytest.approx(s.angle_deg)


def test_wrong_baud_rate_says_check_baud_rate():
    with pytest.raises(NoValidDataError, match=r"no valid Zaber ASCII data on .* check baud rate"):
        open_device("fake+zaber://?baud=9600&device_baud=115200&reply_timeout=0.3")


def test_unknown_option_is_an_error():
    with pytest.raises(UnknownDeviceError, match="bogus"):
        open_device("fake+zaber://?bogus=1")
    with pytest.raises(UnknownDeviceError, match="stall_at_deg"):
        open_device("zaber:///dev/ttyUSB0?stall_at_deg=3")  # fake knobs only on fake URLs


def test_unplug_raises_disconnected_and_reconnect_restores():
    with open_device(f"fake+zaber://?{FAST}") as tt:
        fake = tt.link.transport.fake
        tt.move_to(30.0)
        tt.wait_idle(5)
        fake.unplug()
        with pytest.raises(DeviceDisconnectedError):
            tt.position()
        with pytest.raises(DeviceDisconnectedError, match="did not come back"):
            tt.reconnect(attempts=2, backoff_s=0.05)
        fake.plug()
        tt.reconnect(attempts=3, backoff_s=0.05)
        assert tt.position().angle_deg == pytest.approx(30.0, abs=1e-3)
        assert tt.stats()["reconnects"] == 1
        assert math.isfinite(tt.position().angle_deg)
