"""Zaber ASCII protocol (rotary stages) and the :class:`ZaberTurntable` driver.

Messages are lines (Zaber ASCII protocol manual, "Message Format")::

    /1 1 12 move abs 3200:CC            command: device, axis, optional message id, command, optional checksum
    @01 1 12 OK BUSY -- 0:CC            reply:   device, axis, id, OK|RJ, IDLE|BUSY, warning flag, data
    #01 1 12 text                       info line that belongs to the reply before it
    !01 1 IDLE --                       alert (unsolicited, e.g. a move finished with comm.alert=1)

The checksum is the LRC of the bytes between the type character and the colon (8-bit sum, two's
complement). A move is done when the axis reports IDLE; the warning flag of a reply is the most
important one (``warnings`` lists them all). Positions are microsteps; a rotary stage reports the
microsteps of one revolution in ``limit.cycle.dist``. Velocities are sent in device units of
microsteps/s x 1.6384 and accelerations in microsteps/s^2 x 1.6384e-4 (manual, "Unit conversions").
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass
from typing import Any, ClassVar

from phenorig.drivers.errors import (
    DeviceInitError,
    DeviceRejectedError,
    DeviceTimeoutError,
    HomingRequiredError,
    MotionError,
    ParseError,
    ChecksumError,
)
from phenorig.drivers.parsing import ErrorsPolicy, LineParser, lrc8
from phenorig.drivers.serialdev import SerialLink, closing_on_error, open_serial_link
from phenorig.drivers.transports import split_options
from phenorig.drivers.turntable import MotionLimits, Turntable, TurntableSample

VELOCITY_UNIT = 1.6384  # device velocity data per microstep/s
ACCEL_UNIT = 1.6384e-4  # device acceleration data per microstep/s^2

#: warning flags (Zaber ASCII manual, "Warning Flags"); F* faults, W* warnings, N* notices
FLAGS: dict[str, str] = {
    "--": "no warning",
    "FD": "driver disabled (fault): check motor power and temperature",
    "FQ": "encoder error (fault)",
    "FS": "stalled and stopped (fault): the axis was blocked",
    "FT": "excessive twist (fault)",
    "FB": "stream bounds error (fault)",
    "FP": "interpolated path deviation (fault)",
    "FE": "limit error (fault)",
    "FM": "unexpected limit trigger (fault)",
    "FF": "critical system error (fault)",
    "WR": "no reference position: home the axis first",
    "WH": "device not homed: home the axis first",
    "WL": "unexpected limit trigger",
    "WP": "setting update pending",
    "WV": "supply voltage out of range",
    "WT": "system temperature high",
    "WM": "displaced when stationary",
    "NC": "manual control moved the axis",
    "NI": "command interrupted: a move was stopped or superseded",
    "ND": "stream discontinuity",
    "NU": "setting update pending",
    "NJ": "joystick calibrating",
}

#: reasons of an RJ reply (Zaber ASCII manual, "Reply Flags / Rejections")
REJECT_REASONS: dict[str, str] = {
    "AGAIN": "the device is busy; send the command again",
    "BADAXIS": "the axis number does not exist on this device",
    "BADCOMMAND": "the command is not recognised",
    "BADDATA": "the data is out of range or malformed",
    "BADMESSAGEID": "the message id is not 0-99",
    "DEVICEONLY": "the command must be sent to axis 0",
    "FULL": "the device's buffer is full",
    "LOCKSTEP": "the axis is in a lockstep group",
    "NOACCESS": "the setting needs a higher access level",
    "PARKED": "the axis is parked; unpark it",
    "STATUSBUSY": "the command needs an idle axis",
}


@dataclass(frozen=True)
class ZaberMessage:
    """One parsed Zaber line. ``kind``: ``reply`` (@), ``info`` (#), ``alert`` (!) or ``command`` (/)."""

    t_host_ns: int
    kind: str
    device: int
    axis: int
    msg_id: int | None = None
    reply: str = ""  # OK | RJ
    status: str = ""  # IDLE | BUSY
    flag: str = "--"
    data: str = ""

    @property
    def busy(self) -> bool:
        return self.status == "BUSY"


_REPLY = re.compile(r"^@(\d{1,2}) (\d+) (?:(\d{1,2}) )?(OK|RJ) (IDLE|BUSY) (\S\S) ?(.*)$")
_INFO = re.compile(r"^#(\d{1,2}) (\d+) (?:(\d{1,2}) )?(.*)$")
_ALERT = re.compile(r"^!(\d{1,2}) (\d+) (IDLE|BUSY) (\S\S) ?(.*)$")
_COMMAND = re.compile(r"^/(\d*) ?(\d*) ?(?:(\d{1,2}) )?(.*)$")


class ZaberParser(LineParser):
    """Push parser for Zaber ASCII lines (replies, info, alerts; commands too, for the fake)."""

    protocol = "Zaber ASCII"
    max_frame = 256
    start = re.compile(rb"[@#!]\d{1,2} |/(?=[\d ]|$|\r|\n)")

    def __init__(self, errors: ErrorsPolicy = "count", *, commands: bool = False) -> None:
        super().__init__(errors)
        self.commands = commands

    def _parse_line(self, line: bytes) -> ZaberMessage | ParseError | None:
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            return ParseError("non-ASCII Zaber line", line)
        if len(text) >= 4 and text[-3] == ":" and re.fullmatch(r"[0-9A-Fa-f]{2}", text[-2:]):
            body, cc = text[1:-3], int(text[-2:], 16)
            if lrc8(body.encode()) != cc:
                return ChecksumError(f"Zaber checksum {cc:02X} != {lrc8(body.encode()):02X}", line)
            text = text[:-3]
        t = self._t_host_ns
        if text.startswith("@"):
            m = _REPLY.match(text)
            if m is None:
                return ParseError("malformed Zaber reply", line)
            dev, ax, mid, rep, st, fl, data = m.groups()
            return ZaberMessage(t, "reply", int(dev), int(ax), int(mid) if mid else None, rep, st, fl, data.strip())
        if text.startswith("#"):
            m = _INFO.match(text)
            if m is None:
                return ParseError("malformed Zaber info line", line)
            dev, ax, mid, data = m.groups()
            return ZaberMessage(t, "info", int(dev), int(ax), int(mid) if mid else None, data=data)
        if text.startswith("!"):
            m = _ALERT.match(text)
            if m is None:
                return ParseError("malformed Zaber alert", line)
            dev, ax, st, fl, data = m.groups()
            return ZaberMessage(t, "alert", int(dev), int(ax), None, "", st, fl, data.strip())
        m = _COMMAND.match(text)
        if m is None or not self.commands:
            return ParseError("unexpected Zaber command line from the device", line) if m is None else None
        dev, ax, mid, cmd = m.groups()
        return ZaberMessage(t, "command", int(dev or 0), int(ax or 0), int(mid) if mid else None, data=cmd.strip())


# --- encoders (fakes, simulator, tests) ---------------------------------------------------------


def _finish(body: str, checksum: bool) -> bytes:
    if checksum:
        body = f"{body}:{lrc8(body[1:].encode()):02X}"
    return (body + "\r\n").encode("ascii")


def encode_command(device: int, axis: int, command: str, *, msg_id: int | None = None, checksum: bool = False) -> bytes:
    """``/1 1 [id] command[:CC]`` + CRLF."""
    mid = f" {msg_id:02d}" if msg_id is not None else ""
    return _finish(f"/{device} {axis}{mid} {command}".rstrip(), checksum)


def encode_reply(device: int, axis: int, *, reply: str = "OK", status: str = "IDLE", flag: str = "--", data: str = "0",
                 msg_id: int | None = None, checksum: bool = False) -> bytes:
    """``@01 1 [id] OK IDLE -- data[:CC]`` + CRLF."""
    mid = f" {msg_id:02d}" if msg_id is not None else ""
    return _finish(f"@{device:02d} {axis}{mid} {reply} {status} {flag} {data}", checksum)


def encode_info(device: int, axis: int, text: str, *, msg_id: int | None = None, checksum: bool = False) -> bytes:
    mid = f" {msg_id:02d}" if msg_id is not None else ""
    return _finish(f"#{device:02d} {axis}{mid} {text}", checksum)


def encode_alert(device: int, axis: int, *, status: str = "IDLE", flag: str = "--", checksum: bool = False) -> bytes:
    return _finish(f"!{device:02d} {axis} {status} {flag}", checksum)


# --- the driver ---------------------------------------------------------------------------------


class ZaberTurntable(Turntable):
    """A Zaber rotary stage on one axis of one device of a daisy chain.

    URL: ``zaber:///dev/ttyUSB0?baud=115200&device=1&axis=1`` with options

    ``counts_per_rev`` microsteps per revolution (0: ask the stage's ``limit.cycle.dist``);
    ``checksum`` send checksums (replies with one are always verified); ``reply_timeout`` s;
    ``speed``/``accel`` deg/s, deg/s^2 written to ``maxspeed``/``accel`` at open (0: keep the
    device's); ``stall_s`` the no-progress watchdog of :meth:`wait_idle`.
    """

    OPTIONS: ClassVar[dict[str, Any]] = {
        "device": 1, "axis": 1, "counts_per_rev": 0, "checksum": False, "reply_timeout": 1.0,
        "speed": 0.0, "accel": 0.0, "stall_s": 2.0, "nodata_s": 3.0,
    }
    DEFAULT_BAUD = 115200

    def __init__(self, url: str, link: SerialLink, *, device: int, axis: int, counts_per_rev: int, checksum: bool,
                 reply_timeout: float, speed: float, accel: float, limits: MotionLimits) -> None:
        super().__init__(url, limits)
        self.link = link
        self.device = device
        self.axis = axis
        self.checksum = checksum
        self.reply_timeout = reply_timeout
        self.counts_per_rev = counts_per_rev
        self._speed, self._accel = speed, accel
        self._next_id = 0
        self.last_flag = "--"
        self.info_lines: list[str] = []
        try:
            self._connect()
        except BaseException:
            self._closed = True  # the caller closes the link; no "not closed" warning for a failed open
            raise

    @classmethod
    def from_url(cls, url: Any, **kwargs: Any) -> ZaberTurntable:
        from phenorig.drivers.fakes.zaber import FAKE_OPTIONS, FakeZaber

        opts, fake_opts = split_options(url, cls.OPTIONS, FAKE_OPTIONS)
        fake_opts.update(device=opts["device"])
        link = open_serial_link(url, opts, ZaberParser(), protocol="Zaber ASCII", default_baud=cls.DEFAULT_BAUD,
                                fake_factory=FakeZaber.from_options, fake_options=fake_opts)
        with closing_on_error(link):
            return cls(url.raw, link, device=opts["device"], axis=opts["axis"], counts_per_rev=opts["counts_per_rev"],
                       checksum=opts["checksum"], reply_timeout=opts["reply_timeout"], speed=opts["speed"],
                       accel=opts["accel"], limits=MotionLimits(stall_s=opts["stall_s"]), **kwargs)

    # --- protocol -----------------------------------------------------------------------------

    def _connect(self) -> None:
        """Probe the axis (typed errors for a wrong baud rate or no device), read the resolution."""
        if not self.link.transport.interactive:
            msg = f"{self.url}: a Zaber turntable cannot be replayed (it answers commands); use fake+zaber://"
            raise DeviceInitError(msg)
        self.command("", retries=2)
        if self.counts_per_rev <= 0:
            self.counts_per_rev = int(float(self.command("get limit.cycle.dist").data))
            if self.counts_per_rev <= 0:
                msg = f"{self.url}: limit.cycle.dist is {self.counts_per_rev}; not a rotary stage? set ?counts_per_rev="
                raise DeviceInitError(msg)
        if self._speed > 0:
            self.command(f"set maxspeed {round(self._deg_to_counts(self._speed) * VELOCITY_UNIT)}")
        if self._accel > 0:
            self.command(f"set accel {max(1, round(self._deg_to_counts(self._accel) * ACCEL_UNIT))}")

    def _deg_to_counts(self, deg: float) -> float:
        return deg * self.counts_per_rev / 360.0

    def _counts_to_deg(self, counts: float) -> float:
        return counts * 360.0 / self.counts_per_rev

    def command(self, text: str, *, retries: int = 0, timeout: float | None = None) -> ZaberMessage:
        """Send one command to our axis and return its reply (``OK``).

        The message id matches the reply, so a late reply to an earlier command (one whose reply
        was lost and timed out) is discarded instead of being taken for this one.

        Raises:
            DeviceRejectedError: ``RJ`` with the device's reason (``HomingRequiredError`` if the
                axis has no reference).
            DeviceTimeoutError: no reply within ``reply_timeout`` after ``retries`` re-sends.
            NoValidDataError: only garbage came back (wrong baud rate).
        """
        timeout = self.reply_timeout if timeout is None else timeout
        for attempt in range(retries + 1):
            msg_id = self._next_id
            self._next_id = (self._next_id + 1) % 100
            self.link.write(encode_command(self.device, self.axis, text, msg_id=msg_id, checksum=self.checksum))
            self.counters["commands"] += 1
            reply = self._await_reply(msg_id, timeout)
            if reply is not None:
                return self._check(text, reply)
            self.counters["timeouts"] += 1
            if attempt < retries:
                continue
        if self.link._garbage > 0:  # noqa: SLF001 - the link's own counter of bytes since a valid frame
            self.link.raise_no_data(timeout * (retries + 1))
        msg = (f"no reply to {text or '(status)'!r} from Zaber device {self.device} axis {self.axis} on {self.link.port} "
               f"within {timeout:.1f} s; check power, the cable and ?device=/&axis=")
        raise DeviceTimeoutError(msg)

    def _await_reply(self, msg_id: int, timeout: float) -> ZaberMessage | None:
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            for m in self.link.pump(min(remaining, 0.05), watchdog=False):
                if m.kind == "alert":
                    self.counters["alerts"] += 1
                elif m.kind == "info":
                    self.info_lines.append(m.data)
                elif m.kind == "reply" and m.device == self.device and m.axis in (self.axis, 0):
                    if m.msg_id is None or m.msg_id == msg_id:
                        return m
                    self.counters["stale_replies"] += 1

    def _check(self, text: str, reply: ZaberMessage) -> ZaberMessage:
        self.last_flag = reply.flag
        if reply.reply == "RJ":
            reason = reply.data or "?"
            meaning = REJECT_REASONS.get(reason, "unknown reason")
            if reply.flag in ("WR", "WH"):
                msg = (f"Zaber device {self.device} axis {self.axis} rejected {text!r} ({reason}: {meaning}): "
                       f"flag {reply.flag}, {FLAGS[reply.flag]}; call home() first")
                raise HomingRequiredError(msg, code=reason)
            msg = f"Zaber device {self.device} axis {self.axis} rejected {text!r}: {reason} ({meaning})"
            raise DeviceRejectedError(msg, code=reason, meaning=meaning)
        return reply

    def _sample(self, reply: ZaberMessage) -> TurntableSample:
        try:
            counts = float(reply.data.split()[0])
        except (ValueError, IndexError):
            msg = f"Zaber reply {reply.data!r} to 'get pos' is not a position"
            raise ParseError(msg, reply.data.encode()) from None
        return self._record(TurntableSample(reply.t_host_ns, self._counts_to_deg(counts), self.commanded_deg,
                                            reply.busy, reply.flag))

    # --- Turntable API ------------------------------------------------------------------------

    def _poll_status(self) -> TurntableSample:
        return self._sample(self.command("get pos", retries=1))

    def position(self) -> TurntableSample:
        return self._poll_status()

    def needs_homing(self) -> bool:
        flags = self.command("warnings", retries=1).data.split()
        return any(f in ("WR", "WH") for f in flags[1:] if len(f) == 2) or self.last_flag in ("WR", "WH")

    def home(self, timeout: float = 60.0) -> TurntableSample:
        self.command("warnings clear", retries=1)
        self.command("home", retries=1)
        self.commanded_deg = 0.0
        return self.wait_idle(timeout)

    def move_to(self, deg: float) -> None:
        self.commanded_deg = float(deg)
        self.command(f"move abs {round(self._deg_to_counts(deg))}", retries=1)  # idempotent: safe to re-send

    def move_by(self, deg: float) -> None:
        here = self.position().angle_deg
        self.commanded_deg = here + float(deg)
        self.command(f"move rel {round(self._deg_to_counts(deg))}")  # not idempotent: never re-sent

    def rotate(self, deg_per_s: float) -> None:
        self.commanded_deg = math.nan
        self.command(f"move vel {round(self._deg_to_counts(deg_per_s) * VELOCITY_UNIT)}", retries=1)

    def stop(self) -> TurntableSample:
        self.command("stop", retries=1)
        self.commanded_deg = math.nan  # the stop point is wherever deceleration ends
        s = self.wait_idle(max(5.0, self.limits.stall_s * 2))
        self.commanded_deg = s.angle_deg
        return s

    def _check_arrival(self, s: TurntableSample) -> None:
        if s.flags.startswith("F"):
            msg = (f"Zaber device {self.device} axis {self.axis} stopped at {s.angle_deg:.3f} deg "
                   f"(target {self.commanded_deg:.3f}): flag {s.flags}, {FLAGS.get(s.flags, 'fault')}; clear the jam, then home()")
            raise MotionError(msg, code=s.flags, position_deg=s.angle_deg)
        tol = 2 * 360.0 / self.counts_per_rev
        if not math.isnan(self.commanded_deg) and abs(s.angle_deg - self.commanded_deg) > max(tol, 1e-6):
            if s.flags == "NI":
                return  # a stop() or a new command superseded the move: not an error
            msg = (f"Zaber device {self.device} axis {self.axis} is idle at {s.angle_deg:.3f} deg, "
                   f"not at the target {self.commanded_deg:.3f} deg (flag {s.flags}); check for obstruction")
            raise MotionError(msg, code=s.flags, position_deg=s.angle_deg)

    # --- Device -------------------------------------------------------------------------------

    def stats(self) -> dict[str, int]:
        return {**self.counters, **self.link.parser.stats.as_dict()}

    def reconnect(self, *, attempts: int = 5, backoff_s: float = 0.5) -> None:
        self.link.reconnect(attempts=attempts, backoff_s=backoff_s, on_open=lambda: self.command("", retries=2))
        self.counters["reconnects"] += 1

    def _close(self) -> None:
        self.link.close()


__all__ = ["ZaberTurntable", "ZaberParser", "ZaberMessage", "encode_command", "encode_reply", "encode_info",
           "encode_alert", "FLAGS", "REJECT_REASONS"]
