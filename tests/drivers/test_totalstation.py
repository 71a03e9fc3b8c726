"""NMEA total station: PJK/GGK/GGA parsing (both date layouts), and TotalStation against its fake."""

from __future__ import annotations

import calendar
import math
import time

import pynmea2
import pytest
from drivers_testutil import hw_urls, read_for

from phenorig.drivers.errors import DeviceDisconnectedError, EndOfRecordingError, ParseError
from phenorig.drivers.nmea import NmeaParser, encode_gga, encode_ggk, encode_pjk
from phenorig.drivers.registry import open_device
from phenorig.drivers.totalstation import enu_from_geodetic
from phenorig.drivers.transports import write_transcript

# from Trimble's NMEA-0183 reference (PJK: Jan 11th 2012 in mmddyy; GGK: May 19th 2010)
PJK = b"$PTNL,PJK,202831.50,011112,+805083.350,N,+388997.346,E,10,09,1.5,GHT+25.478,M*77\r\n"
GGK = b"$PTNL,GGK,102939.00,051910,5000.97323841,N,00827.62010742,E,5,09,1.9,EHT150.790,M*73\r\n"
GGA = b"$GPGGA,172814.0,3723.46587704,N,12202.26957864,W,2,6,1.2,18.893,M,-25.669,M,2.0,0031*4F\r\n"


def _utc(y, mo, d, tod):
    return calendar.timegm((y, mo, d, 0, 0, 0)) * 1_000_000_000 + round(tod * 1e9)


def test_trimble_examples_parse_with_mmddyy_dates():
    recs = NmeaParser().feed(PJK + GGK + GGA)
    pjk, ggk, gga = recs
    assert (pjk.x_m, pjk.y_m, pjk.z_m) == (388997.346, 805083.350, 25.478)
    assert (pjk.quality, pjk.satellites, pjk.hdop) == (10, 9, 1.5)
    assert pjk.t_device_ns == _utc(2012, 1, 11, 20 * 3600 + 28 * 60 + 31.5)
    assert ggk.lat_deg == pytest.approx(50 + 0.97323841 / 60) and ggk.lon_deg == pytest.approx(8 + 27.62010742 / 60)
    assert ggk.height_m == 150.790 and ggk.fix == 2  # Trimble quality 5 = SBAS
    assert ggk.t_device_ns == _utc(2010, 5, 19, 10 * 3600 + 29 * 60 + 39)
    assert math.isnan(pjk.lat_deg) and math.isnan(ggk.x_m)
    assert gga.t_device_ns == _utc(2010, 5, 19, 17 * 3600 + 28 * 60 + 14)  # date carried from the GGK


def test_gga_agrees_with_pynmea2():
    (ours,) = NmeaParser().feed(GGA)
    ref = pynmea2.parse(GGA.decode().strip())
    assert ours.lat_deg == pytest.approx(ref.latitude, abs=1e-9)
    assert ours.lon_deg == pytest.approx(ref.longitude, abs=1e-9)
    assert ours.quality == ref.gps_qual and ours.satellites == int(ref.num_sats) and ours.hdop == float(ref.horizontal_dil)
    assert ours.height_m == pytest.approx(float(ref.altitude) + float(ref.geo_sep))
    assert ours.utc_time_s == 17 * 3600 + 28 * 60 + 14


def test_pynmea2_misreads_the_trimble_date_and_lacks_pjk_which_is_why_we_parse_them():
    import datetime

    body = "PTNL,GGK,102939.00,010312,5000.97323841,N,00827.62010742,E,5,09,1.9,EHT150.790,M"
    line = f"${body}*{pynmea2.NMEASentence.checksum(body):02X}"
    assert pynmea2.parse(line).datestamp == datetime.date(2012, 3, 1)  # ddmmyy: wrong for Trimble
    (ours,) = NmeaParser().feed(line.encode() + b"\r\n")
    assert ours.t_device_ns // 86_400_000_000_000 == calendar.timegm((2012, 1, 3, 0, 0, 0)) // 86400  # January 3rd
    pjk = pynmea2.parse(PJK.decode().strip())
    assert type(pjk).__name__ == "TNL" and not hasattr(pjk, "northing")  # no PJK parser in pynmea2 1.19


@pytest.mark.parametrize("layout", ["mmddyy", "ddmmyy"])
def test_both_date_layouts(layout):
    line = encode_pjk(3600.0, (2026, 6, 3), 100.0, 200.0, 3.0, date_format=layout)
    assert (b",060326," if layout == "mmddyy" else b",030626,") in line
    (r,) = NmeaParser(date_format=layout).feed(line)
    assert r.t_device_ns == _utc(2026, 6, 3, 3600.0)
    (wrong,) = NmeaParser(date_format="ddmmyy" if layout == "mmddyy" else "mmddyy").feed(line)
    assert wrong.t_device_ns == _utc(2026, 3, 6, 3600.0)  # the other layout silently means March 6th
    p = NmeaParser(date_format="mmddyy", errors="yield")
    (bad,) = p.feed(encode_pjk(0.0, (2026, 6, 25), 1.0, 2.0, 3.0, date_format="ddmmyy"))  # 250626: no month 25
    assert isinstance(bad, ParseError) and p.stats.parse_errors == 1


def test_bad_checksum_and_garbage_are_counted():
    p = NmeaParser(errors="yield")
    bad = PJK.replace(b"*77", b"*78")
    out = p.feed(b"\xff\xfe$GP" + bad + b"noise" + PJK)
    assert out[-1].x_m == 388997.346 and p.stats.checksum_errors == 1 and p.stats.bytes_skipped > 0


def test_enu_of_a_metre_north():
    e, n, u = enu_from_geodetic(50.0 + 1 / 111_229.0, 6.0, 100.0, (50.0, 6.0, 100.0))
    assert n == pytest.approx(1.0, abs=0.01) and abs(e) < 1e-6 and abs(u) < 1e-3


@pytest.mark.parametrize("url", hw_urls("nmea-ts", "fake+nmea-ts://"))
def test_streams_pjk_at_20_hz(url):
    with open_device(url) as ts:
        assert ts.kind == "totalstation"
        ts.read_one(timeout=10.0)  # wait until the fake streams
        t0 = time.monotonic()
        recs = read_for(ts, 1.0)
        rate = len(recs) / (time.monotonic() - t0)
        assert 12 <= rate <= 25  # 20 Hz; slack for a loaded CI host
        r = recs[-1]
        assert math.hypot(r.x_m - 1000.0, r.y_m - 5000.0) == pytest.approx(5.0, abs=1e-3)
        assert r.fix == 4 and r.t_device_ns > 0
        assert set(r.to_fields()) == {"t_host_ns", *type(r).FIELDS}


def test_geodetic_sentences_become_local_metres_from_the_origin():
    from phenorig.drivers.fakes.totalstation import ORIGIN

    url = f"fake+nmea-ts://?sentences=PJK,GGA&origin={ORIGIN[0]},{ORIGIN[1]},{ORIGIN[2]}"
    with open_device(url) as ts:
        recs = read_for(ts, 0.5)
        pjk = [r for r in recs if r.sentence == "PJK"][-1]
        gga = [r for r in recs if r.sentence == "GGA" and r.utc_time_s == pjk.utc_time_s][-1]
        # the fake puts ORIGIN at grid (1000, 5000, 100): the two must agree to a few mm
        assert gga.x_m == pytest.approx(pjk.x_m - 1000.0, abs=0.02)
        assert gga.y_m == pytest.approx(pjk.y_m - 5000.0, abs=0.02)
        assert gga.z_m == pytest.approx(pjk.z_m - 100.0, abs=0.01)


def test_fake_with_other_date_layout():
    with open_device("fake+nmea-ts://?date_format=ddmmyy") as ts:
        r = read_for(ts, 0.3)[-1]
        assert r.t_device_ns // 86_400_000_000_000 == calendar.timegm((2026, 6, 3, 0, 0, 0)) // 86400


def test_replay_and_unplug(tmp_path):
    from phenorig.drivers.fakes.totalstation import encode_epoch

    path = write_transcript(tmp_path / "ts.phtr", [(i * 50_000_000, encode_epoch(i * 0.05)) for i in range(40)])
    got = []
    with open_device(f"replay+nmea-ts://{path}?rate=0") as ts:
        with pytest.raises(EndOfRecordingError):
            while True:
                got += ts.read(0.2)
    assert len(got) == 40
    with open_device("fake+nmea-ts://") as ts:
        fake = ts.link.transport.fake
        fake.unplug()
        with pytest.raises(DeviceDisconnectedError):
            read_for(ts, 1.0)
        fake.plug()
        ts.reconnect(attempts=3, backoff_s=0.05)
        assert read_for(ts, 0.3)


def test_encoders_match_the_checksums_pynmea2_computes():
    for line in (encode_pjk(1.0, (2026, 1, 2), 1.0, 2.0, 3.0), encode_ggk(1.0, (2026, 1, 2), 50.5, -6.25, 10.0),
                 encode_gga(1.0, -33.5, 151.25, 20.0)):
        text = line.decode().strip()
        body, cs = text[1:].split("*")
        assert int(cs, 16) == pynmea2.NMEASentence.checksum(body)
