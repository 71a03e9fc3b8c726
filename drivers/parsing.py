"""I/O-free push parsers with an errors policy (CONVENTIONS.md 4, after pynmea2's ``NMEAStreamReader``).

A parser is fed bytes as they arrive, split anywhere, and returns the complete records::

    parser = VectorNavParser()
    for chunk in port_chunks:
        for rec in parser.feed(chunk, t_host_ns):
            ...
    parser.flush()          # end of input: what is left is counted, never silently kept

Garbage between frames, truncated frames and frames with bad checksums never raise out of the
reader with the default policy: they are skipped and counted in :class:`ParserStats`
(``bytes_skipped``, ``checksum_errors``, ``parse_errors``). The policy decides what else happens:

``errors="count"`` (default)  drop bad frames, count them;
``errors="yield"``            also return the :class:`~phenorig.drivers.errors.ParseError` objects
                              in the record list (for ``phenorig decode``);
``errors="raise"``            raise the typed :class:`ParseError` once its frame is consumed; the
                              records parsed before it in the same ``feed`` are not lost: the next
                              ``feed`` (or ``flush``) returns them first.

Subclasses implement :meth:`PushParser._step` only: look at the buffer, say how many bytes to
consume and what they were.
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any, Literal

from phenorig.drivers.base import host_now_ns
from phenorig.drivers.errors import ChecksumError, ParseError

ErrorsPolicy = Literal["count", "yield", "raise"]
POLICIES = ("count", "yield", "raise")


@dataclass
class ParserStats:
    """What a parser saw; every byte fed ends up in exactly one of records / skipped / pending."""

    bytes_fed: int = 0
    records: int = 0
    checksum_errors: int = 0
    parse_errors: int = 0
    bytes_skipped: int = 0
    ignored: int = 0  # valid frames the parser recognises but does not turn into records

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True)
class Step:
    """One decision of :meth:`PushParser._step`.

    ``consumed`` bytes leave the buffer; ``skipped`` of them (a prefix) were garbage; ``result`` is
    the record made of the rest, a :class:`ParseError` for a bad frame, or ``None`` for a frame
    that is valid but not a record (counted as ``ignored`` unless ``consumed == skipped``).
    """

    consumed: int
    skipped: int = 0
    result: Any = None


class PushParser(ABC):
    """Base of every protocol parser: buffering, policy, statistics, host timestamps."""

    #: a partial frame longer than this is garbage (no wait forever for a terminator)
    max_frame: int = 1024
    protocol: str = "?"

    def __init__(self, errors: ErrorsPolicy = "count") -> None:
        if errors not in POLICIES:
            msg = f"unknown errors policy {errors!r}; use one of {', '.join(POLICIES)}"
            raise ValueError(msg)
        self.errors = errors
        self.stats = ParserStats()
        self._buf = bytearray()
        self._pending: list[Any] = []
        self._final = False
        self._t_host_ns = 0

    @property
    def buffered(self) -> int:
        """Bytes held waiting for the rest of a frame."""
        return len(self._buf)

    def feed(self, data: bytes, t_host_ns: int | None = None) -> list[Any]:
        """Add ``data`` (any split) and return the records it completed.

        ``t_host_ns`` is the host arrival time of ``data`` (default: now); a record gets the
        arrival time of the chunk holding its last byte.

        Raises:
            ParseError: only with ``errors="raise"``, after the bad frame was consumed.
        """
        self._t_host_ns = host_now_ns() if t_host_ns is None else int(t_host_ns)
        self.stats.bytes_fed += len(data)
        self._buf += data
        return self._run()

    def flush(self) -> list[Any]:
        """End of input: resolve partial frames (they become skipped bytes) and return the rest."""
        self._final = True
        try:
            out = self._run()
        finally:
            self._final = False
        if self._buf:  # pragma: no cover - _step always consumes in final mode
            self.stats.bytes_skipped += len(self._buf)
            self._buf.clear()
        return out

    def _run(self) -> list[Any]:
        out, self._pending = self._pending, []
        while self._buf:
            step = self._step(self._buf, self._final)
            if step is None:
                break
            if step.consumed <= 0:  # pragma: no cover - a bug in a subclass, never loop forever
                msg = f"{type(self).__name__}._step consumed nothing"
                raise RuntimeError(msg)
            frame = bytes(self._buf[step.skipped : step.consumed])
            del self._buf[: step.consumed]
            self.stats.bytes_skipped += step.skipped
            result = step.result
            if isinstance(result, ParseError):
                self.stats.bytes_skipped += len(frame)
                if isinstance(result, ChecksumError):
                    self.stats.checksum_errors += 1
                else:
                    self.stats.parse_errors += 1
                if self.errors == "yield":
                    out.append(result)
                elif self.errors == "raise":
                    self._pending = out
                    raise result
            elif result is None:
                if frame:
                    self.stats.ignored += 1
            else:
                self.stats.records += 1
                out.append(result)
        return out

    @abstractmethod
    def _step(self, buf: bytearray, final: bool) -> Step | None:
        """Decide about the start of ``buf``; ``None`` means: wait for more bytes (never when ``final``)."""


class LineParser(PushParser):
    """Frames that start with a pattern (``start``) and end with LF (CR before it optional).

    Resynchronisation: bytes before a start are skipped; a line that holds a second start is a
    truncated frame followed by a new one, so it is cut there; a non-printable byte inside a line
    ends it (binary garbage, or a binary packet of a mixed protocol).
    """

    start: re.Pattern[bytes] = re.compile(rb"\$")

    def _step(self, buf: bytearray, final: bool) -> Step | None:
        m = self.start.search(buf)
        if m is None:
            # keep a tail that may be the beginning of a start pattern
            keep = 0 if final else min(len(buf), 8)
            if len(buf) - keep <= 0:
                return None
            return Step(consumed=len(buf) - keep, skipped=len(buf) - keep)
        if m.start() > 0:
            return Step(consumed=m.start(), skipped=m.start())
        return self._line_at_start(buf, final)

    def _line_at_start(self, buf: bytearray, final: bool) -> Step | None:
        end = buf.find(b"\n", 1)
        limit = end if end >= 0 else len(buf)
        cuts = []
        nxt = self.start.search(buf, 1, limit)
        if nxt is not None:
            cuts.append(nxt.start())
        bad = _NONPRINTABLE.search(buf, 1, limit)
        if bad is not None:
            cuts.append(bad.start())
        if cuts:  # truncated: a new start or a binary byte before the newline
            cut = min(cuts)
            return Step(consumed=cut, result=ParseError(f"truncated {self.protocol} frame", bytes(buf[:cut])))
        if end >= 0:
            line = bytes(buf[:end]).rstrip(b"\r")
            return Step(consumed=end + 1, result=self._parse_line(line))
        if len(buf) > self.max_frame or final:
            n = len(buf) if final else 1
            return Step(consumed=n, result=ParseError(f"unterminated {self.protocol} frame", bytes(buf[:n])))
        return None

    @abstractmethod
    def _parse_line(self, line: bytes) -> Any:
        """A record, ``None`` (valid, not a record) or a :class:`ParseError` for one line without its LF."""


_NONPRINTABLE = re.compile(rb"[^\x09\x0d\x20-\x7e]")


# ---------------------------------------------------------------------------------------------
# checksums


def xor8(data: bytes) -> int:
    """NMEA 0183 / VectorNav 8-bit checksum: XOR of the bytes between ``$`` and ``*``."""
    c = 0
    for b in data:
        c ^= b
    return c


def crc16_ccitt(data: bytes, crc: int = 0) -> int:
    """VectorNav CRC16 (CCITT polynomial 0x1021, initial 0, as in the VN-100 manual's C routine).

    Over a whole binary packet after the sync byte, *including* its trailing CRC, the result is 0.
    """
    for b in data:
        crc = ((crc >> 8) | (crc << 8)) & 0xFFFF
        crc ^= b
        crc ^= (crc & 0xFF) >> 4
        crc ^= (crc << 12) & 0xFFFF
        crc ^= ((crc & 0xFF) << 5) & 0xFFFF
    return crc


def lrc8(data: bytes) -> int:
    """Zaber ASCII checksum: two's complement of the 8-bit sum of the bytes after the type char."""
    return (-sum(data)) & 0xFF
