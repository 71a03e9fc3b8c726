"""CAN IMU: the shipped DBC, the push decoder, the driver on a python-can virtual bus, candump replay."""

from __future__ import annotations

import math
import time

import can
import pytest
from drivers_testutil import count_example, read_for
from hypothesis import given, settings
from hypothesis import strategies as st

from phenorig.drivers.canimu import CanImuDecoder, default_dbc_path, load_dbc
from phenorig.drivers.errors import DeviceInitError, EndOfRecordingError, NoValidDataError, ParseError
from phenorig.drivers.fakes.canimu import encode_can_sample, synthetic_can_messages, write_can_log
from phenorig.drivers.registry import open_device

DB = load_dbc()


def test_shipped_dbc_has_the_signals_the_fake_uses():
    assert default_dbc_path().is_file()
    names = {s.name for m in DB.messages for s in m.signals}
    assert {"Yaw", "Pitch", "Roll", "GyroX", "GyroY", "GyroZ", "AccelX", "AccelY", "AccelZ", "TimeUs", "Counter"} <= names
    assert DB.get_message_by_name("IMU_Orientation").get_signal_by_name("Yaw").unit == "deg"


def test_decoder_assembles_samples_and_counts_what_it_cannot_use():
    msgs = encode_can_sample(DB, 7, 123_456, (10.0, -2.5, 1.25), (0.1, -0.2, 0.3), (0.5, 0.25, -9.8))
    junk = [can.Message(arbitration_id=0x7E0, data=b"\x01" * 8, is_extended_id=False),
            can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False)]  # short frame
    dec = CanImuDecoder(DB, errors="yield")
    out = dec.feed(junk + msgs)
    errors = [o for o in out if isinstance(o, ParseError)]
    (s,) = [o for o in out if not isinstance(o, ParseError)]
    assert len(errors) == 1 and dec.stats.frames_skipped == 1 and dec.stats.parse_errors == 1
    assert s.ypr_deg == pytest.approx((10.0, -2.5, 1.25)) and s.gyro_rad_s == pytest.approx((0.1, -0.2, 0.3))
    assert s.accel_m_s2 == pytest.approx((0.5, 0.25, -9.8)) and s.t_device_ns == 123_456_000
    assert all(math.isnan(v) for v in s.mag_gauss + s.quat)


def test_lost_frame_gives_an_incomplete_sample_with_nan():
    a = encode_can_sample(DB, 1, 0, (1.0, 2.0, 3.0), (0, 0, 0), (0, 0, -9.8))
    b = encode_can_sample(DB, 2, 10_000, (1.0, 2.0, 3.0), (0, 0, 0), (0, 0, -9.8))
    dec = CanImuDecoder(DB)
    out = dec.feed(a[:3] + b)  # sample 1 lost its accel frame
    assert len(out) == 2 and dec.stats.incomplete == 1
    assert all(math.isnan(v) for v in out[0].accel_m_s2) and out[1].seq == out[0].seq + 1


@settings(max_examples=40, deadline=None)
@given(ids=st.lists(st.integers(0, 0x7FF), max_size=10), datas=st.lists(st.binary(max_size=8), max_size=10),
       yaw=st.floats(-179, 179))
def test_random_frames_never_raise_and_never_hide_the_next_sample(ids, datas, yaw):
    count_example("garbage[canimu]")
    junk = [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in zip(ids, datas)]
    good = encode_can_sample(DB, 200, 1, (yaw, 0.0, 0.0), (0, 0, 0), (0, 0, -9.8))
    dec = CanImuDecoder(DB)
    out = dec.feed(junk + good) + dec.flush()
    assert out and out[-1].ypr_deg[0] == pytest.approx(yaw, abs=0.01)


def test_driver_on_a_virtual_bus():
    with open_device("fake+canimu://?fake_rate=100") as imu:
        assert imu.kind == "imu"
        imu.read_one(timeout=10.0)  # wait until the fake streams
        t0 = time.monotonic()
        recs = read_for(imu, 1.0)
        assert 60 <= len(recs) / (time.monotonic() - t0) <= 130
        assert all(b.seq == a.seq + 1 for a, b in zip(recs, recs[1:]))
        assert math.dist((0, 0, 0), recs[-1].accel_m_s2) == pytest.approx(9.81, abs=0.05)
        assert imu.stats()["incomplete"] == 0


def test_unknown_ids_and_dropped_frames_are_counted():
    with open_device("fake+canimu://?fake_rate=200&unknown_every=5&drop_every=41") as imu:
        read_for(imu, 0.5)
        st_ = imu.stats()
        assert st_["frames_skipped"] > 0 and st_["incomplete"] > 0 and st_["records"] > 50


def test_silent_bus_raises_no_valid_data():
    with open_device("fake+canimu://?nodata_s=0.4") as imu:
        imu.fake.pause()
        with pytest.raises(NoValidDataError, match="no valid CAN IMU data"):
            read_for(imu, 2.0)


@pytest.mark.parametrize("suffix", ["log", "asc"])
def test_replay_candump_log_and_asc(tmp_path, suffix):
    path = write_can_log(tmp_path / f"imu.{suffix}", synthetic_can_messages(DB, 100, rate=100.0))  # 1 s
    for rate, lo, hi in ((1.0, 0.8, 2.0), (0.0, 0.0, 0.6)):
        got = []
        t0 = time.monotonic()
        with open_device(f"replay+canimu://{path}?rate={rate}") as imu:
            with pytest.raises(EndOfRecordingError):
                while True:
                    got += imu.read(0.2)
        assert len(got) == 100 and got[-1].t_device_ns == 990_000_000
        assert lo <= time.monotonic() - t0 <= hi


def test_bad_dbc_and_missing_log_are_init_errors(tmp_path):
    (tmp_path / "bad.dbc").write_text("BO_ nonsense")
    with pytest.raises(DeviceInitError, match="bad.dbc"):
        open_device(f"fake+canimu://?dbc={tmp_path / 'bad.dbc'}")
    with pytest.raises(DeviceInitError, match="not found"):
        open_device(f"replay+canimu://{tmp_path}/nope.log")
