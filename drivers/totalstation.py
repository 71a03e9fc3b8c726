"""Robotic total station / GNSS receiver streaming NMEA 0183: the :class:`TotalStation` driver.

A robotic total station tracking a prism on the platform (Trimble S-series, ``$PTNL,PJK`` in the
job's local grid) or an RTK receiver (``$PTNL,GGK``, ``$GPGGA``). PJK positions are already
metric grid coordinates (x = easting, y = northing, z = height). Geodetic fixes are turned into
metres east, north, up of an origin -- ``origin=lat,lon,h`` or the first fix -- through WGS84
ECEF (a local tangent plane; exact enough over a field plot, not for kilometres).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, ClassVar

from phenorig.drivers.base import StreamingDevice
from phenorig.drivers.errors import DeviceInitError
from phenorig.drivers.nmea import DATE_FORMATS, NmeaParser, PositionFix
from phenorig.drivers.serialdev import SerialLink, raise_end_of_replay, closing_on_error, open_serial_link
from phenorig.drivers.transports import split_options

_A = 6378137.0  # WGS84 semi-major axis (m)
_F = 1 / 298.257223563
_E2 = _F * (2 - _F)


def geodetic_to_ecef(lat_deg: float, lon_deg: float, h_m: float) -> tuple[float, float, float]:
    lat, lon = math.radians(lat_deg), math.radians(lon_deg)
    n = _A / math.sqrt(1 - _E2 * math.sin(lat) ** 2)
    return ((n + h_m) * math.cos(lat) * math.cos(lon), (n + h_m) * math.cos(lat) * math.sin(lon),
            (n * (1 - _E2) + h_m) * math.sin(lat))


def enu_from_geodetic(lat: float, lon: float, h: float, origin: tuple[float, float, float]) -> tuple[float, float, float]:
    """East, north, up (m) of a WGS84 point relative to ``origin`` (lat, lon, h)."""
    x, y, z = geodetic_to_ecef(lat, lon, h)
    x0, y0, z0 = geodetic_to_ecef(*origin)
    dx, dy, dz = x - x0, y - y0, z - z0
    la, lo = math.radians(origin[0]), math.radians(origin[1])
    e = -math.sin(lo) * dx + math.cos(lo) * dy
    n = -math.sin(la) * math.cos(lo) * dx - math.sin(la) * math.sin(lo) * dy + math.cos(la) * dz
    u = math.cos(la) * math.cos(lo) * dx + math.cos(la) * math.sin(lo) * dy + math.sin(la) * dz
    return e, n, u


class TotalStation(StreamingDevice):
    """Position fixes from an NMEA 0183 stream.

    URL ``nmea-ts:///dev/ttyUSB2?baud=38400`` with options ``date_format`` (mmddyy: Trimble,
    ddmmyy), ``origin`` ("lat,lon,h" for GGK/GGA; default the first fix), ``nodata_s``.
    """

    kind: ClassVar[str] = "totalstation"
    record_type = PositionFix
    OPTIONS: ClassVar[dict[str, Any]] = {"date_format": "mmddyy", "origin": "", "nodata_s": 3.0}
    DEFAULT_BAUD = 38400

    def __init__(self, url: str, link: SerialLink, *, origin: tuple[float, float, float] | None = None) -> None:
        super().__init__(url)
        self.link = link
        self.origin = origin

    @classmethod
    def from_url(cls, url: Any, **kwargs: Any) -> TotalStation:
        from phenorig.drivers.fakes.totalstation import FAKE_OPTIONS, FakeTotalStation

        opts, fake_opts = split_options(url, cls.OPTIONS, FAKE_OPTIONS)
        if opts["date_format"] not in DATE_FORMATS:
            msg = f"{url.raw}: date_format={opts['date_format']!r}; use mmddyy (Trimble) or ddmmyy"
            raise DeviceInitError(msg)
        origin = None
        if opts["origin"]:
            try:
                lat, lon, h = (float(v) for v in opts["origin"].split(","))
            except ValueError:
                msg = f"{url.raw}: origin={opts['origin']!r} is not 'lat,lon,h' in degrees and metres"
                raise DeviceInitError(msg) from None
            origin = (lat, lon, h)
        fake_opts.setdefault("date_format", opts["date_format"])
        link = open_serial_link(url, opts, NmeaParser(date_format=opts["date_format"]), protocol="NMEA 0183",
                                default_baud=cls.DEFAULT_BAUD, fake_factory=FakeTotalStation.from_options,
                                fake_options=fake_opts)
        with closing_on_error(link):
            return cls(url.raw, link, origin=origin, **kwargs)

    def _local(self, fix: PositionFix) -> PositionFix:
        if fix.sentence == "PJK" or math.isnan(fix.lat_deg):
            return fix
        if self.origin is None:
            self.origin = (fix.lat_deg, fix.lon_deg, fix.height_m)
        e, n, u = enu_from_geodetic(fix.lat_deg, fix.lon_deg, fix.height_m, self.origin)
        return dataclasses.replace(fix, x_m=e, y_m=n, z_m=u)

    def _read_internal(self, timeout: float) -> list[PositionFix]:
        out = [self._local(r) for r in self.link.pump(min(timeout, 0.1)) if isinstance(r, PositionFix)]
        if not out and self.exhausted:
            raise_end_of_replay(self.url, self.counters["records"])
        return out

    @property
    def exhausted(self) -> bool:
        return self.link.transport.exhausted and self.link.parser.buffered == 0

    def stats(self) -> dict[str, int]:
        return {**self.link.parser.stats.as_dict(), **self.counters}

    def reconnect(self, *, attempts: int = 5, backoff_s: float = 0.5) -> None:
        self.link.reconnect(attempts=attempts, backoff_s=backoff_s)
        self.counters["reconnects"] += 1

    def _close(self) -> None:
        self.link.close()
