"""VectorNav VN-100 (ASCII and binary outputs) and the :class:`VectorNavIMU` driver.

ASCII (VN-100 user manual, "ASCII outputs" and "System registers")::

    $VNYMR,yaw,pitch,roll,magX,magY,magZ,accelX,accelY,accelZ,gyroX,gyroY,gyroZ*68
    $VNQMR,qx,qy,qz,qw,magX..Z,accelX..Z,gyroX..Z*CC     quaternion scalar last
    $VNIMU,magX..Z,accelX..Z,gyroX..Z,temp,pressure*CC   uncompensated
    $VNWRG,06,14*CC  /  $VNRRG,07,200*CC                 register write / read (reply echoes)
    $VNERR,03*CC                                         error code

units deg, gauss, m/s^2, rad/s, deg C, kPa. The checksum after ``*`` is the 8-bit XOR of the
bytes between ``$`` and ``*`` (2 hex digits) or the CRC16-CCITT of the same bytes (4 hex digits);
``*XX`` tells the sensor to skip the check (host commands only; counted as ``bypassed`` here).

Binary output packets: ``0xFA``, a group byte, one little-endian uint16 field mask per group set,
the payload (fields in bit order, little-endian), CRC16 (big-endian) over everything after the
sync byte; the CRC over the whole packet including it is 0.
"""

from __future__ import annotations

import math
import re
import struct
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, ClassVar

from phenorig.drivers.base import StreamingDevice
from phenorig.drivers.errors import ChecksumError, DeviceInitError, DeviceRejectedError, DeviceTimeoutError, ParseError
from phenorig.drivers.imu import NAN3, NAN4, ImuSample
from phenorig.drivers.parsing import ErrorsPolicy, LineParser, Step, crc16_ccitt, xor8
from phenorig.drivers.serialdev import SerialLink, raise_end_of_replay, closing_on_error, open_serial_link
from phenorig.drivers.transports import split_options

#: $VNERR codes (VN-100 manual, "Error codes")
ERRORS: dict[int, str] = {
    1: "hard fault: the sensor reset itself",
    2: "serial buffer overflow: commands sent too fast",
    3: "invalid checksum on the command",
    4: "invalid command",
    5: "not enough parameters",
    6: "too many parameters",
    7: "invalid parameter (value out of range)",
    8: "invalid register",
    9: "unauthorized access (read-only register)",
    10: "watchdog reset",
    11: "output buffer overflow: baud rate too low for the output rate",
    12: "insufficient baud rate for the requested output",
    255: "error buffer overflow",
}

#: register 6, asynchronous data output type (VN-100 manual, table "ADOR")
ASYNC_TYPES: dict[str, int] = {"OFF": 0, "YPR": 1, "QTN": 2, "QMR": 8, "MAG": 10, "ACC": 11, "GYR": 12, "MAR": 13,
                               "YMR": 14, "YBA": 16, "YIA": 17, "IMU": 19}
#: register 7, asynchronous data output frequency (Hz)
ASYNC_RATES = (1, 2, 4, 5, 10, 20, 25, 40, 50, 100, 200)
IMU_RATE_HZ = 800  # binary output rate divisor base of the VN-100
REG_MODEL, REG_ASYNC_TYPE, REG_ASYNC_RATE, REG_BINARY1 = 1, 6, 7, 75

# binary groups: bit of the group byte -> (name, [(field, size, struct format or None)])
_G_COMMON = [("TimeStartup", 8, "<Q"), ("TimeGps", 8, "<Q"), ("TimeSyncIn", 8, "<Q"), ("YawPitchRoll", 12, "<3f"),
             ("Quaternion", 16, "<4f"), ("AngularRate", 12, "<3f"), ("Position", 24, "<3d"), ("Velocity", 12, "<3f"),
             ("Accel", 12, "<3f"), ("Imu", 24, "<6f"), ("MagPres", 20, "<5f"), ("DeltaTheta", 28, "<7f"),
             ("InsStatus", 2, "<H"), ("SyncInCnt", 4, "<I"), ("TimeGpsPps", 8, "<Q")]
_G_TIME = [("TimeStartup", 8, "<Q"), ("TimeGps", 8, "<Q"), ("GpsTow", 8, "<Q"), ("GpsWeek", 2, "<H"),
           ("TimeSyncIn", 8, "<Q"), ("TimeGpsPps", 8, "<Q"), ("TimeUTC", 8, "<bBBBBBH"), ("SyncInCnt", 4, "<I"),
           ("SyncOutCnt", 4, "<I"), ("TimeStatus", 1, "<B")]
_G_IMU = [("ImuStatus", 2, "<H"), ("UncompMag", 12, "<3f"), ("UncompAccel", 12, "<3f"), ("UncompGyro", 12, "<3f"),
          ("Temp", 4, "<f"), ("Pres", 4, "<f"), ("DeltaTheta", 16, "<4f"), ("DeltaVel", 12, "<3f"), ("Mag", 12, "<3f"),
          ("Accel", 12, "<3f"), ("AngularRate", 12, "<3f"), ("SensSat", 2, "<H")]
_G_ATT = [("VpeStatus", 2, "<H"), ("YawPitchRoll", 12, "<3f"), ("Quaternion", 16, "<4f"), ("DCM", 36, "<9f"),
          ("MagNed", 12, "<3f"), ("AccelNed", 12, "<3f"), ("LinearAccelBody", 12, "<3f"), ("LinearAccelNed", 12, "<3f"),
          ("YprU", 12, "<3f")]
BINARY_GROUPS: dict[int, tuple[str, list[tuple[str, int, str]]]] = {
    0: ("common", _G_COMMON), 1: ("time", _G_TIME), 2: ("imu", _G_IMU), 4: ("attitude", _G_ATT)}
COMMON_FIELDS = {name: 1 << i for i, (name, _, _) in enumerate(_G_COMMON)}
#: what the driver asks for with output=BIN: time, yaw-pitch-roll, quaternion, rates, accel, mag+pressure
DEFAULT_BINARY_MASK = sum(COMMON_FIELDS[n] for n in ("TimeStartup", "YawPitchRoll", "Quaternion", "AngularRate",
                                                     "Accel", "MagPres"))
MAX_BINARY = 600


@dataclass(frozen=True)
class VnReply:
    """A register read/write reply (``$VNRRG`` / ``$VNWRG``)."""

    t_host_ns: int
    command: str  # "RRG" | "WRG"
    register: int
    values: tuple[str, ...]

    def to_json(self) -> dict[str, Any]:
        return {"type": f"VN{self.command}", "t_host_ns": self.t_host_ns, "register": self.register,
                "values": list(self.values)}


@dataclass(frozen=True)
class VnError:
    """``$VNERR,<code>``: the sensor's answer to a bad command (or an async overflow report)."""

    t_host_ns: int
    code: int

    @property
    def meaning(self) -> str:
        return ERRORS.get(self.code, "unknown error")

    def to_json(self) -> dict[str, Any]:
        return {"type": "VNERR", "t_host_ns": self.t_host_ns, "code": self.code, "meaning": self.meaning}


_HEX2 = re.compile(rb"^[0-9A-Fa-f]{2}$")
_HEX4 = re.compile(rb"^[0-9A-Fa-f]{4}$")
_ASYNC_LEN = {"YMR": 12, "QMR": 13, "IMU": 11, "YPR": 3}


class VectorNavParser(LineParser):
    """Push parser for a VN-100 stream: ASCII lines and binary packets, mixed, split anywhere."""

    protocol = "VectorNav"
    max_frame = 512
    start = re.compile(rb"\$VN|\xfa")

    def __init__(self, errors: ErrorsPolicy = "count") -> None:
        super().__init__(errors)
        self.bypassed = 0

    def _step(self, buf: bytearray, final: bool) -> Step | None:
        m = self.start.search(buf)
        if m is not None and m.start() == 0 and buf[0] == 0xFA:
            return self._binary(buf, final)
        return super()._step(buf, final)

    # --- ASCII ------------------------------------------------------------------------------

    def _parse_line(self, line: bytes) -> Any:
        star = line.rfind(b"*")
        if star < 0:
            return ParseError("VectorNav line without '*' checksum", line)
        body, cs = line[1:star], line[star + 1 :]
        if cs == b"XX":
            self.bypassed += 1
        elif _HEX2.match(cs):
            if xor8(body) != int(cs, 16):
                return ChecksumError(f"VectorNav checksum *{cs.decode()} != {xor8(body):02X}", line)
        elif _HEX4.match(cs):
            if crc16_ccitt(body) != int(cs, 16):
                return ChecksumError(f"VectorNav CRC16 *{cs.decode()} != {crc16_ccitt(body):04X}", line)
        else:
            return ParseError(f"VectorNav checksum field {cs!r} is neither 2 nor 4 hex digits", line)
        parts = body.decode("ascii").split(",")
        head = parts[0]
        t = self._t_host_ns
        try:
            if head in ("VNWRG", "VNRRG"):
                return VnReply(t, head[2:], int(parts[1]), tuple(parts[2:]))
            if head == "VNERR":
                return VnError(t, int(parts[1], 16) if len(parts[1]) == 2 and not parts[1].isdigit() else int(parts[1]))
            kind = head[2:]
            if kind not in _ASYNC_LEN:
                return None  # a valid VN sentence we do not turn into samples
            if len(parts) - 1 != _ASYNC_LEN[kind]:
                return ParseError(f"$VN{kind} has {len(parts) - 1} fields, expected {_ASYNC_LEN[kind]}", line)
            v = tuple(float(x) for x in parts[1:])
        except (ValueError, IndexError):
            return ParseError(f"malformed ${head}", line)
        if kind == "YMR":
            return ImuSample(t, ypr_deg=v[0:3], mag_gauss=v[3:6], accel_m_s2=v[6:9], gyro_rad_s=v[9:12], source="VNYMR")
        if kind == "QMR":
            return ImuSample(t, quat=v[0:4], mag_gauss=v[4:7], accel_m_s2=v[7:10], gyro_rad_s=v[10:13], source="VNQMR")
        if kind == "IMU":
            return ImuSample(t, mag_gauss=v[0:3], accel_m_s2=v[3:6], gyro_rad_s=v[6:9], temp_c=v[9], pressure_kpa=v[10],
                             source="VNIMU")
        return ImuSample(t, ypr_deg=v[0:3], source="VNYPR")

    # --- binary -----------------------------------------------------------------------------

    def _binary(self, buf: bytearray, final: bool) -> Step | None:
        layout = binary_layout(buf)
        if layout is None:
            return None if (not final and _could_be_header(buf)) else Step(consumed=1, skipped=1)
        length, groups = layout
        if length > MAX_BINARY:
            return Step(consumed=1, skipped=1)
        if len(buf) < length:
            return Step(consumed=1, skipped=1) if final else None
        packet = bytes(buf[:length])
        if crc16_ccitt(packet[1:]) != 0:
            # consume only the sync byte: a truncated packet may be followed by valid frames
            return Step(consumed=1, result=ChecksumError("VectorNav binary packet CRC mismatch", packet))
        return Step(consumed=length, result=decode_binary(packet, groups, self._t_host_ns))


def _could_be_header(buf: bytearray) -> bool:
    """Not enough bytes yet to know the layout, but nothing disqualifies the header so far."""
    if len(buf) < 2:
        return True
    g = buf[1]
    if g == 0 or g & ~sum(1 << b for b in BINARY_GROUPS):
        return False
    return len(buf) < 2 + 2 * bin(g).count("1")


def binary_layout(buf: bytes | bytearray) -> tuple[int, list[tuple[int, int]]] | None:
    """``(packet length, [(group bit, field mask)])`` of the binary packet at ``buf[0]``, or None."""
    if len(buf) < 2 or buf[0] != 0xFA:
        return None
    g = buf[1]
    if g == 0 or g & ~sum(1 << b for b in BINARY_GROUPS):
        return None
    bits = [b for b in range(8) if g & (1 << b)]
    if len(buf) < 2 + 2 * len(bits):
        return None
    pos, size, groups = 2, 0, []
    for bit in bits:
        mask = buf[pos] | (buf[pos + 1] << 8)
        pos += 2
        fields = BINARY_GROUPS[bit][1]
        if mask == 0 or mask >> len(fields):
            return None
        size += sum(f[1] for i, f in enumerate(fields) if mask & (1 << i))
        groups.append((bit, mask))
    return pos + size + 2, groups


def decode_binary(packet: bytes, groups: list[tuple[int, int]], t_host_ns: int) -> ImuSample:
    """An :class:`ImuSample` from a CRC-checked binary packet (fields by name, NaN where absent)."""
    pos = 2 + 2 * len(groups)
    got: dict[str, Any] = {}
    for bit, mask in groups:
        gname, fields = BINARY_GROUPS[bit]
        for i, (name, size, fmt) in enumerate(fields):
            if mask & (1 << i):
                got[f"{gname}.{name}"] = struct.unpack_from(fmt, packet, pos)
                pos += size

    def pick(*names: str) -> tuple[Any, ...] | None:
        for n in names:
            if n in got:
                return got[n]
        return None

    t = pick("common.TimeStartup", "time.TimeStartup")
    mp = pick("common.MagPres")
    mag = mp[0:3] if mp else pick("imu.Mag") or NAN3
    temp = mp[3] if mp else (pick("imu.Temp") or (math.nan,))[0]
    pres = mp[4] if mp else (pick("imu.Pres") or (math.nan,))[0]
    sync = pick("common.SyncInCnt", "time.SyncInCnt")
    return ImuSample(
        t_host_ns,
        t_device_ns=int(t[0]) if t else -1,
        seq=int(sync[0]) if sync else -1,
        ypr_deg=_f(pick("common.YawPitchRoll", "attitude.YawPitchRoll")) or NAN3,
        quat=_f(pick("common.Quaternion", "attitude.Quaternion")) or NAN4,
        gyro_rad_s=_f(pick("common.AngularRate", "imu.AngularRate")) or NAN3,
        accel_m_s2=_f(pick("common.Accel", "imu.Accel")) or NAN3,
        mag_gauss=_f(mag) or NAN3,
        temp_c=float(temp),
        pressure_kpa=float(pres),
        source="binary",
    )


def _f(v: tuple[Any, ...] | None) -> tuple[float, ...] | None:
    return tuple(float(x) for x in v) if v else None


# --- encoders (fakes, simulator, tests) ---------------------------------------------------------


def _frame(body: str, checksum: str = "xor") -> bytes:
    raw = body.encode("ascii")
    if checksum == "crc":
        cs = f"{crc16_ccitt(raw):04X}"
    elif checksum == "none":
        cs = "XX"
    else:
        cs = f"{xor8(raw):02X}"
    return b"$" + raw + b"*" + cs.encode() + b"\r\n"


def encode_command(body: str, checksum: str = "xor") -> bytes:
    """``$<body>*CC`` + CRLF for a command or reply body such as ``VNWRG,06,14``."""
    return _frame(body, checksum)


def encode_vnymr(ypr: tuple[float, ...], mag: tuple[float, ...], accel: tuple[float, ...], gyro: tuple[float, ...],
                 checksum: str = "xor") -> bytes:
    """``$VNYMR`` with the VN-100's own number formats (as in a real capture)."""
    vals = [f"{v:+08.3f}" for v in ypr] + [f"{v:+08.4f}" for v in mag] + [f"{v:+07.3f}" for v in accel]
    vals += [f"{v:+010.6f}" for v in gyro]
    return _frame("VNYMR," + ",".join(vals), checksum)


def encode_vnqmr(quat: tuple[float, ...], mag: tuple[float, ...], accel: tuple[float, ...], gyro: tuple[float, ...],
                 checksum: str = "xor") -> bytes:
    vals = [f"{v:+09.6f}" for v in quat] + [f"{v:+08.4f}" for v in mag] + [f"{v:+07.3f}" for v in accel]
    vals += [f"{v:+010.6f}" for v in gyro]
    return _frame("VNQMR," + ",".join(vals), checksum)


def encode_vnimu(mag: tuple[float, ...], accel: tuple[float, ...], gyro: tuple[float, ...], temp: float, pres: float,
                 checksum: str = "xor") -> bytes:
    vals = [f"{v:+08.4f}" for v in mag] + [f"{v:+07.3f}" for v in accel] + [f"{v:+010.6f}" for v in gyro]
    vals += [f"{temp:+05.1f}", f"{pres:+07.3f}"]
    return _frame("VNIMU," + ",".join(vals), checksum)


def encode_vnerr(code: int, checksum: str = "xor") -> bytes:
    return _frame(f"VNERR,{code:02d}", checksum)


def encode_binary(values: dict[str, tuple[float, ...] | int], mask: int = DEFAULT_BINARY_MASK) -> bytes:
    """A group-1 (common) binary packet; ``values`` by field name (``TimeStartup`` int ns, ...)."""
    payload = b""
    for i, (name, size, fmt) in enumerate(_G_COMMON):
        if mask & (1 << i):
            v = values.get(name, 0)
            args = (v,) if isinstance(v, int) else tuple(v)  # type: ignore[arg-type]
            payload += struct.pack(fmt, *args)
    body = bytes([0x01]) + struct.pack("<H", mask) + payload
    return b"\xfa" + body + struct.pack(">H", crc16_ccitt(body))


# --- the driver ---------------------------------------------------------------------------------


class VectorNavIMU(StreamingDevice):
    """A VN-100 on a serial port: configures output type and rate, streams :class:`ImuSample`.

    URL ``vectornav:///dev/ttyUSB1?baud=921600&output=YMR&rate=200``; ``output`` one of
    ``YMR``/``QMR``/``IMU`` (ASCII, register 6) or ``BIN`` (binary output 1, register 75, with
    time, attitude, rates, acceleration, magnetic field and pressure); empty keeps the sensor's
    configuration. ``checksum`` (xor|crc|none) is what commands carry. Every register write is
    verified by the sensor's echo.
    """

    kind: ClassVar[str] = "imu"
    record_type = ImuSample
    OPTIONS: ClassVar[dict[str, Any]] = {"output": "", "rate": 0, "checksum": "xor", "reply_timeout": 1.0,
                                         "nodata_s": 3.0}
    DEFAULT_BAUD = 115200

    def __init__(self, url: str, link: SerialLink, *, output: str, rate: int, checksum: str, reply_timeout: float) -> None:
        if output.upper() and output.upper() not in ASYNC_TYPES and output.upper() != "BIN":
            msg = f"{url}: output={output!r} is not one of {', '.join([*ASYNC_TYPES, 'BIN'])}"
            raise DeviceInitError(msg)
        if rate and rate not in ASYNC_RATES:
            msg = f"{url}: rate={rate} Hz is not a VN-100 output rate; use one of {', '.join(map(str, ASYNC_RATES))}"
            raise DeviceInitError(msg)
        if checksum not in ("xor", "crc", "none"):
            msg = f"{url}: checksum={checksum!r}; use xor, crc or none"
            raise DeviceInitError(msg)
        super().__init__(url)
        self.link = link
        self.output = output.upper()
        self.rate = rate
        self.checksum = checksum
        self.reply_timeout = reply_timeout
        self.model = ""
        self.device_errors: list[VnError] = []
        self._queue: deque[ImuSample] = deque(maxlen=100_000)
        try:
            self._configure()
        except BaseException:
            self._closed = True  # the caller closes the link; no "not closed" warning for a failed open
            raise

    @classmethod
    def from_url(cls, url: Any, **kwargs: Any) -> VectorNavIMU:
        from phenorig.drivers.fakes.vectornav import FAKE_OPTIONS, FakeVectorNav

        opts, fake_opts = split_options(url, cls.OPTIONS, FAKE_OPTIONS)
        link = open_serial_link(url, opts, VectorNavParser(), protocol="VectorNav", default_baud=cls.DEFAULT_BAUD,
                                fake_factory=FakeVectorNav.from_options, fake_options=fake_opts)
        with closing_on_error(link):
            return cls(url.raw, link, output=opts["output"], rate=opts["rate"], checksum=opts["checksum"],
                       reply_timeout=opts["reply_timeout"], **kwargs)

    # --- registers ------------------------------------------------------------------------------

    def _configure(self) -> None:
        if not self.link.transport.interactive:
            return  # a replay: serve what was recorded
        self.model = ",".join(self.read_register(REG_MODEL))
        if not (self.output or self.rate):
            return
        if self.output == "BIN":
            self.write_register(REG_ASYNC_TYPE, 0)
            div = IMU_RATE_HZ // (self.rate or 40)
            self.write_register(REG_BINARY1, 1, div, "01", f"{DEFAULT_BINARY_MASK:04X}")
            return
        if self.rate:
            self.write_register(REG_ASYNC_RATE, self.rate)
        if self.output:
            self.write_register(REG_ASYNC_TYPE, ASYNC_TYPES[self.output])
        self.link.watch_reset()

    def read_register(self, reg: int) -> tuple[str, ...]:
        """``$VNRRG,<reg>``: the register's values as the sensor prints them."""
        return self._request(f"VNRRG,{reg:02d}", "RRG", reg).values

    def write_register(self, reg: int, *values: Any) -> tuple[str, ...]:
        """``$VNWRG,<reg>,<values>``, verified by the echo.

        Raises:
            DeviceRejectedError: ``$VNERR`` (with its code) or an echo that differs.
        """
        text = ",".join(str(v) for v in values)
        reply = self._request(f"VNWRG,{reg:02d},{text}", "WRG", reg)
        if not _same_values(reply.values, [str(v) for v in values]):
            msg = (f"VectorNav on {self.link.port} echoed register {reg} as {','.join(reply.values)!r} after writing "
                   f"{text!r}: the write did not take; check the value against the manual")
            raise DeviceRejectedError(msg, code="echo", meaning="register echo differs")
        return reply.values

    def _request(self, body: str, command: str, reg: int) -> VnReply:
        for attempt in range(2):
            self.link.write(encode_command(body, self.checksum))
            self.counters["commands"] += 1
            deadline = time.monotonic() + self.reply_timeout
            while time.monotonic() < deadline:
                for rec in self.link.pump(min(0.05, max(deadline - time.monotonic(), 0.0)), watchdog=False):
                    if isinstance(rec, ImuSample):
                        self._queue.append(rec)
                    elif isinstance(rec, VnError):
                        msg = f"VectorNav on {self.link.port} answered ${body} with $VNERR,{rec.code:02d}: {rec.meaning}"
                        raise DeviceRejectedError(msg, code=rec.code, meaning=rec.meaning)
                    elif isinstance(rec, VnReply) and rec.command == command and rec.register == reg:
                        return rec
            self.counters["timeouts"] += 1
            _ = attempt
        if self.link._garbage > 0:  # noqa: SLF001
            self.link.raise_no_data(2 * self.reply_timeout)
        msg = (f"no reply to ${body} from the VectorNav on {self.link.port} within {self.reply_timeout:.1f} s (twice); "
               f"check power, cable and baud rate")
        raise DeviceTimeoutError(msg)

    # --- streaming ------------------------------------------------------------------------------

    def _read_internal(self, timeout: float) -> list[ImuSample]:
        out: list[ImuSample] = list(self._queue)
        self._queue.clear()
        if out:
            return out
        for rec in self.link.pump(min(timeout, 0.1)):
            if isinstance(rec, ImuSample):
                out.append(rec)
            elif isinstance(rec, VnError):
                self.device_errors.append(rec)  # e.g. 11 output buffer overflow: keep streaming, count it
                self.counters["device_errors"] += 1
        if not out and self.exhausted:
            raise_end_of_replay(self.url, self.counters["records"])
        return out

    @property
    def exhausted(self) -> bool:
        """A replay served its last byte."""
        return self.link.transport.exhausted and not self._queue and self.link.parser.buffered == 0

    def stats(self) -> dict[str, int]:
        return {**self.link.parser.stats.as_dict(), "checksum_bypassed": self.link.parser.bypassed, **self.counters}  # type: ignore[attr-defined]

    def reconnect(self, *, attempts: int = 5, backoff_s: float = 0.5) -> None:
        self.link.reconnect(attempts=attempts, backoff_s=backoff_s, on_open=self._configure)
        self.counters["reconnects"] += 1

    def _close(self) -> None:
        self.link.close()


def _same_values(got: tuple[str, ...], sent: list[str]) -> bool:
    if len(got) != len(sent):
        return False
    for g, s in zip(got, sent, strict=True):
        if g.strip().upper() == s.strip().upper():
            continue
        try:
            if float(g) == float(s):
                continue
        except ValueError:
            pass
        try:
            if int(g, 16) == int(s, 16):
                continue
        except ValueError:
            pass
        return False
    return True
