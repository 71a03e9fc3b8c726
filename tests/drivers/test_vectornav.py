"""VectorNav VN-100: the real capture, checksums, binary packets, and VectorNavIMU against FakeVectorNav."""

from __future__ import annotations

import math
import struct
import time

import pytest
from drivers_testutil import VN100_LOG, hw_urls, read_for

from phenorig.drivers.errors import (
    ChecksumError,
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceRejectedError,
    EndOfRecordingError,
    NoValidDataError,
)
from phenorig.drivers.parsing import crc16_ccitt, xor8
from phenorig.drivers.registry import open_device
from phenorig.drivers.transports import write_transcript
from phenorig.drivers.vectornav import (
    DEFAULT_BINARY_MASK,
    VectorNavParser,
    VnError,
    VnReply,
    encode_binary,
    encode_command,
    encode_vnymr,
)

needs_realdata = pytest.mark.skipif(not VN100_LOG.is_file(), reason=f"real VN-100 capture {VN100_LOG} is absent (../shared not mounted)")


@needs_realdata
def test_real_capture_decodes_completely_with_zero_checksum_errors():
    data = VN100_LOG.read_bytes()
    p = VectorNavParser()
    recs = p.feed(data) + p.flush()
    assert len(recs) == 975 == data.count(b"$VNYMR")
    assert p.stats.checksum_errors == 0 and p.stats.parse_errors == 0 and p.stats.bytes_skipped == 0
    first = recs[0]
    assert first.ypr_deg == (170.786, -5.153, 9.880)
    assert first.mag_gauss == (-0.1957, 0.2218, 0.6401)
    assert first.accel_m_s2 == (-0.952, -2.181, -9.775)
    assert first.gyro_rad_s == (-0.074567, 0.621957, -1.272982)
    assert all(math.isnan(q) for q in first.quat)
    # gravity: |accel| of a sensor held by hand stays near 1 g on average
    g = sum(math.dist((0, 0, 0), r.accel_m_s2) for r in recs) / len(recs)
    assert 8.5 < g < 11.0


@needs_realdata
def test_real_capture_split_at_every_byte():
    data = VN100_LOG.read_bytes()[:6000]
    whole = VectorNavParser().feed(data)
    p = VectorNavParser()
    split = [r for i in range(len(data)) for r in p.feed(data[i : i + 1])]
    assert [r.ypr_deg for r in split] == [r.ypr_deg for r in whole] and len(whole) > 40


@needs_realdata
def test_our_encoder_reproduces_the_real_bytes():
    line = VN100_LOG.read_bytes().split(b"\n")[0] + b"\n"
    (r,) = VectorNavParser().feed(line)
    ours = encode_vnymr(r.ypr_deg, r.mag_gauss, r.accel_m_s2, r.gyro_rad_s)
    assert ours.rstrip(b"\r\n") == line.rstrip(b"\n")


@pytest.mark.parametrize("line", [b"$VNRRG,01,VN-100_v4*47", b"$VNRRG,02,4*69", b"$VNRRG,01,VN-100T-CR*32",
                                  b"$VNRRG,03,066F00383733335843124251*2E"])
def test_published_register_replies_verify(line):  # replies quoted in public VN-100 code and docs
    p = VectorNavParser()
    (r,) = p.feed(line + b"\r\n")
    assert isinstance(r, VnReply) and p.stats.checksum_errors == 0


def test_checksum_variants_crc16_and_bypass():
    assert crc16_ccitt(b"123456789") == 0x31C3  # CRC-16/XMODEM check value, the VN-100's CRC
    body = b"VNRRG,07,200"
    assert xor8(body) == int(encode_command("VNRRG,07,200")[-4:-2], 16)
    p = VectorNavParser(errors="yield")
    out = p.feed(encode_command("VNRRG,07,200", "crc") + encode_command("VNRRG,07,200", "none")
                 + b"$VNRRG,07,200*00\r\n" + b"$VNRRG,07,200*0000\r\n")
    assert isinstance(out[0], VnReply) and out[0].values == ("200",)
    assert isinstance(out[1], VnReply) and p.bypassed == 1
    assert isinstance(out[2], ChecksumError) and isinstance(out[3], ChecksumError)
    assert p.stats.checksum_errors == 2


def test_vnerr_is_parsed_with_its_meaning():
    (e,) = VectorNavParser().feed(encode_command("VNERR,03"))
    assert isinstance(e, VnError) and e.code == 3 and "checksum" in e.meaning


def test_binary_packet_layout_and_crc():
    values = {"TimeStartup": 1_234_567_890, "YawPitchRoll": (10.0, -2.0, 1.0), "Quaternion": (0.0, 0.0, 0.0871557, 0.9961947),
              "AngularRate": (0.01, 0.02, 0.03), "Accel": (0.1, 0.2, -9.8), "MagPres": (0.2, 0.0, 0.45, 24.0, 101.3)}
    pkt = encode_binary(values)
    assert pkt[0] == 0xFA and pkt[1] == 0x01 and struct.unpack("<H", pkt[2:4])[0] == DEFAULT_BINARY_MASK
    assert len(pkt) == 1 + 1 + 2 + (8 + 12 + 16 + 12 + 12 + 20) + 2
    assert crc16_ccitt(pkt[1:]) == 0
    p = VectorNavParser()
    (r,) = p.feed(b"\xfa\x01garbage" + pkt)  # a false sync byte before the packet
    assert r.t_device_ns == 1_234_567_890 and r.ypr_deg[0] == pytest.approx(10.0)
    assert r.accel_m_s2[2] == pytest.approx(-9.8) and r.mag_gauss[2] == pytest.approx(0.45)
    assert r.temp_c == pytest.approx(24.0) and r.pressure_kpa == pytest.approx(101.3, rel=1e-6)
    bad = pkt[:10] + bytes([pkt[10] ^ 0x40]) + pkt[11:]
    p2 = VectorNavParser()
    assert p2.feed(bad + pkt) and p2.stats.checksum_errors >= 1


@pytest.mark.parametrize("url", hw_urls("vectornav", "fake+vectornav://?output=YMR&rate=200"))
def test_streams_ymr_at_200_hz(url):
    with open_device(url) as imu:
        assert imu.kind == "imu" and imu.model.startswith("VN-100")
        imu.read_one(timeout=10.0)  # settle: wait for the first record after configuration
        t0 = time.monotonic()
        recs = read_for(imu, 1.0)
        dt = time.monotonic() - t0
        assert 120 <= len(recs) / dt <= 230  # 200 Hz; slack for a loaded CI host
        r = recs[-1]
        assert math.dist((0, 0, 0), r.accel_m_s2) == pytest.approx(9.81, abs=0.1)
        assert set(r.to_fields()) == {"t_host_ns", *type(r).FIELDS}
        assert imu.stats()["checksum_errors"] == 0


def test_configuration_is_written_and_verified_by_echo():
    with open_device("fake+vectornav://?output=QMR&rate=50&checksum=crc") as imu:
        fake = imu.link.transport.fake
        assert "VNWRG,07,50" in fake.commands and "VNWRG,06,8" in fake.commands
        recs = read_for(imu, 0.5)
        assert recs and all(r.source == "VNQMR" for r in recs[-5:])
        q = recs[-1].quat
        assert math.sqrt(sum(v * v for v in q)) == pytest.approx(1.0, abs=1e-4)
        assert all(math.isnan(v) for v in recs[-1].ypr_deg)


def test_binary_output_has_device_time():
    with open_device("fake+vectornav://?output=BIN&rate=100") as imu:
        recs = [r for r in read_for(imu, 0.6) if r.source == "binary"]
        assert len(recs) > 20
        dts = [b.t_device_ns - a.t_device_ns for a, b in zip(recs, recs[1:])]
        assert sorted(dts)[len(dts) // 2] == pytest.approx(10_000_000, rel=0.01)
        assert "VNWRG,75,1,8,01,0539" in imu.link.transport.fake.commands


def test_vnerr_reply_raises_with_code_and_meaning():
    with pytest.raises(DeviceRejectedError) as exc:
        open_device("fake+vectornav://?output=YMR&rate=40&reject=7")
    assert exc.value.code == 7 and "invalid parameter" in exc.value.meaning


def test_invalid_rate_is_refused_before_the_device_is_asked():
    with pytest.raises(DeviceInitError, match="rate=300"):
        open_device("fake+vectornav://?rate=300")


def test_lost_reply_is_retried():
    with open_device("fake+vectornav://?output=YMR&rate=40&swallow=1&reply_timeout=0.3") as imu:
        assert imu.stats()["timeouts"] == 1
        assert read_for(imu, 0.3)


def test_wrong_baud_rate_says_check_baud_rate():
    with pytest.raises(NoValidDataError, match=r"no valid VectorNav data on .* check baud rate"):
        open_device("fake+vectornav://?baud=115200&device_baud=921600&reply_timeout=0.3")


def test_garbage_in_a_stream_only_counts_and_the_watchdog_fires_on_silence_with_garbage():
    with open_device("fake+vectornav://?output=YMR&rate=100&garbage=9") as imu:
        recs = read_for(imu, 0.5)
        assert len(recs) > 30 and imu.stats()["bytes_skipped"] > 0
    with open_device("fake+vectornav://?nodata_s=0.5&fake_rate=40") as imu:
        imu.link.transport.fake.registers[6] = ["0"]  # the sensor goes quiet
        with pytest.raises(NoValidDataError, match="nothing received"):
            read_for(imu, 2.0)


def test_unplug_raises_disconnected_and_reconnect_reconfigures():
    with open_device("fake+vectornav://?output=YMR&rate=100") as imu:
        fake = imu.link.transport.fake
        assert read_for(imu, 0.2)
        fake.unplug()
        with pytest.raises(DeviceDisconnectedError):
            read_for(imu, 1.0)
        fake.plug()
        imu.reconnect(attempts=3, backoff_s=0.05)
        assert len(read_for(imu, 0.5)) > 20
        assert fake.commands.count("VNWRG,07,100") == 2


def test_replay_framed_transcript_at_its_pace_and_fast(tmp_path):
    from phenorig.drivers.fakes.vectornav import encode_sample

    chunks = [(i * 5_000_000, encode_sample("YMR", i * 0.005)) for i in range(400)]  # 2 s at 200 Hz
    path = write_transcript(tmp_path / "vn.phtr", chunks)
    for rate, lo, hi in ((4.0, 0.45, 1.5), (0.0, 0.0, 1.0)):
        t0 = time.monotonic()
        got = []
        with open_device(f"replay+vectornav://{path}?rate={rate}") as imu:
            with pytest.raises(EndOfRecordingError):
                while True:
                    got += imu.read(0.2)
        assert len(got) == 400
        assert lo <= time.monotonic() - t0 <= hi


@needs_realdata
def test_replay_raw_capture():
    n = 0
    with open_device(f"replay+vectornav://{VN100_LOG}?rate=0") as imu:
        with pytest.raises(EndOfRecordingError):
            while True:
                n += len(imu.read(0.2))
        assert imu.stats()["checksum_errors"] == 0
    assert n == 975
