"""Transports and the registry: transcripts, replay pacing, fake ptys, option validation."""

from __future__ import annotations

import struct
import time

import pytest

from phenorig.drivers.errors import DeviceDisconnectedError, DeviceInitError, UnknownDeviceError
from phenorig.drivers.fakes.vectornav import FakeVectorNav
from phenorig.drivers.registry import driver_class, open_device, parse_url
from phenorig.drivers.transports import (
    TO_DEVICE,
    FakeSerialTransport,
    ReplayTransport,
    SerialTransport,
    TranscriptWriter,
    read_transcript,
    write_transcript,
)


def test_transcript_round_trip_and_raw_files(tmp_path):
    with TranscriptWriter(tmp_path / "t.phtr") as w:
        w.write(10, b"abc")
        w.write(20, b"cmd", TO_DEVICE)
        w.write(30, b"")
    chunks = list(read_transcript(tmp_path / "t.phtr"))
    assert [(c.t_ns, c.direction, c.data) for c in chunks] == [(10, 0, b"abc"), (20, 1, b"cmd"), (30, 0, b"")]
    (tmp_path / "raw.bin").write_bytes(b"$VN...")
    (raw,) = read_transcript(tmp_path / "raw.bin")
    assert raw.data == b"$VN..." and raw.t_ns == 0


def test_truncated_transcript_is_an_error_naming_the_offset(tmp_path):
    p = write_transcript(tmp_path / "t.phtr", [(0, b"abcdef")])
    p.write_bytes(p.read_bytes()[:-2])
    with pytest.raises(DeviceInitError, match="truncated at byte"):
        list(read_transcript(p))
    with pytest.raises(DeviceInitError, match="cannot read transcript"):
        list(read_transcript(tmp_path / "missing.phtr"))


def test_replay_serves_chunks_at_their_pace(tmp_path):
    p = write_transcript(tmp_path / "t.phtr", [(0, b"a"), (200_000_000, b"b"), (400_000_000, b"c")])
    r = ReplayTransport(str(p), rate=2.0)  # twice as fast: 0.2 s in all
    t0 = time.monotonic()
    got = b""
    while not r.exhausted:
        data, _ = r.read(0.05)  # every read honours its timeout, even between chunks
        got += data
    assert got == b"abc" and 0.15 < time.monotonic() - t0 < 0.6
    r.write(b"ignored")
    assert r.writes_ignored == 1


def test_fake_pty_is_a_real_serial_port_and_its_unplug_is_a_disconnect():
    fake = FakeVectorNav(baud=115200, rate=100)
    t = FakeSerialTransport(fake, 115200)
    try:
        assert t.port.startswith("/dev/pts/")
        got = b""
        for _ in range(20):
            data, ts = t.read(0.1)
            got += data
            if b"$VNYMR" in got:
                break
        assert b"$VNYMR" in got and ts > 0  # the fake streams at once
        fake.unplug()
        with pytest.raises(DeviceDisconnectedError, match="disconnected"):
            for _ in range(50):
                t.read(0.05)
        with pytest.raises(DeviceDisconnectedError, match="unplugged"):
            t.reopen()
        fake.plug()
        t.reopen()
        assert t.read(0.5)[0]
    finally:
        t.close()


def test_missing_port_is_a_typed_error_with_the_fix():
    with pytest.raises(DeviceDisconnectedError, match="check the port name"):
        SerialTransport("/dev/ttyDOESNOTEXIST", 115200)


def test_record_option_taps_both_directions(tmp_path):
    path = tmp_path / "cap.phtr"
    with open_device(f"fake+vectornav://?output=YMR&rate=100&record={path}") as imu:
        # a loaded CI machine can take well over 0.3 s to start the fake; wait for a real record
        assert imu.read_one(timeout=10.0) is not None
    chunks = list(read_transcript(path))
    assert any(c.direction == TO_DEVICE and b"VNWRG" in c.data for c in chunks)
    assert any(c.direction == 0 and b"$VNYMR" in c.data for c in chunks)


@pytest.mark.parametrize("url, match", [
    ("vectornav:///dev/ttyUSB1?bogus=1", "bogus"),
    ("fake+vectornav://?rate=abc", "not a valid int"),
    ("replay+vectornav://", "names no transcript"),
    ("nmea-ts://", "names no port"),
    ("canimu://?interface=socketcan", "names no CAN channel"),
])
def test_url_errors(url, match):
    with pytest.raises((UnknownDeviceError, DeviceInitError), match=match):
        open_device(url)


def test_registry_names_the_classes():
    for driver, cls in [("zaber", "ZaberTurntable"), ("grbl", "GrblTurntable"), ("vectornav", "VectorNavIMU"),
                        ("nmea-ts", "TotalStation"), ("canimu", "CanIMU")]:
        k = driver_class(driver)
        assert k.__name__ == cls and hasattr(k, "from_url") and hasattr(k, "reconnect") and hasattr(k, "stats")
    u = parse_url("canimu://can0?interface=socketcan&dbc=/etc/phenorig/imu.dbc")
    assert (u.driver, u.host, u.options["dbc"]) == ("canimu", "can0", "/etc/phenorig/imu.dbc")


def test_chunk_header_is_little_endian_int64_uint8_uint32(tmp_path):
    p = write_transcript(tmp_path / "t.phtr", [(-1, b"xy")])
    blob = p.read_bytes()
    assert blob[:8] == b"PHTRSCR1" and struct.unpack("<qBI", blob[8:21]) == (-1, 0, 2) and blob[21:] == b"xy"
