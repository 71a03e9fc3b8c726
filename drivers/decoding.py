"""Decode a captured transcript or CAN log with the drivers' real parsers (``phenorig decode``).

What a user runs on a capture from a misbehaving device: every record, every bad frame (with
its bytes), and a summary of checksum errors and skipped bytes, from the same parser the driver
uses -- so what ``decode`` accepts is what the driver accepts.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from phenorig.drivers.errors import DeviceInitError, ParseError
from phenorig.drivers.transports import FROM_DEVICE, read_transcript

#: driver name (as in device URLs) -> what decodes its bytes
DECODERS = ("vectornav", "zaber", "grbl", "nmea-ts", "canimu")
ALIASES = {"totalstation": "nmea-ts", "nmea": "nmea-ts", "vn100": "vectornav"}


def make_parser(driver: str, *, date_format: str = "mmddyy") -> Any:
    """A fresh push parser (``errors="yield"``) for ``driver``'s byte protocol."""
    driver = ALIASES.get(driver, driver)
    if driver == "vectornav":
        from phenorig.drivers.vectornav import VectorNavParser

        return VectorNavParser(errors="yield")
    if driver == "zaber":
        from phenorig.drivers.zaber import ZaberParser

        return ZaberParser(errors="yield", commands=True)
    if driver == "grbl":
        from phenorig.drivers.grbl import GrblParser

        return GrblParser(errors="yield")
    if driver == "nmea-ts":
        from phenorig.drivers.nmea import NmeaParser

        return NmeaParser(errors="yield", date_format=date_format)
    msg = f"no byte decoder for driver {driver!r}; use one of {', '.join(DECODERS)}"
    raise DeviceInitError(msg)


@dataclasses.dataclass
class DecodeSummary:
    records: int = 0
    checksum_errors: int = 0
    parse_errors: int = 0
    bytes_skipped: int = 0
    bytes: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


def decode_file(driver: str, path: str | Path, *, date_format: str = "mmddyy",
                summary: DecodeSummary | None = None) -> Iterator[Any]:
    """Records and :class:`ParseError` objects of a capture, in order; fills ``summary`` as it goes.

    Framed transcripts give each record the recorded host time of its chunk; raw captures 0.
    CAN (``canimu``): a candump ``.log`` or Vector ``.asc`` read with ``can.LogReader``.
    """
    driver = ALIASES.get(driver, driver)
    summary = summary if summary is not None else DecodeSummary()
    if driver == "canimu":
        yield from _decode_can(path, summary)
        return
    parser = make_parser(driver, date_format=date_format)
    for chunk in read_transcript(path):
        if chunk.direction != FROM_DEVICE:
            continue
        summary.bytes += len(chunk.data)
        yield from _tally(parser.feed(chunk.data, chunk.t_ns), summary)
    yield from _tally(parser.flush(), summary)
    st = parser.stats
    summary.checksum_errors, summary.parse_errors, summary.bytes_skipped = st.checksum_errors, st.parse_errors, st.bytes_skipped


def _tally(items: list[Any], summary: DecodeSummary) -> Iterator[Any]:
    for it in items:
        if not isinstance(it, ParseError):
            summary.records += 1
        yield it


def _decode_can(path: str | Path, summary: DecodeSummary) -> Iterator[Any]:
    import can

    from phenorig.drivers.canimu import CanImuDecoder

    p = Path(path)
    if not p.is_file():
        msg = f"CAN log {p} not found"
        raise DeviceInitError(msg)
    dec = CanImuDecoder(errors="yield")
    try:
        reader = can.LogReader(str(p))
    except ValueError as exc:
        msg = f"cannot read CAN log {p}: {exc}; use a candump .log or a Vector .asc"
        raise DeviceInitError(msg) from exc
    try:
        for m in reader:
            summary.bytes += len(m.data)
            yield from _tally(dec.feed([m], int(m.timestamp * 1e9)), summary)
    except ValueError as exc:
        msg = f"CAN log {p} has an unreadable line: {exc}"
        raise DeviceInitError(msg) from exc
    finally:
        reader.stop()
    yield from _tally(dec.flush(), summary)
    summary.parse_errors, summary.bytes_skipped = dec.stats.parse_errors, dec.stats.bytes_skipped


def record_json(rec: Any) -> dict[str, Any]:
    """One JSON-ready dict per record or parse error."""
    if isinstance(rec, ParseError):
        return {"type": "error", "error": type(rec).__name__, "message": str(rec),
                "raw": rec.raw.decode("ascii", "backslashreplace")}
    if hasattr(rec, "to_json"):
        return rec.to_json()
    d = dataclasses.asdict(rec)
    out: dict[str, Any] = {"type": getattr(rec, "kind", type(rec).__name__)}
    for k, v in d.items():
        if k == "kind":
            continue
        out[k] = None if isinstance(v, float) and math.isnan(v) else list(v) if isinstance(v, tuple) else v
    return out
