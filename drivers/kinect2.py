"""Kinect v2 through pylibfreenect2 (an adapter; the module is imported only when a URL asks for it).

URLs::

    kinect2://<serial>?pipeline=opencl&ir=1        a Kinect v2 on USB 3 (serial optional if only one)
    fake+kinect2:///path/archive?hang_after=50     a frame archive served by the pylibfreenect2 fake

Options: ``pipeline`` (``auto`` | ``opencl`` | ``cuda`` | ``cpu`` | ``opengl``; ``auto`` tries
OpenCL, CUDA, then CPU and never OpenGL, which needs an X display a headless daemon does not
have), ``ir`` (deliver the IR image too), ``hang_timeout`` (seconds without a frameset before the
device is restarted: libfreenect2 is known to hang in ``waitForNewFrame`` after 1-11 hours of
streaming, libfreenect2 issue #414, and Protonect gained a timeout for it in PR #612 (issue #598);
each restart is counted as ``restarts``). The fake
also takes ``hang_after`` (hang once after N framesets) and ``real_time``.

pylibfreenect2's ``waitForNewFrame`` has no timeout (it blocks in C++ without the GIL), so the
adapter polls ``hasNewFrame`` and calls ``waitForNewFrame`` only when a frameset is complete.

Frames: colour 1920x1080 BGRX -> HxWx3 RGB uint8; depth 512x424 float32 mm -> uint16 mm with 0,
NaN, inf and values beyond 65535 mm stored as 0 (invalid); IR float32 -> uint16. Timestamps are
libfreenect2 ticks of 0.125 ms (uint32, unwrapped here) -> ns; the depth frame's sequence number
numbers the frameset and gaps are counted as drops. libfreenect2's own IR and colour parameters
(IR: fx, fy, cx, cy, k1, k2, k3, p1, p2; colour: pinhole, shift_d, shift_m, mx_*, my_*) go into
``calibration.vendor_params`` so analysis can register depth to colour as libfreenect2 does.
"""

from __future__ import annotations

import importlib
import os
import time
from dataclasses import dataclass
from types import ModuleType
from typing import Any

import cv2
import numpy as np

from phenorig.drivers.base import host_now_ns
from phenorig.drivers.camera import (
    Camera,
    CameraCalibration,
    DeviceInfo,
    Extrinsics,
    FrameNumberTracker,
    Frameset,
    Intrinsics,
)
from phenorig.drivers.errors import (
    CameraNotFoundError,
    DeviceDisconnectedError,
    DeviceInitError,
    DeviceNotAvailableError,
    EndOfRecordingError,
    UnknownDeviceError,
)
from phenorig.drivers.kinect_archive import TICK_NS, ColorParams

INSTALL_HINT = (
    "pylibfreenect2 is not installed (it needs libfreenect2, which is built from source): "
    "git clone https://github.com/OpenKinect/libfreenect2 && cd libfreenect2 && mkdir build && cd build && "
    "cmake .. -DCMAKE_INSTALL_PREFIX=$HOME/freenect2 -DENABLE_CXX11=ON && make && make install; "
    "sudo cp ../platform/linux/udev/90-kinect2.rules /etc/udev/rules.d/; then "
    "LIBFREENECT2_INSTALL_PREFIX=$HOME/freenect2 pip install pylibfreenect2 (or pip install 'phenorig[kinect]') "
    "and export LD_LIBRARY_PATH=$HOME/freenect2/lib. Without a Kinect, use fake+kinect2:///path/archive"
)

PIPELINES = {
    "opencl": "OpenCLPacketPipeline",
    "cuda": "CudaPacketPipeline",
    "cpu": "CpuPacketPipeline",
    "opengl": "OpenGLPacketPipeline",
}
#: what ``pipeline=auto`` tries, in order: never OpenGL (it needs an X display)
AUTO_ORDER = ("opencl", "cuda", "cpu")
COLOR_SIZE = (1920, 1080)
DEPTH_SIZE = (512, 424)
TIME_DOMAIN = "kinect2_ticks"  # device clock, 0.125 ms ticks


def import_pylibfreenect2() -> ModuleType:
    """The real module, or :class:`DeviceNotAvailableError` saying how to install it."""
    try:
        return importlib.import_module("pylibfreenect2")
    except (ImportError, OSError) as exc:  # OSError: libfreenect2.so not on the library path
        msg = f"{INSTALL_HINT} ({exc})"
        raise DeviceNotAvailableError(msg) from exc


def list_kinects(module: ModuleType | None = None) -> list[DeviceInfo]:
    """Connected Kinect v2 serial numbers (libfreenect2 reports nothing more without opening)."""
    mod = module if module is not None else import_pylibfreenect2()
    fn = mod.Freenect2()
    n = fn.enumerateDevices()
    return [DeviceInfo(model="Kinect v2", serial=_text(fn.getDeviceSerialNumber(i))) for i in range(n)]


def _text(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


@dataclass(frozen=True)
class Kinect2Config:
    pipeline: str = "auto"
    ir: bool = False
    hang_timeout: float = 2.0

    def __post_init__(self) -> None:
        if self.pipeline != "auto" and self.pipeline not in PIPELINES:
            msg = f"unknown Kinect packet pipeline {self.pipeline!r}; use auto, {', '.join(PIPELINES)}"
            raise UnknownDeviceError(msg)
        if self.hang_timeout <= 0:
            msg = f"hang_timeout must be > 0 s, got {self.hang_timeout}"
            raise UnknownDeviceError(msg)


OPTIONS: dict[str, Any] = {"pipeline": "auto", "ir": False, "hang_timeout": 2.0}
FAKE_OPTIONS: dict[str, Any] = {**OPTIONS, "hang_after": -1, "real_time": False}


class _Unwrap:
    """libfreenect2 timestamps are uint32 ticks: they wrap after 6.2 days of streaming."""

    def __init__(self) -> None:
        self.last: int | None = None
        self.offset = 0

    def __call__(self, ticks: int) -> int:
        if self.last is not None and ticks < self.last and self.last - ticks > 2**31:
            self.offset += 2**32
        self.last = ticks
        return ticks + self.offset


class Kinect2Camera(Camera):
    """A Kinect v2 through any module with pylibfreenect2's API (the real one, or the fake)."""

    def __init__(self, url: str, *, module: ModuleType, serial: str = "", config: Kinect2Config | None = None) -> None:
        super().__init__(url)
        self.module = module
        self.serial = serial
        self.config = config or Kinect2Config()
        self._fn: Any = None
        self._device: Any = None
        self._listener: Any = None
        self.registration: Any = None
        self.pipeline_name = ""
        self._calibration: CameraCalibration | None = None
        self._firmware = ""
        self._trackers: dict[str, FrameNumberTracker] = {}
        self._unwrap = {"color": _Unwrap(), "depth": _Unwrap(), "ir": _Unwrap()}
        self._last_frame_mono = 0.0
        try:
            self._open()
        except BaseException:
            self._closed = True
            raise

    @classmethod
    def from_url(cls, url: Any, *, module: ModuleType | None = None) -> Kinect2Camera:
        """Open ``kinect2://<serial>`` (needs pylibfreenect2) or ``fake+kinect2:///archive``.

        Raises:
            DeviceNotAvailableError: pylibfreenect2 is missing (says how to install it).
            CameraNotFoundError: no Kinect with that serial.
            NotARecordingError: the fake's archive is missing or invalid.
            UnknownDeviceError: an unknown option or pipeline.
        """
        if url.variant == "fake":
            opts = url.take_options(FAKE_OPTIONS)
            from phenorig.drivers.fakes import pylibfreenect2_fake as fake

            hang_after = opts.pop("hang_after")
            real_time = opts.pop("real_time")
            serial = fake.attach(url.path or url.host, hang_after=hang_after if hang_after >= 0 else None, real_time=real_time)
            return cls(url.raw, module=module or fake, serial=serial, config=Kinect2Config(**opts))
        if url.variant:
            msg = f"kinect2 has no {url.variant!r} variant ({url.raw}); use kinect2://SERIAL or fake+kinect2:///archive"
            raise DeviceInitError(msg)
        opts = url.take_options(OPTIONS)
        config = Kinect2Config(**opts)
        return cls(url.raw, module=module or import_pylibfreenect2(), serial=url.host, config=config)

    # -- opening ------------------------------------------------------------------------------------------
    def _serials(self) -> list[str]:
        self._fn = self._fn or self.module.Freenect2()
        n = self._fn.enumerateDevices()
        return [_text(self._fn.getDeviceSerialNumber(i)) for i in range(n)]

    def _make_pipeline(self) -> Any:
        names = AUTO_ORDER if self.config.pipeline == "auto" else (self.config.pipeline,)
        if "opengl" in names and not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
            msg = (
                f"{self.url}: the OpenGL packet pipeline needs an X display and none is set (headless daemon); "
                f"use pipeline=opencl, cuda or cpu"
            )
            raise DeviceInitError(msg)
        problems = []
        for name in names:
            cls = getattr(self.module, PIPELINES[name], None)
            if cls is None:
                problems.append(f"{name}: not compiled into this libfreenect2")
                continue
            try:
                pipeline = cls()
            except (RuntimeError, OSError) as exc:
                problems.append(f"{name}: {exc}")
                continue
            self.pipeline_name = name
            return pipeline
        msg = (
            f"{self.url}: no usable packet pipeline ({'; '.join(problems)}); "
            f"rebuild libfreenect2 with OpenCL or CUDA, or use pipeline=cpu"
        )
        raise DeviceInitError(msg)

    def _open(self) -> None:
        serials = self._serials()
        if not self.serial:
            if not serials:
                msg = f"{self.url}: no Kinect v2 found (check USB 3 and the udev rule 90-kinect2.rules)"
                raise CameraNotFoundError(msg)
            self.serial = serials[0]
        elif self.serial not in serials:
            msg = f"Kinect v2 with serial {self.serial} is not connected; connected: {', '.join(serials) or 'none'}"
            raise CameraNotFoundError(msg)
        pipeline = self._make_pipeline()
        device = self._fn.openDevice(self.serial, pipeline=pipeline)
        if device is None:
            msg = f"libfreenect2 could not open Kinect v2 {self.serial} (in use by another process?)"
            raise DeviceInitError(msg)
        ft = self.module.FrameType
        types = ft.Color | ft.Depth | (ft.Ir if self.config.ir else 0)
        listener = self.module.SyncMultiFrameListener(types)
        device.setColorFrameListener(listener)
        device.setIrAndDepthFrameListener(listener)
        self._device, self._listener = device, listener
        self._firmware = _text(device.getFirmwareVersion())
        self._read_params()

    def _read_params(self) -> None:
        """Calibration from the device (libfreenect2 reads the camera's tables when streams start)."""
        ir = self._device.getIrCameraParams()
        color = self._device.getColorCameraParams()
        self.registration = self.module.Registration(ir, color)
        ir_d = {k: float(getattr(ir, k)) for k in ("fx", "fy", "cx", "cy", "k1", "k2", "k3", "p1", "p2")}
        color_names = list(ColorParams.__dataclass_fields__)  # pylibfreenect2 exposes each as a property
        color_d = {k: float(getattr(color, k)) for k in color_names if hasattr(color, k)}
        depth_i = Intrinsics(
            DEPTH_SIZE[0],
            DEPTH_SIZE[1],
            ir_d["fx"],
            ir_d["fy"],
            ir_d["cx"],
            ir_d["cy"],
            "brown_conrady",
            (ir_d["k1"], ir_d["k2"], ir_d["p1"], ir_d["p2"], ir_d["k3"]),  # OpenCV / Brown order
        )
        color_i = Intrinsics(COLOR_SIZE[0], COLOR_SIZE[1], color_d["fx"], color_d["fy"], color_d["cx"], color_d["cy"])
        self._calibration = CameraCalibration(
            color=color_i,
            depth=depth_i,
            # libfreenect2 maps depth to colour with shift_d / shift_m and the mx/my polynomials,
            # not a rigid transform: identity here, the mapping is in vendor_params
            depth_to_color=Extrinsics(),
            depth_scale=0.001,
            ir=depth_i if self.config.ir else None,
            vendor_params={"sdk": "libfreenect2", "ir_params": ir_d, "color_params": color_d},
        )

    # -- Camera API ---------------------------------------------------------------------------------------------
    @property
    def calibration(self) -> CameraCalibration:
        """libfreenect2's parameters; read again at start(), when the device reports its own tables."""
        assert self._calibration is not None
        return self._calibration

    @property
    def info(self) -> DeviceInfo:
        return DeviceInfo(model="Kinect v2", serial=self.serial, firmware=self._firmware, usb_type="3.0")

    def _start(self) -> None:
        if self._device is None:
            self._open()
        if self._device.start() is False:  # libfreenect2 returns false; pylibfreenect2 passes None on
            msg = f"libfreenect2 could not start Kinect v2 {self.serial}"
            raise DeviceInitError(msg)
        self._read_params()
        self._last_frame_mono = time.monotonic()

    def _stop(self) -> None:
        if self._device is None:
            return
        self._device.stop()
        self._device.close()
        self._device = self._listener = None

    def _restart(self) -> None:
        """Cure a hung libfreenect2: stop, close, open again, start; counted as ``restarts``."""
        self.counters["restarts"] += 1
        self._stop()
        if self.serial not in self._serials():
            self._started = False
            msg = f"Kinect v2 {self.serial} was unplugged ({self.url}); call reconnect() to resume"
            raise DeviceDisconnectedError(msg)
        self._open()
        self._start()

    def _wait_internal(self, timeout: float) -> Frameset | None:
        deadline = time.monotonic() + timeout
        while True:
            if self._listener.hasNewFrame():
                frames = self._listener.waitForNewFrame()
                try:
                    fs = self._convert(frames)
                finally:
                    self._listener.release(frames)
                self._last_frame_mono = time.monotonic()
                if fs is not None:
                    return fs
                continue
            if getattr(self._device, "end_of_archive", False):
                msg = f"Kinect archive of {self.url} played to its end ({self.counters['framesets']} framesets)"
                raise EndOfRecordingError(msg)
            now = time.monotonic()
            if now - self._last_frame_mono > self.config.hang_timeout:
                self._restart()
                continue
            if now >= deadline:
                return None
            time.sleep(min(0.002, max(deadline - now, 0.0)))

    def reconnect(self, *, attempts: int = 5, backoff_s: float = 0.5) -> None:
        """Open the Kinect again once it enumerates (back-off doubles per attempt)."""
        self._started = False
        if self._device is not None:
            self._stop()
        self._reopen(f"Kinect v2 {self.serial}", attempts=attempts, backoff_s=backoff_s)

    def _close(self) -> None:
        self._started = False
        self._stop()

    # -- frames --------------------------------------------------------------------------------------------------
    def _stamp(self, stream: str, frame: Any) -> tuple[int, int]:
        ticks = self._unwrap[stream](int(frame.timestamp))
        return ticks * TICK_NS, int(frame.sequence)

    def _count(self, stream: str, sequence: int) -> int | None:
        gap = self._trackers.setdefault(stream, FrameNumberTracker()).update(sequence)
        if gap:
            self.count_drops(stream, gap)
        return gap

    def _convert(self, frames: Any) -> Frameset | None:
        t_host = host_now_ns()
        color_f, depth_f = frames["color"], frames["depth"]
        t_dev, seq = self._stamp("depth", depth_f)
        gap = self._count("depth", seq)
        if gap is None:  # the same frameset again
            return None
        c_dev, c_seq = self._stamp("color", color_f)
        self._count("color", c_seq)
        bgrx = color_f.asarray(np.uint8)
        # BGRX -> RGB into a new array (libfreenect2 reuses the frame memory); cv2 does it in ~1 ms where
        # numpy's strided copy took 45 ms per 1080p frame -- more than a core at 30 Hz
        color = cv2.cvtColor(bgrx, cv2.COLOR_BGRA2RGB)
        depth = depth_to_uint16_mm(depth_f.asarray(np.float32))
        metadata: dict[str, Any] = {
            "drops": gap,
            "depth_sequence": seq,
            "depth_timestamp_ticks": int(depth_f.timestamp),
            "color_frame_number": c_seq,
            "color_t_device_ns": c_dev,
            "color_timestamp_ticks": int(color_f.timestamp),
            "color_exposure": float(color_f.exposure),
            "color_gain": float(color_f.gain),
            "color_gamma": float(color_f.gamma),
            "pipeline": self.pipeline_name,
        }
        ir = None
        if self.config.ir:
            ir_f = frames["ir"]
            i_dev, i_seq = self._stamp("ir", ir_f)
            self._count("ir", i_seq)
            ir = np.clip(np.nan_to_num(ir_f.asarray(np.float32), nan=0.0, posinf=0.0, neginf=0.0), 0, 65535).astype(np.uint16)
            metadata.update(ir_frame_number=i_seq, ir_t_device_ns=i_dev)
        return Frameset(
            t_host_ns=t_host,
            t_device_ns=t_dev,
            time_domain=TIME_DOMAIN,
            frame_number=seq,
            color=color,
            depth=depth,
            ir=ir,
            metadata=metadata,
        )


def depth_to_uint16_mm(depth_mm: np.ndarray) -> np.ndarray:
    """libfreenect2 float mm -> uint16 mm; 0, NaN, +-inf, negatives and > 65535 mm become 0 (invalid)."""
    d = np.asarray(depth_mm, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0) & (d <= 65535)
    out = np.zeros(d.shape, np.uint16)
    out[valid] = np.rint(d[valid]).astype(np.uint16)
    return out
