"""Byte transports a driver is handed by the registry: it never opens a port itself (CONVENTIONS.md 3).

========================  ==================================================================
URL variant               transport
========================  ==================================================================
``zaber:///dev/ttyUSB0``  :class:`SerialTransport` over pyserial ``serial_for_url`` (a real
                          port, or any pyserial URL such as ``loop://``)
``fake+zaber://``         :class:`FakeSerialTransport`: pyserial on the slave end of an
                          ``os.openpty`` pair whose master end is a protocol-speaking fake
``replay+vectornav:///f`` :class:`ReplayTransport`: a recorded transcript, served at its
                          recorded pace (``rate=1``), faster/slower, or at once (``rate=0``)
========================  ==================================================================

Every read has a timeout; a port that vanishes (USB unplug: EIO/ENXIO, the pty's far end closed)
raises :class:`DeviceDisconnectedError`, and ``reopen()`` re-opens the same port.

Transcript format (``docs/protocols.md``): ``b"PHTRSCR1"`` then chunks of little-endian
``int64 t_ns, uint8 direction (0 device->host, 1 host->device), uint32 length, bytes``. A file
without the magic is a raw capture: one device->host chunk with no timing.
"""

from __future__ import annotations

import os
import struct
import time
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO, Protocol

from phenorig.drivers.base import host_now_ns

try:  # pyserial's posix backend lets termios.error (not an OSError) escape from flush()/tcdrain
    from termios import error as _TermiosError
except ImportError:  # pragma: no cover - not posix
    class _TermiosError(Exception):  # type: ignore[no-redef]
        pass
from phenorig.drivers.errors import DeviceDisconnectedError, DeviceInitError, DeviceTimeoutError

TRANSCRIPT_MAGIC = b"PHTRSCR1"
_CHUNK = struct.Struct("<qBI")
FROM_DEVICE, TO_DEVICE = 0, 1

#: options every serial driver takes besides its own (``record`` taps the link to a transcript)
SERIAL_OPTIONS: dict[str, Any] = {"baud": 0, "record": ""}
REPLAY_OPTIONS: dict[str, Any] = {"rate": 1.0}


class Transport(ABC):
    """A byte link: timed reads, writes, reopen after a disconnect."""

    name: str = "?"
    #: False for replays: drivers then skip configuration writes
    interactive: bool = True

    @property
    def exhausted(self) -> bool:
        """True once a replay has served its last byte (never for a live port)."""
        return False

    @abstractmethod
    def read(self, timeout: float) -> tuple[bytes, int]:
        """Bytes that arrived within ``timeout`` s (``b""`` if none) and the host time they did.

        Raises:
            DeviceDisconnectedError: the port vanished.
        """

    @abstractmethod
    def write(self, data: bytes) -> None:
        """Send ``data``; raises :class:`DeviceDisconnectedError` or :class:`DeviceTimeoutError`."""

    def reset_input(self) -> None:  # noqa: B027 - optional
        """Drop bytes received but not read (before a command whose reply matters)."""

    @abstractmethod
    def reopen(self) -> None:
        """Close and open the link again; raises :class:`DeviceDisconnectedError` if it cannot."""

    @abstractmethod
    def close(self) -> None:
        """Release the link; idempotent."""


# ---------------------------------------------------------------------------------------------
# transcripts


@dataclass(frozen=True)
class Chunk:
    t_ns: int
    direction: int
    data: bytes


class TranscriptWriter:
    """Write a framed transcript (what the simulator and ``record=`` produce)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        self._fh: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._fh.write(TRANSCRIPT_MAGIC)

    def write(self, t_ns: int, data: bytes, direction: int = FROM_DEVICE) -> None:
        if self._fh is None:
            msg = f"transcript {self.path} is closed"
            raise ValueError(msg)
        self._fh.write(_CHUNK.pack(int(t_ns), direction, len(data)))
        self._fh.write(data)

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> TranscriptWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_transcript(path: str | os.PathLike[str], chunks: list[tuple[int, bytes]]) -> Path:
    """Write device->host ``(t_ns, bytes)`` chunks as a framed transcript; returns the path."""
    with TranscriptWriter(path) as w:
        for t_ns, data in chunks:
            w.write(t_ns, data)
    return Path(path)


def read_transcript(path: str | os.PathLike[str]) -> Iterator[Chunk]:
    """The chunks of a framed transcript, or one untimed chunk for a raw capture.

    Raises:
        DeviceInitError: the file is missing or a framed transcript is cut inside a chunk.
    """
    p = Path(path)
    try:
        blob = p.read_bytes()
    except OSError as exc:
        msg = f"cannot read transcript {p}: {exc.strerror or exc}; check the path"
        raise DeviceInitError(msg) from exc
    if not blob.startswith(TRANSCRIPT_MAGIC):
        yield Chunk(0, FROM_DEVICE, blob)
        return
    pos = len(TRANSCRIPT_MAGIC)
    while pos < len(blob):
        if pos + _CHUNK.size > len(blob):
            msg = f"transcript {p} is truncated at byte {pos} (inside a chunk header); re-record or cut it there"
            raise DeviceInitError(msg)
        t_ns, direction, n = _CHUNK.unpack_from(blob, pos)
        pos += _CHUNK.size
        if pos + n > len(blob):
            msg = f"transcript {p} is truncated at byte {pos} (chunk of {n} bytes); re-record or cut it there"
            raise DeviceInitError(msg)
        yield Chunk(t_ns, direction, blob[pos : pos + n])
        pos += n


def is_framed_transcript(path: str | os.PathLike[str]) -> bool:
    with open(path, "rb") as fh:
        return fh.read(len(TRANSCRIPT_MAGIC)) == TRANSCRIPT_MAGIC


# ---------------------------------------------------------------------------------------------
# serial


class SerialTransport(Transport):
    """A pyserial port (``serial_for_url``): real device, ``loop://`` or a pty slave.

    ``poll_s`` is pyserial's own timeout, kept short and fixed (changing it reconfigures the
    port); :meth:`read` loops over it until its own deadline.
    """

    def __init__(
        self, port: str, baudrate: int, *, record: str = "", poll_s: float = 0.02, write_timeout_s: float = 1.0
    ) -> None:
        self.name = port
        self.port = port
        self.baudrate = baudrate
        self.poll_s = poll_s
        self.write_timeout_s = write_timeout_s
        self._ser: Any = None
        self._tap = TranscriptWriter(record) if record else None
        self._open()

    def _open(self) -> None:
        import serial  # pyserial; a hard dependency, imported here to keep module import cheap

        kwargs: dict[str, Any] = {"baudrate": self.baudrate, "timeout": self.poll_s,
                                  "write_timeout": self.write_timeout_s}
        if self.port.startswith("/dev/"):
            kwargs["exclusive"] = True  # a second daemon on the same port gets an error, not half the bytes
        try:
            self._ser = serial.serial_for_url(self.port, **kwargs)
        except (serial.SerialException, OSError, ValueError, _TermiosError) as exc:
            msg = f"cannot open serial port {self.port} at {self.baudrate} baud: {exc}; check the port name, permissions (dialout group) and that nothing else holds it"
            raise DeviceDisconnectedError(msg) from exc

    def read(self, timeout: float) -> tuple[bytes, int]:
        import serial

        if self._ser is None:
            msg = f"serial port {self.port} is closed; call reconnect()"
            raise DeviceDisconnectedError(msg)
        deadline = time.monotonic() + max(timeout, 0.0)
        while True:
            try:
                data = self._ser.read(max(1, self._ser.in_waiting))
            except (serial.SerialException, OSError, _TermiosError) as exc:
                self._drop()
                msg = f"serial port {self.port} disconnected ({exc}); check the cable, then reconnect()"
                raise DeviceDisconnectedError(msg) from exc
            if data:
                t = host_now_ns()
                if self._tap is not None:
                    self._tap.write(t, data, FROM_DEVICE)
                return data, t
            if time.monotonic() >= deadline:
                return b"", host_now_ns()

    def write(self, data: bytes) -> None:
        import serial

        if self._ser is None:
            msg = f"serial port {self.port} is closed; call reconnect()"
            raise DeviceDisconnectedError(msg)
        try:
            self._ser.write(data)
            self._ser.flush()
        except serial.SerialTimeoutException as exc:
            msg = f"write to {self.port} timed out after {self.write_timeout_s} s; check flow control and cable"
            raise DeviceTimeoutError(msg) from exc
        except (serial.SerialException, OSError, _TermiosError) as exc:
            self._drop()
            msg = f"serial port {self.port} disconnected on write ({exc}); check the cable, then reconnect()"
            raise DeviceDisconnectedError(msg) from exc
        if self._tap is not None:
            self._tap.write(host_now_ns(), data, TO_DEVICE)

    def reset_input(self) -> None:
        if self._ser is not None:
            try:
                self._ser.reset_input_buffer()
            except (OSError, _TermiosError):  # a vanished port shows on the next read
                pass

    def _drop(self) -> None:
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (OSError, _TermiosError):
                pass

    def reopen(self) -> None:
        self._drop()
        self._open()

    def close(self) -> None:
        self._drop()
        if self._tap is not None:
            self._tap.close()
            self._tap = None


class FakeEndpoint(Protocol):
    """What a fake device gives the transport (see :class:`phenorig.drivers.fakes.base.PtyFake`)."""

    @property
    def port(self) -> str | None: ...

    def close(self) -> None: ...


class FakeSerialTransport(SerialTransport):
    """pyserial on the slave end of a fake's pty; the fake owns the master end and its thread.

    ``reopen()`` follows the fake to its current port (a replugged fake gets a new pty, like a
    USB adapter re-enumerating behind a stable udev name).
    """

    def __init__(self, fake: Any, baudrate: int, *, record: str = "") -> None:
        self.fake = fake
        port = fake.port
        if port is None:
            msg = f"fake {type(fake).__name__} is unplugged; plug() it first"
            raise DeviceDisconnectedError(msg)
        super().__init__(port, baudrate, record=record)

    def reopen(self) -> None:
        self._drop()
        port = self.fake.port
        if port is None:
            msg = f"fake {type(self.fake).__name__} is unplugged (no port)"
            raise DeviceDisconnectedError(msg)
        self.port = self.name = port
        self._open()

    def close(self) -> None:
        super().close()
        self.fake.close()


class ReplayTransport(Transport):
    """Serve a transcript's device->host chunks at their recorded pace times ``1/rate``.

    ``rate=0`` serves everything as fast as the reader takes it; raw captures (no timing) always
    do. Writes are discarded and counted in ``writes_ignored`` (drivers do not configure a replay).
    """

    interactive = False

    def __init__(self, path: str, rate: float = 1.0, *, max_chunk: int = 4096) -> None:
        if rate < 0:
            msg = f"replay rate must be >= 0 (0 = as fast as possible), got {rate}"
            raise DeviceInitError(msg)
        self.name = path
        self.path = path
        self.rate = rate
        self.max_chunk = max_chunk
        self.writes_ignored = 0
        self._chunks = [c for c in read_transcript(path) if c.direction == FROM_DEVICE]
        self._timed = is_framed_transcript(path) and rate > 0
        self._i = 0
        self._offset = 0
        self._t0_wall = time.monotonic()
        self._t0_rec = self._chunks[0].t_ns if self._chunks else 0

    @property
    def exhausted(self) -> bool:
        return self._i >= len(self._chunks)

    def _due(self, chunk: Chunk) -> float:
        return self._t0_wall + (chunk.t_ns - self._t0_rec) / 1e9 / self.rate

    def read(self, timeout: float) -> tuple[bytes, int]:
        if self.exhausted:
            time.sleep(min(max(timeout, 0.0), 0.01))
            return b"", host_now_ns()
        chunk = self._chunks[self._i]
        if self._timed:
            wait = self._due(chunk) - time.monotonic()
            if wait > timeout:
                time.sleep(max(timeout, 0.0))
                return b"", host_now_ns()
            if wait > 0:
                time.sleep(wait)
        data = chunk.data[self._offset : self._offset + self.max_chunk]
        self._offset += len(data)
        if self._offset >= len(chunk.data):
            self._i += 1
            self._offset = 0
        return data, host_now_ns()

    def write(self, data: bytes) -> None:
        self.writes_ignored += 1

    def reopen(self) -> None:
        """A replay restarts from its beginning."""
        self._i = 0
        self._offset = 0
        self._t0_wall = time.monotonic()

    def close(self) -> None:
        self._i = len(self._chunks)


# ---------------------------------------------------------------------------------------------
# the one place serial drivers get their transport from


def serial_transport(url: Any, options: dict[str, Any], *, default_baud: int, fake_factory: Any = None,
                     fake_options: dict[str, Any] | None = None) -> Transport:
    """The transport a serial driver's URL names (real port, fake, or replay).

    ``options`` are the driver's already-validated options (``baud``, ``record``, ``rate``);
    ``fake_factory(baud=..., **fake_options)`` builds and starts the fake for ``fake+`` URLs.
    """
    baud = int(options.get("baud") or default_baud)
    if url.variant == "replay":
        if not url.path:
            msg = f"replay URL {url.raw!r} names no transcript; write replay+{url.driver}:///path/to/transcript"
            raise DeviceInitError(msg)
        return ReplayTransport(url.path, float(options.get("rate", 1.0)))
    if url.variant == "fake":
        if fake_factory is None:
            msg = f"driver {url.driver} has no fake"
            raise DeviceInitError(msg)
        fake = fake_factory(baud=baud, **(fake_options or {}))
        try:
            return FakeSerialTransport(fake, baud, record=options.get("record", ""))
        except BaseException:
            fake.close()
            raise
    if url.variant:
        msg = f"device URL {url.raw!r}: variant {url.variant!r} is not supported by {url.driver}; use fake+ or replay+"
        raise DeviceInitError(msg)
    port = url.target
    if not port:
        msg = f"device URL {url.raw!r} names no port; write {url.driver}:///dev/ttyUSB0"
        raise DeviceInitError(msg)
    return SerialTransport(port, baud, record=options.get("record", ""))


def split_options(url: Any, driver_spec: dict[str, Any], fake_spec: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Validate a serial URL's options: the driver's, plus the fake's for ``fake+`` and ``rate`` for replay.

    Unknown options are errors (``DeviceURL.take_options``).
    """
    spec = {**SERIAL_OPTIONS, **driver_spec}
    if url.variant == "fake":
        spec.update(fake_spec)
    elif url.variant == "replay":
        spec.update(REPLAY_OPTIONS)
    opts = url.take_options(spec)
    fake_opts = {k: opts.pop(k) for k in list(opts) if url.variant == "fake" and k in fake_spec and k not in driver_spec}
    return opts, fake_opts
