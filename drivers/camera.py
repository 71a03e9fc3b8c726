"""What every 3D camera driver delivers: calibration, device info and framesets.

Shared by the RealSense and Kinect v2 drivers, the simulator (which writes recordings with the same
calibration) and the daemon (which stores them). Calibration round-trips through plain dicts so it
can live in store attributes (``to_dict`` / ``from_dict``, CONVENTIONS.md 9).
"""

from __future__ import annotations

import time
from abc import abstractmethod
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from typing import Any, ClassVar

import numpy as np

from phenorig.drivers.base import Device
from phenorig.drivers.errors import DeviceDisconnectedError, DeviceInitError, DeviceTimeoutError, EndOfRecordingError

#: distortion models, named as librealsense names them (rs.distortion.*)
DISTORTION_MODELS = ("none", "brown_conrady", "modified_brown_conrady", "inverse_brown_conrady", "kannala_brandt4")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of one stream: pixel = (fx * x / z + ppx, fy * y / z + ppy) before distortion."""

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    model: str = "none"
    coeffs: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        if self.model not in DISTORTION_MODELS:
            msg = f"unknown distortion model {self.model!r}; known: {', '.join(DISTORTION_MODELS)}"
            raise ValueError(msg)
        object.__setattr__(self, "coeffs", tuple(float(c) for c in self.coeffs))

    @property
    def matrix(self) -> np.ndarray:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.ppx], [0.0, self.fy, self.ppy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["coeffs"] = list(self.coeffs)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Intrinsics:
        return cls(**{**d, "coeffs": tuple(d.get("coeffs", (0.0,) * 5))})


@dataclass(frozen=True)
class Extrinsics:
    """Rigid transform from one stream's frame to another's: p_to = R @ p_from + t (metres)."""

    rotation: tuple[float, ...] = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)  # row-major 3x3
    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous transform."""
        m = np.eye(4)
        m[:3, :3] = np.asarray(self.rotation, dtype=float).reshape(3, 3)
        m[:3, 3] = self.translation
        return m

    def to_dict(self) -> dict[str, Any]:
        return {"rotation": list(self.rotation), "translation": list(self.translation)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Extrinsics:
        return cls(rotation=tuple(d["rotation"]), translation=tuple(d["translation"]))  # type: ignore[arg-type]


@dataclass(frozen=True)
class CameraCalibration:
    """Static calibration of an RGB-D camera, as stored in ``cameras/<name>`` attributes.

    ``depth_scale`` converts raw depth units to metres (RealSense z16: typically 0.001; Kinect v2
    depth stored as uint16 mm: 0.001).
    """

    color: Intrinsics
    depth: Intrinsics
    depth_to_color: Extrinsics
    depth_scale: float
    ir: Intrinsics | None = None
    #: the SDK's own calibration where a pinhole + rigid transform does not capture it (Kinect v2:
    #: libfreenect2's IR and colour parameters, which ``Registration`` needs), JSON-able
    vendor_params: dict[str, Any] = field(default_factory=dict, compare=False, hash=False)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "color_intrinsics": self.color.to_dict(),
            "depth_intrinsics": self.depth.to_dict(),
            "depth_to_color": self.depth_to_color.to_dict(),
            "depth_scale": self.depth_scale,
        }
        if self.ir is not None:
            d["ir_intrinsics"] = self.ir.to_dict()
        if self.vendor_params:
            d["vendor_params"] = self.vendor_params
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> CameraCalibration:
        ir = d.get("ir_intrinsics")
        return cls(
            color=Intrinsics.from_dict(d["color_intrinsics"]),
            depth=Intrinsics.from_dict(d["depth_intrinsics"]),
            depth_to_color=Extrinsics.from_dict(d["depth_to_color"]),
            depth_scale=float(d["depth_scale"]),
            ir=Intrinsics.from_dict(ir) if ir else None,
            vendor_params=dict(d.get("vendor_params", {})),
        )


@dataclass(frozen=True)
class DeviceInfo:
    """What the device says it is."""

    model: str
    serial: str
    firmware: str = ""
    usb_type: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Frameset:
    """One synchronised set of frames from a camera.

    ``color`` is HxWx3 uint8 RGB; ``depth`` is HxW uint16 in units of ``depth_scale``; ``ir`` is
    HxW uint16 when enabled. ``t_host_ns`` is the host monotonic clock at arrival;
    ``t_device_ns`` is the device's own timestamp in ``time_domain`` (kept raw: the daemon fits
    device->host offset and drift per stream).
    """

    t_host_ns: int
    t_device_ns: int
    time_domain: str
    frame_number: int
    color: np.ndarray | None
    depth: np.ndarray | None
    ir: np.ndarray | None = None
    metadata: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class MotionSample:
    """One accelerometer (m/s^2) or gyroscope (rad/s) sample of a camera's IMU."""

    stream: str  # "accel" or "gyro"
    t_host_ns: int
    t_device_ns: int
    frame_number: int
    xyz: tuple[float, float, float]


class Camera(Device):
    """One RGB-D camera opened from a URL (``realsense://``, ``kinect2://`` and their file/fake variants).

    The base owns the timeout loop and the drop / frame counters (CONVENTIONS.md 1: python-can's
    ``BusABC.recv`` owns the loop, the subclass implements ``_recv_internal``); a subclass only talks
    to its SDK in :meth:`_start`, :meth:`_stop` and :meth:`_wait_internal`.

    Counters in :meth:`stats`: ``framesets``, ``drops`` (frame-number gaps of the primary stream),
    ``drops_<stream>``, ``motion_samples``, ``timeouts``, ``reconnects``, ``restarts``.
    """

    kind: ClassVar[str] = "camera"
    #: the stream whose frame numbers number the framesets
    primary_stream: ClassVar[str] = "depth"

    def __init__(self, url: str) -> None:
        super().__init__(url)
        self._started = False

    # -- what every camera tells about itself -------------------------------------------------
    @property
    @abstractmethod
    def calibration(self) -> CameraCalibration:
        """Static calibration of the streams as configured (valid once opened)."""

    @property
    @abstractmethod
    def info(self) -> DeviceInfo:
        """Model, serial, firmware and USB type."""

    # -- streaming ------------------------------------------------------------------------------
    def start(self) -> None:
        """Start streaming; a second call is a no-op."""
        if self._closed:
            msg = f"camera {self.url} is closed; open it again with open_device({self.url!r})"
            raise DeviceInitError(msg)
        if self._started:
            return
        self._start()
        self._started = True

    def stop(self) -> None:
        """Stop streaming; safe to call when not started."""
        if not self._started:
            return
        self._started = False
        self._stop()

    @property
    def streaming(self) -> bool:
        return self._started

    def wait_frames(self, timeout: float = 1.0) -> Frameset:
        """The next frameset, waiting at most ``timeout`` seconds.

        Raises:
            DeviceTimeoutError: nothing arrived in time (counted as ``timeouts``).
            DeviceDisconnectedError: the camera vanished; :meth:`reconnect` restores the stream.
            EndOfRecordingError: a recording played to its end.
        """
        if not self._started:
            msg = f"camera {self.url} is not streaming; call start() (or reconnect() after a disconnect) first"
            raise DeviceInitError(msg)
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            fs = self._wait_internal(max(remaining, 0.0))
            if fs is not None:
                self.counters["framesets"] += 1
                return fs
            if remaining <= 0:
                self.counters["timeouts"] += 1
                msg = f"no frameset from {self.url} within {timeout:.1f} s"
                raise DeviceTimeoutError(msg)

    def iter_frames(self, timeout: float = 1.0) -> Iterator[Frameset]:
        """Every frameset of a recording, until it has played to its end (``timeout`` per frameset).

        On a live camera this never ends; errors other than :class:`EndOfRecordingError` (a
        timeout, an unplug) propagate as from :meth:`wait_frames`.
        """
        while True:
            try:
                fs = self.wait_frames(timeout)
            except EndOfRecordingError:
                return
            yield fs

    def poll_motion(self) -> list[MotionSample]:
        """IMU samples that arrived since the last call (empty for cameras without an IMU)."""
        return []

    def count_drops(self, stream: str, n: int) -> None:
        """Count ``n`` lost frames of ``stream`` (frame-number gaps) as ``drops_<stream>``.

        ``drops`` counts lost framesets: the gaps of :attr:`primary_stream` (depth), so that it
        matches what the store's ``count_drop`` of the camera stream means.
        """
        if n > 0:
            self.counters[f"drops_{stream}"] += n
            if stream == self.primary_stream:
                self.counters["drops"] += n

    def stats(self) -> dict[str, int]:
        out = super().stats()
        out.setdefault("drops", 0)
        return out

    def _reopen(self, what: str, *, attempts: int, backoff_s: float) -> None:
        """The retry loop of every camera's ``reconnect()``: ``_open()`` and ``start()`` until they
        succeed, the back-off doubling per attempt (the subclass resets its own state first).

        Raises:
            DeviceDisconnectedError: ``what`` did not come back within ``attempts``.
        """
        last: Exception | None = None
        for attempt in range(attempts):
            try:
                self._open()
                self.start()
            except DeviceInitError as exc:  # not found yet, not a recording yet, init failed
                last = exc
                time.sleep(backoff_s * 2**attempt)
                continue
            self.counters["reconnects"] += 1
            return
        msg = f"{what} did not come back after {attempts} attempts: {last}"
        raise DeviceDisconnectedError(msg)

    def _open(self) -> None:
        """Subclass hook for :meth:`_reopen`: find the device or recording again."""
        raise NotImplementedError(f"{type(self).__name__} cannot be re-opened")

    @abstractmethod
    def _start(self) -> None:
        """Open the SDK's streams."""

    @abstractmethod
    def _stop(self) -> None:
        """Close the SDK's streams."""

    @abstractmethod
    def _wait_internal(self, timeout: float) -> Frameset | None:
        """A frameset, or ``None`` when none is ready within ``timeout`` seconds."""

    def _close(self) -> None:
        self.stop()

    def __enter__(self) -> Camera:
        return self


class FrameNumberTracker:
    """Counts frame-number gaps of one stream as drops (``n`` after ``n - 3`` means 2 lost).

    Frame numbers that go backwards (a device restart, a looped recording) reset the tracker
    instead of counting negative drops; a repeated number is a duplicate and reported as such.
    """

    def __init__(self) -> None:
        self.last: int | None = None

    def update(self, frame_number: int) -> int | None:
        """Drops since the previous frame, or ``None`` when ``frame_number`` repeats the previous one."""
        last, self.last = self.last, frame_number
        if last is None or frame_number < last:
            return 0
        if frame_number == last:
            return None
        return frame_number - last - 1
