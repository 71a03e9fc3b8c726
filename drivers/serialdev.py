"""What every serial driver shares: a transport, a push parser, the no-valid-data watchdog, reconnect.

A driver owns one :class:`SerialLink`. :meth:`SerialLink.pump` does one timed read and feeds the
parser; the watchdog turns "bytes but no valid frame for ``nodata_s``" into
:class:`NoValidDataError` ("check baud rate") -- the symptom of a wrong baud rate, where the UART
delivers framing garbage -- and "no bytes at all" into the same error with a different fix.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from phenorig.drivers.errors import DeviceDisconnectedError, EndOfRecordingError, NoValidDataError
from phenorig.drivers.parsing import PushParser
from phenorig.drivers.transports import Transport, serial_transport


class SerialLink:
    """Transport + parser + watchdog; no protocol knowledge."""

    def __init__(self, transport: Transport, parser: PushParser, *, protocol: str, baud: int, nodata_s: float) -> None:
        self.transport = transport
        self.parser = parser
        self.protocol = protocol
        self.baud = baud
        self.nodata_s = nodata_s
        self.watch_reset()

    @property
    def port(self) -> str:
        return self.transport.name

    def watch_reset(self) -> None:
        """Restart the watchdog (after open, reconnect or a configuration pause)."""
        self._last_valid = time.monotonic()
        self._garbage = 0
        self._valid_seen = self.parser.stats.records + self.parser.stats.ignored

    def _valid_count(self) -> int:
        return self.parser.stats.records + self.parser.stats.ignored

    def pump(self, timeout: float, *, watchdog: bool = True) -> list[Any]:
        """One read of at most ``timeout`` s, fed to the parser; returns the parsed records.

        Raises:
            DeviceDisconnectedError: the port vanished.
            NoValidDataError: ``watchdog`` and no valid frame for ``nodata_s`` seconds.
        """
        data, t = self.transport.read(timeout)
        records = self.parser.feed(data, t) if data else []
        if self.transport.exhausted and not data:
            records += self.parser.flush()
        valid = self._valid_count()
        if valid != self._valid_seen:
            self._valid_seen = valid
            self._last_valid = time.monotonic()
            self._garbage = 0
        else:
            self._garbage += len(data)  # bytes since the last valid frame
        if watchdog and self.transport.interactive:
            self.check_watchdog()
        return records

    def check_watchdog(self) -> None:
        idle = time.monotonic() - self._last_valid
        if idle <= self.nodata_s:
            return
        self.raise_no_data(idle)

    def raise_no_data(self, idle: float) -> None:
        if self._garbage > 0:
            msg = (
                f"no valid {self.protocol} data on {self.port} for {idle:.1f} s ({self._garbage} bytes of garbage) "
                f"— check baud rate (the URL asks for {self.baud}; set ?baud= to the device's rate)"
            )
        else:
            msg = (
                f"no valid {self.protocol} data on {self.port} for {idle:.1f} s: nothing received "
                f"— check power, the cable and that the device's output is enabled"
            )
        raise NoValidDataError(msg)

    def write(self, data: bytes) -> None:
        self.transport.write(data)

    def reconnect(self, *, attempts: int, backoff_s: float, on_open: Any = None) -> int:
        """Reopen with exponential back-off; ``on_open()`` re-configures; returns the attempts used.

        Raises:
            DeviceDisconnectedError: still gone after ``attempts`` tries.
        """
        delay = backoff_s
        last: Exception | None = None
        for i in range(1, attempts + 1):
            try:
                self.transport.reopen()
                self.parser.flush()
                self.watch_reset()
                if on_open is not None:
                    on_open()
                return i
            except DeviceDisconnectedError as exc:
                last = exc
                if i < attempts:
                    time.sleep(delay)
                    delay = min(delay * 2.0, 10.0)
        msg = f"{self.protocol} device on {self.port} did not come back after {attempts} attempts: {last}"
        raise DeviceDisconnectedError(msg)

    def close(self) -> None:
        self.transport.close()


def raise_end_of_replay(url: str, records: int) -> None:
    """A replay served everything: :class:`EndOfRecordingError` (an ``EOFError``, not a disconnect)."""
    msg = f"replay {url} reached its end after {records} records"
    raise EndOfRecordingError(msg)


def open_serial_link(url: Any, opts: dict[str, Any], parser: PushParser, *, protocol: str, default_baud: int,
                     fake_factory: Callable[..., Any] | None = None,
                     fake_options: dict[str, Any] | None = None) -> SerialLink:
    """The :class:`SerialLink` a serial driver's URL names: real port, ``fake+`` pty or ``replay+`` file.

    ``opts`` are the driver's validated options (:func:`~phenorig.drivers.transports.split_options`);
    the baud rate falls back to the device's factory default.
    """
    transport = serial_transport(url, opts, default_baud=default_baud, fake_factory=fake_factory,
                                 fake_options=fake_options)
    return SerialLink(transport, parser, protocol=protocol, baud=int(opts["baud"] or default_baud),
                      nodata_s=opts["nodata_s"])


@contextmanager
def closing_on_error(link: SerialLink) -> Iterator[SerialLink]:
    """Close ``link`` when constructing its driver fails, so a bad option never leaks an open port."""
    try:
        yield link
    except BaseException:
        link.close()
        raise
