"""NMEA 0183 sentences of robotic total stations and GNSS receivers: ``$PTNL,PJK``, ``$PTNL,GGK``, ``$--GGA``.

Parsed here rather than with pynmea2 1.19 (the PyPI release): it has no PJK parser and reads the
date fields as ddmmyy, while Trimble's PTNL sentences write **mmddyy** (Trimble "NMEA-0183
messages" reference: PJK and GGK "UTC date of position fix, mmddyy"). The layout is a parser
option so either can be read; both are tested.

::

    $PTNL,PJK,202831.50,011112,+805083.350,N,+388997.346,E,10,09,1.5,GHT+25.478,M*77
              UTC time  date    northing      easting       q  sv dop height
    $PTNL,GGK,102939.00,051910,5000.97323841,N,00827.62010742,E,5,09,1.9,EHT150.790,M*73
    $GPGGA,172814.0,3723.46587704,N,12202.26957864,W,2,6,1.2,18.893,M,-25.669,M,2.0,0031*4F

``fix`` normalises the two quality tables (GGA's and Trimble's PJK/GGK one) to
0 none, 1 autonomous, 2 differential/SBAS, 3 RTK float, 4 RTK fixed.
"""

from __future__ import annotations

import calendar
import math
import re
from dataclasses import dataclass
from typing import Any, ClassVar

from phenorig.drivers.base import Record
from phenorig.drivers.errors import ChecksumError, ParseError
from phenorig.drivers.parsing import ErrorsPolicy, LineParser, xor8

DATE_FORMATS = ("mmddyy", "ddmmyy")
#: GGA quality -> fix
GGA_FIX = {0: 0, 1: 1, 2: 2, 3: 2, 4: 4, 5: 3, 6: 1, 7: 1, 8: 0, 9: 2}
#: Trimble PJK/GGK quality -> fix
TRIMBLE_FIX = {0: 0, 1: 1, 2: 3, 3: 4, 4: 2, 5: 2, 6: 3, 7: 4, 8: 3, 9: 4, 10: 2, 11: 2, 12: 4, 13: 2}


@dataclass(frozen=True)
class PositionFix(Record):
    """A position sample (store stream ``totalstation``).

    ``x_m, y_m, z_m``: local grid easting, northing, height (PJK), or east, north, up from the
    driver's origin (GGK, GGA); ``lat_deg, lon_deg, height_m`` the geodetic fix (NaN for PJK);
    ``quality`` the sentence's own code, ``fix`` the normalised one; ``hdop`` the sentence's DOP;
    ``t_device_ns`` UTC ns since 1970 when the sentence (or an earlier one) gave a date, else -1;
    ``utc_time_s`` the seconds of the UTC day.
    """

    FIELDS: ClassVar[dict[str, tuple[str, tuple[int, ...]]]] = {
        "x_m": ("f8", ()), "y_m": ("f8", ()), "z_m": ("f8", ()),
        "quality": ("i2", ()), "fix": ("i2", ()), "satellites": ("i2", ()), "hdop": ("f8", ()),
        "t_device_ns": ("i8", ()), "utc_time_s": ("f8", ()),
        "lat_deg": ("f8", ()), "lon_deg": ("f8", ()), "height_m": ("f8", ()),
    }

    x_m: float = math.nan
    y_m: float = math.nan
    z_m: float = math.nan
    quality: int = 0
    fix: int = 0
    satellites: int = 0
    hdop: float = math.nan
    t_device_ns: int = -1
    utc_time_s: float = math.nan
    lat_deg: float = math.nan
    lon_deg: float = math.nan
    height_m: float = math.nan
    sentence: str = ""  # PJK | GGK | GGA; not stored

    def to_json(self) -> dict[str, Any]:
        d: dict[str, Any] = {"type": self.sentence, "t_host_ns": self.t_host_ns}
        for name in self.FIELDS:
            v = getattr(self, name)
            d[name] = None if isinstance(v, float) and math.isnan(v) else v
        return d


def nmea_checksum(body: bytes) -> int:
    return xor8(body)


def _time_of_day(text: str) -> float:
    if len(text) < 6:
        raise ValueError(text)
    return int(text[0:2]) * 3600 + int(text[2:4]) * 60 + float(text[4:])


def parse_date(text: str, layout: str) -> tuple[int, int, int]:
    """``(year, month, day)`` from a 6-digit NMEA date in ``layout`` (mmddyy or ddmmyy).

    Raises:
        ValueError: not 6 digits, or not a calendar date in that layout.
    """
    if len(text) != 6 or not text.isdigit():
        raise ValueError(text)
    a, b, yy = int(text[0:2]), int(text[2:4]), int(text[4:6])
    month, day = (a, b) if layout == "mmddyy" else (b, a)
    year = 2000 + yy if yy < 80 else 1900 + yy
    if not 1 <= month <= 12 or not 1 <= day <= calendar.monthrange(year, month)[1]:
        raise ValueError(f"{text} is not a {layout} date")
    return year, month, day


def _epoch_ns(ymd: tuple[int, int, int], tod_s: float) -> int:
    days = calendar.timegm((ymd[0], ymd[1], ymd[2], 0, 0, 0))
    return days * 1_000_000_000 + round(tod_s * 1e9)


def _latlon(value: str, hemi: str, deg_digits: int) -> float:
    deg = int(value[:deg_digits])
    minutes = float(value[deg_digits:])
    if minutes >= 60:
        raise ValueError(value)
    v = deg + minutes / 60.0
    if hemi in ("S", "W"):
        return -v
    if hemi not in ("N", "E"):
        raise ValueError(hemi)
    return v


_HEIGHT = re.compile(r"^([A-Z]{3})?([+-]?\d+(?:\.\d+)?)$")


class NmeaParser(LineParser):
    """Push parser for PJK, GGK and GGA (any talker); other valid sentences are counted as ignored."""

    protocol = "NMEA 0183"
    max_frame = 200
    start = re.compile(rb"\$[A-Z][A-Z0-9]{3,5},")

    def __init__(self, errors: ErrorsPolicy = "count", *, date_format: str = "mmddyy") -> None:
        super().__init__(errors)
        if date_format not in DATE_FORMATS:
            msg = f"date_format {date_format!r}: use mmddyy (Trimble) or ddmmyy"
            raise ValueError(msg)
        self.date_format = date_format
        self.last_date: tuple[int, int, int] | None = None

    def _parse_line(self, line: bytes) -> PositionFix | ParseError | None:
        star = line.rfind(b"*")
        if star < 0 or len(line) - star != 3:
            return ParseError("NMEA sentence without *hh checksum", line)
        body = line[1:star]
        try:
            cs = int(line[star + 1 :], 16)
        except ValueError:
            return ParseError("NMEA checksum is not hex", line)
        if nmea_checksum(body) != cs:
            return ChecksumError(f"NMEA checksum *{cs:02X} != {nmea_checksum(body):02X}", line)
        f = body.decode("ascii").split(",")
        try:
            if f[0] == "PTNL" and len(f) > 1 and f[1] == "PJK":
                return self._pjk(f)
            if f[0] == "PTNL" and len(f) > 1 and f[1] == "GGK":
                return self._ggk(f)
            if len(f[0]) == 5 and f[0][2:] == "GGA":
                return self._gga(f)
        except (ValueError, IndexError) as exc:
            return ParseError(f"malformed {','.join(f[:2])}: {exc}", line)
        return None

    def _height(self, text: str) -> float:
        m = _HEIGHT.match(text)
        if m is None:
            raise ValueError(f"height {text!r}")
        return float(m.group(2))

    def _stamp(self, date: str, tod: float) -> int:
        if date:
            self.last_date = parse_date(date, self.date_format)
        return _epoch_ns(self.last_date, tod) if self.last_date else -1

    def _pjk(self, f: list[str]) -> PositionFix:
        # PTNL,PJK,time,date,northing,N,easting,E,quality,sats,dop,height,M
        if len(f) != 13:
            raise ValueError(f"{len(f) - 2} fields, expected 11")
        tod = _time_of_day(f[2])
        q = int(f[8])
        return PositionFix(self._t_host_ns, x_m=float(f[6]), y_m=float(f[4]), z_m=self._height(f[11]), quality=q,
                           fix=TRIMBLE_FIX.get(q, 0), satellites=int(f[9] or 0), hdop=float(f[10] or "nan"),
                           t_device_ns=self._stamp(f[3], tod), utc_time_s=tod, sentence="PJK")

    def _ggk(self, f: list[str]) -> PositionFix:
        # PTNL,GGK,time,date,lat,N,lon,E,quality,sats,dop,height,M
        if len(f) != 13:
            raise ValueError(f"{len(f) - 2} fields, expected 11")
        tod = _time_of_day(f[2])
        q = int(f[8])
        return PositionFix(self._t_host_ns, quality=q, fix=TRIMBLE_FIX.get(q, 0), satellites=int(f[9] or 0),
                           hdop=float(f[10] or "nan"), t_device_ns=self._stamp(f[3], tod), utc_time_s=tod,
                           lat_deg=_latlon(f[4], f[5], 2), lon_deg=_latlon(f[6], f[7], 3), height_m=self._height(f[11]),
                           sentence="GGK")

    def _gga(self, f: list[str]) -> PositionFix:
        # GGA,time,lat,N,lon,E,quality,sats,hdop,alt,M,sep,M,age,station
        if len(f) < 15:
            raise ValueError(f"{len(f) - 1} fields, expected 14")
        tod = _time_of_day(f[1])
        q = int(f[6])
        alt = float(f[9]) if f[9] else math.nan
        sep = float(f[11]) if f[11] else 0.0
        lat = _latlon(f[2], f[3], 2) if f[2] else math.nan
        lon = _latlon(f[4], f[5], 3) if f[4] else math.nan
        return PositionFix(self._t_host_ns, quality=q, fix=GGA_FIX.get(q, 0), satellites=int(f[7] or 0),
                           hdop=float(f[8]) if f[8] else math.nan, t_device_ns=self._stamp("", tod), utc_time_s=tod,
                           lat_deg=lat, lon_deg=lon, height_m=alt + sep, sentence="GGA")


# --- encoders (fakes, simulator, tests) ---------------------------------------------------------


def _frame(body: str) -> bytes:
    return f"${body}*{nmea_checksum(body.encode()):02X}\r\n".encode("ascii")


def _fmt_time(tod_s: float) -> str:
    cs = round(tod_s * 100)
    h, rem = divmod(cs, 360000)
    m, rem = divmod(rem, 6000)
    return f"{h % 24:02d}{m:02d}{rem / 100:05.2f}"


def _fmt_date(ymd: tuple[int, int, int], layout: str) -> str:
    y, mo, d = ymd
    return f"{mo:02d}{d:02d}{y % 100:02d}" if layout == "mmddyy" else f"{d:02d}{mo:02d}{y % 100:02d}"


def _fmt_lat(v: float) -> tuple[str, str]:
    a = abs(v)
    deg = int(a)
    return f"{deg:02d}{(a - deg) * 60:011.8f}", "N" if v >= 0 else "S"


def _fmt_lon(v: float) -> tuple[str, str]:
    a = abs(v)
    deg = int(a)
    return f"{deg:03d}{(a - deg) * 60:011.8f}", "E" if v >= 0 else "W"


def encode_pjk(tod_s: float, date: tuple[int, int, int], northing: float, easting: float, height: float, *,
               quality: int = 3, satellites: int = 12, dop: float = 1.0, date_format: str = "mmddyy",
               height_kind: str = "EHT") -> bytes:
    """``$PTNL,PJK`` (Trimble local grid) with the date in ``date_format`` (Trimble: mmddyy)."""
    body = (f"PTNL,PJK,{_fmt_time(tod_s)},{_fmt_date(date, date_format)},{northing:+.3f},N,{easting:+.3f},E,"
            f"{quality},{satellites:02d},{dop:.1f},{height_kind}{height:+.3f},M")
    return _frame(body)


def encode_ggk(tod_s: float, date: tuple[int, int, int], lat: float, lon: float, height: float, *, quality: int = 3,
               satellites: int = 12, dop: float = 1.0, date_format: str = "mmddyy") -> bytes:
    la, ns = _fmt_lat(lat)
    lo, ew = _fmt_lon(lon)
    body = (f"PTNL,GGK,{_fmt_time(tod_s)},{_fmt_date(date, date_format)},{la},{ns},{lo},{ew},{quality},"
            f"{satellites:02d},{dop:.1f},EHT{height:.3f},M")
    return _frame(body)


def encode_gga(tod_s: float, lat: float, lon: float, alt_msl: float, *, quality: int = 4, satellites: int = 12,
               hdop: float = 0.9, geoid_sep: float = 47.0, talker: str = "GP") -> bytes:
    la, ns = _fmt_lat(lat)
    lo, ew = _fmt_lon(lon)
    body = (f"{talker}GGA,{_fmt_time(tod_s)},{la},{ns},{lo},{ew},{quality},{satellites:02d},{hdop:.1f},"
            f"{alt_msl:.3f},M,{geoid_sep:.3f},M,,")
    return _frame(body)
