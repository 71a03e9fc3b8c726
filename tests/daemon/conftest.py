"""Far-end doubles for the daemon's unit tests: a camera SDK and a serial IMU we can unplug or wedge.

They subclass the real driver ABCs (drivers/camera.py Camera, drivers/base.py StreamingDevice), so
the daemon code under test sees exactly the driver API; the end-to-end tests use the real drivers
on their fakes (``fake+zaber://``, ``realsense+file://``).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pytest

from phenorig.drivers.base import Record, StreamingDevice
from phenorig.drivers.camera import Camera, CameraCalibration, DeviceInfo, Extrinsics, Frameset, Intrinsics, MotionSample
from phenorig.drivers.errors import DeviceDisconnectedError, EndOfRecordingError


class Plug:
    """Shared state of a double across re-opens: unplugged / wedged flags."""

    def __init__(self) -> None:
        self.plugged = threading.Event()
        self.plugged.set()
        self.opens = 0


class SynthCamera(Camera):
    W, H = 32, 24

    def __init__(self, url: str, plug: Plug, *, fps: float = 60.0, frames: int = 0) -> None:
        super().__init__(url)
        self.plug = plug
        self.fps = fps
        self.limit = frames
        self.n = 0
        self.wedged = threading.Event()
        self.release = threading.Event()
        self._next = time.monotonic()
        plug.opens += 1
        if not plug.plugged.is_set():
            self._closed = True
            raise DeviceDisconnectedError(f"{url}: camera not present")
        intr = Intrinsics(self.W, self.H, 30.0, 30.0, self.W / 2, self.H / 2)
        self._cal = CameraCalibration(color=intr, depth=intr, depth_to_color=Extrinsics(), depth_scale=0.001)

    @classmethod
    def from_url(cls, url, **kw):  # pragma: no cover - opened through the test opener
        raise NotImplementedError

    @property
    def calibration(self):
        return self._cal

    @property
    def info(self):
        return DeviceInfo(model="synth", serial="0001")

    def _start(self):
        pass

    def _stop(self):
        pass

    def _wait_internal(self, timeout):
        if self.wedged.is_set():  # a wedged USB transfer: this instance never returns until released
            self.release.wait()
        if not self.plug.plugged.is_set():
            raise DeviceDisconnectedError(f"{self.url}: camera unplugged")
        if self.limit and self.n >= self.limit:
            raise EndOfRecordingError(f"{self.url}: end")
        wait = self._next - time.monotonic()
        if wait > timeout:
            time.sleep(timeout)
            return None
        time.sleep(max(wait, 0))
        self._next = max(self._next + 1 / self.fps, time.monotonic() - 0.1)
        self.n += 1
        color = np.full((self.H, self.W, 3), self.n % 256, np.uint8)
        depth = np.full((self.H, self.W), 1000 + self.n, np.uint16)
        return Frameset(time.monotonic_ns(), self.n * 16_666_667, "hardware_clock", self.n, color, depth)

    def poll_motion(self):
        t = time.monotonic_ns()
        return [MotionSample("accel", t, t, self.n, (0.0, 0.0, 9.81)), MotionSample("gyro", t, t, self.n, (0.0, 0.0, 0.1))]

    def reconnect(self, *, attempts=5, backoff_s=0.5):
        if not self.plug.plugged.is_set():
            raise DeviceDisconnectedError(f"{self.url}: still unplugged")
        self.counters["reconnects"] += 1


@dataclass(frozen=True)
class SynthRecord(Record):
    FIELDS: ClassVar[dict] = {"t_device_ns": ("i8", ()), "seq": ("i8", ()), "yaw_deg": ("f8", ())}
    t_device_ns: int = 0
    seq: int = 0
    yaw_deg: float = 0.0


class SynthIMU(StreamingDevice):
    kind = "imu"
    record_type = SynthRecord

    def __init__(self, url: str, plug: Plug, rate_hz: float = 200.0) -> None:
        super().__init__(url)
        self.plug = plug
        if not plug.plugged.is_set():
            self._closed = True
            raise DeviceDisconnectedError(f"{url}: not present")
        self.rate = rate_hz
        self.seq = 0
        self.garbage = 0
        self._t = time.monotonic()

    @classmethod
    def from_url(cls, url, **kw):  # pragma: no cover
        raise NotImplementedError

    def _read_internal(self, timeout):
        if not self.plug.plugged.is_set():
            raise DeviceDisconnectedError(f"{self.url}: gone")
        time.sleep(min(timeout, 0.01))
        if self.garbage:
            self.counters["checksum_errors"] += self.garbage
            self.garbage = 0
        now = time.monotonic()
        n = int((now - self._t) * self.rate)
        self._t += n / self.rate
        out = []
        for _ in range(n):
            self.seq += 1
            out.append(SynthRecord(time.monotonic_ns(), self.seq * 5_000_000, self.seq, float(self.seq % 360)))
        return out


class Opener:
    def __init__(self) -> None:
        self.plugs: dict[str, Plug] = {}
        self.kinds: dict[str, str] = {}
        self.devices: dict[str, list] = {}

    def add(self, url: str, kind: str, **kw) -> Plug:
        self.plugs[url] = Plug()
        self.kinds[url] = kind
        self.devices[url] = []
        self.kw = getattr(self, "kw", {})
        self.kw[url] = kw
        return self.plugs[url]

    def __call__(self, url: str):
        if url not in self.kinds:  # a real driver (fake+zaber://, realsense+file://...)
            from phenorig.drivers.registry import open_device

            return open_device(url)
        kind = self.kinds[url]
        cls = {"camera": SynthCamera, "imu": SynthIMU}[kind]
        dev = cls(url, self.plugs[url], **self.kw[url])
        self.devices[url].append(dev)
        return dev

    def kind_of(self, url: str) -> str:
        from phenorig.daemon.supervisor import device_kind

        return self.kinds[url] if url in self.kinds else device_kind(url)


@pytest.fixture
def opener():
    return Opener()


def write_small_recording(path, n_frames: int, *, w: int = 64, h: int = 48) -> str:
    """A real librealsense recording (drivers/realsense_record.py) of ``n_frames`` at 30 Hz + IMU."""
    from phenorig.drivers.realsense_record import write_recording

    intr = Intrinsics(w, h, 50.0, 50.0, w / 2, h / 2, model="brown_conrady")
    cal = CameraCalibration(color=intr, depth=intr, depth_to_color=Extrinsics(), depth_scale=0.001)
    frames = [
        (i * 33_333_333, np.full((h, w, 3), (i * 10) % 256, np.uint8), np.full((h, w), 500 + i, np.uint16))
        for i in range(n_frames)
    ]
    motion = [
        MotionSample(kind, 0, k * 5_000_000 + (2_500_000 if kind == "gyro" else 0), k + 1, (0.0, 0.0, 9.8))
        for k in range(n_frames * 6)
        for kind in ("accel", "gyro")
    ]
    write_recording(str(path), calibration=cal, frames=frames, motion=motion)
    return str(path)


@pytest.fixture(scope="session")
def recording(tmp_path_factory):
    """150 frames (5 s at 30 Hz) of a 64x48 D435i, as a .db3 file."""
    return write_small_recording(tmp_path_factory.mktemp("rec") / "d435i.db3", 150)
