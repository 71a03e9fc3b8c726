"""Property-based tests of every push parser (hypothesis).

For each protocol: render -> parse round trip, any split of the byte stream, random garbage and
truncated frames before a valid frame (nothing raises with the default policy, the valid frame
is never lost; with errors="raise" only the typed ParseError comes out and nothing is lost), and
every byte accounted for (records, skipped or still buffered).
"""

from __future__ import annotations

import math

import pytest
from drivers_testutil import count_example
from hypothesis import given, settings
from hypothesis import strategies as st

from phenorig.drivers.errors import ParseError
from phenorig.drivers.grbl import GrblParser, encode_line, encode_status
from phenorig.drivers.nmea import NmeaParser, encode_gga, encode_ggk, encode_pjk
from phenorig.drivers.vectornav import (
    VectorNavParser,
    encode_binary,
    encode_vnimu,
    encode_vnqmr,
    encode_vnymr,
)
from phenorig.drivers.zaber import ZaberParser, encode_reply

HYP = settings(max_examples=40, deadline=None)

finite = st.floats(min_value=-99.0, max_value=99.0, allow_nan=False, allow_infinity=False)
vec3 = st.tuples(finite, finite, finite)
angle3 = st.tuples(st.floats(-179.9, 179.9), st.floats(-89.9, 89.9), st.floats(-179.9, 179.9))
unit = st.floats(-0.999, 0.999)
garbage = st.binary(min_size=0, max_size=80)
checksums = st.sampled_from(["xor", "crc"])


# --- renderers: (bytes, expected values) -------------------------------------------------------


@st.composite
def vn_frames(draw):
    kind = draw(st.sampled_from(["YMR", "QMR", "IMU", "BIN"]))
    cs = draw(checksums)
    if kind == "YMR":
        ypr, mag, acc, gyr = draw(angle3), draw(vec3), draw(vec3), draw(vec3)
        return encode_vnymr(ypr, mag, acc, gyr, cs), {"ypr_deg": ypr, "accel_m_s2": acc, "gyro_rad_s": gyr}
    if kind == "QMR":
        q, mag, acc, gyr = draw(st.tuples(unit, unit, unit, unit)), draw(vec3), draw(vec3), draw(vec3)
        return encode_vnqmr(q, mag, acc, gyr, cs), {"quat": q, "mag_gauss": mag}
    if kind == "IMU":
        mag, acc, gyr = draw(vec3), draw(vec3), draw(vec3)
        return encode_vnimu(mag, acc, gyr, 25.5, 101.3, cs), {"accel_m_s2": acc, "temp_c": 25.5}
    t = draw(st.integers(0, 2**63 - 1))
    ypr, acc = draw(angle3), draw(vec3)
    pkt = encode_binary({"TimeStartup": t, "YawPitchRoll": ypr, "Quaternion": (0, 0, 0, 1), "AngularRate": (0, 0, 0),
                         "Accel": acc, "MagPres": (0, 0, 0, 20, 100)})
    return pkt, {"t_device_ns": t, "ypr_deg": ypr, "accel_m_s2": acc}


@st.composite
def nmea_frames(draw, layout=None):
    kind = draw(st.sampled_from(["PJK", "GGK", "GGA"]))
    tod = draw(st.integers(0, 86399 * 100)) / 100
    date = (draw(st.integers(2000, 2079)), draw(st.integers(1, 12)), draw(st.integers(1, 28)))
    layout = layout or draw(st.sampled_from(["mmddyy", "ddmmyy"]))
    if kind == "PJK":
        n, e, h = draw(st.floats(-1e6, 1e6)), draw(st.floats(-1e6, 1e6)), draw(st.floats(-500, 5000))
        return (encode_pjk(tod, date, n, e, h, date_format=layout), layout,
                {"x_m": round(e, 3), "y_m": round(n, 3), "z_m": round(h, 3), "utc_time_s": tod})
    lat, lon = draw(st.floats(-89.9, 89.9)), draw(st.floats(-179.9, 179.9))
    if kind == "GGK":
        return encode_ggk(tod, date, lat, lon, 100.0, date_format=layout), layout, {"lat_deg": lat, "lon_deg": lon}
    return encode_gga(tod, lat, lon, 50.0), layout, {"lat_deg": lat, "lon_deg": lon, "utc_time_s": tod}


@st.composite
def zaber_frames(draw):
    data = str(draw(st.integers(-(2**31), 2**31 - 1)))
    mid = draw(st.none() | st.integers(0, 99))
    cs = draw(st.booleans())
    status = draw(st.sampled_from(["IDLE", "BUSY"]))
    flag = draw(st.sampled_from(["--", "WR", "NI", "FS"]))
    frame = encode_reply(1, 1, status=status, flag=flag, data=data, msg_id=mid, checksum=cs)
    return frame, {"data": data, "msg_id": mid, "status": status, "flag": flag}


@st.composite
def grbl_frames(draw):
    kind = draw(st.sampled_from(["ok", "error", "alarm", "status"]))
    if kind == "ok":
        return encode_line("ok"), {"kind": "ok"}
    if kind in ("error", "alarm"):
        code = draw(st.integers(1, 38))
        return encode_line(kind, code), {"kind": kind, "code": code}
    x = round(draw(st.floats(-9999, 9999)), 3)
    state = draw(st.sampled_from(["Idle", "Run", "Jog", "Alarm"]))
    return encode_status(state, (x, 0.0, 0.0)), {"kind": "status", "state": state, "mpos": (x, 0.0, 0.0)}


def _close(a, b, tol):
    if isinstance(a, tuple):
        return all(_close(x, y, tol) for x, y in zip(a, b, strict=True))
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(a, b, abs_tol=tol, rel_tol=1e-6)
    return a == b


def _check(rec, expected, tol):
    for k, v in expected.items():
        got = getattr(rec, k)
        assert _close(got, v, tol), (k, got, v)


# --- one harness for all parsers --------------------------------------------------------------

PROTOCOLS = {
    "vectornav": (VectorNavParser, vn_frames, 1e-3),
    "zaber": (ZaberParser, zaber_frames, 0),
    "grbl": (GrblParser, grbl_frames, 1e-3),
}


def _frames(name, data):
    parser_cls, strat, tol = PROTOCOLS[name]
    frame, expected = data.draw(strat())
    return parser_cls, frame, expected, tol


def _parse_all(parser, chunks):
    out = []
    for c in chunks:
        out += parser.feed(c)
    return out + parser.flush()


def _split(data, blob):
    cuts = sorted(data.draw(st.lists(st.integers(0, len(blob)), max_size=6)))
    return [blob[a:b] for a, b in zip([0, *cuts], [*cuts, len(blob)], strict=True)]


@pytest.mark.parametrize("name", sorted(PROTOCOLS))
@HYP
@given(data=st.data())
def test_round_trip_any_split(name, data):
    count_example(f"round_trip[{name}]")
    parser_cls, frame, expected, tol = _frames(name, data)
    _, frame2, expected2, _ = _frames(name, data)
    blob = frame + frame2
    p = parser_cls()
    recs = _parse_all(p, _split(data, blob))
    assert len(recs) == 2
    _check(recs[0], expected, tol)
    _check(recs[1], expected2, tol)
    assert p.stats.bytes_skipped == 0 and p.stats.checksum_errors == 0


@pytest.mark.parametrize("name", sorted(PROTOCOLS))
@HYP
@given(data=st.data(), junk=garbage, cut=st.integers(1, 60))
def test_garbage_and_truncation_never_lose_the_next_frame(name, data, junk, cut):
    count_example(f"garbage[{name}]")
    parser_cls, frame, expected, tol = _frames(name, data)
    _, victim, _, _ = _frames(name, data)
    truncated = victim[: max(1, min(cut, len(victim) - 3))]
    # garbage, a truncated frame, then a valid frame that must come out (for GRBL, which has no
    # start byte, glued to the front of the same line)
    blob = junk + truncated + frame
    p = parser_cls()
    recs = _parse_all(p, _split(data, blob))  # the default policy never raises
    assert recs, "the valid frame after the garbage was lost"
    _check(recs[-1], expected, tol)
    assert p.stats.bytes_fed == len(blob)
    assert p.buffered == 0


@pytest.mark.parametrize("name", sorted(PROTOCOLS))
@HYP
@given(data=st.data(), junk=garbage)
def test_raise_policy_raises_only_parse_errors_and_loses_nothing(name, data, junk):
    count_example(f"raise_policy[{name}]")
    parser_cls, frame, expected, tol = _frames(name, data)
    blob = junk + frame
    p = parser_cls(errors="raise")
    recs = []
    raised = 0

    def call(fn, *args):
        nonlocal raised, recs
        for _ in range(len(blob) + 2):  # each raise consumes a bad frame: this ends
            try:
                recs += fn(*args)
                return
            except ParseError:  # anything else fails the test
                raised += 1
                args = (b"",) if args else ()

    for chunk in _split(data, blob):
        call(p.feed, chunk)
    call(p.flush)
    assert recs, "the valid frame after the garbage was lost"
    _check(recs[-1], expected, tol)
    assert raised == p.stats.checksum_errors + p.stats.parse_errors


@pytest.mark.parametrize("name", sorted(PROTOCOLS))
@HYP
@given(data=st.data(), pos=st.integers(0, 200), byte=st.integers(0, 255))
def test_corrupted_byte_is_counted_not_raised(name, data, pos, byte):
    count_example(f"corruption[{name}]")
    parser_cls, frame, expected, tol = _frames(name, data)
    _, good, expected2, _ = _frames(name, data)
    i = pos % len(frame)
    bad = frame[:i] + bytes([byte]) + frame[i + 1 :]
    p = parser_cls(errors="yield")
    out = _parse_all(p, [bad, good])
    recs = [r for r in out if not isinstance(r, ParseError)]
    assert recs, "the valid frame after a corrupted one was lost"
    _check(recs[-1], expected2, tol)
    errors = [r for r in out if isinstance(r, ParseError)]
    assert len(errors) == p.stats.checksum_errors + p.stats.parse_errors


@HYP
@given(data=st.data())
def test_nmea_round_trip_both_date_layouts(data):
    count_example("round_trip[nmea]")
    frame, layout, expected = data.draw(nmea_frames())
    frame2, _, expected2 = data.draw(nmea_frames(layout))
    p = NmeaParser(date_format=layout)
    recs = _parse_all(p, _split(data, frame + frame2))
    assert len(recs) == 2
    _check(recs[0], expected, 1e-6)
    _check(recs[1], expected2, 1e-6)
    assert p.stats.bytes_skipped == 0


@HYP
@given(data=st.data(), junk=garbage, cut=st.integers(1, 60))
def test_nmea_garbage_never_loses_the_next_sentence(data, junk, cut):
    count_example("garbage[nmea]")
    frame, layout, expected = data.draw(nmea_frames())
    victim, _, _ = data.draw(nmea_frames())
    p = NmeaParser(date_format="mmddyy")
    # a ddmmyy date may not be a valid mmddyy one: that sentence is a parse error, not an exception
    blob = junk + victim[:cut] + frame
    out = _parse_all(p, _split(data, blob))
    if layout == "mmddyy" or b"GGA" in frame[:7]:
        assert out, "the valid sentence was lost"
        _check(out[-1], expected, 1e-6)
    assert p.stats.bytes_fed == len(blob) and p.buffered == 0
