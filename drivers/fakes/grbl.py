"""A GRBL 1.1 controller with a turntable on axis X, on the far end of a pty.

Behaves as GRBL 1.1 does where the driver can tell: banner at power-on and after a soft reset,
send-response ``ok`` / ``error:N``, realtime ``?`` ``!`` ``~`` 0x18 0x85, alarm lock-out with homing
enabled (``$22=1``), ``ALARM:3`` on a reset while moving, ``G4 P0`` answered when motion ends.

Knobs (attributes, or URL options of ``fake+grbl://``): ``require_homing`` (``$22=1``, start in
Alarm), ``stall_at_deg`` (the table jams there while GRBL keeps reporting Run, as an open-loop
stepper does), ``reject`` (the next line starting with a prefix gets ``error:N``; URL
``reject=G1:20``), ``swallow`` (the next N ``ok`` are lost).
"""

from __future__ import annotations

import re
from typing import Any

from phenorig.drivers.fakes.base import PtyFake
from phenorig.drivers.fakes.motion import Axis
from phenorig.drivers.grbl import encode_banner, encode_line, encode_status

FAKE_OPTIONS: dict[str, Any] = {
    "device_baud": 0, "require_homing": False, "stall_at_deg": float("nan"), "reject": "", "swallow": 0,
    "fake_steps_per_unit": 0.0, "max_speed": 120.0, "max_accel": 240.0,
}

_WORD = re.compile(r"([A-Z])(-?\d*\.?\d+)")


class FakeGrbl(PtyFake):
    """GRBL 1.1h on an Arduino Uno + CNC shield; the turntable is axis X."""

    def __init__(self, *, baud: int = 115200, steps_per_unit: float = 36.39, steps_per_deg: float = 36.39,
                 require_homing: bool = False, max_speed_deg_s: float = 120.0, accel_deg_s2: float = 240.0,
                 seed: int = 0) -> None:
        self.steps_per_deg = steps_per_deg
        self.settings: dict[int, float] = {0: 10, 1: 25, 2: 0, 3: 0, 4: 0, 5: 0, 6: 0, 10: 1, 11: 0.01, 12: 0.002,
                                           13: 0, 20: 0, 21: 0, 22: 1 if require_homing else 0, 23: 0, 24: 25,
                                           25: 500, 26: 250, 27: 1, 30: 1000, 31: 0, 32: 0,
                                           100: steps_per_unit, 101: 250, 102: 250,
                                           110: max_speed_deg_s * 60 * steps_per_deg / steps_per_unit, 111: 500, 112: 500,
                                           120: accel_deg_s2 * steps_per_deg / steps_per_unit, 121: 10, 122: 10,
                                           130: 200, 131: 200, 132: 200}
        # the axis simulates machine units (mm as GRBL believes them)
        self.axis = Axis(vmax=1.0, accel=self.settings[120])
        self.state = "Alarm" if require_homing else "Idle"
        self.hold = False
        self.absolute = True
        self.feed = 0.0
        self.queue: list[tuple[float, float]] = []  # (target units, units/s)
        self.pending: list[str] = []  # lines waiting behind a blocking one
        self.blocking = ""  # "G4" | "$H" while a line waits for motion to end
        self.reject: dict[str, int] = {}
        self.swallow = 0
        self.lines: list[str] = []
        self._rx = bytearray()
        self._stall_at_units: float | None = None
        self._jam_pos: float | None = None
        self.status_count = 0
        self._pending_banner = True
        super().__init__(baud=baud, seed=seed)

    @classmethod
    def from_options(cls, *, baud: int, device_baud: int = 0, require_homing: bool = False,
                     stall_at_deg: float = float("nan"), reject: str = "", swallow: int = 0,
                     fake_steps_per_unit: float = 0.0, max_speed: float = 120.0, max_accel: float = 240.0) -> FakeGrbl:
        spu = fake_steps_per_unit or 36.39
        fake = cls(baud=device_baud or baud, steps_per_unit=spu, steps_per_deg=36.39, require_homing=require_homing,
                   max_speed_deg_s=max_speed, accel_deg_s2=max_accel)
        if stall_at_deg == stall_at_deg:
            fake.stall_next_move(stall_at_deg)
        for item in filter(None, reject.split(",")):
            prefix, _, code = item.partition(":")
            fake.reject[prefix.upper()] = int(code or 20)
        fake.swallow = swallow
        return fake

    # --- knobs --------------------------------------------------------------------------------

    def stall_next_move(self, at_deg: float) -> None:
        with self.lock:
            self._stall_at_units = at_deg * self.steps_per_deg / self.settings[100]

    def reject_next(self, prefix: str, code: int = 20) -> None:
        with self.lock:
            self.reject[prefix.upper()] = code

    def swallow_next(self, n: int = 1) -> None:
        with self.lock:
            self.swallow += n

    @property
    def angle_deg(self) -> float:
        return self.axis.pos * self.settings[100] / self.steps_per_deg

    # --- protocol -----------------------------------------------------------------------------

    def on_plug(self) -> None:
        # the banner comes once the host has opened the port at our baud rate (an Arduino resets on
        # DTR when the port opens and prints it ~1 s later)
        self._pending_banner = True

    def on_garbled(self, data: bytes) -> None:
        self.send(encode_line("error", 1))

    def _boot(self) -> None:
        self.send(encode_banner())
        if self.state == "Alarm":
            self.send(encode_line("msg", "'$H'|'$X' to unlock"))

    def _ok(self) -> None:
        if self.swallow > 0:
            self.swallow -= 1
            return
        self.send(encode_line("ok"))

    def _error(self, code: int) -> None:
        self.send(encode_line("error", code))

    def on_bytes(self, data: bytes) -> None:
        for b in data:
            c = bytes([b])
            if c == b"?":
                self._status()
            elif c == b"!":
                if self.state in ("Run", "Jog"):
                    self.hold = True
                    self.state = "Hold"
                    self.axis.stop()
            elif c == b"~":
                if self.state == "Hold" and not self.axis.busy:
                    self.hold = False
                    self.state = "Run"
                    if self.queue:
                        self._start_next(resume=True)
            elif c == b"\x18":
                self._reset()
            elif c == b"\x85":
                if self.state == "Jog":
                    self.axis.stop()
                    self.queue.clear()
            elif c in (b"\n", b"\r"):
                line = self._rx.decode("ascii", "replace").upper().replace(" ", "")
                self._rx.clear()
                if line:
                    self.pending.append(line)
            elif len(self._rx) < 128:
                self._rx += c
        self._drain()

    def _status(self) -> None:
        self.status_count += 1
        state = self.state
        sub = ""
        if state == "Hold":
            sub = "1" if self.axis.busy else "0"
        extra = "|WCO:0.000,0.000,0.000" if self.status_count % 10 == 1 else ""
        feed = abs(self.axis.vel) * 60
        self.send(encode_status(state, (self.axis.pos, 0.0, 0.0), substate=sub, feed=feed, extra=extra))

    def _reset(self) -> None:
        moving = self.axis.busy and self.state in ("Run", "Jog", "Home")
        self.axis.halt()
        self.queue.clear()
        self.pending.clear()
        self.blocking = ""
        self.hold = False
        self._jam_pos = None
        if moving:
            self.send(encode_line("alarm", 3))
            self.state = "Alarm"
        elif self.state != "Alarm":
            self.state = "Idle"
        self._boot()

    def _drain(self) -> None:
        while self.pending and not self.blocking:
            self._line(self.pending.pop(0))

    def _line(self, line: str) -> None:
        self.lines.append(line)
        for prefix, code in list(self.reject.items()):
            if line.startswith(prefix):
                del self.reject[prefix]
                self._error(code)
                return
        if line == "$$":
            for k in sorted(self.settings):
                v = self.settings[k]
                self.send(encode_line("setting", f"${k}={v:.3f}" if k >= 100 or v != int(v) else f"${k}={int(v)}"))
            self._ok()
        elif line == "$H":
            if not self.settings[22]:
                self._error(5)
                return
            self.state = "Home"
            self.axis.vmax = self.settings[25] / 60.0 * 4  # seek rate
            self.axis.move_to(0.0)
            self.blocking = "$H"
        elif line == "$X":
            if self.state == "Alarm":
                self.state = "Idle"
                self.send(encode_line("msg", "Caution: Unlocked"))
            self._ok()
        elif line.startswith("$J="):
            self._jog(line[3:])
        elif re.fullmatch(r"\$\d+=-?[\d.]+", line):
            k, v = line[1:].split("=")
            self.settings[int(k)] = float(v)
            self._ok()
        elif line.startswith("$"):
            self._error(3)
        else:
            self._gcode(line)

    def _words(self, line: str) -> list[tuple[str, float]] | None:
        words = _WORD.findall(line)
        if "".join(f"{a}{b}" for a, b in words) != line:
            return None
        return [(a, float(b)) for a, b in words]

    def _jog(self, body: str) -> None:
        if self.state not in ("Idle", "Jog"):
            self._error(9 if self.state == "Alarm" else 8)
            return
        words = self._words(body)
        if words is None or not any(a == "F" for a, _ in words):
            self._error(16)
            return
        rel = any(a == "G" and v == 91 for a, v in words)
        x = next((v for a, v in words if a == "X"), None)
        f = next(v for a, v in words if a == "F")
        if x is None:
            self._error(26)
            return
        target = self.axis.pos + x if rel else x
        self.state = "Jog"
        self.axis.vmax = min(f, self.settings[110]) / 60.0
        self.axis.move_to(target)
        self._ok()

    def _gcode(self, line: str) -> None:
        words = self._words(line)
        if words is None:
            self._error(1 if not line[:1].isalpha() else 20)
            return
        if self.state in ("Alarm", "Jog"):
            self._error(9)
            return
        x = None
        dwell = False
        motion = False
        for a, v in words:
            if a == "G" and v in (90, 91):
                self.absolute = v == 90
            elif a == "G" and v in (0, 1):
                motion = True
                self._rapid = v == 0
            elif a == "G" and v == 4:
                dwell = True
            elif a == "F":
                self.feed = v
            elif a == "X":
                x = v
            elif a in ("P", "Y", "Z", "N"):
                pass
            else:
                self._error(20)
                return
        if dwell:
            if self.axis.busy or self.queue:
                self.blocking = "G4"
            else:
                self._ok()
            return
        if x is not None:
            if motion and not getattr(self, "_rapid", False) and self.feed <= 0:
                self._error(22)
                return
            base = self.queue[-1][0] if self.queue else (self.axis.target if self.axis.busy else self.axis.pos)
            target = x if self.absolute else base + x
            rate = self.settings[110] / 60.0 if getattr(self, "_rapid", False) else min(self.feed, self.settings[110]) / 60.0
            self.queue.append((target, rate))
            if self.state == "Idle":
                self.state = "Run"
                self._start_next()
        self._ok()

    def _start_next(self, resume: bool = False) -> None:
        target, rate = self.queue[0]
        self.axis.vmax = rate
        if self._stall_at_units is not None:
            self.axis.stall_at, self._stall_at_units = self._stall_at_units, None
        self.axis.move_to(target)

    def on_tick(self, now: float, dt: float) -> None:
        if self._pending_banner and self.baud_matches():
            self._pending_banner = False
            self._boot()
        if self._jam_pos is not None:
            return  # jammed: GRBL still thinks it is running, nothing moves
        self.axis.step(dt)
        if self.axis.stalled:
            self.axis.stalled = False
            self._jam_pos = self.axis.pos
            return
        if self.axis.busy:
            return
        if self.state == "Home":
            self.state = "Idle"
            self.blocking = ""
            self._ok()
        elif self.state == "Jog":
            self.state = "Idle"
            self.queue.clear()
        elif self.state == "Run":
            if self.queue:
                self.queue.pop(0)
            if self.queue:
                self._start_next()
                return
            self.state = "Idle"
        if self.blocking == "G4" and self.state == "Idle":
            self.blocking = ""
            self._ok()
        self._drain()
