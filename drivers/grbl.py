"""GRBL 1.1 (Arduino + CNC shield turntables) and the :class:`GrblTurntable` driver.

GRBL 1.1 "Interface" document: the host sends one G-code line and waits for ``ok`` or
``error:N`` before the next (send-response streaming); realtime bytes bypass the line buffer and
get no ``ok``: ``?`` status report ``<Idle|MPos:1.000,0.000,0.000|FS:0,0>``, ``!`` feed hold,
``~`` cycle start/resume, ``0x18`` soft reset, ``0x85`` jog cancel. Unsolicited: ``ALARM:N``,
``[MSG:...]``, the start-up banner ``Grbl 1.1h ['$' for help]``.

The turntable is one GRBL axis whose units are whatever ``$10x`` steps/unit says; the driver maps
them to degrees with the table's real ``steps_per_deg`` (motor steps x microsteps x gear ratio /
360), reading ``$10x`` from ``$$`` instead of rewriting the controller's EEPROM.

A stepper that stalls keeps GRBL believing it moves; the base class's no-progress watchdog
catches the symptom GRBL does show (busy without position change: a feed hold, a door, a jam).
"""

from __future__ import annotations

import math
import re
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

from phenorig.drivers.errors import (
    DeviceInitError,
    DeviceRejectedError,
    DeviceTimeoutError,
    HomingRequiredError,
    MotionError,
    ParseError,
)
from phenorig.drivers.parsing import ErrorsPolicy, PushParser, Step, _NONPRINTABLE
from phenorig.drivers.serialdev import SerialLink, closing_on_error, open_serial_link
from phenorig.drivers.transports import split_options
from phenorig.drivers.turntable import MotionLimits, Turntable, TurntableSample

RESET, JOG_CANCEL = b"\x18", b"\x85"
AXES = "XYZA"

#: GRBL 1.1 error codes (grbl wiki, "Interface", error_codes_en_US.csv)
ERRORS: dict[int, str] = {
    1: "G-code words consist of a letter and a value; letter was not found",
    2: "missing the expected G-code word value or numeric value format is not valid",
    3: "grbl '$' system command was not recognized or supported",
    4: "negative value received for an expected positive value",
    5: "homing cycle failure: homing is not enabled via settings ($22)",
    6: "minimum step pulse time must be greater than 3 usec",
    7: "an EEPROM read failed: auto-restoring affected EEPROM to default values",
    8: "grbl '$' command cannot be used unless grbl is IDLE",
    9: "G-code commands are locked out during alarm or jog state: home ($H) or unlock ($X)",
    10: "soft limits cannot be enabled without homing also enabled",
    11: "max characters per line exceeded; received command line was not executed",
    12: "grbl '$' setting value cause the step rate to exceed the maximum supported",
    13: "safety door detected as opened and door state initiated",
    14: "build info or startup line exceeded EEPROM line length limit",
    15: "jog target exceeds machine travel; jog command has been ignored",
    16: "jog command has no '=' or contains prohibited g-code",
    17: "laser mode requires PWM output",
    20: "unsupported or invalid g-code command found in block",
    21: "more than one g-code command from same modal group found in block",
    22: "feed rate has not yet been set or is undefined",
    23: "g-code command in block requires an integer value",
    24: "more than one g-code command that requires axis words found in block",
    25: "repeated g-code word found in block",
    26: "no axis words found in block for g-code command that requires them",
    27: "line number value is invalid",
    28: "g-code command is missing a required value word",
    29: "G59.x work coordinate systems are not supported",
    30: "G53 only allowed with G0 and G1 motion modes",
    31: "axis words found in block when no command or current modal state uses them",
    32: "G2 and G3 arcs require at least one in-plane axis word",
    33: "motion command target is invalid",
    34: "arc radius value is invalid",
    35: "G2 and G3 arcs require at least one in-plane offset word",
    36: "unused value words found in block",
    37: "G43.1 dynamic tool length offset is not assigned to configured tool length axis",
    38: "tool number greater than max supported value",
}

#: GRBL 1.1 alarm codes (alarm_codes_en_US.csv)
ALARMS: dict[int, str] = {
    1: "hard limit triggered; machine position is likely lost: re-home",
    2: "G-code motion target exceeds machine travel (soft limit)",
    3: "reset while in motion; position is likely lost: re-home",
    4: "probe fail: the probe is not in the expected initial state",
    5: "probe fail: the probe did not contact the workpiece",
    6: "homing fail: reset during active homing cycle",
    7: "homing fail: safety door was opened during active homing cycle",
    8: "homing fail: cycle failed to clear limit switch when pulling off",
    9: "homing fail: could not find limit switch within search distance",
    10: "homing fail: on dual axis machines, could not find the second limit switch",
}

STATES = ("Idle", "Run", "Hold", "Jog", "Alarm", "Door", "Check", "Home", "Sleep")


@dataclass(frozen=True)
class GrblMessage:
    """One GRBL line. ``kind``: ok | error | alarm | status | banner | msg | feedback | setting | startup."""

    t_host_ns: int
    kind: str
    code: int = 0
    text: str = ""
    state: str = ""
    substate: str = ""
    mpos: tuple[float, ...] = ()
    wpos: tuple[float, ...] = ()
    fields: dict[str, str] = field(default_factory=dict)


_STATUS = re.compile(r"^<([A-Za-z]+)(?::(\d))?((?:\|[A-Za-z]+:[^|<>]*)*)>$")
_BANNER = re.compile(r"^Grbl (\d+\.\d+[a-z]?) \['\$' for help\]$")
_SETTING = re.compile(r"^\$(\d+)=(-?[\d.]+)$")
#: a valid message at the end of a line that began with garbage
_TAIL = re.compile(rb"(ok|error:\d+|ALARM:\d+|<[A-Za-z][^<>]*>|\[[A-Z]+:[^\[\]]*\]|Grbl \d+\.\d+[a-z]? \['\$' for help\]|\$\d+=-?[\d.]+)$")


def _floats(text: str) -> tuple[float, ...]:
    return tuple(float(v) for v in text.split(","))


class GrblParser(PushParser):
    """Push parser for GRBL 1.1 output lines (LF or CRLF).

    GRBL lines have no start character, so resynchronisation works at line ends: a line that is
    not a GRBL message is searched for one at its end (garbage glued to the front of ``ok``).
    """

    protocol = "GRBL"
    max_frame = 256

    def __init__(self, errors: ErrorsPolicy = "count") -> None:
        super().__init__(errors)

    def _step(self, buf: bytearray, final: bool) -> Step | None:
        end = buf.find(b"\n")
        if end < 0:
            if len(buf) > self.max_frame or final:
                return Step(consumed=len(buf), result=ParseError("unterminated GRBL line", bytes(buf)))
            return None
        line = bytes(buf[:end]).rstrip(b"\r")
        if not line.strip():
            return Step(consumed=end + 1, skipped=end + 1)  # GRBL sends blank lines around the banner
        msg = self._parse(line)
        if msg is not None:
            return Step(consumed=end + 1, result=msg)
        m = _TAIL.search(line)
        if m is not None and m.start() > 0:
            tail = self._parse(m.group(0))
            if tail is not None:
                return Step(consumed=end + 1, skipped=m.start(), result=tail)
        return Step(consumed=end + 1, result=ParseError("not a GRBL message", line))

    def _parse(self, line: bytes) -> GrblMessage | None:
        if _NONPRINTABLE.search(line.rstrip(b"\r")):
            return None
        text = line.decode("ascii").strip()
        t = self._t_host_ns
        if text == "ok":
            return GrblMessage(t, "ok")
        if text.startswith("error:") and text[6:].isdigit():
            return GrblMessage(t, "error", int(text[6:]), ERRORS.get(int(text[6:]), "unknown error"))
        if text.startswith("ALARM:") and text[6:].isdigit():
            return GrblMessage(t, "alarm", int(text[6:]), ALARMS.get(int(text[6:]), "unknown alarm"))
        if text.startswith("<"):
            m = _STATUS.match(text)
            if m is None or m.group(1) not in STATES:
                return None
            fields = dict(part.split(":", 1) for part in m.group(3).split("|")[1:])
            try:
                mpos = _floats(fields["MPos"]) if "MPos" in fields else ()
                wpos = _floats(fields["WPos"]) if "WPos" in fields else ()
            except ValueError:
                return None
            if not mpos and not wpos:
                return None
            return GrblMessage(t, "status", state=m.group(1), substate=m.group(2) or "", mpos=mpos, wpos=wpos,
                               fields=fields, text=text)
        if _BANNER.match(text):
            return GrblMessage(t, "banner", text=_BANNER.match(text).group(1))  # type: ignore[union-attr]
        if text.startswith("[") and text.endswith("]") and ":" in text:
            kind = "msg" if text.startswith("[MSG:") else "feedback"
            return GrblMessage(t, kind, text=text[1:-1].split(":", 1)[1] if kind == "msg" else text[1:-1])
        m2 = _SETTING.match(text)
        if m2:
            return GrblMessage(t, "setting", int(m2.group(1)), m2.group(2))
        if text.startswith(">") and text.endswith((":ok", ":error")) or (text.startswith(">") and ":error:" in text):
            return GrblMessage(t, "startup", text=text[1:])  # a startup block ($N0=) executed at boot
        return None


# --- encoders ------------------------------------------------------------------------------


def encode_status(state: str, mpos: tuple[float, ...], *, substate: str = "", feed: float = 0.0, speed: float = 0.0,
                  extra: str = "") -> bytes:
    """``<Idle|MPos:0.000,0.000,0.000|FS:0,0>`` + CRLF."""
    st = f"{state}:{substate}" if substate != "" else state
    pos = ",".join(f"{v:.3f}" for v in mpos)
    return f"<{st}|MPos:{pos}|FS:{feed:.0f},{speed:.0f}{extra}>\r\n".encode()


def encode_banner(version: str = "1.1h") -> bytes:
    return f"\r\nGrbl {version} ['$' for help]\r\n".encode()


def encode_line(kind: str, value: int | str = 0) -> bytes:
    """``ok``, ``error:N``, ``ALARM:N``, ``[MSG:text]`` or ``$N=value`` + CRLF."""
    if kind == "ok":
        return b"ok\r\n"
    if kind == "error":
        return f"error:{value}\r\n".encode()
    if kind == "alarm":
        return f"ALARM:{value}\r\n".encode()
    if kind == "msg":
        return f"[MSG:{value}]\r\n".encode()
    if kind == "setting":
        return f"{value}\r\n".encode()
    msg = f"unknown GRBL line kind {kind!r}"
    raise ValueError(msg)


# --- the driver ------------------------------------------------------------------------------


class GrblTurntable(Turntable):
    """A turntable on one GRBL axis.

    URL ``grbl:///dev/ttyACM0?steps_per_deg=36.39`` with options ``axis`` (X/Y/Z/A), ``speed``
    (deg/s for moves and the default of rotate), ``boot_s`` (the Arduino resets when the port
    opens and prints its banner ~1-2 s later), ``reply_timeout``, ``stall_s``.
    """

    OPTIONS: ClassVar[dict[str, Any]] = {
        "steps_per_deg": 0.0, "axis": "X", "speed": 30.0, "boot_s": 3.0, "reply_timeout": 2.0, "stall_s": 2.0,
        "nodata_s": 3.0,
    }
    DEFAULT_BAUD = 115200

    def __init__(self, url: str, link: SerialLink, *, steps_per_deg: float, axis: str, speed: float, boot_s: float,
                 reply_timeout: float, limits: MotionLimits) -> None:
        if axis.upper() not in AXES:
            msg = f"{url}: axis {axis!r} is not one of {', '.join(AXES)}"
            raise DeviceInitError(msg)
        if steps_per_deg <= 0:
            msg = f"{url}: steps_per_deg must be set (>0): motor steps/rev x microsteps x gear ratio / 360"
            raise DeviceInitError(msg)
        super().__init__(url, limits)
        self.link = link
        self.steps_per_deg = steps_per_deg
        self.axis_index = AXES.index(axis.upper())
        self.axis = axis.upper()
        self.speed = speed
        self.boot_s = boot_s
        self.reply_timeout = reply_timeout
        self.settings: dict[int, float] = {}
        self.messages: list[str] = []
        self.status: GrblMessage | None = None
        self.last_alarm: int | None = None
        self.version = ""
        self._offset_units = 0.0
        try:
            self._connect()
        except BaseException:
            self._closed = True  # the caller closes the link; no "not closed" warning for a failed open
            raise

    @classmethod
    def from_url(cls, url: Any, **kwargs: Any) -> GrblTurntable:
        from phenorig.drivers.fakes.grbl import FAKE_OPTIONS, FakeGrbl

        opts, fake_opts = split_options(url, cls.OPTIONS, FAKE_OPTIONS)
        link = open_serial_link(url, opts, GrblParser(), protocol="GRBL", default_baud=cls.DEFAULT_BAUD,
                                fake_factory=FakeGrbl.from_options, fake_options=fake_opts)
        with closing_on_error(link):
            return cls(url.raw, link, steps_per_deg=opts["steps_per_deg"], axis=opts["axis"], speed=opts["speed"],
                       boot_s=opts["boot_s"], reply_timeout=opts["reply_timeout"],
                       limits=MotionLimits(stall_s=opts["stall_s"]), **kwargs)

    # --- protocol -----------------------------------------------------------------------------

    def _connect(self) -> None:
        if not self.link.transport.interactive:
            msg = f"{self.url}: a GRBL turntable cannot be replayed (it answers commands); use fake+grbl://"
            raise DeviceInitError(msg)
        if not self._await_banner(self.boot_s):
            self.link.write(RESET)  # no banner (board without auto-reset): ask for one
            if not self._await_banner(self.boot_s):
                self._no_reply("the start-up banner (after a soft reset)", self.boot_s * 2)
        for m in self._send("$$"):
            if m.kind == "setting":
                self.settings[m.code] = float(m.text)
        key = 100 + self.axis_index
        if key not in self.settings or self.settings[key] <= 0:
            msg = f"{self.url}: GRBL reported no ${key} (steps/unit of axis {self.axis}); check the firmware settings"
            raise DeviceInitError(msg)
        self.steps_per_unit = self.settings[key]
        self.query_status()

    def _no_reply(self, what: str, waited: float) -> None:
        if self.link._garbage > 0:  # noqa: SLF001
            self.link.raise_no_data(waited)
        msg = f"no {what} from GRBL on {self.link.port} within {waited:.1f} s; check power, the cable and the baud rate"
        raise DeviceTimeoutError(msg)

    def _await_banner(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.link.pump(min(0.05, max(deadline - time.monotonic(), 0.0)), watchdog=False):
                self._note(m)
                if m.kind == "banner":
                    self.version = m.text
                    return True
        return False

    def _note(self, m: GrblMessage) -> None:
        """Bookkeeping for messages that may arrive at any time."""
        if m.kind == "status":
            self.status = m
        elif m.kind == "alarm":
            self.last_alarm = m.code
            self.counters["alarms"] += 1
        elif m.kind == "msg":
            self.messages.append(m.text)
        elif m.kind == "banner":
            self.version = m.text

    def _send(self, line: str, *, timeout: float | None = None) -> list[GrblMessage]:
        """Send one line, wait for ``ok``; returns what arrived before it.

        Raises:
            DeviceRejectedError: ``error:N`` with GRBL's meaning.
            MotionError: ``ALARM:N`` arrived while waiting.
            DeviceTimeoutError: no ``ok`` in time.
        """
        timeout = self.reply_timeout if timeout is None else timeout
        self.link.write(line.encode("ascii") + b"\n")
        self.counters["commands"] += 1
        got: list[GrblMessage] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for m in self.link.pump(min(0.05, max(deadline - time.monotonic(), 0.0)), watchdog=False):
                self._note(m)
                if m.kind == "ok":
                    return got
                if m.kind == "error":
                    msg = f"GRBL on {self.link.port} rejected {line!r}: error:{m.code} ({m.text})"
                    if m.code == 9 and self.status is not None and self.status.state == "Alarm":
                        raise HomingRequiredError(msg, code=9, meaning=m.text)
                    raise DeviceRejectedError(msg, code=m.code, meaning=m.text)
                if m.kind == "alarm":
                    self._raise_alarm(m.code, line)
                got.append(m)
        self.counters["timeouts"] += 1
        self._no_reply(f"'ok' to {line!r}", timeout)
        raise AssertionError("unreachable")  # pragma: no cover

    def _raise_alarm(self, code: int, during: str) -> None:
        meaning = ALARMS.get(code, "unknown alarm")
        pos = self.status_deg() if self.status else math.nan
        msg = f"GRBL on {self.link.port} raised ALARM:{code} during {during!r}: {meaning}"
        if code in (1, 3, 6, 7, 8, 9, 10):
            raise HomingRequiredError(msg + "; home() or unlock, then re-home", code=code, position_deg=pos)
        raise MotionError(msg, code=code, position_deg=pos)

    def query_status(self, timeout: float = 0.5) -> GrblMessage:
        """Realtime ``?``: the next status report."""
        for _attempt in range(2):
            self.link.write(b"?")
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                for m in self.link.pump(min(0.05, max(deadline - time.monotonic(), 0.0)), watchdog=False):
                    self._note(m)
                    if m.kind == "alarm":
                        self._raise_alarm(m.code, "?")
                    if m.kind == "status":
                        return m
        self._no_reply("status report to '?'", 2 * timeout)
        raise AssertionError("unreachable")  # pragma: no cover

    def _units_to_deg(self, units: float) -> float:
        return units * self.steps_per_unit / self.steps_per_deg

    def _deg_to_units(self, deg: float) -> float:
        return deg * self.steps_per_deg / self.steps_per_unit

    def status_deg(self) -> float:
        s = self.status
        if s is None:
            return math.nan
        pos = s.wpos or s.mpos
        if len(pos) <= self.axis_index:
            return math.nan
        return self._units_to_deg(pos[self.axis_index] - self._offset_units)

    def _feed(self, deg_per_s: float) -> float:
        return abs(self._deg_to_units(deg_per_s)) * 60.0  # GRBL F is units/min

    # --- Turntable API ------------------------------------------------------------------------

    def _poll_status(self) -> TurntableSample:
        m = self.query_status()
        if m.state == "Alarm":
            code = self.last_alarm
            msg = f"GRBL on {self.link.port} is in alarm state" + (f" (ALARM:{code}: {ALARMS.get(code, '?')})" if code else "")
            raise HomingRequiredError(msg + "; call home()", code=code, position_deg=self.status_deg())
        if m.state == "Door":
            msg = f"GRBL on {self.link.port}: safety door open; close it and resume"
            raise MotionError(msg, code="Door", position_deg=self.status_deg())
        busy = m.state in ("Run", "Jog", "Home") or (m.state == "Hold" and m.substate == "1")
        return self._record(TurntableSample(m.t_host_ns, self.status_deg(), self.commanded_deg, busy,
                                            f"{m.state}:{m.substate}" if m.substate else m.state))

    def position(self) -> TurntableSample:
        m = self.query_status()
        return self._record(TurntableSample(m.t_host_ns, self.status_deg(), self.commanded_deg,
                                            m.state in ("Run", "Jog", "Home"), m.state))

    def needs_homing(self) -> bool:
        m = self.query_status()
        return m.state == "Alarm" or self.last_alarm in (1, 3, 6, 7, 8, 9, 10)

    def home(self, timeout: float = 60.0) -> TurntableSample:
        if self.settings.get(22, 0.0) == 0:
            # homing disabled ($22=0): no switch; the current position becomes zero (in the driver,
            # so the controller's work offsets stay untouched)
            self.wait_idle(timeout)
            self._offset_units += self._deg_to_units(self.status_deg())
            self.commanded_deg = 0.0
            return self.wait_idle(timeout)
        self._send("$H", timeout=timeout)
        self.last_alarm = None
        self.commanded_deg = 0.0
        return self.wait_idle(timeout)

    def move_to(self, deg: float) -> None:
        self.commanded_deg = float(deg)
        self._send(f"G90 G1 {self.axis}{self._deg_to_units(deg) + self._offset_units:.4f} F{self._feed(self.speed):.1f}")

    def move_by(self, deg: float) -> None:
        here = self.position().angle_deg
        self.commanded_deg = here + float(deg)
        self._send(f"G91 G1 {self.axis}{self._deg_to_units(deg):.4f} F{self._feed(self.speed):.1f}")
        self._send("G90")

    def rotate(self, deg_per_s: float) -> None:
        """A long jog (``$J=``), cancelled by :meth:`stop` with the realtime jog-cancel byte."""
        if deg_per_s == 0:
            self.stop()
            return
        self.commanded_deg = math.nan
        far = math.copysign(self._deg_to_units(360.0 * 1000), deg_per_s)
        self._send(f"$J=G91 {self.axis}{far:.3f} F{self._feed(deg_per_s):.1f}")

    def stop(self) -> TurntableSample:
        """Jog: jog-cancel. Move: feed hold, wait until fully stopped (Hold:0), soft reset.

        Resetting only after the hold completes keeps the position (GRBL 1.1 Interface: a reset
        while moving raises ALARM:3 and loses it).
        """
        m = self.query_status()
        if m.state == "Jog":
            self.link.write(JOG_CANCEL)
        elif m.state in ("Run", "Hold"):
            self.link.write(b"!")
            deadline = time.monotonic() + max(5.0, self.limits.stall_s * 2)
            while not (m.state == "Hold" and m.substate == "0") and m.state != "Idle":
                if time.monotonic() > deadline:
                    msg = f"GRBL on {self.link.port} did not come to a hold within 5 s"
                    raise DeviceTimeoutError(msg)
                time.sleep(self.limits.poll_s)
                m = self.query_status()
            self.link.write(RESET)
            if not self._await_banner(self.boot_s):
                self._no_reply("banner after the soft reset", self.boot_s)
        self.commanded_deg = math.nan
        s = self.wait_idle(max(5.0, self.limits.stall_s * 2))
        self.commanded_deg = s.angle_deg
        return s

    def hold(self) -> None:
        """Realtime feed hold (``!``): decelerate and pause; :meth:`resume` continues the move."""
        self.link.write(b"!")

    def resume(self) -> None:
        """Realtime cycle start (``~``) after a :meth:`hold`."""
        self.link.write(b"~")

    def _check_arrival(self, s: TurntableSample) -> None:
        if s.flags.startswith("Hold"):
            msg = f"GRBL on {self.link.port} is in feed hold at {s.angle_deg:.3f} deg; send resume (~) or stop()"
            raise MotionError(msg, code="Hold", position_deg=s.angle_deg)
        tol = 2.0 / self.steps_per_deg
        if not math.isnan(self.commanded_deg) and abs(s.angle_deg - self.commanded_deg) > max(tol, 1e-3):
            msg = (f"GRBL on {self.link.port} is idle at {s.angle_deg:.3f} deg, not at the target "
                   f"{self.commanded_deg:.3f} deg; check limits and the move command")
            raise MotionError(msg, code="short", position_deg=s.angle_deg)

    # --- Device -------------------------------------------------------------------------------

    def stats(self) -> dict[str, int]:
        return {**self.counters, **self.link.parser.stats.as_dict()}

    def reconnect(self, *, attempts: int = 5, backoff_s: float = 0.5) -> None:
        self.link.reconnect(attempts=attempts, backoff_s=backoff_s, on_open=self._connect)
        self.counters["reconnects"] += 1

    def _close(self) -> None:
        self.link.close()
