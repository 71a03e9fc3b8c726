"""GRBL 1.1: the parser on known lines, and GrblTurntable against FakeGrbl on a pty."""

from __future__ import annotations

import time

import pytest
from drivers_testutil import hw_urls

from phenorig.drivers.errors import (
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceRejectedError,
    DeviceTimeoutError,
    HomingRequiredError,
    MotionError,
    NoValidDataError,
)
from phenorig.drivers.grbl import GrblParser, encode_banner
from phenorig.drivers.registry import open_device

FAST = "steps_per_deg=36.39&speed=360&max_speed=720&max_accel=7200"


def test_parser_reads_every_kind_of_line():
    p = GrblParser()
    data = (encode_banner() + b"[MSG:'$H'|'$X' to unlock]\r\nok\r\nerror:9\r\nALARM:3\r\n"
            b"<Hold:0|MPos:12.500,0.000,0.000|FS:0,0|WCO:0.000,0.000,0.000>\r\n$100=36.390\r\n\x13\x11junk ok\r\n")
    recs = p.feed(data)
    kinds = [r.kind for r in recs]
    assert kinds == ["banner", "msg", "ok", "error", "alarm", "status", "setting", "ok"]
    assert recs[0].text == "1.1h" and recs[3].code == 9 and "alarm or jog" in recs[3].text
    assert recs[4].code == 3 and "re-home" in recs[4].text
    assert (recs[5].state, recs[5].substate, recs[5].mpos[0]) == ("Hold", "0", 12.5)
    assert recs[6].code == 100 and recs[6].text == "36.390"
    assert p.stats.bytes_skipped == 2 + 7  # the banner's leading blank line, the junk glued before ok


def test_not_a_grbl_line_is_counted():
    p = GrblParser(errors="yield")
    out = p.feed(b"<Bogus|MPos:1,2,3>\r\nok\r\n")
    assert out[-1].kind == "ok" and p.stats.parse_errors == 1


@pytest.mark.parametrize("url", hw_urls("grbl", f"fake+grbl://?{FAST}"))
def test_move_and_samples_in_degrees(url):
    with open_device(url) as tt:
        assert tt.version.startswith("1.1")
        tt.home(timeout=10)
        tt.move_to(90.0)
        s = tt.wait_idle(10)
        assert s.angle_deg == pytest.approx(90.0, abs=0.05)
        tt.move_by(-45.0)
        assert tt.wait_idle(10).angle_deg == pytest.approx(45.0, abs=0.05)
        samples = tt.drain_samples()
        assert any(x.busy for x in samples) and samples[-1].angle_deg == pytest.approx(45.0, abs=0.05)


def test_units_map_to_degrees_through_the_controllers_steps_per_unit():
    # $100=80 steps/mm on the controller, the table needs 36.39 steps/deg: 1 deg = 0.45488 units
    with open_device(f"fake+grbl://?{FAST}&fake_steps_per_unit=80") as tt:
        assert tt.steps_per_unit == 80.0
        tt.move_to(30.0)
        tt.wait_idle(5)
        fake = tt.link.transport.fake
        assert fake.axis.pos == pytest.approx(30.0 * 36.39 / 80.0, abs=1e-3)
        assert fake.angle_deg == pytest.approx(30.0, abs=0.01)


def test_alarm_at_start_needs_homing_then_home_clears_it():
    with open_device(f"fake+grbl://?{FAST}&require_homing=1") as tt:
        assert tt.needs_homing()
        with pytest.raises(HomingRequiredError) as exc:
            tt.move_to(10.0)
        assert exc.value.code == 9
        tt.home(timeout=10)
        assert not tt.needs_homing()
        tt.move_to(10.0)
        assert tt.wait_idle(5).angle_deg == pytest.approx(10.0, abs=0.05)


def test_error_code_carries_grbls_meaning():
    with open_device(f"fake+grbl://?{FAST}&reject=G90:20") as tt:
        with pytest.raises(DeviceRejectedError) as exc:
            tt.move_to(10.0)
        assert exc.value.code == 20 and "unsupported" in exc.value.meaning


def test_lost_ok_times_out():
    with open_device(f"fake+grbl://?{FAST}&reply_timeout=0.3") as tt:
        tt.link.transport.fake.swallow_next(1)
        with pytest.raises(DeviceTimeoutError, match="'ok'"):
            tt.move_to(5.0)


def test_jammed_table_is_a_stall():
    with open_device(f"fake+grbl://?{FAST}&stall_at_deg=15&stall_s=0.4") as tt:
        tt.move_to(60.0)
        with pytest.raises(MotionError, match="stalled") as exc:
            tt.wait_idle(5)
        assert exc.value.position_deg == pytest.approx(15.0, abs=0.1)


def test_rotate_is_a_jog_and_stop_cancels_it():
    with open_device(f"fake+grbl://?{FAST}") as tt:
        tt.rotate(180.0)
        time.sleep(0.3)
        assert tt.position().flags == "Jog"
        s = tt.stop()
        assert not s.busy and s.angle_deg > 10
        assert tt.position().flags == "Idle" and tt.last_alarm is None


def test_stop_during_a_move_holds_then_resets_without_losing_position():
    with open_device("fake+grbl://?steps_per_deg=36.39&speed=90&max_accel=7200") as tt:
        tt.move_to(300.0)
        time.sleep(0.4)
        s = tt.stop()
        assert 5 < s.angle_deg < 300
        assert tt.last_alarm is None and not tt.needs_homing()  # no ALARM:3: position kept
        tt.move_to(0.0)
        assert tt.wait_idle(10).angle_deg == pytest.approx(0.0, abs=0.05)


def test_missing_steps_per_deg_is_an_init_error():
    with pytest.raises(DeviceInitError, match="steps_per_deg"):
        open_device("fake+grbl://")


def test_wrong_baud_rate_says_check_baud_rate():
    with pytest.raises(NoValidDataError, match=r"no valid GRBL data .* check baud rate"):
        open_device("fake+grbl://?steps_per_deg=36.39&baud=9600&device_baud=115200&boot_s=0.4")


def test_unplug_and_reconnect():
    with open_device(f"fake+grbl://?{FAST}") as tt:
        tt.move_to(20.0)
        tt.wait_idle(5)
        fake = tt.link.transport.fake
        fake.unplug()
        with pytest.raises(DeviceDisconnectedError):
            tt.position()
        fake.plug()
        tt.reconnect(attempts=3, backoff_s=0.05)
        assert tt.position().angle_deg == pytest.approx(20.0, abs=0.05)


def test_hold_and_resume_finish_the_move():
    with open_device("fake+grbl://?steps_per_deg=36.39&speed=120&max_accel=7200") as tt:
        tt.move_to(90.0)
        time.sleep(0.2)
        tt.hold()
        time.sleep(0.2)
        held = tt.position()
        assert held.flags == "Hold" and 0 < held.angle_deg < 90
        with pytest.raises(MotionError, match="feed hold"):
            tt.wait_idle(2)
        tt.resume()
        assert tt.wait_idle(5).angle_deg == pytest.approx(90.0, abs=0.05)
