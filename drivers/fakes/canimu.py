"""A CAN IMU on a python-can ``virtual`` bus, and encoders for candump / ASC fixtures.

The fake sends, per sample, ``IMU_Time``, ``IMU_Orientation``, ``IMU_AngularRate`` and
``IMU_Accel`` (``drivers/data/imu.dbc``) with a shared ``Counter``, at ``rate`` Hz, from its own
``Bus`` on the same virtual channel as the driver's. Knobs: ``drop_every`` (lose every N-th
frame), ``unknown_every`` (add a frame with an id the DBC lacks every N frames), ``pause()``.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

from phenorig.drivers.fakes.vectornav import synthetic_state

UNKNOWN_ID = 0x7E0


def encode_can_sample(db: Any, counter: int, t_us: int, ypr: tuple[float, ...], gyro: tuple[float, ...],
                      accel: tuple[float, ...], *, timestamp: float = 0.0, channel: str | None = None) -> list[Any]:
    """The four ``can.Message`` of one sample (DBC-encoded, values clipped to the signal ranges)."""
    import can

    def clip(v: float, lo: float = -32.7, hi: float = 32.7) -> float:
        return max(lo, min(hi, v))

    payloads = [
        ("IMU_Time", {"TimeUs": t_us % 2**32, "Counter": counter % 256}),
        ("IMU_Orientation", {"Yaw": clip(ypr[0], -180, 180), "Pitch": clip(ypr[1], -90, 90),
                             "Roll": clip(ypr[2], -180, 180), "Counter": counter % 256, "Status": 1}),
        ("IMU_AngularRate", {"GyroX": clip(gyro[0]), "GyroY": clip(gyro[1]), "GyroZ": clip(gyro[2]),
                             "Counter": counter % 256}),
        ("IMU_Accel", {"AccelX": clip(accel[0]), "AccelY": clip(accel[1]), "AccelZ": clip(accel[2]),
                       "Counter": counter % 256}),
    ]
    out = []
    for name, values in payloads:
        spec = db.get_message_by_name(name)
        out.append(can.Message(arbitration_id=spec.frame_id, data=spec.encode(values), is_extended_id=False,
                               timestamp=timestamp, channel=channel))
    return out


def synthetic_can_messages(db: Any, n: int, rate: float = 100.0, t0: float = 1_700_000_000.0,
                           channel: str = "can0") -> list[Any]:
    """``n`` samples of the synthetic sensor (same motion as the VN-100 fake) as timestamped frames."""
    msgs: list[Any] = []
    for i in range(n):
        t = i / rate
        s = synthetic_state(t)
        msgs += encode_can_sample(db, i, round(t * 1e6), s["ypr"], s["gyro"], s["accel"], timestamp=t0 + t,
                                  channel=channel)
    return msgs


def write_can_log(path: str | Path, messages: list[Any]) -> Path:
    """Write frames as a candump ``.log`` or Vector ``.asc`` (by suffix) with python-can's writers."""
    import can

    p = Path(path)
    with can.Logger(str(p)) as log:
        for m in messages:
            log.on_message_received(m)
    return p


class FakeCanIMU:
    """Sends synthetic IMU samples on a virtual CAN channel from a thread."""

    def __init__(self, *, channel: str, db: Any, fake_rate: float = 100.0, drop_every: int = 0,
                 unknown_every: int = 0) -> None:
        import can

        self.channel = channel
        self.db = db
        self.rate = fake_rate
        self.drop_every = drop_every
        self.unknown_every = unknown_every
        self.frames_sent = 0
        self.samples_sent = 0
        self._paused = threading.Event()
        self._stop = threading.Event()
        self._bus = can.Bus(channel=channel, interface="virtual")
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="FakeCanIMU", daemon=True)
        self._thread.start()

    def pause(self) -> None:
        self._paused.set()

    def resume(self) -> None:
        self._paused.clear()

    def _run(self) -> None:
        import can

        nxt = time.monotonic()
        n = 0
        while not self._stop.is_set():
            now = time.monotonic()
            if now < nxt:
                time.sleep(min(nxt - now, 0.005))
                continue
            nxt += 1.0 / self.rate
            if now - nxt > 0.5:
                nxt = now
            if self._paused.is_set():
                continue
            t = now - self._t0
            s = synthetic_state(t)
            for m in encode_can_sample(self.db, n, round(t * 1e6), s["ypr"], s["gyro"], s["accel"]):
                self.frames_sent += 1
                if self.drop_every and self.frames_sent % self.drop_every == 0:
                    continue
                if self.unknown_every and self.frames_sent % self.unknown_every == 0:
                    self._bus.send(can.Message(arbitration_id=UNKNOWN_ID, data=b"\x00" * 8, is_extended_id=False))
                self._bus.send(m)
            n += 1
            self.samples_sent += 1

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        self._bus.shutdown()
