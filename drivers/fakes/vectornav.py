"""A VN-100 on the far end of a pty: async ASCII or binary output at up to 200 Hz, registers 1/6/7/75.

The simulated sensor turns slowly in yaw (``yaw_rate_deg_s``) with a small pitch/roll wobble;
accelerations are gravity seen in the body frame, so a driver test can check physics, not just
bytes. Knobs (attributes, or URL options of ``fake+vectornav://``): ``reject`` (the next command
gets ``$VNERR,<code>``), ``swallow`` (the next N replies are lost), ``out_checksum`` (xor|crc for
async outputs), ``garbage`` (bytes of junk between every N-th pair of lines), ``device_baud``.
"""

from __future__ import annotations

import math
import time
from typing import Any

from phenorig.drivers.fakes.base import PtyFake
from phenorig.drivers.imu import quat_from_ypr
from phenorig.drivers.parsing import crc16_ccitt, xor8
from phenorig.drivers.vectornav import (
    ASYNC_RATES,
    ASYNC_TYPES,
    COMMON_FIELDS,
    IMU_RATE_HZ,
    encode_binary,
    encode_command,
    encode_vnerr,
    encode_vnimu,
    encode_vnqmr,
    encode_vnymr,
)

FAKE_OPTIONS: dict[str, Any] = {"device_baud": 0, "reject": 0, "swallow": 0, "out_checksum": "xor", "garbage": 0,
                                "fake_rate": 40, "fake_output": "YMR"}
G = 9.80665


def synthetic_state(t: float, yaw_rate_deg_s: float = 10.0) -> dict[str, tuple[float, ...]]:
    """Attitude, rates, gravity in the body frame and the magnetic field at time ``t`` (s).

    Shared with the simulator so transcripts and the live fake agree.
    """
    yaw = (yaw_rate_deg_s * t + 180.0) % 360.0 - 180.0
    pitch = 2.0 * math.sin(2 * math.pi * 0.2 * t)
    roll = 1.5 * math.cos(2 * math.pi * 0.3 * t)
    p, r, y = math.radians(pitch), math.radians(roll), math.radians(yaw)
    accel = (G * math.sin(p), -G * math.cos(p) * math.sin(r), -G * math.cos(p) * math.cos(r))
    gyro = (math.radians(1.5 * -2 * math.pi * 0.3 * math.sin(2 * math.pi * 0.3 * t)),
            math.radians(2.0 * 2 * math.pi * 0.2 * math.cos(2 * math.pi * 0.2 * t)),
            math.radians(yaw_rate_deg_s))
    mag = (0.2 * math.cos(y), -0.2 * math.sin(y), 0.45)
    return {"ypr": (yaw, pitch, roll), "quat": quat_from_ypr(yaw, pitch, roll), "accel": accel, "gyro": gyro,
            "mag": mag, "temp": (24.5,), "pres": (101.325,)}


def encode_sample(kind: str, t: float, *, checksum: str = "xor", t_ns: int | None = None,
                  mask: int | None = None) -> bytes:
    """One output of type ``kind`` (YMR|QMR|IMU|BIN) of the synthetic sensor at time ``t``."""
    s = synthetic_state(t)
    if kind == "QMR":
        return encode_vnqmr(s["quat"], s["mag"], s["accel"], s["gyro"], checksum)
    if kind == "IMU":
        return encode_vnimu(s["mag"], s["accel"], s["gyro"], s["temp"][0], s["pres"][0], checksum)
    if kind == "BIN":
        return encode_binary({"TimeStartup": int(t * 1e9) if t_ns is None else t_ns, "YawPitchRoll": s["ypr"],
                              "Quaternion": s["quat"], "AngularRate": s["gyro"], "Accel": s["accel"],
                              "MagPres": (*s["mag"], s["temp"][0], s["pres"][0])},
                             **({"mask": mask} if mask else {}))
    return encode_vnymr(s["ypr"], s["mag"], s["accel"], s["gyro"], checksum)


class FakeVectorNav(PtyFake):
    """VN-100T: registers 1 (model), 6 (async type), 7 (async rate), 75 (binary output 1)."""

    MODEL = "VN-100T-CR"

    def __init__(self, *, baud: int = 115200, rate: int = 40, output: str = "YMR", out_checksum: str = "xor",
                 garbage: int = 0, seed: int = 0) -> None:
        self.registers: dict[int, list[str]] = {
            1: [self.MODEL], 5: [str(baud)], 6: [str(ASYNC_TYPES[output])], 7: [str(rate)],
            75: ["0", "20", "01", "0000"],
        }
        self.out_checksum = out_checksum
        self.garbage = garbage
        self.reject = 0
        self.swallow = 0
        self.sent = 0
        self.commands: list[str] = []
        self._rx = bytearray()
        self._t0 = time.monotonic()
        self._next_ascii = self._t0
        self._next_bin = self._t0
        super().__init__(baud=baud, seed=seed)

    @classmethod
    def from_options(cls, *, baud: int, device_baud: int = 0, reject: int = 0, swallow: int = 0,
                     out_checksum: str = "xor", garbage: int = 0, fake_rate: int = 40,
                     fake_output: str = "YMR") -> FakeVectorNav:
        fake = cls(baud=device_baud or baud, rate=fake_rate, output=fake_output.upper(), out_checksum=out_checksum,
                   garbage=garbage)
        fake.reject, fake.swallow = reject, swallow
        return fake

    def reject_next(self, code: int = 7) -> None:
        with self.lock:
            self.reject = code

    def swallow_next(self, n: int = 1) -> None:
        with self.lock:
            self.swallow += n

    # --- commands -----------------------------------------------------------------------------

    def on_bytes(self, data: bytes) -> None:
        self._rx += data
        while b"\n" in self._rx:
            i = self._rx.index(b"\n")
            line = bytes(self._rx[:i]).strip()
            del self._rx[: i + 1]
            start = line.find(b"$")
            if start >= 0:
                self._command(line[start:])
        if len(self._rx) > 256:
            self._rx.clear()

    def _answer(self, data: bytes) -> None:
        if self.swallow > 0:
            self.swallow -= 1
            return
        self.send(data)

    def _command(self, line: bytes) -> None:
        star = line.rfind(b"*")
        if star < 0:
            self._answer(encode_vnerr(3))
            return
        body, cs = line[1:star], line[star + 1 :].decode("ascii", "replace")
        ok = (cs == "XX" or (len(cs) == 2 and _hex(cs) == xor8(body)) or (len(cs) == 4 and _hex(cs) == crc16_ccitt(body)))
        if not ok:
            self._answer(encode_vnerr(3))
            return
        text = body.decode("ascii", "replace")
        self.commands.append(text)
        if self.reject:
            code, self.reject = self.reject, 0
            self._answer(encode_vnerr(code))
            return
        parts = text.split(",")
        head = parts[0]
        if head not in ("VNRRG", "VNWRG"):
            self._answer(encode_vnerr(4))
            return
        if len(parts) < 2 or not parts[1].isdigit():
            self._answer(encode_vnerr(5))
            return
        reg = int(parts[1])
        if reg not in self.registers:
            self._answer(encode_vnerr(8))
            return
        if head == "VNWRG":
            values = parts[2:]
            err = self._write(reg, values)
            if err:
                self._answer(encode_vnerr(err))
                return
        self._answer(encode_command(f"{head},{reg:02d},{','.join(self.registers[reg])}"))

    def _write(self, reg: int, values: list[str]) -> int:
        try:
            if reg == 1:
                return 9  # read-only
            if reg == 6:
                if len(values) != 1:
                    return 6 if len(values) > 1 else 5
                if int(values[0]) not in ASYNC_TYPES.values():
                    return 7
            elif reg == 7:
                if len(values) != 1:
                    return 6 if len(values) > 1 else 5
                if int(values[0]) not in ASYNC_RATES:
                    return 7
                self._next_ascii = time.monotonic()
            elif reg == 75:
                if len(values) != 4:
                    return 5 if len(values) < 4 else 6
                mode, div, groups, fields = int(values[0]), int(values[1]), int(values[2], 16), int(values[3], 16)
                if mode not in (0, 1, 2, 3) or div < 1 or groups not in (0, 1) or fields & ~sum(COMMON_FIELDS.values()):
                    return 7
                values = [str(mode), str(div), f"{groups:02X}", f"{fields:04X}"]
                self._next_bin = time.monotonic()
            elif reg == 5:
                return 9  # changing the baud rate is not simulated
        except ValueError:
            return 7
        self.registers[reg] = [v.strip() for v in values]
        return 0

    # --- output -------------------------------------------------------------------------------

    def on_tick(self, now: float, dt: float) -> None:
        ador = int(self.registers[6][0])
        rate = int(self.registers[7][0])
        kind = {v: k for k, v in ASYNC_TYPES.items()}.get(ador, "OFF")
        if kind in ("YMR", "QMR", "IMU"):
            if now - self._next_ascii > 0.2:  # fell behind (loaded host): skip, as a real UART would not
                self._next_ascii = now
            while now >= self._next_ascii:
                self._emit(encode_sample(kind, self._next_ascii - self._t0, checksum=self.out_checksum))
                self._next_ascii += 1.0 / rate
        b = self.registers[75]
        if b[0] != "0" and b[3] != "0000":
            period = int(b[1]) / IMU_RATE_HZ
            if now - self._next_bin > 0.2:
                self._next_bin = now
            while now >= self._next_bin:
                self._emit(encode_sample("BIN", self._next_bin - self._t0, mask=int(b[3], 16)))
                self._next_bin += period

    def _emit(self, data: bytes) -> None:
        self.sent += 1
        if self.garbage and self.sent % 2 == 0:
            data = bytes(self.rng.randrange(256) for _ in range(self.garbage)) + data
        self.send(data)


def _hex(text: str) -> int:
    try:
        return int(text, 16)
    except ValueError:
        return -1
