"""A Zaber ASCII rotary stage on the far end of a pty (see :class:`~phenorig.drivers.fakes.base.PtyFake`).

Knobs (attributes, or URL options of ``fake+zaber://``):

``require_homing``  start without a reference (flag ``WR``; moves rejected until ``home``)
``stall_at_deg``    the next move jams at this angle (flag ``FS``, idle short of the target)
``reject``          command words to reject, ``{"move": "BADDATA"}``; URL: ``reject=move:BADDATA``
``swallow``         the next N replies are never sent (a lost reply)
``alerts``          send ``!`` alerts when a move finishes (``comm.alert 1``)
"""

from __future__ import annotations

from typing import Any

from phenorig.drivers.fakes.base import PtyFake
from phenorig.drivers.fakes.motion import Axis
from phenorig.drivers.parsing import lrc8
from phenorig.drivers.zaber import ACCEL_UNIT, VELOCITY_UNIT, encode_alert, encode_reply

#: URL options of fake+zaber:// (the driver's own options come on top)
FAKE_OPTIONS: dict[str, Any] = {
    "device_baud": 0, "require_homing": False, "stall_at_deg": float("nan"), "reject": "", "swallow": 0,
    "alerts": False, "fake_counts_per_rev": 1536000, "max_speed": 90.0, "max_accel": 180.0,
}


class FakeZaber(PtyFake):
    """One Zaber device with one rotary axis (``X-RSW60A``-like: 1 536 000 microsteps/rev)."""

    def __init__(self, *, baud: int = 115200, device: int = 1, counts_per_rev: int = 1536000,
                 speed_deg_s: float = 90.0, accel_deg_s2: float = 180.0, require_homing: bool = False,
                 alerts: bool = False, seed: int = 0) -> None:
        self.device = device
        self.counts_per_rev = counts_per_rev
        self.axis = Axis(vmax=speed_deg_s, accel=accel_deg_s2)
        self.referenced = not require_homing
        if require_homing:
            self.axis.pos = 37.5  # power-on: somewhere, unknown to the device
        self.alerts = alerts
        self.reject: dict[str, str] = {}
        self.swallow = 0
        self.notice = "--"
        self.fault = "--"
        self.commands: list[str] = []
        self._was_busy = False
        self._homing = False
        self._buf = bytearray()
        super().__init__(baud=baud, seed=seed)

    @classmethod
    def from_options(cls, *, baud: int, device: int = 1, device_baud: int = 0, require_homing: bool = False,
                     stall_at_deg: float = float("nan"), reject: str = "", swallow: int = 0, alerts: bool = False,
                     fake_counts_per_rev: int = 1536000, max_speed: float = 90.0, max_accel: float = 180.0) -> FakeZaber:
        fake = cls(baud=device_baud or baud, device=device, counts_per_rev=fake_counts_per_rev, speed_deg_s=max_speed,
                   accel_deg_s2=max_accel, require_homing=require_homing, alerts=alerts)
        if stall_at_deg == stall_at_deg:  # not NaN
            fake.stall_next_move(stall_at_deg)
        for item in filter(None, reject.split(",")):
            word, _, reason = item.partition(":")
            fake.reject[word] = reason or "BADDATA"
        fake.swallow = swallow
        return fake

    # --- knobs --------------------------------------------------------------------------------

    def stall_next_move(self, at_deg: float) -> None:
        with self.lock:
            self.axis.stall_at = at_deg

    def reject_next(self, word: str, reason: str = "BADDATA") -> None:
        with self.lock:
            self.reject[word] = reason

    def swallow_next(self, n: int = 1) -> None:
        with self.lock:
            self.swallow += n

    @property
    def angle_deg(self) -> float:
        return self.axis.pos

    # --- protocol -----------------------------------------------------------------------------

    def _counts(self) -> int:
        return round(self.axis.pos * self.counts_per_rev / 360.0)

    def _flag(self) -> str:
        if self.fault != "--":
            return self.fault
        if not self.referenced:
            return "WR"
        return self.notice

    def _reply(self, axis: int, msg_id: int | None, data: str, *, ok: bool = True, checksum: bool = False) -> None:
        if self.swallow > 0:
            self.swallow -= 1
            return
        status = "BUSY" if self.axis.busy else "IDLE"
        self.send(encode_reply(self.device, axis, reply="OK" if ok else "RJ", status=status, flag=self._flag(),
                               data=data, msg_id=msg_id, checksum=checksum))

    def on_garbled(self, data: bytes) -> None:
        if b"\n" in data or b"\r" in data:  # the device saw a line of noise and rejects it
            self.send(encode_reply(self.device, 0, reply="RJ", data="BADCOMMAND"))

    def on_bytes(self, data: bytes) -> None:
        self._buf += data
        while True:
            i = self._buf.find(b"\n")
            j = self._buf.find(b"\r")
            ends = [k for k in (i, j) if k >= 0]
            if not ends:
                if len(self._buf) > 256:
                    self._buf.clear()
                return
            k = min(ends)
            line = bytes(self._buf[:k]).decode("ascii", "replace").strip()
            del self._buf[: k + 1]
            if line.startswith("/"):
                self._command(line)

    def _command(self, line: str) -> None:
        checksum = False
        if len(line) > 3 and line[-3] == ":":
            if lrc8(line[1:-3].encode()) != int(line[-2:], 16):
                return  # a device ignores a command with a bad checksum
            line, checksum = line[:-3], True
        words = line[1:].split()
        nums: list[int] = []
        while words and words[0].isdigit() and len(nums) < 3:
            nums.append(int(words.pop(0)))
        device = nums[0] if nums else 0
        axis = nums[1] if len(nums) > 1 else 0
        msg_id = nums[2] if len(nums) > 2 else None
        if device not in (0, self.device):
            return
        self.commands.append(" ".join(words))
        if axis not in (0, 1):
            self._reply(axis, msg_id, "BADAXIS", ok=False, checksum=checksum)
            return
        self._execute(axis, msg_id, words, checksum)

    def _execute(self, axis: int, msg_id: int | None, words: list[str], checksum: bool) -> None:
        def ok(data: str = "0") -> None:
            self._reply(axis, msg_id, data, checksum=checksum)

        def rj(reason: str) -> None:
            self._reply(axis, msg_id, reason, ok=False, checksum=checksum)

        if words and words[0] in self.reject:
            rj(self.reject.pop(words[0]))
            return
        cpr = self.counts_per_rev
        to_deg = 360.0 / cpr
        try:
            match words:
                case []:
                    ok()
                case ["get", "pos"]:
                    ok(str(self._counts()))
                case ["get", "limit.cycle.dist"]:
                    ok(str(cpr))
                case ["get", "maxspeed"]:
                    ok(str(round(self.axis.vmax / to_deg * VELOCITY_UNIT)))
                case ["get", "accel"]:
                    ok(str(round(self.axis.accel / to_deg * ACCEL_UNIT)))
                case ["set", "maxspeed", v]:
                    self.axis.vmax = int(v) / VELOCITY_UNIT * to_deg
                    ok()
                case ["set", "accel", v]:
                    self.axis.accel = max(int(v), 1) / ACCEL_UNIT * to_deg
                    ok()
                case ["warnings"]:
                    flags = [f for f in (self.fault, "WR" if not self.referenced else "--", self.notice) if f != "--"]
                    ok(" ".join([f"{len(flags):02d}", *flags]))
                case ["warnings", "clear"]:
                    flags = [f for f in (self.fault, self.notice) if f != "--"]
                    self.fault = self.notice = "--"
                    ok(" ".join([f"{len(flags):02d}", *flags]))
                case ["home"]:
                    self._start_motion()
                    self.axis.move_to(0.0)
                    self._homing = True
                    ok()
                case ["stop"]:
                    if self.axis.busy:
                        self.notice = "NI"
                    self.axis.stop()
                    ok()
                case ["move", "abs" | "rel", v]:
                    if not self.referenced:
                        rj("BADDATA")
                        return
                    target = int(v) * to_deg + (self.axis.pos if words[1] == "rel" else 0.0)
                    self._start_motion()
                    self.axis.move_to(target)
                    ok()
                case ["move", "vel", v]:
                    if not self.referenced:
                        rj("BADDATA")
                        return
                    self._start_motion()
                    self.axis.move_vel(int(v) / VELOCITY_UNIT * to_deg)
                    ok()
                case _:
                    rj("BADCOMMAND")
        except ValueError:
            rj("BADDATA")

    def _start_motion(self) -> None:
        if self.axis.busy:
            self.notice = "NI"
        else:
            self.notice = "--"
        self._homing = False
        self._was_busy = True  # so that on_tick sees the end even of a zero-length move

    def on_tick(self, now: float, dt: float) -> None:
        self.axis.step(dt)
        if self.axis.stalled:
            self.fault, self.axis.stalled = "FS", False
        busy = self.axis.busy
        if self._was_busy and not busy:
            if getattr(self, "_homing", False) and self.fault == "--":
                self.referenced = True
                self._homing = False
            if self.alerts:
                self.send(encode_alert(self.device, 1, status="IDLE", flag=self._flag()))
        self._was_busy = busy
