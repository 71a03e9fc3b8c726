"""A stand-in for the ``pylibfreenect2`` module: the same classes and methods, frames from archives.

pylibfreenect2 needs libfreenect2 built from source, so it cannot be installed on most CI and
development machines. This module has its API surface — ``Freenect2``, ``Freenect2Device``,
``SyncMultiFrameListener``, ``FrameType``, ``FrameMap``, ``Frame.asarray``, ``Registration``,
``IrCameraParams``, ``ColorCameraParams``, the packet pipelines, the logger functions — so the
adapter :class:`phenorig.drivers.kinect2.Kinect2Camera` runs its own code against it
(CONVENTIONS.md 3: the fake replaces the far end, a Kinect on USB, not the driver).

A "plugged-in Kinect" is an archive (:mod:`phenorig.drivers.kinect_archive`) attached with
:func:`attach`; :func:`detach` unplugs it. Faults of the real stack are reproducible:

- ``hang_after=N``: after N framesets the device stops delivering, as libfreenect2 does after hours
  (``waitForNewFrame`` then blocks forever); a device restart (stop, close, open, start) cures it;
- ``detach``: the device vanishes from ``enumerateDevices`` and delivers nothing more;
- ``pipelines=``: which packet pipelines this "build" of libfreenect2 has (OpenGL needs a display).

Like libfreenect2, frames handed out by ``waitForNewFrame`` are only valid until ``release``: the
fake overwrites them on release, so an adapter that forgets to copy is caught by its tests.

Extension beyond pylibfreenect2 (a real Kinect never ends): ``Freenect2Device.end_of_archive``.
"""

from __future__ import annotations

import enum
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from phenorig.drivers.kinect_archive import TICK_NS, Archive, ArchiveFrame, read_archive

__version__ = "0.1.4+phenorig-fake"

ALL_PIPELINES = ("CpuPacketPipeline", "OpenCLPacketPipeline", "CudaPacketPipeline", "OpenGLPacketPipeline")


class FrameType(enum.IntEnum):
    """Same values as libfreenect2::Frame::Type."""

    Color = 1
    Ir = 2
    Depth = 4


class LoggerLevel(enum.IntEnum):
    NONE = 0
    Error = 1
    Warning = 2
    Info = 3
    Debug = 4


class Logger:
    def __init__(self, level: int = LoggerLevel.Info) -> None:
        self._level = level

    def level(self) -> int:
        return self._level

    def log(self, level: int, message: str) -> None:
        if level <= self._level:
            print(f"[fake libfreenect2] {message}")


_global_logger: Logger | None = None


def createConsoleLogger(level: int) -> Logger:  # noqa: N802 - pylibfreenect2's name
    return Logger(level)


def createConsoleLoggerWithDefaultLevel() -> Logger:  # noqa: N802
    return Logger()


def getGlobalLogger() -> Logger | None:  # noqa: N802
    return _global_logger


def setGlobalLogger(logger: Logger | None = None) -> None:  # noqa: N802
    global _global_logger
    _global_logger = logger


# -- packet pipelines -----------------------------------------------------------------------------------


class PacketPipeline:
    """Base of the depth-decoding pipelines; the fake decodes nothing (archives hold decoded frames)."""

    def __init__(self, device_id: int = -1) -> None:
        if type(self).__name__ not in _state.pipelines:
            msg = f"{type(self).__name__} is not available in this libfreenect2 build"
            raise RuntimeError(msg)
        self.device_id = device_id


class CpuPacketPipeline(PacketPipeline):
    pass


class OpenCLPacketPipeline(PacketPipeline):
    pass


class CudaPacketPipeline(PacketPipeline):
    pass


class OpenGLPacketPipeline(PacketPipeline):
    def __init__(self, device_id: int = -1, debug: bool = False) -> None:
        super().__init__(device_id)


# -- camera parameters -------------------------------------------------------------------------------


class IrCameraParams:
    """``Freenect2Device::IrCameraParams``: fx, fy, cx, cy, k1, k2, k3, p1, p2."""

    def __init__(self, **values: float) -> None:
        for name in ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "p1", "p2"):
            setattr(self, name, float(values.get(name, 0.0)))


class ColorCameraParams:
    """``Freenect2Device::ColorCameraParams``: pinhole, shift_d, shift_m, mx_*, my_* polynomials."""

    def __init__(self, **values: float) -> None:
        for name, value in values.items():
            setattr(self, name, float(value))


# -- frames ----------------------------------------------------------------------------------------------


class Frame:
    """``libfreenect2::Frame``: timestamp (0.125 ms ticks), sequence, exposure, gain, gamma, data."""

    def __init__(
        self,
        width: int | None = None,
        height: int | None = None,
        bytes_per_pixel: int | None = None,
        frame_type: int = -1,
        numpy_array: np.ndarray | None = None,
    ) -> None:
        self.frame_type = frame_type
        self.width = width or 0
        self.height = height or 0
        self.bytes_per_pixel = bytes_per_pixel or 0
        self.timestamp = 0
        self.sequence = 0
        self.exposure = 0.0
        self.gain = 0.0
        self.gamma = 0.0
        self._data: np.ndarray | None = None
        if numpy_array is not None:
            self._data = np.ascontiguousarray(numpy_array, dtype=np.float32)
        elif width and height and bytes_per_pixel:
            color = bytes_per_pixel == 4 and frame_type == FrameType.Color
            self._data = np.zeros((height, width, 4), np.uint8) if color else np.zeros((height, width), np.float32)

    def asarray(self, dtype: Any = None) -> np.ndarray:
        """Colour as HxWx4 uint8, IR and depth as HxW float32 (views, valid until release)."""
        if self._data is None:
            msg = "Cannot determine type of data. Specify dtype explicitly."
            raise ValueError(msg)
        if dtype is None and self.frame_type < 0:
            msg = "Cannot determine type of data. Specify dtype explicitly."
            raise ValueError(msg)
        if dtype is not None and dtype not in (np.uint8, np.float32):
            msg = "np.uint8 or np.float32 is only supported"
            raise ValueError(msg)
        want = dtype or (np.uint8 if self.frame_type == FrameType.Color else np.float32)
        if self._data.dtype != np.dtype(want):
            return self._data.view(want).reshape(self.height, self.width, -1).squeeze()
        return self._data

    def _spoil(self) -> None:
        if self._data is not None:
            if self._data.dtype == np.uint8:
                self._data[...] = 0xA5
            else:
                self._data[...] = np.nan


class FrameMap:
    """``libfreenect2::FrameMap``: indexable by FrameType, its int value, or 'color' / 'ir' / 'depth'."""

    def __init__(self, take_ownership: bool = False) -> None:
        self._frames: dict[int, Frame] = {}

    def __getitem__(self, key: Any) -> Frame:
        if isinstance(key, str):
            try:
                key = {"color": FrameType.Color, "ir": FrameType.Ir, "depth": FrameType.Depth}[key.lower()]
            except KeyError:
                raise ValueError("Not supported") from None
        if not isinstance(key, int):
            raise KeyError("")
        return self._frames[int(key)]


# -- the devices ---------------------------------------------------------------------------------------------


@dataclass
class _Plugged:
    archive: Archive
    hang_after: int | None
    real_time: bool
    next_index: int = 0
    delivered: int = 0
    hung: bool = False
    hung_once: bool = False
    attached: bool = True


@dataclass
class _State:
    devices: dict[str, _Plugged] = field(default_factory=dict)
    pipelines: tuple[str, ...] = ALL_PIPELINES
    lock: threading.Lock = field(default_factory=threading.Lock)


_state = _State()


def attach(
    archive: str | Path, *, serial: str | None = None, hang_after: int | None = None, real_time: bool = False
) -> str:
    """Plug in a fake Kinect that plays ``archive``; returns its serial number.

    ``hang_after``: stop delivering after that many framesets, once, until the device restarts.
    ``real_time``: deliver at the recorded pace instead of as fast as frames are taken.
    """
    arch = read_archive(archive)
    serial = serial or arch.serial
    with _state.lock:
        _state.devices[serial] = _Plugged(archive=arch, hang_after=hang_after, real_time=real_time)
    return serial


def detach(serial: str) -> None:
    """Unplug a fake Kinect: gone from enumeration, its open device delivers nothing more."""
    with _state.lock:
        plugged = _state.devices.pop(serial, None)
    if plugged is not None:
        plugged.attached = False


def reset(pipelines: tuple[str, ...] = ALL_PIPELINES) -> None:
    """Unplug everything and choose which packet pipelines this 'build' has."""
    with _state.lock:
        for p in _state.devices.values():
            p.attached = False
        _state.devices.clear()
        _state.pipelines = tuple(pipelines)


class SyncMultiFrameListener:
    """Collects one frame of each subscribed type; ``waitForNewFrame`` blocks until it has them."""

    def __init__(self, frame_types: int = FrameType.Color | FrameType.Ir | FrameType.Depth) -> None:
        self.frame_types = int(frame_types)
        self._device: Freenect2Device | None = None
        self._cond = threading.Condition()
        self._out: FrameMap | None = None

    def hasNewFrame(self) -> bool:  # noqa: N802
        device = self._device
        return device is not None and device._ready()

    def waitForNewFrame(self, frame_map: FrameMap | None = None) -> FrameMap:  # noqa: N802
        """Blocks — forever, when the device hangs or is gone (as libfreenect2 does)."""
        frame_map = frame_map if frame_map is not None else FrameMap()
        while True:
            device = self._device
            if device is not None and device._ready():
                frame_map._frames = device._take(self.frame_types)
                self._out = frame_map
                return frame_map
            with self._cond:
                self._cond.wait(0.005)

    def release(self, frame_map: FrameMap) -> None:
        for frame in frame_map._frames.values():
            frame._spoil()
        frame_map._frames = {}


class Freenect2Device:
    """An opened fake Kinect."""

    def __init__(self, serial: str, plugged: _Plugged, pipeline: PacketPipeline | None) -> None:
        self._serial = serial
        self._plugged = plugged
        self.pipeline = pipeline
        self._color_listener: SyncMultiFrameListener | None = None
        self._depth_listener: SyncMultiFrameListener | None = None
        self._running = False
        self._closed = False
        self._t0 = 0.0
        self._tick0: int | None = None

    def getSerialNumber(self) -> str:  # noqa: N802
        return self._serial

    def getFirmwareVersion(self) -> str:  # noqa: N802
        return self._plugged.archive.firmware

    def getColorCameraParams(self) -> ColorCameraParams:  # noqa: N802
        return ColorCameraParams(**self._plugged.archive.color_params.to_dict())

    def getIrCameraParams(self) -> IrCameraParams:  # noqa: N802
        return IrCameraParams(**self._plugged.archive.ir_params.to_dict())

    def setColorFrameListener(self, listener: SyncMultiFrameListener) -> None:  # noqa: N802
        self._color_listener = listener
        listener._device = self

    def setIrAndDepthFrameListener(self, listener: SyncMultiFrameListener) -> None:  # noqa: N802
        self._depth_listener = listener
        listener._device = self

    # like pylibfreenect2, these return None (libfreenect2's bool is not passed on)
    def start(self) -> None:
        self.startStreams(True, True)

    def startStreams(self, rgb: bool, depth: bool) -> None:  # noqa: N802
        if self._closed or not self._plugged.attached:
            return
        self._running = True
        self._plugged.hung = False  # a restart cures the hang
        self._t0 = time.monotonic()
        self._tick0 = None

    def stop(self) -> None:
        self._running = False

    def close(self) -> None:
        self._running = False
        self._closed = True

    @property
    def end_of_archive(self) -> bool:
        """Fake-only: every frameset of the archive was delivered (a real Kinect never ends)."""
        return self._plugged.next_index >= len(self._plugged.archive)

    # -- delivery, called by the listener --------------------------------------------------------------
    def _ready(self) -> bool:
        p = self._plugged
        if not (self._running and p.attached) or p.hung or self.end_of_archive:
            return False
        if p.hang_after is not None and not p.hung_once and p.delivered >= p.hang_after:
            p.hung = p.hung_once = True
            return False
        if p.real_time:
            ticks = p.archive.entries[p.next_index]["depth"][0]
            if self._tick0 is None:
                self._tick0 = ticks
            due = self._t0 + ((ticks - self._tick0) % 2**32) * TICK_NS / 1e9
            return time.monotonic() >= due
        return True

    def _take(self, frame_types: int) -> dict[int, Frame]:
        p = self._plugged
        af: ArchiveFrame = p.archive.frame(p.next_index)
        p.next_index += 1
        p.delivered += 1
        out: dict[int, Frame] = {}
        parts = (
            (FrameType.Color, af.color, af.color_stamp, 4),
            (FrameType.Depth, af.depth, af.depth_stamp, 4),
            (FrameType.Ir, af.ir, af.ir_stamp, 4),
        )
        for ftype, data, stamp, bpp in parts:
            if not frame_types & ftype or data is None or stamp is None:
                continue
            f = Frame(frame_type=int(ftype))
            f._data = np.array(data, copy=True)
            f.height, f.width = data.shape[:2]
            f.bytes_per_pixel = bpp
            f.timestamp, f.sequence = stamp
            if ftype == FrameType.Color:
                f.exposure, f.gain, f.gamma = 16.0, 1.0, 1.0
            out[int(ftype)] = f
        return out


class Freenect2:
    """The library context: enumerates and opens the attached fake Kinects."""

    def enumerateDevices(self) -> int:  # noqa: N802
        with _state.lock:
            self._serials = list(_state.devices)
        return len(self._serials)

    def getDeviceSerialNumber(self, idx: int) -> str:  # noqa: N802
        if not hasattr(self, "_serials"):
            self.enumerateDevices()
        return self._serials[idx]

    def getDefaultDeviceSerialNumber(self) -> str:  # noqa: N802
        return self.getDeviceSerialNumber(0) if self.enumerateDevices() else ""

    def openDevice(self, name: int | str | bytes, pipeline: PacketPipeline | None = None) -> Freenect2Device | None:  # noqa: N802
        """The device, or None when no such device is attached (libfreenect2 returns NULL)."""
        if isinstance(name, int):
            if name >= self.enumerateDevices():
                return None
            name = self._serials[name]
        elif isinstance(name, bytes):
            name = name.decode()
        elif not isinstance(name, str):
            msg = "device name must be of str, bytes or integer type"
            raise ValueError(msg)
        with _state.lock:
            plugged = _state.devices.get(name)
        if plugged is None:
            return None
        return Freenect2Device(name, plugged, pipeline)

    def openDefaultDevice(self, pipeline: PacketPipeline | None = None) -> Freenect2Device | None:  # noqa: N802
        return self.openDevice(0, pipeline)


class Registration:
    """``libfreenect2::Registration``; the fake's depth has no lens distortion, so undistortion copies."""

    def __init__(self, irparams: IrCameraParams, cparams: ColorCameraParams) -> None:
        self.ir = irparams
        self.color = cparams

    def undistortDepth(self, depth: Frame, undistorted: Frame) -> None:  # noqa: N802
        undistorted._data = np.array(depth.asarray(np.float32), copy=True)
        undistorted.height, undistorted.width = undistorted._data.shape

    def getPointXYZ(self, undistorted: Frame, r: int, c: int) -> tuple[float, float, float]:  # noqa: N802
        """libfreenect2 registration.cpp: metres, NaN for invalid depth."""
        z = float(undistorted.asarray(np.float32)[r, c]) / 1000.0
        if not np.isfinite(z) or z <= 0.001:
            return (float("nan"),) * 3
        x = (c + 0.5 - self.ir.cx) / self.ir.fx * z
        y = (r + 0.5 - self.ir.cy) / self.ir.fy * z
        return (x, y, z)
