"""A CAN IMU: python-can ``Bus`` + a cantools DBC, the :class:`CanIMU` driver and its decoder.

One IMU sample is several CAN frames sharing a ``Counter`` signal (``drivers/data/imu.dbc``,
shipped and used by the fake): ``IMU_Time`` (µs clock), ``IMU_Orientation`` (yaw, pitch, roll),
``IMU_AngularRate`` and ``IMU_Accel``. :class:`CanImuDecoder` is the I/O-free push decoder:
``feed(messages) -> samples``, counting frames with unknown ids (``frames_skipped``), frames that
do not decode (``parse_errors``) and samples that lost a frame (``incomplete``).

Transports (:func:`can_transport`): ``canimu://can0?interface=socketcan`` a live bus;
``fake+canimu://`` a python-can ``virtual`` bus with :class:`~phenorig.drivers.fakes.canimu.FakeCanIMU`
on it; ``replay+canimu:///log.log?rate=1`` a candump ``.log`` or Vector ``.asc`` read with
``can.LogReader`` and paced by ``can.MessageSync`` (``rate=0``: as fast as possible).
"""

from __future__ import annotations

import itertools
import math
import queue
import threading
import time
from dataclasses import asdict, dataclass
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

from phenorig.drivers.base import StreamingDevice, host_now_ns
from phenorig.drivers.errors import (
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceNotAvailableError,
    NoValidDataError,
    ParseError,
)
from phenorig.drivers.imu import ImuSample
from phenorig.drivers.parsing import POLICIES, ErrorsPolicy
from phenorig.drivers.serialdev import raise_end_of_replay

REQUIRED = ("IMU_Orientation", "IMU_AngularRate", "IMU_Accel")
_channel_ids = itertools.count(1)


def default_dbc_path() -> Path:
    """The DBC shipped with phenorig (``phenorig.drivers/data/imu.dbc``)."""
    return Path(str(resources.files("phenorig.drivers") / "data" / "imu.dbc"))


def load_dbc(path: str | Path | None = None) -> Any:
    """Load a DBC with cantools; typed errors for a missing or malformed file."""
    import cantools

    p = Path(path) if path else default_dbc_path()
    try:
        db = cantools.database.load_file(str(p))
    except FileNotFoundError:
        msg = f"DBC file {p} not found; pass dbc=/path/to/imu.dbc or omit it for the shipped one"
        raise DeviceInitError(msg) from None
    except Exception as exc:  # cantools raises several parse error types  # noqa: BLE001
        msg = f"DBC file {p} does not parse ({type(exc).__name__}: {exc})"
        raise DeviceInitError(msg) from exc
    names = {m.name for m in db.messages}
    missing = [n for n in REQUIRED if n not in names]
    if missing:
        msg = f"DBC file {p} lacks message(s) {', '.join(missing)}; see drivers/data/imu.dbc for the expected layout"
        raise DeviceInitError(msg)
    return db


@dataclass
class CanStats:
    frames: int = 0
    records: int = 0
    frames_skipped: int = 0
    bytes_skipped: int = 0
    parse_errors: int = 0
    checksum_errors: int = 0  # CAN frames carry a hardware CRC: always 0, kept for one stats schema
    incomplete: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class CanImuDecoder:
    """Push decoder: CAN frames in, :class:`ImuSample` out (same errors policy as the byte parsers)."""

    protocol = "CAN IMU"

    def __init__(self, db: Any = None, errors: ErrorsPolicy = "count") -> None:
        if errors not in POLICIES:
            msg = f"unknown errors policy {errors!r}"
            raise ValueError(msg)
        self.db = db if db is not None else load_dbc()
        self.errors = errors
        self.stats = CanStats()
        self._by_id = {m.frame_id: m for m in self.db.messages}
        self._has_time = any(m.name == "IMU_Time" for m in self.db.messages)
        self._cur: dict[str, dict[str, float]] = {}
        self._cur_counter: int | None = None
        self._cur_t = 0
        self._last_counter: int | None = None
        self._seq = -1
        self._last_us: int | None = None
        self._t_wraps = 0
        self._pending: list[Any] = []

    def feed(self, messages: Any, t_host_ns: int | None = None) -> list[Any]:
        """Decode ``messages`` (``can.Message``); returns completed samples (and errors with ``yield``)."""
        out, self._pending = self._pending, []
        for msg in messages:
            self.stats.frames += 1
            t = t_host_ns if t_host_ns is not None else host_now_ns()
            spec = self._by_id.get(msg.arbitration_id)
            if spec is None or msg.is_error_frame or msg.is_remote_frame:
                self.stats.frames_skipped += 1
                self.stats.bytes_skipped += len(msg.data)
                continue
            try:
                values = spec.decode(bytes(msg.data), decode_choices=False)
            except Exception as exc:  # cantools: DecodeError, struct errors on short frames  # noqa: BLE001
                err = ParseError(f"CAN frame 0x{msg.arbitration_id:X} ({spec.name}) does not decode: {exc}", bytes(msg.data))
                self.stats.parse_errors += 1
                self.stats.bytes_skipped += len(msg.data)
                if self.errors == "yield":
                    out.append(err)
                elif self.errors == "raise":
                    self._pending = out
                    raise err from None
                continue
            counter = int(values.get("Counter", -1))
            if self._cur and counter != self._cur_counter:
                out.extend(self._emit(complete=False))
            if not self._cur:
                self._cur_counter, self._cur_t = counter, t
            self._cur[spec.name] = values
            self._cur_t = t
            if all(n in self._cur for n in REQUIRED):
                out.extend(self._emit(complete=True))
        self.stats.records += sum(isinstance(r, ImuSample) for r in out)
        return out

    def flush(self) -> list[Any]:
        return self._emit(complete=False) if self._cur else []

    def _emit(self, *, complete: bool) -> list[ImuSample]:
        cur, self._cur = self._cur, {}
        if not complete:
            self.stats.incomplete += 1
        c = self._cur_counter if self._cur_counter is not None else -1
        if self._last_counter is None or c < 0:
            self._seq += 1
        else:
            self._seq += (c - self._last_counter) % 256 or 256
        self._last_counter = c if c >= 0 else self._last_counter
        nan3 = (math.nan,) * 3
        o, r, a = cur.get("IMU_Orientation"), cur.get("IMU_AngularRate"), cur.get("IMU_Accel")
        tm = cur.get("IMU_Time")
        t_dev = -1
        if tm is not None:
            us = int(tm["TimeUs"])
            if self._last_us is not None and us < self._last_us:
                self._t_wraps += 1
            self._last_us = us
            t_dev = (us + self._t_wraps * 2**32) * 1000
        return [ImuSample(
            self._cur_t, t_device_ns=t_dev, seq=self._seq,
            ypr_deg=(float(o["Yaw"]), float(o["Pitch"]), float(o["Roll"])) if o else nan3,
            gyro_rad_s=(float(r["GyroX"]), float(r["GyroY"]), float(r["GyroZ"])) if r else nan3,
            accel_m_s2=(float(a["AccelX"]), float(a["AccelY"]), float(a["AccelZ"])) if a else nan3,
            source="can",
        )]


# --- transports ------------------------------------------------------------------------------------


class CanTransport:
    """A python-can bus (live or virtual) with timed reads that return every frame waiting."""

    interactive = True

    def __init__(self, bus_factory: Any, name: str) -> None:
        self._factory = bus_factory
        self.name = name
        self.bus: Any = None
        self._open()

    @property
    def exhausted(self) -> bool:
        return False

    def _open(self) -> None:
        import can

        try:
            self.bus = self._factory()
        except (can.CanError, OSError, ValueError) as exc:
            msg = f"cannot open CAN bus {self.name}: {exc}; check that the interface is up (ip link set {self.name} up type can bitrate ...)"
            raise DeviceDisconnectedError(msg) from exc

    def recv(self, timeout: float) -> list[Any]:
        import can

        if self.bus is None:
            msg = f"CAN bus {self.name} is closed; call reconnect()"
            raise DeviceDisconnectedError(msg)
        try:
            first = self.bus.recv(timeout=max(timeout, 0.0))
            if first is None:
                return []
            out = [first]
            while len(out) < 1000:
                m = self.bus.recv(timeout=0.0)
                if m is None:
                    break
                out.append(m)
            return out
        except (can.CanOperationError, OSError) as exc:
            self.close()
            msg = f"CAN bus {self.name} failed ({exc}); check the cable and the interface, then reconnect()"
            raise DeviceDisconnectedError(msg) from exc

    def reopen(self) -> None:
        self.close()
        self._open()

    def close(self) -> None:
        bus, self.bus = self.bus, None
        if bus is not None:
            bus.shutdown()


class CanReplayTransport:
    """Frames from a candump ``.log`` / ``.asc``: ``can.LogReader`` paced by ``can.MessageSync``.

    The pacing runs in a thread that fills a queue, so :meth:`recv` honours its timeout even when
    the recording has a long gap.
    """

    interactive = False

    def __init__(self, path: str, rate: float = 1.0) -> None:
        import can

        if rate < 0:
            msg = f"replay rate must be >= 0 (0 = as fast as possible), got {rate}"
            raise DeviceInitError(msg)
        if not Path(path).is_file():
            msg = f"CAN log {path} not found; record one with candump -l can0"
            raise DeviceInitError(msg)
        try:
            self._reader = can.LogReader(path)
        except (ValueError, OSError) as exc:
            msg = f"cannot read CAN log {path}: {exc}; use a candump .log or a Vector .asc file"
            raise DeviceInitError(msg) from exc
        self.name = path
        self.rate = rate
        self._q: queue.Queue[Any] = queue.Queue(maxsize=10_000)
        self._done = threading.Event()
        self._stop = threading.Event()
        self.error: Exception | None = None
        self._thread = threading.Thread(target=self._run, name="can-replay", daemon=True)
        self._thread.start()

    def _messages(self) -> Any:
        for m in self._reader:
            if self.rate not in (0, 1):
                m.timestamp = m.timestamp / self.rate  # MessageSync paces by timestamps: scale them
            yield m

    def _run(self) -> None:
        import can

        try:
            source = self._messages() if self.rate == 0 else can.MessageSync(self._messages(), timestamps=True, skip=3600)
            for m in source:
                while not self._stop.is_set():
                    try:
                        self._q.put(m, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if self._stop.is_set():
                    return
        except (ValueError, OSError) as exc:  # a malformed line in the log
            self.error = exc
        finally:
            self._done.set()

    @property
    def exhausted(self) -> bool:
        return self._done.is_set() and self._q.empty()

    def recv(self, timeout: float) -> list[Any]:
        out: list[Any] = []
        try:
            out.append(self._q.get(timeout=max(timeout, 0.0) if not self.exhausted else 0.0))
        except queue.Empty:
            if self.error is not None:
                err, self.error = self.error, None
                msg = f"CAN log {self.name} has an unreadable line: {err}"
                raise ParseError(msg) from err
            return out
        while len(out) < 1000:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                break
        return out

    def reopen(self) -> None:
        msg = f"a CAN replay ({self.name}) cannot be reopened; open the URL again"
        raise DeviceDisconnectedError(msg)

    def close(self) -> None:
        self._stop.set()
        self._reader.stop()


def can_transport(url: Any, opts: dict[str, Any], fake_opts: dict[str, Any], db: Any) -> tuple[Any, Any]:
    """``(transport, fake or None)`` for a canimu URL."""
    try:
        import can
    except ImportError as exc:  # pragma: no cover - python-can is a dependency
        msg = "python-can is not installed; pip install python-can"
        raise DeviceNotAvailableError(msg) from exc
    if url.variant == "replay":
        return CanReplayTransport(url.path, float(opts.get("rate", 1.0))), None
    if url.variant == "fake":
        from phenorig.drivers.fakes.canimu import FakeCanIMU

        channel = url.host or f"phenorig-fake-canimu-{next(_channel_ids)}"
        transport = CanTransport(lambda: can.Bus(channel=channel, interface="virtual", receive_own_messages=False),
                                 channel)
        fake = FakeCanIMU(channel=channel, db=db, **fake_opts)
        return transport, fake
    if url.variant:
        msg = f"device URL {url.raw!r}: variant {url.variant!r} is not supported by canimu"
        raise DeviceInitError(msg)
    if not url.host:
        msg = f"device URL {url.raw!r} names no CAN channel; write canimu://can0?interface=socketcan"
        raise DeviceInitError(msg)
    kwargs: dict[str, Any] = {"channel": url.host, "interface": opts["interface"]}
    if opts["bitrate"]:
        kwargs["bitrate"] = opts["bitrate"]
    ids = sorted(m.frame_id for m in db.messages)
    kwargs["can_filters"] = [{"can_id": i, "can_mask": 0x7FF} for i in ids]
    return CanTransport(lambda: can.Bus(**kwargs), url.host), None


# --- the driver ------------------------------------------------------------------------------------


class CanIMU(StreamingDevice):
    """An IMU on a CAN bus, decoded with a DBC (default: the shipped ``imu.dbc``).

    URL ``canimu://can0?interface=socketcan&dbc=/etc/phenorig/imu.dbc`` (``bitrate`` optional);
    ``fake+canimu://`` (virtual bus, ``fake_rate`` Hz, ``drop_every``, ``unknown_every``);
    ``replay+canimu:///path/capture.log?rate=1``.
    """

    kind: ClassVar[str] = "imu"
    record_type = ImuSample
    OPTIONS: ClassVar[dict[str, Any]] = {"interface": "socketcan", "dbc": "", "bitrate": 0, "nodata_s": 3.0}
    FAKE_OPTIONS: ClassVar[dict[str, Any]] = {"fake_rate": 100.0, "drop_every": 0, "unknown_every": 0}

    def __init__(self, url: str, transport: Any, decoder: CanImuDecoder, *, nodata_s: float, fake: Any = None) -> None:
        super().__init__(url)
        self.transport = transport
        self.decoder = decoder
        self.fake = fake
        self.nodata_s = nodata_s
        self._last_valid = time.monotonic()

    @classmethod
    def from_url(cls, url: Any, **kwargs: Any) -> CanIMU:
        spec = dict(cls.OPTIONS)
        if url.variant == "fake":
            spec.update(cls.FAKE_OPTIONS)
        elif url.variant == "replay":
            spec["rate"] = 1.0
        opts = url.take_options(spec)
        fake_opts = {k: opts.pop(k) for k in list(opts) if k in cls.FAKE_OPTIONS}
        db = load_dbc(opts["dbc"] or None)
        transport, fake = can_transport(url, opts, fake_opts, db)
        return cls(url.raw, transport, CanImuDecoder(db), nodata_s=opts["nodata_s"], fake=fake, **kwargs)

    def _read_internal(self, timeout: float) -> list[ImuSample]:
        frames = self.transport.recv(min(timeout, 0.1))
        t = host_now_ns()
        out = [r for r in self.decoder.feed(frames, t) if isinstance(r, ImuSample)]
        if not frames and self.transport.exhausted:
            out += self.decoder.flush()
            if not out:
                raise_end_of_replay(self.url, self.counters["records"])
        if out:
            self._last_valid = time.monotonic()
        elif self.transport.interactive and time.monotonic() - self._last_valid > self.nodata_s:
            idle = time.monotonic() - self._last_valid
            what = (f"{self.decoder.stats.frames_skipped} frames with ids not in the DBC" if self.decoder.stats.frames_skipped
                    else "no frames at all")
            msg = (f"no valid CAN IMU data on {self.transport.name} for {idle:.1f} s ({what}) — check the bitrate, "
                   f"the DBC and that the IMU is powered")
            raise NoValidDataError(msg)
        return out

    @property
    def exhausted(self) -> bool:
        return self.transport.exhausted

    def stats(self) -> dict[str, int]:
        return {**self.decoder.stats.as_dict(), **self.counters}

    def reconnect(self, *, attempts: int = 5, backoff_s: float = 0.5) -> None:
        delay = backoff_s
        for i in range(attempts):
            try:
                self.transport.reopen()
                self._last_valid = time.monotonic()
                self.counters["reconnects"] += 1
                return
            except DeviceDisconnectedError:
                if i == attempts - 1:
                    raise
                time.sleep(delay)
                delay = min(2 * delay, 10.0)

    def _close(self) -> None:
        if self.fake is not None:
            self.fake.close()
        self.transport.close()
