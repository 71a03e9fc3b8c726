"""A robotic total station (or RTK receiver) on the far end of a pty, streaming NMEA at up to 20 Hz.

The prism moves on a circle (``radius_m`` around ``centre``, one turn per ``period_s``), the way a
platform carrying it drives a loop. Knobs (URL options of ``fake+nmea-ts://``): ``sentences``
(comma list of PJK, GGK, GGA), ``fake_rate`` (Hz), ``date_format``, ``garbage`` (junk bytes
before every other sentence), ``device_baud``.
"""

from __future__ import annotations

import math
import time
from typing import Any

from phenorig.drivers.fakes.base import PtyFake
from phenorig.drivers.nmea import encode_gga, encode_ggk, encode_pjk

FAKE_OPTIONS: dict[str, Any] = {"device_baud": 0, "sentences": "PJK", "fake_rate": 20.0, "garbage": 0,
                                "fake_date_format": ""}

#: a field plot near Jülich (lat, lon, ellipsoidal h) for geodetic sentences
ORIGIN = (50.9100, 6.4130, 140.0)
DATE = (2026, 6, 3)  # June 3rd: 060326 mmddyy vs 030626 ddmmyy -- both valid dates, so tests tell them apart


def prism_state(t: float, *, radius_m: float = 5.0, period_s: float = 60.0,
                centre: tuple[float, float, float] = (1000.0, 5000.0, 100.0)) -> tuple[float, float, float]:
    """Easting, northing, height (m) of the prism at ``t`` s."""
    a = 2 * math.pi * t / period_s
    return centre[0] + radius_m * math.cos(a), centre[1] + radius_m * math.sin(a), centre[2] + 0.01 * math.sin(3 * a)


def encode_epoch(t: float, sentences: tuple[str, ...] = ("PJK",), *, date_format: str = "mmddyy",
                 tod0_s: float = 36000.0) -> bytes:
    """The sentences of one epoch at ``t`` s (UTC time of day ``tod0_s + t``)."""
    e, n, h = prism_state(t)
    tod = (tod0_s + t) % 86400
    out = b""
    for s in sentences:
        if s == "PJK":
            out += encode_pjk(tod, DATE, n, e, h, quality=3, satellites=14, dop=1.2, date_format=date_format)
        else:
            # geodetic: the same path as metres east/north of ORIGIN (small-angle)
            lat = ORIGIN[0] + (n - 5000.0) / 111_320.0
            lon = ORIGIN[1] + (e - 1000.0) / (111_320.0 * math.cos(math.radians(ORIGIN[0])))
            hh = ORIGIN[2] + h - 100.0
            if s == "GGK":
                out += encode_ggk(tod, DATE, lat, lon, hh, quality=3, satellites=14, dop=1.2, date_format=date_format)
            elif s == "GGA":
                out += encode_gga(tod, lat, lon, hh - 47.0, quality=4, satellites=14, hdop=0.8, geoid_sep=47.0)
    return out


class FakeTotalStation(PtyFake):
    """Streams one epoch of ``sentences`` every ``1/rate`` s; ignores what the host sends."""

    def __init__(self, *, baud: int = 38400, rate: float = 20.0, sentences: tuple[str, ...] = ("PJK",),
                 date_format: str = "mmddyy", garbage: int = 0, seed: int = 0) -> None:
        self.rate = rate
        self.sentences = sentences
        self.date_format = date_format
        self.garbage = garbage
        self.epochs = 0
        self._t0 = time.monotonic()
        self._next = self._t0
        super().__init__(baud=baud, seed=seed)

    @classmethod
    def from_options(cls, *, baud: int, device_baud: int = 0, sentences: str = "PJK", fake_rate: float = 20.0,
                     garbage: int = 0, date_format: str = "mmddyy", fake_date_format: str = "") -> FakeTotalStation:
        names = tuple(s.strip().upper() for s in sentences.split(",") if s.strip())
        return cls(baud=device_baud or baud, rate=fake_rate, sentences=names,
                   date_format=fake_date_format or date_format, garbage=garbage)

    def on_bytes(self, data: bytes) -> None:
        pass  # a total station in streaming mode takes no commands on this port

    def on_tick(self, now: float, dt: float) -> None:
        if now - self._next > 0.5:
            self._next = now
        while now >= self._next:
            data = encode_epoch(self._next - self._t0, self.sentences, date_format=self.date_format)
            self.epochs += 1
            if self.garbage and self.epochs % 2 == 0:
                data = bytes(self.rng.randrange(256) for _ in range(self.garbage)) + data
            self.send(data)
            self._next += 1.0 / self.rate
